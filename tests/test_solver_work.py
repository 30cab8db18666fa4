"""`solver.solve_min_work`, the exact minimal-work problem, against scipy, analytic cases and properties.

* scipy SLSQP on the same constraints, written out plainly here: the paper's hyperplanes (as in
  `reference.reference_min_force_lp`, feasibility from HiGHS) and the exact cones ``fᵀ A f ≤ F²`` in scaled
  coordinates; real cup grasps with the cup's stiffness map, and with a stronger contrast between the jaws.
* Rigid contacts reduce it to `solve_min_force` with ``W = ε Σ F``; it never needs more work and never less
  force than the min-force solution.
* Two flat disk pads lifting a box with unequal compliances: the forces are the min-force ones.
* Gradients (`check_grads`, and the envelope theorem ``∂W/∂c_i = F_i²``), finite for a wrench the grasp cannot
  hold and with a missing contact; float32 and batching.

Everything runs under ``jit``; the compiled batches are shared through module fixtures.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import WIDTH, all_finite, assert_result_dtypes, concat, disk_problem, host, lift_total, stack, take
from jax.test_util import check_grads
from scipy.optimize import minimize

from jaxwork.errors import JaxworkError
from jaxwork.limit_surface import ellipsoid_directions
from jaxwork.objects import cup
from jaxwork.pipeline import sample_grasp_problems
from jaxwork.reference import reference_min_force_lp
from jaxwork.solver import GraspProblem, SolverOptions, solve_min_force, solve_min_work

F64 = jnp.float64
EPSILON = 1e-4  # m
NUM_DIRECTIONS = 64
ELLIPSOID = SolverOptions(method="primal-dual")  # the dual method: test_dual.py
LINEARIZED = SolverOptions(model="linearized", num_directions=NUM_DIRECTIONS)
GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))
CONTRAST = np.array([0.25, 2.0])  # the jaws' compliances times these: one stiff, one soft side

# Two-disk lift: the analytic problems of tests/test_solver.py.
DISK_COMPLIANCE = np.array([1e-3, 2.5e-4])  # m/N: a soft and a stiff pad
OFFSETS = (0.0, 0.01)
# One pad alone (the other missing), the centre of mass at its centre: a push along its normal, a tangential
# force and a torsion within friction (μ F = 1 N, (2/3) μ F R ≈ 6.7 mN·m at F = 2 N).
SINGLE = dict(valid=(True, False), center_of_mass=(0.0, WIDTH / 2, 0.0),
              disturbance=(0.25, 2.0, 0.0, 0.0, 0.002, 0.0))
SPAN = np.eye(6)[[0, 1, 2, 4]]  # the wrenches it can apply: forces, and torsion about its normal y


# ---------------------------------------------------------------------------------------------------------
# Shared compiled functions and helpers (each compiled once: compiling dominates the run time)


@functools.cache
def _batched_work(options):
    return jax.jit(jax.vmap(lambda p, c: solve_min_work(p, c, EPSILON, options)))


@functools.cache
def _batched_work_and_force(options):
    return jax.jit(jax.vmap(lambda p, c: (solve_min_work(p, c, EPSILON, options), solve_min_force(p, options))))


def _objective(res, c, weights):
    """``W`` plus a fixed random weighting of the forces and friction wrenches."""
    w_forces, w_friction = weights
    return (jnp.sum(res.forces * (c * res.forces + EPSILON)) + jnp.sum(w_forces * res.forces)
            + jnp.sum(w_friction * res.friction_wrenches))


@jax.jit
@functools.partial(jax.value_and_grad, argnums=(1, 2), has_aux=True)
def _value_and_grad(problem, t, c, weights):
    """One problem (ellipsoid): `_objective` and the result, and the gradient w.r.t. ``(t, c)``."""
    res = solve_min_work(GraspProblem(**{**vars(problem), "disturbance": t}), c, EPSILON, ELLIPSOID)
    return _objective(res, c, weights), res


def _checkable(problem, weights):
    """``(t, c) ↦ _objective`` whose reverse mode is `_value_and_grad` (the implicit gradients of
    `solve_min_work`, compiled once): `check_grads` compares it with its own central differences."""
    @jax.custom_vjp
    def f(t, c):
        return _value_and_grad(problem, t, c, weights)[0][0]

    def fwd(t, c):
        (value, _), grads = _value_and_grad(problem, t, c, weights)
        return value, grads

    f.defvjp(fwd, lambda grads, ct: tuple(ct * g for g in grads))
    return f


def _work(forces, compliance):
    """``W = Σ F (c F + ε)`` (J), in numpy."""
    forces = np.asarray(forces, np.float64)
    return np.sum(forces * (np.asarray(compliance, np.float64) * forces + EPSILON), axis=-1)


# ---------------------------------------------------------------------------------------------------------
# scipy reference: the minimal-work QP written out plainly (variables per valid contact: f_i (6), F_i)


def _skew3(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _equilibrium(problem, contacts):
    """``A_eq`` with ``A_eq z = Σ_i G_i (S_i f_i + F_i ŵ⊥_i)``."""
    columns = []
    for i in contacts:
        S = np.diag([1.0, 1.0, 1.0] + [problem.length_scale[i]] * 3)
        G = np.eye(6)
        G[3:, :3] = _skew3(problem.centers[i] - problem.center_of_mass)
        columns.append(np.concatenate([G @ S, (G @ problem.normal_wrenches[i])[:, None]], axis=1))
    return np.concatenate(columns, axis=1)


def scipy_min_work(problem, compliance, start, model, directions=None):
    """SLSQP on ``min Σ c_i F_i² + ε F_i`` s.t. equilibrium, ``0 ≤ F_i ≤ F_max`` and friction: the hyperplanes
    ``n_m · f_i ≤ F_i (n_m · p_m)`` (``"linearized"``, as `reference.reference_min_force_lp` writes them) or
    ``f_iᵀ A_i f_i ≤ F_i²`` (``"ellipsoid"``). ``start``: a feasible point ``(7k,)``. Returns ``(W, scipy
    result, constraint violation)``."""
    contacts = np.flatnonzero(problem.valid)
    k = len(contacts)
    F = 6 + 7 * np.arange(k)
    c = np.asarray(compliance)[contacts]
    scale = _work(start[F], c)  # the objective O(1) for SLSQP's tolerances

    def fun(z):
        return np.sum(z[F] * (c * z[F] + EPSILON)) / scale

    def jac(z):
        g = np.zeros_like(z)
        g[F] = (2 * c * z[F] + EPSILON) / scale
        return g

    A_eq = _equilibrium(problem, contacts)
    constraints = [dict(type="eq", fun=lambda z: A_eq @ z + problem.disturbance, jac=lambda z: A_eq)]
    if model == "linearized":
        rows = []
        for j, i in enumerate(contacts):
            R = np.linalg.cholesky(problem.A_scaled[i])
            points, normals = np.linalg.solve(R.T, directions.T).T, directions @ R.T
            block = np.zeros((len(directions), 7 * k))
            block[:, 7 * j:7 * j + 6] = -normals
            block[:, 7 * j + 6] = np.sum(normals * points, axis=1)
            rows.append(block)
        A_in = np.concatenate(rows)
        friction, friction_jac = (lambda z: A_in @ z), (lambda z: A_in)
    else:
        A = [problem.A_scaled[i] for i in contacts]

        def friction(z):
            return np.array([z[7 * j + 6] ** 2 - z[7 * j:7 * j + 6] @ A[j] @ z[7 * j:7 * j + 6] for j in range(k)])

        def friction_jac(z):
            J = np.zeros((k, 7 * k))
            for j in range(k):
                J[j, 7 * j:7 * j + 6] = -2 * A[j] @ z[7 * j:7 * j + 6]
                J[j, 7 * j + 6] = 2 * z[7 * j + 6]
            return J
    constraints.append(dict(type="ineq", fun=friction, jac=friction_jac))
    bounds = sum(([(None, None)] * 6 + [(0.0, float(problem.max_force))]
                                           for _ in range(k)), [])
    res = minimize(fun, start, jac=jac, constraints=constraints, bounds=bounds, method="SLSQP",
                   options=dict(ftol=1e-15, maxiter=1000))
    z = res.x
    violation = max(np.max(np.abs(A_eq @ z + problem.disturbance)) / np.linalg.norm(problem.disturbance),
                    np.max(np.maximum(-friction(z), 0.0)) / max(np.max(z[F]), 1.0) ** (2 if model == "ellipsoid"
                                                                                     else 1))
    return scale * res.fun, res, violation


def _start_point(problem, forces, friction_wrenches):
    """Stacked ``(f_i scaled, F_i)`` of the valid contacts from SI forces and friction wrenches."""
    parts = []
    for i in np.flatnonzero(problem.valid):
        to_scaled = np.r_[1.0, 1.0, 1.0, [1.0 / problem.length_scale[i]] * 3]
        parts.append(np.concatenate([friction_wrenches[i] * to_scaled, [forces[i]]]))
    return np.concatenate(parts)


# ---------------------------------------------------------------------------------------------------------
# Fixtures


@pytest.fixture(scope="module")
def cup_problems():
    """24 cup problems (3 grasps × 4 perturbations × 2 gravity directions, both verdicts occur) with the cup's
    interpolated compliance at the pressure centres, ``(24, 2)``."""
    obj = cup()
    problems = sample_grasp_problems(obj, 3, 4, GRAVITY, seed=1, chunk=12)
    compliance = jax.jit(jax.vmap(jax.vmap(obj.stiffness.compliance_at)))(problems.centers)
    assert problems.disturbance.shape == (24, 6)
    return problems, compliance


@pytest.fixture(scope="module")
def batch(cup_problems):
    """All float64 rows in one batch per friction model: the cup problems with their compliance (``real``),
    with a contrast between the jaws (``contrast``), with rigid contacts (``rigid``), with the second jaw
    missing (``missing``), and the two-disk lifts (``disks``, the last row `SINGLE`). Min work for both
    models, min force for the ellipsoid (the hyperplanes' is HiGHS's)."""
    problems, compliance = cup_problems
    missing = GraspProblem(**{**vars(problems), "valid": problems.valid & jnp.asarray([True, False])})
    disks = stack([disk_problem(d) for d in OFFSETS]
                   + [disk_problem(**SINGLE)])
    disk_compliance = jnp.asarray(np.tile(DISK_COMPLIANCE, (len(OFFSETS) + 1, 1)), F64)
    parts = dict(real=(problems, compliance), contrast=(problems, compliance * CONTRAST),
                 rigid=(problems, jnp.zeros_like(compliance)), missing=(missing, compliance),
                 disks=(disks, disk_compliance))
    all_problems = concat([p for p, _ in parts.values()])
    all_compliance = jnp.concatenate([c for _, c in parts.values()])
    slices, start = {}, 0
    for name, (p, _) in parts.items():
        slices[name] = slice(start, start + p.disturbance.shape[0])
        start = slices[name].stop
    work, force = host(_batched_work_and_force(ELLIPSOID)(all_problems, all_compliance))
    return dict(problems=host(all_problems), compliance=np.asarray(all_compliance), slices=slices,
                ellipsoid=dict(work=work, force=force),
                linearized=dict(work=host(_batched_work(LINEARIZED)(all_problems, all_compliance))),
                device_problems=all_problems, device_compliance=all_compliance)


@pytest.fixture(scope="module")
def highs(batch):
    """HiGHS min-force LPs (`reference.reference_min_force_lp`) of the cup rows with both jaws, by row."""
    directions = np.asarray(ellipsoid_directions(NUM_DIRECTIONS, dtype=F64))
    s = batch["slices"]["real"]
    refs = [reference_min_force_lp(take(batch["problems"], i), directions) for i in range(s.start, s.stop)]
    return dict(directions=directions, refs=refs, feasible=np.array([r.feasible for r in refs]),
                total=np.array([r.total_force for r in refs]), forces=np.stack([r.forces for r in refs]))


def _part(batch, model, name):
    s = batch["slices"][name]
    force = batch[model].get("force")
    return (take(batch["problems"], s), batch["compliance"][s], take(batch[model]["work"], s),
            None if force is None else take(force, s))


# ---------------------------------------------------------------------------------------------------------
# Against scipy


@pytest.mark.parametrize("name", ["real", "contrast"])
def test_linearized_matches_scipy(batch, highs, name):
    """The hyperplane model: HiGHS decides feasibility (the constraints do not depend on the objective), SLSQP
    from its min-force point solves the QP; W within 1e-5 relative, same verdict on every problem (SLSQP on
    every feasible row of ``real``, every other one of ``contrast``)."""
    problems, compliance, work, _ = _part(batch, "linearized", name)
    rel, gain = [], []
    for i in np.flatnonzero(highs["feasible"])[::1 if name == "real" else 2]:
        problem, lp = take(problems, i), highs["refs"][i]
        start = _start_point(problem, lp.forces, lp.friction_wrenches)
        W, res, violation = scipy_min_work(problem, compliance[i], start, "linearized", highs["directions"])
        assert violation < 1e-9, (i, res.message, violation)
        rel.append((_work(work.forces[i], compliance[i]) - W) / W)
        gain.append((_work(lp.forces, compliance[i]) - W) / W)  # what min force misses by
    rel, gain = np.array(rel), np.array(gain)
    print(f"\nlinearized, {name}: {highs['feasible'].sum()} of {len(work.resisted)} feasible, {len(rel)} by SLSQP; "
          f"W relative to SLSQP: max |rel| "
          f"{np.max(np.abs(rel)):.1e}, median {np.median(np.abs(rel)):.1e}; the min-force solution's work is "
          f"up to {gain.max():.1e} higher")
    np.testing.assert_array_equal(work.resisted, highs["feasible"])
    assert 0 < highs["feasible"].sum() < len(highs["feasible"])
    assert np.max(np.abs(rel)) <= 1e-5
    assert gain.max() > 1e-5  # the comparison tells min work from min force


@pytest.mark.parametrize("name", ["real", "contrast"])
def test_ellipsoid_matches_scipy(batch, name):
    """The exact cones ``fᵀ A f ≤ F²``: SLSQP from the (feasible) JAX min-force point; W within 1e-4."""
    problems, compliance, work, force = _part(batch, "ellipsoid", name)
    rel, gain = [], []
    rows = np.flatnonzero(work.resisted)
    for i in rows:
        problem = take(problems, i)
        start = _start_point(problem, force.forces[i], force.friction_wrenches[i])
        W, res, violation = scipy_min_work(problem, compliance[i], start, "ellipsoid")
        assert violation < 1e-7, (i, res.message, violation)
        rel.append((_work(work.forces[i], compliance[i]) - W) / W)
        gain.append((_work(force.forces[i], compliance[i]) - W) / W)
    rel, gain = np.array(rel), np.array(gain)
    print(f"\nellipsoid, {name}: {len(rows)} resisted; W relative to SLSQP: max |rel| {np.max(np.abs(rel)):.1e}, "
          f"median {np.median(np.abs(rel)):.1e}; the min-force solution's work is up to {gain.max():.1e} higher")
    assert len(rows) >= 5
    np.testing.assert_array_equal(work.resisted, force.resisted)  # same constraints, same verdict
    assert np.max(np.abs(rel)) <= 1e-4
    assert gain.max() > 1e-4


# ---------------------------------------------------------------------------------------------------------
# Properties


def test_rigid_contacts_are_min_force(batch, highs):
    """``c = 0``: the min-force program itself, ``W = ε Σ F``; the work's bias bound and sensitivity are ε
    times the force's. The hyperplanes against HiGHS."""
    _, compliance, work, force = _part(batch, "ellipsoid", "rigid")
    assert np.all(compliance == 0)
    np.testing.assert_array_equal(work.resisted, force.resisted)
    # Equal up to where the iterations stop (a quadratic objective takes one more Newton step).
    np.testing.assert_allclose(work.total_force, force.total_force, rtol=1e-6)
    np.testing.assert_allclose(work.forces, force.forces, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(_work(work.forces, compliance), EPSILON * work.total_force, rtol=1e-12)
    np.testing.assert_allclose(work.bias_bound, EPSILON * force.bias_bound, rtol=1e-2)
    np.testing.assert_allclose(work.sensitivity, EPSILON * force.sensitivity, rtol=1e-5,
                               atol=1e-9 * EPSILON * np.abs(force.sensitivity).max())
    linear = _part(batch, "linearized", "rigid")[2]
    np.testing.assert_array_equal(linear.resisted, highs["feasible"])
    held = highs["feasible"]
    W = _work(linear.forces, compliance)
    assert np.all(np.abs(W[held] - EPSILON * highs["total"][held]) <= 1e-6 * W[held] + linear.bias_bound[held])


@pytest.mark.parametrize("name", ["real", "contrast", "missing"])
def test_never_more_work_never_less_force(batch, name):
    """On every problem: the same verdict, ``W(min work) ≤ W(min-force forces)`` and ``Σ F(min force) ≤
    Σ F(min work)``, up to the bias bounds."""
    _, compliance, work, force = _part(batch, "ellipsoid", name)
    assert all_finite(work)
    np.testing.assert_array_equal(work.resisted, force.resisted)
    held = work.resisted
    W_work, W_force = _work(work.forces, compliance), _work(force.forces, compliance)
    assert np.all(W_work[held] <= W_force[held] + work.bias_bound[held])
    assert np.all(force.total_force[held] <= work.total_force[held] + force.bias_bound[held])
    if name == "missing":
        assert np.all(work.forces[:, 1] == 0) and np.all(work.friction_wrenches[:, 1] == 0)
    else:
        ratio = W_work[held] / W_force[held]
        print(f"\n{name}: W(min work) / W(min force) in [{ratio.min():.5f}, {ratio.max():.7f}]")


@pytest.mark.parametrize("name", ["real", "contrast"])
def test_linearized_never_more_work_never_less_force(batch, highs, name):
    """The same against HiGHS's min-force solutions (every row with both jaws)."""
    _, compliance, work, _ = _part(batch, "linearized", name)
    held = highs["feasible"]
    W_work, W_force = _work(work.forces, compliance), _work(highs["forces"], compliance)
    assert np.all(W_work[held] <= W_force[held] + work.bias_bound[held])
    assert np.all(highs["total"][held] <= work.total_force[held] * (1 + 1e-9))


def test_bias_bound_is_in_joules(batch):
    """The reported bound is the gap of the work, ``≈ smoothing · d (ε + c̄ d)`` at the central point (it does
    bound the distance to scipy's exact minimum, checked there)."""
    _, compliance, work, _ = _part(batch, "ellipsoid", "real")
    d = work.disturbance_scale
    unit = d * (EPSILON + np.sqrt(np.mean(compliance**2, axis=1)) * d)
    ratio = work.bias_bound / (ELLIPSOID.smoothing_for(F64) * unit)
    held = work.resisted
    assert np.all((ratio[held] > 0.5) & (ratio[held] < 2.0)), ratio[held]


# ---------------------------------------------------------------------------------------------------------
# Two flat pads


@pytest.mark.parametrize("index", range(len(OFFSETS)))
def test_two_disk_lift_unequal_compliance(batch, index):
    """Antipodal flat pads: neither can push along the other's normal by friction, so the normal forces must
    balance (``F_1 = F_2``) however unequal the pads' compliances, and the least work is the least force:
    ``F_i = Σ F / 2`` of the analytic min-force lift, ``W = (c_1 + c_2) F² + 2 ε F``."""
    _, compliance, work, force = _part(batch, "ellipsoid", "disks")
    res = take(work, index)
    F = lift_total(OFFSETS[index]) / 2
    assert bool(res.resisted)
    np.testing.assert_allclose(res.forces, [F, F], rtol=5e-3)  # as tests/test_solver.py's exact disks
    np.testing.assert_allclose(res.forces[0], res.forces[1], rtol=1e-6)
    np.testing.assert_allclose(res.forces, force.forces[index], rtol=1e-6)
    W = _work(res.forces, compliance[index])
    assert W == pytest.approx(DISK_COMPLIANCE.sum() * res.forces[0] ** 2 + 2 * EPSILON * res.forces[0], rel=1e-6)
    assert W == pytest.approx(DISK_COMPLIANCE.sum() * F**2 + 2 * EPSILON * F, rel=1e-2)


def test_single_pad(batch):
    """`SINGLE`: friction cannot push along the normal, so ``F = 2`` N (the push), ``W = 4 c + 2 ε``."""
    _, compliance, work, _ = _part(batch, "ellipsoid", "disks")
    res = take(work, len(OFFSETS))
    assert bool(res.resisted)
    assert res.forces[1] == 0.0
    assert res.forces[0] == pytest.approx(2.0, rel=1e-5)
    assert _work(res.forces, compliance[len(OFFSETS)]) == pytest.approx(4 * DISK_COMPLIANCE[0] + 2 * EPSILON,
                                                                        rel=1e-5)


# ---------------------------------------------------------------------------------------------------------
# Gradients


def _gradient_rows(batch):
    """``(kind, row)``: two resisted cup problems, one not resisted, the single pushed pad (a missing contact,
    resisted) and a cup problem with its second jaw missing (not resisted)."""
    real = batch["slices"]["real"]
    rows = np.arange(real.start, real.stop)
    held = rows[batch["ellipsoid"]["work"].resisted[rows]]
    not_held = rows[~batch["ellipsoid"]["work"].resisted[rows]]
    return [("held", held[0]), ("held", held[-1]), ("not_held", not_held[0]),
            ("missing_held", batch["slices"]["disks"].stop - 1), ("missing_not_held", batch["slices"]["missing"].start)]


def test_gradients(batch):
    """`check_grads` (reverse mode, order 1) w.r.t. the disturbance and the compliance, values and gradients
    finite, on every kind of row. Not resisted, the slack's price (~(F_max/d)² Σ q) makes the duals large and
    the float64 central point coarse: the gradients there hold to ~1e-3 (~1e-5 with a 100× lower price)."""
    rng = np.random.default_rng(0)
    weights = (jnp.asarray(rng.normal(size=2)), jnp.asarray(rng.normal(size=(2, 6))))
    for kind, row in _gradient_rows(batch):
        problem = take(batch["device_problems"], row)
        c = batch["device_compliance"][row]
        (value, res), grads = _value_and_grad(problem, problem.disturbance, c, weights)
        assert all_finite((value, res, grads)), (kind, row)
        held = not kind.endswith("not_held")
        assert bool(res.resisted) == held, (kind, row)
        tol = 1e-4 if held else 2e-3
        f = _checkable(problem, weights)
        if kind == "missing_held":
            # One contact spans 4 of the 6 wrench directions; off them the smoothed slack |s| bends on the
            # scale of μ at s = 0 (for `solve_min_force` alike), so the disturbance moves within the span.
            def within(u, c, f=f, t=problem.disturbance):
                return f(t + u @ SPAN, c)

            check_grads(within, (jnp.zeros(4, F64), c), order=1, modes=["rev"], eps=3e-6, atol=tol, rtol=tol)
            assert float(grads[1][1]) == 0.0  # the missing pad's compliance does nothing
        else:
            check_grads(f, (problem.disturbance, c), order=1, modes=["rev"], eps=3e-6, atol=tol, rtol=tol)


def test_envelope_theorem(batch):
    """At the minimum ``∂W/∂c_i = F_i²`` and ``∂W/∂t`` is the reported sensitivity (the smoothing moves both by
    O(μ)): the implicit gradients against the optimality conditions, on the resisted cup rows."""
    real = batch["slices"]["real"]
    rows = np.arange(real.start, real.stop)[batch["ellipsoid"]["work"].resisted[real]][:3]
    zero = (jnp.zeros(2, F64), jnp.zeros((2, 6), F64))
    for row in rows:
        problem = take(batch["device_problems"], row)
        (_, res), (dt, dc) = _value_and_grad(problem, problem.disturbance, batch["device_compliance"][row], zero)
        np.testing.assert_allclose(dc, np.asarray(res.forces) ** 2, rtol=1e-4)
        np.testing.assert_allclose(dt, res.sensitivity, rtol=1e-4, atol=1e-6 * np.abs(res.sensitivity).max())


# ---------------------------------------------------------------------------------------------------------
# dtypes, batching, bad input


def test_float32_batch(batch):
    """The real cup problems in float32: float32 out, finite, verdicts and W close to float64."""
    s = batch["slices"]["real"]
    problems = jax.tree.map(lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                            take(batch["device_problems"], s))
    compliance = batch["device_compliance"][s].astype(jnp.float32)
    res = host(_batched_work(ELLIPSOID)(problems, compliance))
    assert_result_dtypes(res, np.float32)
    assert all_finite(res)
    ref = take(batch["ellipsoid"]["work"], s)
    assert np.mean(res.resisted == ref.resisted) >= 0.9
    both = res.resisted & ref.resisted
    W32, W64 = _work(res.forces, compliance), _work(ref.forces, batch["compliance"][s])
    rel = np.abs(W32 - W64)[both] / W64[both]
    print(f"\nfloat32, {both.sum()} held: W relative to float64 median {np.median(rel):.1e}, max {rel.max():.1e}")
    assert np.median(rel) <= 1e-3 and rel.max() <= 2e-2


def test_vmap_matches_single_calls(batch):
    """Batched lanes against one-problem calls (`_value_and_grad`'s results)."""
    zero = (jnp.zeros(2, F64), jnp.zeros((2, 6), F64))
    for _, row in _gradient_rows(batch):
        problem = take(batch["device_problems"], row)
        (_, single), _ = _value_and_grad(problem, problem.disturbance, batch["device_compliance"][row], zero)
        single, lane = host(single), take(batch["ellipsoid"]["work"], row)
        np.testing.assert_allclose(single.forces, lane.forces, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(single.sensitivity, lane.sensitivity, rtol=1e-5, atol=1e-9)
        assert bool(single.resisted) == bool(lane.resisted)


def test_bad_input_raises(cup_problems):
    problems, compliance = cup_problems
    problem = take(problems, 0)
    with pytest.raises(ValueError):
        solve_min_work(problem, compliance[0, :1])
    with pytest.raises(ValueError):
        solve_min_work(problems, compliance)  # a batch: vmap instead
    with pytest.raises(JaxworkError):
        solve_min_work(problem, compliance[0], epsilon=-1e-4)
    with pytest.raises(JaxworkError):
        solve_min_work(problem, jnp.asarray([np.nan, 1e-3]))
