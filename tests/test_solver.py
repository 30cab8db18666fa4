"""The minimal-force solver (Xu et al. 2020, Eq. 1), its primal–dual method, against analytic cases and properties.

* Two flat disk pads lifting a box: the exact ellipsoid of a uniform disk (force ``μN``, torsion ``(2/3)μNR``)
  needs ``mg/μ`` with the centre of mass between the pads and ``2 sqrt((mg/2μ)² + (3mgd/4μR)²)`` with it
  offset by ``d`` along the pads; limit surfaces fitted to sampled disk patches come within 3 %; the
  hyperplane model needs no more, and more as its hyperplanes multiply.
* Properties on real cup grasps: homogeneity in the disturbance, monotonicity in friction, invariance under
  swapping the jaws and under rigid motions.
* Gradients (`check_grads`, float64) on real instances, finite through the whole chain pose → solver, and
  finite values and gradients for degenerate problems; dtypes, batching, bad input and result codes.

Everything runs under ``jit``; compiled functions are shared between tests (compiling dominates the run time).
"""

import functools

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from helpers import (
    F_MAX,
    LENGTH,
    MU,
    RADIUS,
    WEIGHT,
    WIDTH,
    all_finite,
    assert_result_dtypes,
    disk_A_scaled,
    disk_problem,
    host,
    lift_total,
    nonfinite,
    solve_one,
    stack,
    take,
)
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from jaxwork.contact import ContactPatch, baked_geometry
from jaxwork.errors import JaxworkError
from jaxwork.friction import friction_wrenches, patch_length, sample_screw_twists
from jaxwork.gripper import Grasp, ParallelJawGripper
from jaxwork.limit_surface import fit_limit_surface, grasp_limit_surfaces
from jaxwork.objects import cup
from jaxwork.reference import reference_disk_limit_surface
from jaxwork.sampling import perturbed_poses, sample_antipodal_grasps
from jaxwork.solver import CONVERGED, GraspProblem, SolverOptions, grasp_problem, solve_min_force

F64 = jnp.float64
ELLIPSOID = SolverOptions(method="primal-dual")  # the dual method: test_dual.py
LINEARIZED = SolverOptions(model="linearized", num_directions=64)

# Two-disk lift (tests/helpers.py).
PUSH, PULL = 2.0, 2.0  # single-contact case: normal push (N) and tangential pull (N), PULL = 2 μ PUSH
OFFSETS = (0.0, 0.005, 0.01, 0.03)

# Real problems: the built-in cup (as `sample_grasp_problems(cup(), 8, 4, GRAVITY, seed=1)`).
GRASPS, PERTURBATIONS, SEED = 8, 4, 1
GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))

DIFF_FIELDS = ("A_scaled", "normal_wrenches", "centers", "center_of_mass", "disturbance", "max_force")


# ---------------------------------------------------------------------------------------------------------
# Shared compiled functions


_solve = solve_one  # one problem (tests/helpers.py: compiled once per worker for the solver tests)


@functools.cache
def _batched(options, depth=1):
    fn = lambda p: solve_min_force(p, options)  # noqa: E731
    for _ in range(depth):
        fn = jax.vmap(fn)
    return jax.jit(fn)


def _split(problem: GraspProblem):
    """``(differentiable fields, the rest)`` of a problem."""
    return (tuple(getattr(problem, k) for k in DIFF_FIELDS), (problem.length_scale, problem.valid))


def _join(args, rest) -> GraspProblem:
    return GraspProblem(**dict(zip(DIFF_FIELDS, args, strict=True)), length_scale=rest[0], valid=rest[1])


def _objective(result, weights):
    """Total force plus a fixed random weighting of the forces and friction wrenches."""
    w_forces, w_friction = weights
    return result.total_force + jnp.sum(w_forces * result.forces) + jnp.sum(w_friction * result.friction_wrenches)


def _random_weights(num_contacts, seed):
    rng = np.random.default_rng(seed)
    return (jnp.asarray(rng.normal(size=num_contacts)), jnp.asarray(rng.normal(size=(num_contacts, 6))))


@functools.cache
def _batched_value_and_grad(options):
    """Per problem of a batch: the result and the gradient of `_objective` w.r.t. `DIFF_FIELDS`."""
    def total(args, rest, weights):
        def one(a, r, w):
            result = solve_min_force(_join(a, r), options)
            return _objective(result, w), result

        values, results = jax.vmap(one)(args, rest, weights)
        return jnp.sum(values), results

    return jax.jit(jax.value_and_grad(total, has_aux=True))


# ---------------------------------------------------------------------------------------------------------
# Two-disk lift


def disk_patch(side, n=48):
    """Uniform pressure on the pad disk at ``side · w/2`` along ``y``, an ``n × n`` grid masked to the disk;
    inward normal ``−side · y``."""
    g = (np.arange(n) + 0.5) / n * 2 * RADIUS - RADIUS
    x, z = (a.ravel() for a in np.meshgrid(g, g))
    inside = x**2 + z**2 <= RADIUS**2
    points = np.stack([x, np.full_like(x, side * WIDTH / 2), z], axis=1)
    normal = np.array([0.0, -side, 0.0])
    p = len(x)
    return ContactPatch(
        points=jnp.asarray(points, F64), normals=jnp.asarray(np.tile(normal, (p, 1)), F64),
        areas=jnp.asarray(np.where(inside, (2 * RADIUS / n) ** 2, 0.0), F64),
        weights=jnp.asarray(inside / inside.sum(), F64), deformation=jnp.asarray(np.where(inside, 1e-3, 0.0), F64),
        mask=jnp.asarray(inside), closing_direction=jnp.asarray(normal, F64), travel=jnp.zeros((), F64),
        touches=jnp.array(True), too_wide=jnp.array(False), culling_overflow=jnp.array(False))


@jax.jit
def _fit_pads(patches):
    twists = sample_screw_twists(128, dtype=F64)

    def fit(patch):
        wrenches = friction_wrenches(patch, twists, MU)
        return fit_limit_surface(wrenches, patch_length(patch), patch.center_of_pressure, True)

    return jax.vmap(fit)(patches)


@pytest.fixture(scope="module")
def fitted_pads():
    patches = stack([disk_patch(+1), disk_patch(-1)])
    return patches, _fit_pads(patches)


DEGENERATE = {
    # A missing second pad: the first alone can only push along its normal (ΣF = 2), not lift.
    "missing_push": dict(valid=(True, False), disturbance=(0.0, 2.0, 0.0, 0.0, 0.0, 0.0)),
    "missing_lift": dict(valid=(True, False)),
    "missing_zero_A_push": dict(valid=(True, False), A=np.stack([disk_A_scaled(), np.zeros((6, 6))]),
                                length_scale=(LENGTH, 0.0), disturbance=(0.0, 2.0, 0.0, 0.0, 0.0, 0.0)),
    "missing_zero_A_lift": dict(valid=(True, False), A=np.stack([disk_A_scaled(), np.zeros((6, 6))]),
                                length_scale=(LENGTH, 0.0)),
    # Each pad needs mg/2μ; F_max just above and below that.
    "fmax_above": dict(max_force=1.02 * WEIGHT / (2 * MU)),
    "fmax_below": dict(max_force=0.95 * WEIGHT / (2 * MU)),
    "zero_disturbance": dict(disturbance=(0.0,) * 6),
    # One contact only (the second pad is missing), at the centre of mass, against a push along its normal and
    # a pull along its tangent within and beyond friction (see `test_single_contact_beyond_friction`).
    "single_held": dict(valid=(True, False), center_of_mass=(0.0, WIDTH / 2, 0.0),
                        disturbance=(0.5 * MU * PUSH, PUSH, 0.0, 0.0, 0.0, 0.0)),
    "single_beyond": dict(valid=(True, False), center_of_mass=(0.0, WIDTH / 2, 0.0),
                          disturbance=(PULL, PUSH, 0.0, 0.0, 0.0, 0.0)),
}


@pytest.fixture(scope="module")
def disk_batch(fitted_pads):
    """All two-pad disk problems in one batch (one compiled value-and-gradient): exact and fitted surfaces
    at every offset, and the degenerate cases. Returns ``{name: (problem, result, gradients)}``."""
    patches, surfaces = fitted_pads
    problems = {f"exact_{d}": disk_problem(d) for d in OFFSETS}
    for d in OFFSETS:
        problems[f"fitted_{d}"] = grasp_problem(patches, surfaces, jnp.asarray([d, 0.0, 0.0], F64),
                                                jnp.asarray([0.0, 0.0, -WEIGHT, 0.0, 0.0, 0.0], F64), F_MAX)
    problems.update({name: disk_problem(**kw) for name, kw in DEGENERATE.items()})
    names = list(problems)
    batch = stack([problems[k] for k in names])
    args, rest = _split(batch)
    weights = stack([_random_weights(2, seed=i) for i in range(len(names))])
    (_, results), grads = _batched_value_and_grad(ELLIPSOID)(args, rest, weights)
    results, grads = host(results), host(grads)
    return {k: (problems[k], take(results, i), take(grads, i)) for i, k in enumerate(names)}


def test_disk_surface_matches_reference():
    """The hand-built ellipsoid is `reference_disk_limit_surface` turned from normal ``z`` to normal ``y``
    (except for the stiffness given to what friction cannot produce)."""
    A, length = reference_disk_limit_surface(MU, RADIUS)
    assert length == pytest.approx(LENGTH)
    mine = np.diag(disk_A_scaled())
    np.testing.assert_allclose(mine[[0, 2, 4]], np.diag(A)[[0, 1, 5]], rtol=1e-12)


@pytest.mark.parametrize("offset", OFFSETS)
def test_exact_disk_ellipsoid_lift(disk_batch, offset):
    _, res, _ = disk_batch[f"exact_{offset}"]
    expected = lift_total(offset)
    print(f"\nexact disk, d = {offset}: Σ F {res.total_force:.6f}, analytic {expected:.6f}, "
          f"rel {res.total_force / expected - 1:.1e}")
    assert bool(res.resisted)
    assert res.total_force == pytest.approx(expected, rel=5e-3)
    np.testing.assert_allclose(res.forces[0], res.forces[1], rtol=1e-5)  # equal share
    if offset == 0.0:
        assert expected == pytest.approx(WEIGHT / MU)


@pytest.mark.parametrize("offset", OFFSETS)
def test_fitted_disk_surface_lift(disk_batch, offset):
    problem, res, _ = disk_batch[f"fitted_{offset}"]
    print(f"\nfitted disk, d = {offset}: Σ F {res.total_force:.6f}, analytic {lift_total(offset):.6f}, "
          f"rel {res.total_force / lift_total(offset) - 1:.1e}")
    assert bool(problem.valid.all())
    np.testing.assert_allclose(problem.length_scale, LENGTH, rtol=2e-2)
    assert bool(res.resisted)
    assert res.total_force == pytest.approx(lift_total(offset), rel=3e-2)
    np.testing.assert_allclose(res.forces[0], res.forces[1], rtol=1e-3)


@pytest.mark.parametrize("directions", [(64, 256), pytest.param((64, 256, 1024), marks=pytest.mark.slow)],
                         ids=["M64-256", "M64-1024"])
def test_linearized_disk_below_ellipsoid_and_increasing(disk_batch, directions):
    """The M-hyperplane polytope contains the ellipsoid: it needs no more force, and more as M grows."""
    exact = disk_batch["exact_0.0"][1]
    problem = disk_problem(0.0)
    totals = []
    for m in directions:
        res = _solve(problem, SolverOptions(model="linearized", num_directions=m))
        assert bool(res.resisted)
        assert float(res.total_force) <= WEIGHT / MU + float(res.bias_bound)
        assert float(res.total_force) <= float(exact.total_force) + float(res.bias_bound)
        totals.append(float(res.total_force))
    ratios = np.round(np.array(totals) * MU / WEIGHT, 4)
    print(f"\nlinearised two-disk lift, Σ F / (mg/μ) for M = {directions}: {ratios}")
    assert np.all(np.diff(totals) > 0)
    assert totals[-1] >= (0.9 if directions[-1] >= 1024 else 0.85) * WEIGHT / MU


# ---------------------------------------------------------------------------------------------------------
# Degenerate problems: finite values and gradients


def _check_finite(entry):
    _, res, grads = entry
    assert all_finite(res), f"non-finite results: {nonfinite(res)}"
    assert all_finite(grads), f"non-finite gradients w.r.t. {[DIFF_FIELDS[i] for i in nonfinite(grads)]}"


@pytest.mark.parametrize("kind", ["missing_push", "missing_zero_A_push"])
def test_missing_patch_holdable(disk_batch, kind):
    _, res, _ = disk_batch[kind]
    assert all_finite(res), res
    assert bool(res.resisted)
    assert res.forces[1] == 0.0 and np.all(res.friction_wrenches[1] == 0.0)
    assert res.total_force == pytest.approx(2.0, rel=1e-5, abs=res.bias_bound)


@pytest.mark.parametrize("kind", ["missing_lift", "missing_zero_A_lift"])
def test_missing_patch_cannot_lift(disk_batch, kind):
    _, res, _ = disk_batch[kind]
    assert all_finite(res), res
    assert not bool(res.resisted)
    assert res.slack_fraction > 1e-3
    assert res.forces[1] == 0.0 and np.all(res.friction_wrenches[1] == 0.0)


@pytest.mark.parametrize("kind", ["missing_push", "missing_lift"])
def test_missing_patch_gradients_finite(disk_batch, kind):
    _check_finite(disk_batch[kind])


@pytest.mark.parametrize("kind", ["missing_zero_A_push", "missing_zero_A_lift"])
def test_missing_patch_zero_A_gradients_finite(disk_batch, kind):
    _check_finite(disk_batch[kind])


def test_max_force_just_enough(disk_batch):
    entry = disk_batch["fmax_above"]
    _check_finite(entry)
    problem, res, _ = entry
    assert bool(res.resisted)
    assert np.all(res.forces <= float(problem.max_force))
    assert res.total_force == pytest.approx(WEIGHT / MU, rel=5e-3)


def test_max_force_too_small(disk_batch):
    """With both pads at ``F_max`` friction lifts ``2 μ F_max < mg``: the rest is slack."""
    entry = disk_batch["fmax_below"]
    _check_finite(entry)
    problem, res, _ = entry
    f_max = float(problem.max_force)
    assert not bool(res.resisted)
    assert res.slack_fraction > 0
    assert np.all(res.forces <= f_max)
    np.testing.assert_allclose(res.forces, f_max, rtol=1e-3)
    shortfall = WEIGHT - 2 * MU * f_max
    assert res.slack_fraction * res.disturbance_scale == pytest.approx(shortfall, rel=1e-2)


def test_zero_disturbance(disk_batch):
    entry = disk_batch["zero_disturbance"]
    _check_finite(entry)
    _, res, _ = entry
    assert bool(res.resisted)
    assert 0.0 <= res.total_force <= res.bias_bound
    assert res.bias_bound < 1e-3


def test_single_contact_within_friction(disk_batch):
    entry = disk_batch["single_held"]
    _check_finite(entry)
    _, res, _ = entry
    assert bool(res.resisted)
    assert res.total_force == pytest.approx(PUSH, rel=1e-5)  # the push alone sets the normal force


def test_single_contact_beyond_friction(disk_batch):
    """One pad, at the centre of mass, against a push ``P`` along its normal and a pull ``T > μP`` along its
    tangent: not held, and the elastic slack is the least residual ``min_F |(T − μF, P − F)| = (T − μP) /
    sqrt(1 + μ²)``, at ``F = (μT + P) / (1 + μ²)`` (the slack price moves ``F`` by ~1e-3 relative); values and
    gradients finite."""
    entry = disk_batch["single_beyond"]
    _check_finite(entry)
    _, res, _ = entry
    assert not bool(res.resisted)
    expected_slack = (PULL - MU * PUSH) / np.sqrt(1 + MU**2)
    assert res.slack_fraction * res.disturbance_scale == pytest.approx(expected_slack, rel=1e-3)
    assert np.linalg.norm(res.slack) == pytest.approx(expected_slack, rel=1e-3)
    assert res.total_force == pytest.approx((MU * PULL + PUSH) / (1 + MU**2), rel=1e-2)


# ---------------------------------------------------------------------------------------------------------
# Real problems


@pytest.fixture(scope="module")
def cup_data():
    """The cup's grasps as `sample_grasp_problems(cup(), 8, 4, GRAVITY, seed=1)` builds them, with limit
    surfaces for friction 0.5 (the base problems), 0.3 and 0.6, all at the same poses (`sample_grasp_problems`'
    own friction argument also narrows the antipodal sampling cone, so it would change the grasps)."""
    obj = cup()
    gripper = ParallelJawGripper()
    nominal, widths, _ = sample_antipodal_grasps(obj.mesh, GRASPS, gripper, 0.5, SEED)
    poses, widths = perturbed_poses(nominal, PERTURBATIONS, seed=SEED + 1, widths=widths)
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, F64)), jnp.asarray(widths, F64))
    geometry = baked_geometry(obj, gripper).astype(F64)
    twists = sample_screw_twists(128, dtype=F64)
    chain = jax.jit(jax.vmap(lambda geo, tw, g, mu: grasp_limit_surfaces(geo, gripper, g, tw, mu),
                             in_axes=(None, None, 0, None)))
    gravity = np.asarray(GRAVITY)
    gravity = gravity / np.linalg.norm(gravity, axis=1, keepdims=True)
    disturbances = jnp.asarray(np.concatenate([obj.mass * 9.81 * gravity, np.zeros_like(gravity)], axis=1), F64)
    com = jnp.asarray(obj.center_of_mass, F64)
    per_pose = jax.jit(jax.vmap(lambda p, s: jax.vmap(
        lambda t: grasp_problem(p, s, com, t, gripper.max_force))(disturbances)))
    problems = {}
    for mu in (0.5, 0.3, 0.6):
        patches, surfaces = chain(geometry, twists, grasps, jnp.asarray(mu, F64))
        problems[mu] = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), per_pose(patches, surfaces))
    return dict(obj=obj, gripper=gripper, poses=poses, widths=widths, geometry=geometry, twists=twists,
                com=com, disturbances=disturbances, problems=problems)


def _doubled(p: GraspProblem) -> GraspProblem:
    return GraspProblem(**{**vars(p), "disturbance": 2 * p.disturbance})


def _swapped(p: GraspProblem) -> GraspProblem:
    per_contact = ("A_scaled", "length_scale", "centers", "normal_wrenches", "valid")
    return GraspProblem(**{**vars(p), **{k: jnp.flip(getattr(p, k), axis=1) for k in per_contact}})


def _moved(p: GraspProblem, rotation: np.ndarray, translation: np.ndarray) -> GraspProblem:
    """The whole problem rigidly moved: points ``x ↦ R x + p``; wrenches (and scaled wrenches) ``w ↦ T w`` with
    ``T = blockdiag(R, R)``, so ``A ↦ T A Tᵀ``."""
    R = jnp.asarray(rotation, F64)
    T = jnp.asarray(np.kron(np.eye(2), rotation), F64)
    return GraspProblem(
        A_scaled=T @ p.A_scaled @ T.T, length_scale=p.length_scale,
        centers=p.centers @ R.T + translation, normal_wrenches=p.normal_wrenches @ T.T, valid=p.valid,
        center_of_mass=p.center_of_mass @ R.T + translation, disturbance=p.disturbance @ T.T,
        max_force=p.max_force)


VARIANTS = ("base", "doubled", "swapped", "moved", "friction_0.3", "friction_0.6")

@pytest.fixture(scope="module")
def cup_results(cup_data):
    """Every variant of the cup problems in one flat batch (one compiled solve)."""
    base = cup_data["problems"][0.5]
    rotation = Rotation.from_rotvec([0.7, -1.9, 0.4]).as_matrix()
    translation = jnp.asarray([0.31, -0.12, 0.47], F64)
    variants = dict(base=base, doubled=_doubled(base), swapped=_swapped(base),
                    moved=_moved(base, rotation, translation),
                    **{"friction_0.3": cup_data["problems"][0.3], "friction_0.6": cup_data["problems"][0.6]})
    count = base.disturbance.shape[0]
    batch = jax.tree.map(lambda *xs: jnp.concatenate(xs), *(variants[k] for k in VARIANTS))
    results = host(_batched(ELLIPSOID)(batch))
    out = {k: take(results, slice(i * count, (i + 1) * count)) for i, k in enumerate(VARIANTS)}
    resisted = out["base"].resisted
    print(f"\n{count} cup problems, {resisted.sum()} resisted; friction 0.3: {out['friction_0.3'].resisted.sum()}, "
          f"0.6: {out['friction_0.6'].resisted.sum()}")
    assert count >= 50
    assert 5 <= resisted.sum() < count  # both verdicts occur
    return dict(out, batch=batch, batch_results=results)


def test_results_finite(cup_results):
    for name in VARIANTS:
        assert all_finite(cup_results[name]), name


def test_doubling_disturbance_doubles_force(cup_results):
    base, doubled = cup_results["base"], cup_results["doubled"]
    roomy = doubled.forces.max(axis=1) < 0.5 * F_MAX
    both = base.resisted & doubled.resisted & roomy
    assert both.sum() >= 5
    assert np.all(doubled.resisted[base.resisted & roomy])  # what is held is held twice as hard
    rel = np.abs(doubled.total_force - 2 * base.total_force) / doubled.total_force
    allowed = 1e-4 + 2 * doubled.bias_bound / doubled.total_force
    print(f"\ndoubling, {both.sum()} rows: max relative deviation from 2 Σ F {rel[both].max():.1e}")
    bad = np.flatnonzero(both & (rel > allowed))
    assert len(bad) == 0, f"rows {bad}: rel {rel[bad]}, allowed {allowed[bad]}"


def test_more_friction_never_needs_more_force(cup_results):
    low, high = cup_results["friction_0.3"], cup_results["friction_0.6"]
    assert np.all(high.resisted[low.resisted]), np.flatnonzero(low.resisted & ~high.resisted)
    both = low.resisted & high.resisted
    assert both.sum() >= 3
    bad = np.flatnonzero(both & (high.total_force > low.total_force * (1 + 1e-5)))
    print(f"\nfriction, {both.sum()} rows held at 0.3 and 0.6: Σ F(0.6) / Σ F(0.3) in "
          f"[{np.min(high.total_force[both] / low.total_force[both]):.3f}, "
          f"{np.max(high.total_force[both] / low.total_force[both]):.3f}]")
    assert len(bad) == 0, f"rows {bad}: Σ F(0.6) {high.total_force[bad]} > Σ F(0.3) {low.total_force[bad]}"


@pytest.mark.parametrize("variant", ["swapped", "moved"])
def test_swapping_contacts_or_rigid_motion_changes_nothing(cup_results, variant):
    """Swapping the two contacts, or moving the whole problem rigidly, leaves the verdict and Σ F unchanged
    (and, for the swap, the forces up to order)."""
    base, other = cup_results["base"], cup_results[variant]
    print(f"\n{variant}: max relative change of Σ F {np.max(np.abs(other.total_force / base.total_force - 1)):.1e}")
    np.testing.assert_array_equal(other.resisted, base.resisted)
    np.testing.assert_allclose(other.total_force, base.total_force, rtol=1e-6)
    if variant == "swapped":
        diff = np.abs(np.sort(other.forces, axis=1) - np.sort(base.forces, axis=1))
        bad = np.flatnonzero(np.any(diff > 1e-6 * base.total_force[:, None], axis=1))
        assert len(bad) == 0, f"rows {bad}: sorted forces differ by {diff[bad]}"


def test_feasible_instances_converge(cup_results, disk_batch):
    """Every resisted float64 instance, cup variants and disk problems, reports CONVERGED."""
    bad = {}
    for variant in VARIANTS:
        res = cup_results[variant]
        rows = np.flatnonzero(res.resisted & (res.result != CONVERGED))
        if len(rows):
            bad[variant] = dict(rows=rows.tolist(), codes=res.result[rows].tolist())
    for name, (_, res, _) in disk_batch.items():
        if bool(res.resisted) and int(res.result) != CONVERGED:
            bad[name] = int(res.result)
    assert not bad, bad


def _instances(cup_results, count, roomy=True):
    """Feasible, converged base rows, forces well below ``F_max``; ``roomy``: far inside the feasible set
    (``Σ F < 5 d``)."""
    base = cup_results["base"]
    ok = base.resisted & (base.result == CONVERGED) & (base.forces.max(axis=1) < 0.5 * F_MAX)
    ratio = base.total_force / base.disturbance_scale
    rows = np.flatnonzero(ok & (ratio < 5.0) if roomy else ok & (ratio > 20.0))[:count]
    assert len(rows) == count
    return rows


def _check_grads_on(cup_data, row, options, eps):
    args, rest = _split(take(cup_data["problems"][0.5], row))
    weights = _random_weights(2, seed=int(row))

    def f(*a):
        return _objective(_solve(_join(a, rest), options), weights)

    assert bool(_solve(_join(args, rest), options).resisted)
    check_grads(f, args, order=1, modes=["rev"], eps=eps, atol=1e-4, rtol=1e-4)


# The exact model's gradients are checked in the fast tier by test_dual (check_grads, and against the
# primal-dual method) and near the boundary below; its sweep here is slow.
@pytest.mark.parametrize("options", [pytest.param(ELLIPSOID, marks=pytest.mark.slow), LINEARIZED],
                         ids=["ellipsoid", "linearized"])
def test_gradients_match_finite_differences(cup_data, cup_results, options):
    """Three feasible grasps well inside their feasible sets."""
    for row in _instances(cup_results, 3):
        _check_grads_on(cup_data, row, options, eps=1e-5)


@pytest.mark.parametrize("options", [ELLIPSOID, LINEARIZED], ids=["ellipsoid", "linearized"])
def test_gradients_near_feasibility_boundary(cup_data, cup_results, options):
    """A grasp that needs ~30 times the weight: Σ F curves so much that central differences need a smaller step
    (at 1e-5 their truncation error in the normal wrenches and centres is ~3e-4 relative; the VJP agrees with
    converged differences to ~1e-8)."""
    _check_grads_on(cup_data, _instances(cup_results, 1, roomy=False)[0], options, eps=1e-6)


def test_gradient_through_whole_chain(cup_data, cup_results):
    """pose → patches → limit surfaces → problem → solver: the gradient w.r.t. the grasp's SE(3) tangent."""
    row = _instances(cup_results, 1)[0]
    pose_index, gravity_index = divmod(int(row), len(GRAVITY))
    grasp = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(cup_data["poses"][pose_index], F64)),
                  jnp.asarray(cup_data["widths"][pose_index], F64))
    gripper = cup_data["gripper"]
    disturbance = cup_data["disturbances"][gravity_index]

    @jax.jit
    def total(tangent, geometry, twists):
        patches, surfaces = grasp_limit_surfaces(geometry, gripper, grasp.perturbed(tangent), twists, 0.5)
        problem = grasp_problem(patches, surfaces, cup_data["com"], disturbance, gripper.max_force)
        result = solve_min_force(problem, ELLIPSOID)
        return result.total_force, result

    (value, result), grad = jax.value_and_grad(total, has_aux=True)(jnp.zeros(6, F64), cup_data["geometry"],
                                                                     cup_data["twists"])
    assert bool(result.resisted)
    assert float(value) == pytest.approx(cup_results["base"].total_force[row], rel=1e-6)
    grad = np.asarray(grad)
    assert np.all(np.isfinite(grad)), grad
    assert np.linalg.norm(grad) > 0


# ---------------------------------------------------------------------------------------------------------
# dtypes, batching, bad input


def test_float32_in_float32_out(cup_data, cup_results):
    row = _instances(cup_results, 1)[0]
    problem = take(cup_data["problems"][0.5], row)
    problem32 = jax.tree.map(lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, problem)
    res = _solve(problem32, ELLIPSOID)
    assert_result_dtypes(res, jnp.float32)
    assert all_finite(res)
    assert bool(res.resisted)
    # float32 may leave slack up to its resisted tolerance (1e-3 d), worth up to |∂ΣF/∂t| |slack| of force.
    ref = take(cup_results["base"], row)
    allowed = (1e-3 * ref.total_force + np.linalg.norm(ref.sensitivity) * np.linalg.norm(res.slack)
               + float(res.bias_bound) + ref.bias_bound)
    assert abs(float(res.total_force) - ref.total_force) <= allowed


COMPARED = ("total_force", "forces", "friction_wrenches", "contact_wrenches", "slack", "slack_fraction",
            "sensitivity", "disturbance_scale")


def _assert_same(got, want):
    """Batched and single lanes round differently (XLA vectorises them differently); the end game of an interior
    point method amplifies that to ~1e-8 in the duals."""
    for name in COMPARED:
        np.testing.assert_allclose(getattr(got, name), getattr(want, name), rtol=1e-6, atol=1e-9, err_msg=name)
    # The duality gap sums Lorentz products s₀z₀ + s₁·z₁ ≈ μ that cancel terms of size |s||z|: rounding.
    np.testing.assert_allclose(got.bias_bound, want.bias_bound, rtol=1e-4)
    for name in ("resisted", "iterations", "result"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_vmap_matches_single_calls(cup_results):
    """The flat batch of every cup variant (``(384,)``) and a nested ``(2, 3)`` vmap against one-problem calls."""
    batch, results = cup_results["batch"], cup_results["batch_results"]
    rows = np.array([16, 17, 40, 41, 10, 11])  # resisted and not
    problems = take(batch, rows)
    singles = host(stack([_solve(take(problems, i), ELLIPSOID) for i in range(len(rows))]))
    _assert_same(take(results, rows), singles)
    nested = host(_batched(ELLIPSOID, depth=2)(jax.tree.map(lambda x: x.reshape((2, 3) + x.shape[1:]), problems)))
    assert nested.total_force.shape == (2, 3) and nested.friction_wrenches.shape == (2, 3, 2, 6)
    _assert_same(jax.tree.map(lambda x: x.reshape((6,) + x.shape[2:]), nested), singles)


def test_stray_batch_dimension_raises(cup_data):
    problems = take(cup_data["problems"][0.5], slice(0, 3))
    with pytest.raises(ValueError):
        _solve(problems, ELLIPSOID)


@pytest.mark.parametrize("kwargs", [dict(model="foo"), dict(model="linearized", num_directions=4),
                                    dict(smoothing=2.0)])
def test_bad_options_raise(kwargs):
    with pytest.raises(JaxworkError):
        SolverOptions(**kwargs)
