"""The dual minimal-force method (`jaxwork.solver.Dual`, ``SolverOptions(method="dual")``) in
float64 and float32 against Clarabel and the analytic two-disk lift, its implicit gradients (`check_grads`, and
against the primal–dual method's), the degenerate cases, and its refusals."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import disk_problem, lift_total, solve_one
from jax.test_util import check_grads

from jaxwork._numerics import small_lu_solve
from jaxwork.errors import JaxworkError
from jaxwork.objects import cup
from jaxwork.pipeline import sample_grasp_problems
from jaxwork.reference import reference_min_force_cone
from jaxwork.solver import (
    CONVERGED,
    UNCERTIFIED,
    GraspProblem,
    Result,
    SolverOptions,
    _dual_method,
    solve_min_force,
    solve_with_second_tries,
)
from jaxwork.solver._polish import AT_LIMIT, IDLE, PRESSING, contact_states

DUAL = SolverOptions(method="dual")
PRIMAL_DUAL = SolverOptions(method="primal-dual")
GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))


force_gradient = jax.jit(jax.grad(lambda t, p: solve_min_force(GraspProblem(**{**vars(p), "disturbance": t}),
                                                               DUAL).total_force))
"""``∂ΣF/∂t`` of one dual solve, compiled once (eager, each test compiled its primitives anew)."""


def _solve(problems, options=DUAL):
    """The library's batch solve (the dual method's second tries included)."""
    return jax.tree.map(np.asarray, solve_with_second_tries(problems, options))


@pytest.fixture(scope="module")
def problems():
    """64 float64 cup problems: 4 grasps × 4 perturbations × 2 gravity directions, at their weight and at 200
    times it (a grip near F_max: both verdicts occur)."""
    lifts = sample_grasp_problems(cup(), 4, 4, GRAVITY, seed=3, chunk=16, dtype=jnp.float64)
    heavy = GraspProblem(**{**vars(lifts), "disturbance": 200 * lifts.disturbance})
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), lifts, heavy)


def test_dual_matches_clarabel_and_the_primal_dual_method(problems):
    res, other = _solve(problems), _solve(problems, PRIMAL_DUAL)
    host = jax.tree.map(np.asarray, problems)
    refs = [reference_min_force_cone(jax.tree.map(lambda x, i=i: x[i], host)) for i in range(len(res.total_force))]
    decided = np.array([r.status in (0, 2) for r in refs])
    feasible = np.array([r.feasible for r in refs])
    assert 0 < feasible.sum() < len(refs)
    assert np.all(res.resisted[decided] == feasible[decided]) and decided.sum() >= 60
    both = decided & feasible
    total = np.array([r.total_force for r in refs])
    # The polished optimum is the exact one, not the smoothed one: no bias to allow for.
    np.testing.assert_allclose(res.total_force[both], total[both], rtol=1e-6)
    assert np.all(res.result == CONVERGED)
    # The same central point as the primal–dual method: same verdicts, forces and prices.
    np.testing.assert_array_equal(res.resisted, other.resisted)
    held = res.resisted
    np.testing.assert_allclose(res.forces[held], other.forces[held], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(res.sensitivity[held], other.sensitivity[held], rtol=1e-4, atol=1e-4)
    for name in ("forces", "friction_wrenches", "contact_wrenches", "slack", "sensitivity", "bias_bound"):
        assert np.all(np.isfinite(getattr(res, name))), name


def test_swapping_the_contacts_changes_nothing(problems):
    per_contact = ("A_scaled", "length_scale", "centers", "normal_wrenches", "valid")
    swapped = GraspProblem(**{**vars(problems), **{k: jnp.flip(getattr(problems, k), axis=1) for k in per_contact}})
    res, other = _solve(problems), _solve(swapped)
    np.testing.assert_array_equal(res.resisted, other.resisted)
    held = res.resisted  # (an unheld wrench's forces, priced by the slack, are not an optimum worth comparing)
    np.testing.assert_allclose(other.total_force[held], res.total_force[held], rtol=1e-9)
    np.testing.assert_allclose(other.forces[held], res.forces[held][:, ::-1], rtol=1e-8, atol=1e-9)


def test_zero_disturbance_needs_no_force_and_is_certified():
    res = solve_one(disk_problem(disturbance=(0.0,) * 6), DUAL)
    assert bool(res.resisted) and int(res.result) == CONVERGED
    assert float(res.total_force) <= 1e-9


def test_dual_lifts_the_two_disk_box_with_the_analytic_force():
    for offset in (0.0, 0.02):
        res = solve_one(disk_problem(offset), DUAL)
        assert bool(res.resisted)
        np.testing.assert_allclose(float(res.total_force), lift_total(offset), rtol=1e-5)


def test_gradients_pass_check_grads_and_match_the_primal_dual_method(problems):
    held = np.flatnonzero(_solve(problems).resisted)[:2]

    def total(options, i):
        one = jax.tree.map(lambda x: x[i], problems)
        return lambda t, c: solve_min_force(
            GraspProblem(**{**vars(one), "disturbance": t, "center_of_mass": c}), options).total_force

    for i in held:
        one = jax.tree.map(lambda x, i=i: x[i], problems)
        args = (one.disturbance, one.center_of_mass)
        f = jax.jit(total(DUAL, i))
        check_grads(f, args, order=1, modes=("rev",), eps=1e-6, rtol=1e-4, atol=1e-6)
        ours = jax.grad(f, argnums=(0, 1))(*args)
        theirs = jax.grad(jax.jit(total(PRIMAL_DUAL, i)), argnums=(0, 1))(*args)
        for a, b in zip(ours, theirs, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_a_missing_contact_and_an_unholdable_wrench_give_no_nan():
    missing = disk_problem(valid=(True, False))
    heavy = disk_problem(disturbance=(0.0, 0.0, -200 * 0.3 * 9.81, 0.0, 0.0, 0.0))
    for problem in (missing, heavy):
        res = solve_one(problem, DUAL)
        assert not bool(res.resisted)
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(res) if jnp.issubdtype(x.dtype, jnp.inexact))
        assert bool(jnp.all(jnp.isfinite(force_gradient(problem.disturbance, problem))))
    assert float(solve_one(missing, DUAL).forces[1]) == 0.0


def test_float32_decides_as_clarabel_and_its_forces_agree_to_1e_3(problems):
    problems32 = jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, problems)
    res = _solve(problems32)
    assert res.forces.dtype == np.float32 and res.sensitivity.dtype == np.float32
    host = jax.tree.map(np.asarray, problems)
    refs = [reference_min_force_cone(jax.tree.map(lambda x, i=i: x[i], host)) for i in range(len(res.total_force))]
    decided = np.array([r.status in (0, 2) for r in refs])
    feasible = np.array([r.feasible for r in refs])
    # Every certified verdict is Clarabel's; at most one decided lane is left uncertified (float32's rounding
    # can leave a lane near f_max there, whichever way the batch is compiled), and it is not trusted.
    converged = res.result == CONVERGED
    assert np.all(res.resisted[decided & converged] == feasible[decided & converged])
    assert np.sum(decided & ~converged) <= 1
    certified = decided & feasible & converged
    assert certified.sum() >= (decided & feasible).sum() - 1
    total = np.array([r.total_force for r in refs])
    np.testing.assert_allclose(res.total_force[certified], total[certified], rtol=1e-3)
    assert not np.any((res.result == UNCERTIFIED) & res.resisted)  # an uncertified verdict is never trusted
    for leaf in jax.tree.leaves(res):
        assert np.all(np.isfinite(leaf))


def test_a_second_try_certifies_what_a_wrong_slack_state_left_uncertified(problems, monkeypatch):
    # Every lane's first polish with the slack in use: the held wrenches go uncertified (and count as not
    # resisted); `solve_with_second_tries` tries again with both states and certifies them as a right first try.
    few = jax.tree.map(lambda x: x[:8], problems)  # the lifts: held
    right = _solve(few)
    monkeypatch.setattr(_dual_method, "SLACK_USED_FRACTION", 0.0)
    first = jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda p: solve_min_force(p, DUAL)))(few))
    held = right.resisted
    assert held.sum() >= 4 and np.all(first.result[held] == UNCERTIFIED) and not np.any(first.resisted)
    again = _solve(few)
    np.testing.assert_array_equal(again.resisted, right.resisted)
    np.testing.assert_allclose(again.total_force[held], right.total_force[held], rtol=1e-9)
    assert np.all(again.result == CONVERGED)


def test_float32_gradients_are_finite_and_near_float64(problems):
    i = int(np.flatnonzero(_solve(problems).resisted)[0])
    one = jax.tree.map(lambda x: x[i], problems)

    def grad_of(dtype):
        cast = jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, one)
        f = jax.jit(jax.grad(lambda t: solve_min_force(GraspProblem(**{**vars(cast), "disturbance": t}),
                                                       DUAL).total_force))
        return np.asarray(f(cast.disturbance))

    g32, g64 = grad_of(jnp.float32), grad_of(jnp.float64)
    assert g32.dtype == np.float32 and np.all(np.isfinite(g32))
    np.testing.assert_allclose(g32, g64, rtol=1e-2, atol=1e-2 * np.abs(g64).max())


def test_contact_states_read_idle_pressing_and_at_limit_contacts():
    states = contact_states(jnp.array([0.0, 5.0, 99.95, 3.0]), jnp.array([True, True, True, False]),
                            jnp.asarray(100.0))
    np.testing.assert_array_equal(states, [IDLE, PRESSING, AT_LIMIT, IDLE])


def test_result_codes_carry_messages():
    assert Result(UNCERTIFIED).message.startswith("the dual method's polish")
    assert {int(code) for code in Result} == {0, 1, 2, 3}


def test_dual_refuses_the_linearised_model_and_unknown_methods():
    with pytest.raises(JaxworkError, match="ellipsoid"):
        SolverOptions(method="dual", model="linearized")
    with pytest.raises(JaxworkError, match="method"):
        SolverOptions(method="newton")


@pytest.mark.parametrize("dtype, tol", [(jnp.float64, 1e-14), (jnp.float32, 1e-5)])
def test_small_lu_solve_is_backward_stable_and_pivots(dtype, tol):
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 8, 8))
    a[:50, 0, 0] = 0.0  # a zero leading entry: nothing works without a row swap
    a[50:100] *= np.logspace(-2, 2, 8)[None, :, None]  # rows spanning decades
    b = rng.normal(size=(200, 8))
    x = jax.jit(jax.vmap(small_lu_solve))(jnp.asarray(a, dtype), jnp.asarray(b, dtype))
    assert x.dtype == dtype
    x = np.asarray(x, np.float64)
    # Normwise backward error |a x − b| / (|a| |x| + |b|): what partial pivoting guarantees (Higham, §9.3).
    residual = np.linalg.norm(np.einsum("nij,nj->ni", a, x) - b, axis=1)
    scale = np.linalg.norm(a, axis=(1, 2)) * np.linalg.norm(x, axis=1) + np.linalg.norm(b, axis=1)
    assert float(np.max(residual / scale)) < tol
