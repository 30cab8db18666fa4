"""The JAX minimal-force solver (``"linearized"`` model) against scipy HiGHS (`reference.reference_min_force_lp`)
on real grasp problems, and the HiGHS reference itself against the analytic two-disk lift.

Problems come from `pipeline.sample_grasp_problems`: the slow tier (``reference``) solves ≥ 1,000 on the
built-in cup and the paper's plastic cup, shampoo bottle and box (../shared/data; without it the cup alone,
with more grasps) in float64 and float32; the fast tier a few dozen on the cup. Run with ``pytest -s`` to see
the measured agreement.
"""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import PAPER_DATA, solve_one
from scipy.optimize import linprog

from jaxwork.errors import JaxworkError
from jaxwork.limit_surface import ellipsoid_directions
from jaxwork.objects import cup, paper_object
from jaxwork.pipeline import sample_grasp_problems
from jaxwork.reference import reference_disk_limit_surface, reference_min_force_lp
from jaxwork.solver import CONVERGED, GraspProblem, SolverOptions, solve_min_force

NUM_DIRECTIONS = 64  # hyperplanes per contact: few, so that ~1,000 HiGHS solves stay fast (the default is 256)
GRASPS, PERTURBATIONS = 40, 4  # 1,280 problems (slow tier)
FAST_GRASPS = 4  # 32 cup problems (fast tier)
MAX_CONDITION = 1e8  # of a valid contact's A_scaled (the fits stay near 2e6 at most)
GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))  # a lift, and gravity with the object tilted 45°
OPTIONS = SolverOptions(model="linearized", num_directions=NUM_DIRECTIONS)


def _solve(problems):
    return jax.tree.map(np.asarray, jax.jit(jax.vmap(lambda p: solve_min_force(p, OPTIONS)))(problems))


def _build(objs, grasps, dtype):
    batches, names = [], []
    for obj in objs:
        batch = sample_grasp_problems(obj, grasps, PERTURBATIONS, GRAVITY, seed=3, chunk=grasps * PERTURBATIONS,
                                      dtype=dtype)
        batches.append(batch)
        names += [obj.name] * batch.disturbance.shape[0]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *batches), np.array(names)


def _highs(problems):
    directions = np.asarray(ellipsoid_directions(NUM_DIRECTIONS, dtype=jnp.float64))
    host = jax.tree.map(lambda x: np.asarray(x, np.float64) if np.issubdtype(x.dtype, np.floating) else np.asarray(x),
                        problems)
    count = host.disturbance.shape[0]
    return [reference_min_force_lp(jax.tree.map(lambda x, i=i: x[i], host), directions) for i in range(count)]


@pytest.fixture(scope="module")
def instances():
    """≥ 1,000 float64 problems (four objects × 40 grasps × 4 perturbations × 2 gravity directions), their
    HiGHS solutions and the JAX float64 solutions; the same grasps through the float32 pipeline too."""
    if PAPER_DATA.is_dir():
        objs = [cup()] + [paper_object(name, data_dir=PAPER_DATA) for name in ("plastic_cup", "shampoo", "box")]
        grasps = GRASPS
    else:  # a fresh clone: the built-in cup alone, with as many instances
        objs, grasps = [cup()], 4 * GRASPS
    problems, names = _build(objs, grasps, jnp.float64)
    count = problems.disturbance.shape[0]
    print(f"\n{count} problems")
    assert count >= 1000
    refs = _highs(problems)
    problems32, _ = _build(objs, grasps, jnp.float32)
    refs32 = _highs(problems32)
    return SimpleNamespace(problems=problems, names=names, refs=refs, jax=_solve(problems),
                           feasible=np.array([r.feasible for r in refs]),
                           total=np.array([r.total_force for r in refs]),
                           problems32=problems32, jax32=_solve(problems32),
                           feasible32=np.array([r.feasible for r in refs32]),
                           total32=np.array([r.total_force for r in refs32]))


def test_a_few_cup_problems_match_highs():
    """Fast: 64 float64 cup problems (4 grasps × 4 perturbations × 2 gravity directions, at their weight and at
    200 times it): the same verdict as HiGHS on all but one, Σ F within 1e-4 plus the bias bound where both hold,
    every fit well conditioned."""
    lifts, names = _build([cup()], FAST_GRASPS, jnp.float64)
    assert lifts.disturbance.shape[0] == 32
    # The same grasps against 200 times their weight as well (a grip near F_max): both verdicts occur.
    heavy = GraspProblem(**{**vars(lifts), "disturbance": 200 * lifts.disturbance})
    problems = jax.tree.map(lambda *xs: jnp.concatenate(xs), lifts, heavy)
    names = np.concatenate([names, names])
    refs = _highs(problems)
    inst = SimpleNamespace(names=names, refs=refs, feasible=np.array([r.feasible for r in refs]),
                           total=np.array([r.total_force for r in refs]))
    res = _solve(problems)
    assert np.all(np.isfinite(res.total_force)) and np.all(np.isfinite(res.forces))
    assert 0 < inst.feasible.sum() < len(refs)  # both verdicts occur
    agree = res.resisted == inst.feasible
    assert np.sum(~agree) <= 1, "verdicts differ:\n" + _describe(inst, res, np.flatnonzero(~agree))
    both = np.flatnonzero(inst.feasible & res.resisted)
    rel = np.abs(res.total_force[both] - inst.total[both]) / inst.total[both]
    bad = both[rel > 1e-4 + res.bias_bound[both] / inst.total[both]]
    assert len(bad) == 0, f"{len(bad)} totals off:\n" + _describe(inst, res, bad)
    evals = np.linalg.eigvalsh(np.asarray(problems.A_scaled, np.float64))
    assert np.all((evals[..., -1] / evals[..., 0] <= MAX_CONDITION) | ~np.asarray(problems.valid))


def _describe(inst, res, rows) -> str:
    return "\n".join(
        f"  #{i} {inst.names[i]}: HiGHS status {inst.refs[i].status} total {inst.total[i]:.6g} forces "
        f"{np.round(inst.refs[i].forces, 4)}; JAX resisted {bool(res.resisted[i])} total {res.total_force[i]:.6g} "
        f"slack {res.slack_fraction[i]:.2e} result {int(res.result[i])} iterations {int(res.iterations[i])}"
        for i in rows[:20])


@pytest.mark.reference
def test_feasibility_verdicts_agree(instances):
    res = instances.jax
    agree = res.resisted == instances.feasible
    print(f"\n{len(agree)} problems, HiGHS feasible fraction {instances.feasible.mean():.3f}, verdict agreement "
          f"{agree.mean():.5f}, JAX converged {np.mean(res.result == CONVERGED):.4f}")
    assert np.all(np.isfinite(res.total_force)) and np.all(np.isfinite(res.forces))
    assert 0.05 < instances.feasible.mean() < 0.995  # both verdicts occur: the comparison is not vacuous
    assert agree.mean() >= 0.999, "verdicts differ:\n" + _describe(instances, res, np.flatnonzero(~agree))


@pytest.mark.reference
def test_fitted_limit_surfaces_are_well_conditioned(instances):
    """The fit's eigenvalue floor (no semi-axis beyond twice the longest sampled wrench) keeps every valid
    contact's ``A_scaled`` within a condition number of 1e8; without it ~15 % of real fits reached 1e15."""
    for problems in (instances.problems, instances.problems32):
        evals = np.linalg.eigvalsh(np.asarray(problems.A_scaled, np.float64))  # (B, N, 6)
        cond = evals[..., -1] / evals[..., 0]
        assert np.all(evals[..., 0] > 0)
        assert np.all((cond <= MAX_CONDITION) | ~np.asarray(problems.valid)), f"condition up to {cond.max():.3g}"


@pytest.mark.reference
def test_total_force_matches_highs_float64(instances):
    res = instances.jax
    both = np.flatnonzero(instances.feasible & res.resisted)
    highs = instances.total[both]
    rel = np.abs(res.total_force[both] - highs) / highs
    allowed = 1e-4 + res.bias_bound[both] / highs
    print(f"\nfloat64, {len(both)} feasible: relative error of Σ F max {rel.max():.2e}, median {np.median(rel):.2e}"
          f"; bias bound / Σ F max {np.max(res.bias_bound[both] / highs):.2e}")
    bad = both[rel > allowed]
    assert len(bad) == 0, f"{len(bad)} totals off:\n" + _describe(instances, res, bad)


@pytest.mark.reference
def test_float32_matches_highs(instances):
    """The float32 pipeline end to end (patches, fits and solver in float32) against HiGHS on the same
    float32 problems: verdicts agree on ≥ 99.5 %, Σ F within 1e-3 on ≥ 99 % of the feasible ones (the rest
    are ill-conditioned grasps needing ~50× the disturbance in grip, where float32 rounding reaches ~1e-2)."""
    res = instances.jax32
    assert res.total_force.dtype == np.float32
    assert np.all(np.isfinite(res.total_force)) and np.all(np.isfinite(res.forces))
    agree = res.resisted == instances.feasible32
    both = np.flatnonzero(instances.feasible32 & res.resisted)
    rel = np.abs(res.total_force[both] - instances.total32[both]) / instances.total32[both]
    print(f"\nfloat32: verdict agreement {agree.mean():.5f}; {len(both)} feasible: relative error of Σ F median "
          f"{np.median(rel):.2e}, 99th percentile {np.percentile(rel, 99):.2e}, max {rel.max():.2e}, "
          f"within 1e-3 {np.mean(rel <= 1e-3):.4f}")
    assert agree.mean() >= 0.995
    assert np.mean(rel <= 1e-3) >= 0.99
    assert np.median(rel) <= 1e-4


def _two_disk_lift(num_directions, mass=0.3, mu=0.5, radius=0.01):
    """Two flat disks at ``±0.03 y`` squeezing a box (centre of mass at the origin) against gravity ``−z``."""
    A, length = reference_disk_limit_surface(mu, radius)
    Q = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # disk frame → object: normal z → y
    rotate = np.kron(np.eye(2), Q)  # forces and scaled torques turn alike
    A = rotate @ A @ rotate.T
    problem = SimpleNamespace(
        A_scaled=np.stack([A, A]), length_scale=np.array([length, length]),
        centers=np.array([[0.0, 0.03, 0.0], [0.0, -0.03, 0.0]]),
        normal_wrenches=np.array([[0.0, -1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]]),  # inward
        valid=np.array([True, True]), center_of_mass=np.zeros(3),
        disturbance=np.array([0.0, 0.0, -mass * 9.81, 0.0, 0.0, 0.0]), max_force=235.0)
    directions = np.asarray(ellipsoid_directions(num_directions, dtype=jnp.float64))
    return problem, directions, mass * 9.81 / mu


def test_highs_reference_on_two_disk_lift():
    """The exact ellipsoid needs ``mg/μ``. The hyperplanes lie outside it, so HiGHS needs no more; each disk
    lifts ``f_z = μ g_z ≤ μ h F`` with ``h`` the polytope's extent along ``g_z`` (``g = Rᵀ f``), so it needs at
    least ``mg/(μ h)``; and more directions close the gap."""
    totals = []
    for num in (64, 256, 1024):
        problem, directions, exact = _two_disk_lift(num)
        ref = reference_min_force_lp(problem, directions)
        assert ref.feasible and ref.status == 0
        extent = -linprog(-np.eye(6)[2], A_ub=directions, b_ub=np.ones(num), bounds=[(None, None)] * 6,
                          method="highs").fun
        assert exact / extent * (1 - 1e-9) <= ref.total_force <= exact * (1 + 1e-9)
        np.testing.assert_allclose(ref.forces[0], ref.forces[1], rtol=1e-3)  # symmetric squeeze
        np.testing.assert_allclose(ref.friction_wrenches[:, 2].sum(), -problem.disturbance[2], rtol=1e-7)  # lifts mg
        totals.append(ref.total_force)
    print(f"\ntwo-disk lift, HiGHS Σ F / (mg/μ) for M = 64, 256, 1024: {np.round(np.array(totals) / exact, 4)}")
    assert totals[0] < totals[1] < totals[2]
    # 1,024 directions in R⁶ still leave the polytope ~7 % wide along g_z: 5.4 % less force than mg/μ.
    assert totals[2] >= 0.94 * exact


def test_jax_linearized_matches_highs_on_two_disk_lift():
    problem, directions, _ = _two_disk_lift(256)
    ref = reference_min_force_lp(problem, directions)
    res = solve_one(GraspProblem(**{k: jnp.asarray(v) for k, v in vars(problem).items()}),
                    SolverOptions(model="linearized", num_directions=256))
    assert bool(res.resisted)
    assert abs(float(res.total_force) - ref.total_force) <= 1e-4 * ref.total_force + float(res.bias_bound)


def test_sample_grasp_problems_rejects_bad_input():
    with pytest.raises(JaxworkError):
        sample_grasp_problems(cup(), 0)
    with pytest.raises(JaxworkError):
        sample_grasp_problems(cup(), 4, gravity_directions=((0.0, 0.0, 0.0),))
