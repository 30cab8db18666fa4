"""The JAX minimal-force solver's exact ellipsoid model (the default) against Clarabel, a conic interior-point
solver (`reference.reference_min_force_cone`), on real grasp problems; and Clarabel itself against the
analytic two-disk lift.

Problems come from `pipeline.sample_grasp_problems` as in tests/test_solver_reference.py: the fast tier 64 cup
problems in float64, the slow tier (``reference``) ≥ 1,000 on the cup and the paper's objects in float64 and
float32. Run with ``pytest -s`` to see the measured agreement.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PAPER_DATA, disk_problem, lift_total

from jaxwork.objects import cup, paper_object
from jaxwork.pipeline import sample_grasp_problems
from jaxwork.reference import reference_min_force_cone
from jaxwork.solver import GraspProblem, SolverOptions, solve_min_force

GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))  # a lift, and gravity with the object tilted 45°
OPTIONS = SolverOptions()  # the exact ellipsoid


def _solve(problems):
    return jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda p: solve_min_force(p, OPTIONS)))(problems))


def _clarabel(problems):
    host = jax.tree.map(lambda x: np.asarray(x, np.float64) if np.issubdtype(x.dtype, np.floating) else np.asarray(x),
                        problems)
    return [reference_min_force_cone(jax.tree.map(lambda x, i=i: x[i], host)) for i in range(host.disturbance.shape[0])]


def _build(objs, grasps, perturbations, dtype):
    batches = [sample_grasp_problems(obj, grasps, perturbations, GRAVITY, seed=3, chunk=grasps * perturbations,
                                     dtype=dtype) for obj in objs]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *batches)


def _agreement(problems, refs, res):
    """Verdict agreement where Clarabel decided (solved or proved infeasible), and the relative Σ F error
    beyond the smoothing's bias bound where both hold."""
    decided = np.array([r.status in (0, 2) for r in refs])
    feasible = np.array([r.feasible for r in refs])
    total = np.array([r.total_force for r in refs])
    agree = (res.resisted == feasible)[decided]
    both = np.flatnonzero(decided & feasible & res.resisted)
    rel = np.abs(res.total_force[both] - total[both]) / total[both]
    excess = np.maximum(np.abs(res.total_force[both] - total[both]) - res.bias_bound[both], 0.0) / total[both]
    return agree, rel, excess, feasible[decided]


def test_clarabel_lifts_the_two_disk_box_with_the_analytic_force():
    """Two flat disks squeezing a box: ``2 hypot(mg/2μ, 3mgd/4μR)`` for a centre of mass ``d`` off the pads'
    axis (each pad lifts half the weight and twists half its moment); 200 times the weight is beyond
    ``F_max`` and infeasible."""
    for offset in (0.0, 0.01, 0.03):
        ref = reference_min_force_cone(jax.tree.map(np.asarray, disk_problem(offset)))
        assert ref.feasible
        np.testing.assert_allclose(ref.total_force, lift_total(offset), rtol=1e-6)
    heavy = disk_problem(disturbance=(0.0, 0.0, -200 * 0.3 * 9.81, 0.0, 0.0, 0.0))
    assert not reference_min_force_cone(jax.tree.map(np.asarray, heavy)).feasible


def test_a_few_cup_problems_match_clarabel():
    """Fast: 64 float64 cup problems (4 grasps × 4 perturbations × 2 gravity directions, at their weight and at
    200 times it): the same verdict as Clarabel on all but one it decided, Σ F within 1e-6 beyond the bias
    bound where both hold."""
    lifts = _build([cup()], 4, 4, jnp.float64)
    assert lifts.disturbance.shape[0] == 32
    heavy = GraspProblem(**{**vars(lifts), "disturbance": 200 * lifts.disturbance})
    problems = jax.tree.map(lambda *xs: jnp.concatenate(xs), lifts, heavy)
    refs = _clarabel(problems)
    res = _solve(problems)
    agree, rel, excess, feasible = _agreement(problems, refs, res)
    assert 0 < feasible.sum() < len(feasible)  # both verdicts occur
    assert np.sum(~agree) <= 1 and len(agree) >= 60
    assert np.all(excess <= 1e-6), np.max(excess)


@pytest.mark.reference
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32], ids=["float64", "float32"])
def test_exact_ellipsoid_matches_clarabel_on_a_thousand_problems(dtype):
    """≥ 1,000 problems: verdicts agree on ≥ 99.5 % of those Clarabel decided; Σ F within the bias bound plus
    1e-6 of it (float64) on all but 1 % where both hold. Float32 is looser today (lanes that end unconverged:
    measured p99 about 1e-2 beyond the bias bound); 2e-2 guards against it getting worse."""
    if PAPER_DATA.is_dir():
        objs = [cup()] + [paper_object(name, data_dir=PAPER_DATA) for name in ("plastic_cup", "shampoo", "box")]
        grasps = 40
    else:
        objs, grasps = [cup()], 160
    problems = _build(objs, grasps, 4, dtype)
    assert problems.disturbance.shape[0] >= 1000
    refs = _clarabel(problems)
    res = _solve(problems)
    agree, rel, excess, feasible = _agreement(problems, refs, res)
    print(f"\n{jnp.dtype(dtype).name}: {len(agree)} decided problems, {feasible.mean():.3f} feasible, verdicts agree "
          f"{agree.mean():.5f}; Σ F relative error median {np.median(rel):.2e}, p99 {np.quantile(rel, 0.99):.2e}, "
          f"beyond the bias bound p99 {np.quantile(excess, 0.99):.2e}")
    assert agree.mean() >= 0.995
    assert np.quantile(excess, 0.99) <= (1e-6 if dtype == jnp.float64 else 2e-2)
