"""The solver's methods as objects (`solver.PrimalDual`, `solver.Dual`), the host batch solve
`solver.solve_problems` against the plain compiled one (`solver.solve_flat`), and the trusted verdict
`SolverResult.held`."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxwork as jw
from jaxwork.errors import JaxworkError
from jaxwork.pipeline import sample_grasp_problems
from jaxwork.solver import (
    CONVERGED,
    MAX_ITERATIONS,
    TRUSTED_BIAS,
    Dual,
    GraspProblem,
    PrimalDual,
    SolverOptions,
    SolverResult,
    solve_flat,
    solve_problems,
)


def test_method_names_resolve_to_hashable_method_objects():
    assert SolverOptions(method="dual").solver == Dual()
    assert SolverOptions(method="primal-dual").solver == PrimalDual()
    assert SolverOptions().solver == Dual() and SolverOptions(model="linearized").solver == PrimalDual()
    assert SolverOptions(method=PrimalDual()).solver is not None and Dual() != PrimalDual()
    assert hash(SolverOptions(method="dual")) == hash(SolverOptions(method="dual"))
    assert {Dual(), Dual(), PrimalDual()} == {Dual(), PrimalDual()}
    assert (Dual.name, PrimalDual.name) == ("dual", "primal-dual")


@pytest.mark.parametrize("method", ["newton", 3, None])
def test_a_bad_method_is_one_sentence_jaxwork_error(method):
    with pytest.raises(JaxworkError, match="method") as info:
        SolverOptions(method=method)
    message = str(info.value)
    assert message.endswith(".") and message.count(". ") == 0
    with pytest.raises(JaxworkError, match="ellipsoid"):
        SolverOptions(method=Dual(), model="linearized")


@pytest.fixture(scope="module")
def problems() -> GraspProblem:
    """16 float64 cup problems: 4 grasps × 2 perturbations × 2 gravity directions."""
    return sample_grasp_problems(jw.cup(), 4, 2, ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071)), seed=3, chunk=8,
                                 dtype=jnp.float64)


@pytest.mark.parametrize("method", ["dual", "primal-dual"])
def test_solve_problems_equals_solve_flat(problems, method, monkeypatch):
    from jaxwork.solver import _methods

    monkeypatch.setattr(_methods, "FIRST_PASS_ITERATIONS", 6)  # the primal–dual second pass on most lanes
    options = SolverOptions(method=method)
    one = jax.tree.map(np.asarray, jax.jit(solve_flat, static_argnames=("options",))(problems, None, None, options))
    both = jax.tree.map(np.asarray, solve_problems(problems, options))
    assert np.all(one.result == CONVERGED) or method == "primal-dual"
    for name in ("forces", "total_force", "resisted", "result", "bias_bound", "slack_fraction"):
        np.testing.assert_allclose(np.asarray(getattr(both, name), np.float64),
                                   np.asarray(getattr(one, name), np.float64), rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_array_equal(both.held, one.held)


def test_held_trusts_converged_lanes_or_small_gaps_and_works_under_jit():
    ones = jnp.ones(4)
    result = SolverResult(forces=jnp.ones((4, 2)), total_force=2 * ones, friction_wrenches=jnp.zeros((4, 2, 6)),
                          contact_wrenches=jnp.zeros((4, 2, 6)), slack=jnp.zeros((4, 6)), slack_fraction=0 * ones,
                          resisted=jnp.array([True, True, True, False]), sensitivity=jnp.zeros((4, 6)),
                          bias_bound=jnp.array([1.0, 0.5 * TRUSTED_BIAS * 3, 2 * TRUSTED_BIAS * 3, 0.0]),
                          disturbance_scale=ones, iterations=jnp.zeros(4, jnp.int32),
                          result=jnp.array([CONVERGED, MAX_ITERATIONS, MAX_ITERATIONS, CONVERGED], jnp.int32))
    expected = [True, True, False, False]
    np.testing.assert_array_equal(result.held, expected)
    np.testing.assert_array_equal(jax.jit(lambda r: r.held)(result), expected)
    np.testing.assert_array_equal(jax.vmap(lambda r: r.held)(result), expected)
    assert dataclasses.is_dataclass(result)
