"""Friction wrenches and limit surfaces against analytic results (a uniform flat disk) and exact ellipsoids."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxwork.contact import ContactPatch
from jaxwork.friction import ScrewTwists, batch_friction_wrenches, friction_wrenches, patch_length, sample_screw_twists
from jaxwork.limit_surface import (
    batch_limit_surfaces,
    ellipsoid_directions,
    fit_limit_surface,
    linearize,
    patch_limit_surface,
)

MU = 0.5


def disk_patch(radius=0.01, n=80, dtype=jnp.float64, normal=(0.0, 0.0, 1.0)):
    """Uniform pressure on a flat disk in the xy plane, sampled on an n × n grid (inward normal +z)."""
    g = (np.arange(n) + 0.5) / n * 2 * radius - radius
    x, y = np.meshgrid(g, g)
    inside = x**2 + y**2 <= radius**2
    points = np.stack([x[inside], y[inside], np.zeros(inside.sum())], axis=1)
    p = len(points)
    return ContactPatch(
        points=jnp.asarray(points, dtype), normals=jnp.tile(jnp.asarray(normal, dtype), (p, 1)),
        areas=jnp.full(p, (2 * radius / n) ** 2, dtype), weights=jnp.full(p, 1.0 / p, dtype),
        deformation=jnp.full(p, 1e-3, dtype), mask=jnp.ones(p, bool),
        closing_direction=jnp.asarray(normal, dtype), travel=jnp.zeros((), dtype),
        touches=jnp.array(True), too_wide=jnp.array(False), culling_overflow=jnp.array(False))


def pure_twists(dtype=jnp.float64):
    """Translation along x, translation along y, torsion about z through the pressure centre."""
    return ScrewTwists(directions=jnp.asarray([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]], dtype),
                       offsets=jnp.zeros((3, 3), dtype),
                       pitch_angles=jnp.asarray([np.pi / 2, np.pi / 2, 0.0], dtype))


def test_disk_translation_friction_is_mu_n():
    patch = disk_patch()
    w = jax.jit(friction_wrenches)(patch, pure_twists(), MU)
    np.testing.assert_allclose(np.linalg.norm(w[:2, :3], axis=1), MU, rtol=1e-2)


def test_disk_torsion_is_two_thirds_mu_n_r():
    radius = 0.01
    patch = disk_patch(radius)
    w = jax.jit(friction_wrenches)(patch, pure_twists(), MU)
    torsion = abs(float(w[2, 5])) * float(patch_length(patch))
    assert torsion == pytest.approx(2 / 3 * MU * radius, rel=2e-2)
    assert patch_length(patch) == pytest.approx(radius / np.sqrt(2), rel=1e-2)  # RMS radius of a disk


def test_disk_fitted_ellipsoid_semi_axes():
    radius = 0.01
    surface = jax.jit(patch_limit_surface)(disk_patch(radius), sample_screw_twists(256, dtype=jnp.float64), MU)
    A = np.asarray(surface.A)
    semi = 1 / np.sqrt(np.diag(A))
    assert semi[0] == pytest.approx(MU, rel=3e-2)
    assert semi[1] == pytest.approx(MU, rel=3e-2)
    assert semi[5] == pytest.approx(2 / 3 * MU * radius, rel=3e-2)
    # A flat patch has no normal friction and no tilting torque: those directions are pinned, not open.
    assert int(surface.num_null) == 3
    assert np.all(semi[[2, 3, 4]] < 1e-2 * semi[[0, 0, 5]])
    assert float(surface.residual) < 0.1


def test_fit_recovers_an_exact_ellipsoid():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    A_true = M @ M.T + 0.5 * np.eye(6)
    u = rng.normal(size=(400, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    chol = np.linalg.cholesky(A_true)
    points = np.linalg.solve(chol.T, u.T).T  # on fᵀ A f = 1
    surface = fit_limit_surface(jnp.asarray(points), jnp.asarray(1.0), jnp.zeros(3), jnp.array(True))
    np.testing.assert_allclose(surface.A_scaled, A_true, rtol=1e-6, atol=1e-8)
    assert float(surface.residual) < 1e-6  # the tiny ridge biases the fit slightly


def test_an_indefinite_fit_is_floored_and_the_floor_is_differentiated_exactly():
    """Samples on a hyperboloid fᵀBf = 1 (B with a negative eigenvalue) give an indefinite least-squares fit,
    whose eigenvalue is raised to the floor. The raised matrix's derivative (Daleckii–Krein) must match finite
    differences in both modes: a raise held constant passed the indefinite eigenvalue's derivative through
    and gave pose gradients of the wrong sign downstream."""
    rng = np.random.default_rng(1)
    B = np.diag([1.0, 2.0, 1.5, 1.0, 3.0, -0.5])
    g = rng.normal(size=(600, 6))
    q = np.einsum("ti,ij,tj->t", g, B, g)
    g = g[q > 0.2] / np.sqrt(q[q > 0.2])[:, None]  # on the hyperboloid
    points = jnp.asarray(g[:200])

    def fitted(w):
        return fit_limit_surface(w, jnp.asarray(1.0), jnp.zeros(3), jnp.array(True)).A_scaled

    surface = fit_limit_surface(points, jnp.asarray(1.0), jnp.zeros(3), jnp.array(True))
    assert float(surface.psd_shift) > 0.4  # the -0.5 eigenvalue was raised to the floor
    assert float(jnp.min(jnp.linalg.eigvalsh(surface.A_scaled))) > 0
    check_grads(jax.jit(fitted), (points,), order=1, modes=("fwd", "rev"), eps=1e-6, atol=1e-6, rtol=1e-5)


def test_linearization_points_on_surface_and_polytope_contains_ellipsoid():
    surface = patch_limit_surface(disk_patch(), sample_screw_twists(128, dtype=jnp.float64), MU)
    points, normals = linearize(surface, ellipsoid_directions(128, dtype=jnp.float64))
    A = np.asarray(surface.A_scaled)
    np.testing.assert_allclose(np.einsum("mi,ij,mj->m", points, A, points), 1.0, rtol=1e-8)
    np.testing.assert_allclose(normals, points @ A, rtol=1e-8, atol=1e-10)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(2000, 6))
    chol = np.linalg.cholesky(A)
    on_ellipsoid = np.linalg.solve(chol.T, (u / np.linalg.norm(u, axis=1, keepdims=True)).T).T
    slack = np.asarray(normals) @ on_ellipsoid.T - np.sum(np.asarray(normals) * np.asarray(points), 1)[:, None]
    assert slack.max() <= 1e-9


def test_friction_gradients_check():
    patch = disk_patch(n=20)
    twists = sample_screw_twists(32, dtype=jnp.float64)

    def f(points):
        return friction_wrenches(jax.tree_util.tree_map(lambda x: x, patch.__class__(
            **{**patch.__dict__, "points": points})), twists, MU)

    bumpy = patch.points.at[:, 2].add(0.001 * jnp.sin(300 * patch.points[:, 0]))
    check_grads(jax.jit(f), (bumpy,), order=1, modes=("fwd", "rev"), eps=1e-7)


def test_empty_patch_gives_finite_surface_and_gradients():
    patch = disk_patch(n=10)
    empty = patch.__class__(**{**patch.__dict__, "weights": jnp.zeros_like(patch.weights),
                               "touches": jnp.array(False)})
    twists = sample_screw_twists(64, dtype=jnp.float64)

    def f(points):
        s = patch_limit_surface(empty.__class__(**{**empty.__dict__, "points": points}), twists, MU)
        return jnp.sum(s.A_scaled) + s.residual

    value, grad = jax.jit(jax.value_and_grad(f))(empty.points)
    assert np.isfinite(value) and np.all(np.isfinite(grad))
    assert not bool(patch_limit_surface(empty, twists, MU).valid)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_in_equals_dtype_out(dtype):
    surface = jax.jit(patch_limit_surface)(disk_patch(dtype=dtype), sample_screw_twists(64, dtype=dtype), MU)
    assert surface.A_scaled.dtype == dtype and surface.residual.dtype == dtype
    semi = 1 / np.sqrt(np.diag(np.asarray(surface.A)))
    assert semi[0] == pytest.approx(MU, rel=3e-2)  # float32 works because torques are scaled by L


def symmetric_cases(rng, num=40):
    """Random symmetric 6×6 matrices: SPD, indefinite, clustered and repeated spectra, rank deficient, zero."""
    cases = []
    for k in range(num):
        Q, _ = np.linalg.qr(rng.normal(size=(6, 6)))
        if k % 2:
            lam = rng.choice([0.0, 1e-8, 1.0, 1.0, 2.0, 1e6], size=6) * rng.choice([1.0, -1.0], size=6)
        else:
            lam = rng.uniform(0.1, 10.0, size=6)
        cases.append(Q @ np.diag(lam) @ Q.T)
    cases += [np.zeros((6, 6)), np.eye(6), np.diag([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])]
    return np.stack(cases)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_jacobi_eigh_matches_numpy(dtype):
    from jaxwork._numerics import jacobi_eigh
    from jaxwork.limit_surface import JACOBI_SWEEPS

    a = symmetric_cases(np.random.default_rng(2))
    sweeps = JACOBI_SWEEPS[jnp.dtype(dtype).name]
    lam, V = jax.jit(jax.vmap(lambda m: jacobi_eigh(m, sweeps)))(jnp.asarray(a, dtype))
    assert lam.dtype == dtype and V.dtype == dtype
    lam, V = np.asarray(lam, np.float64), np.asarray(V, np.float64)
    assert np.all(np.isfinite(lam)) and np.all(np.isfinite(V))
    scale = np.maximum(np.linalg.norm(a, axis=(1, 2)), 1.0)[:, None]
    tol = 50 * float(jnp.finfo(dtype).eps)
    np.testing.assert_allclose(np.sort(lam, -1) / scale, np.linalg.eigvalsh(a) / scale, atol=tol)
    np.testing.assert_allclose(np.einsum("bji,bjk->bik", V, V), np.broadcast_to(np.eye(6), a.shape), atol=tol)
    np.testing.assert_allclose(np.einsum("bij,bj,bkj->bik", V, lam, V) / scale[..., None], a / scale[..., None],
                               atol=tol)


def reference_fit(w, ridge=1e-9, nu=1e-3):
    """`fit_limit_surface`'s algorithm in numpy float64 with LAPACK's eigh and solve (its A only)."""
    T = len(w)
    evals, basis = np.linalg.eigh(w.T @ w / T)
    top = evals[-1] if evals[-1] > 1e3 * np.finfo(float).tiny else 1.0
    null = evals <= nu**2 * top
    whiten = np.where(null, 0.0, 1.0 / np.sqrt(np.where(null, 1.0, evals)))
    g = (w @ basis) * whiten
    rows, cols = np.triu_indices(6)
    X = np.where(rows == cols, 1.0, 2.0) * g[:, rows] * g[:, cols]
    gram = X.T @ X
    data_scale = max(np.trace(gram) / 21, np.finfo(float).tiny)
    pinned = null[rows] | null[cols]
    prior = np.where((rows == cols) & pinned, 1.0 / (6 * nu**2 * top), 0.0)
    lam = np.where(pinned, data_scale, max(ridge, 100 * np.finfo(float).eps) * data_scale)
    theta = np.linalg.solve(gram + np.diag(lam), X.T @ np.ones(T) + lam * prior)
    A_white = np.zeros((6, 6))
    A_white[rows, cols] = theta
    A_white = A_white + A_white.T - np.diag(np.diag(A_white))
    unwhiten = np.where(null, 1.0, whiten)
    A = basis @ (unwhiten[:, None] * A_white * unwhiten[None, :]) @ basis.T
    A = 0.5 * (A + A.T)
    reach = np.max(np.sum(w**2, axis=-1))
    floor_reach = 0.25 / reach if reach > np.finfo(float).tiny * 1e4 else 0.0
    a_evals, a_vecs = np.linalg.eigh(A)
    floor = max(10 * np.finfo(float).eps * max(a_evals[-1], 1.0), floor_reach)
    return A + (a_vecs * np.maximum(floor - a_evals, 0.0)) @ a_vecs.T


def wrench_cases():
    """Scaled wrench sets ``(T, 6)``: on an exact ellipsoid, on a hyperboloid (an indefinite fit, floored), a
    flat disk's (three null directions, repeated eigenvalues), a few samples, a rank-one set, all zero."""
    rng = np.random.default_rng(3)
    M = rng.normal(size=(6, 6))
    u = rng.normal(size=(128, 6))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    ellipsoid = np.linalg.solve(np.linalg.cholesky(M @ M.T + 0.5 * np.eye(6)).T, u.T).T
    g = rng.normal(size=(600, 6))
    q = np.einsum("ti,ij,tj->t", g, np.diag([1.0, 2.0, 1.5, 1.0, 3.0, -0.5]), g)
    hyperboloid = (g[q > 0.2] / np.sqrt(q[q > 0.2])[:, None])[:128]
    disk = np.asarray(friction_wrenches(disk_patch(n=12), sample_screw_twists(128, dtype=jnp.float64), MU))
    few = np.zeros((128, 6))
    few[:5] = ellipsoid[:5]
    rank_one = np.outer(rng.normal(size=128), rng.normal(size=6))
    return np.stack([ellipsoid, hyperboloid, disk, few, rank_one, np.zeros((128, 6))])


def test_fit_matches_an_eigh_and_solve_reference():
    cases = wrench_cases()
    fit = jax.jit(jax.vmap(lambda w: fit_limit_surface(w, jnp.asarray(1.0), jnp.zeros(3), jnp.array(True)).A_scaled))
    A = np.asarray(fit(jnp.asarray(cases)))
    for w, got in zip(cases, A, strict=True):
        want = reference_fit(w)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * np.abs(want).max())
    # float32 against the float64 reference on the well-conditioned ellipsoid.
    A32 = fit(jnp.asarray(cases[:1], jnp.float32))
    assert A32.dtype == jnp.float32
    np.testing.assert_allclose(A32[0], reference_fit(cases[0]), rtol=0, atol=1e-3 * np.abs(A[0]).max())


def test_fit_batch_shapes_agree():
    cases = jnp.asarray(wrench_cases()[:4])
    fit = lambda w: fit_limit_surface(w, jnp.asarray(1.0), jnp.zeros(3), jnp.array(True)).A_scaled  # noqa: E731
    one = jnp.stack([jax.jit(fit)(w) for w in cases])
    nested = jax.jit(jax.vmap(jax.vmap(fit)))(cases.reshape(2, 2, 128, 6))
    np.testing.assert_allclose(nested.reshape(4, 6, 6), one, rtol=1e-12, atol=1e-12 * float(jnp.abs(one).max()))


def test_fit_gradients_check_on_a_symmetric_patch():
    """A flat disk has repeated eigenvalues (x/y friction, and the null directions): the fit's gradient must
    stay finite and exact there, since neither eigendecomposition is differentiated. Checked on the spanned
    block (x/y force, z torque): the pinned entries depend on the sample extent, which is held constant by
    design (`fit_limit_surface`)."""
    patch = disk_patch(n=8)
    twists = sample_screw_twists(32, dtype=jnp.float64)
    spanned = np.ix_([0, 1, 5], [0, 1, 5])

    def fitted(points):
        surface = patch_limit_surface(patch.__class__(**{**patch.__dict__, "points": points}), twists, MU)
        return surface.A_scaled[spanned]

    bumpy = patch.points.at[:, 2].add(0.0005 * jnp.cos(400 * patch.points[:, 1]))
    grad = jax.jit(jax.grad(lambda p: jnp.sum(fitted(p) ** 2)))(patch.points)  # exactly symmetric
    assert np.all(np.isfinite(grad))
    check_grads(jax.jit(fitted), (bumpy,), order=1, modes=("fwd", "rev"), eps=1e-7, atol=1e-5, rtol=1e-4)


def random_patches(num, num_samples=96, seed=0, dtype=jnp.float64):
    """``num`` patches with random geometry and in-contact counts from none to all ``num_samples``, and the
    raw pressures their weights are normalised from (zero out of contact by selection, as in `contact`)."""
    rng = np.random.default_rng(seed)
    counts = np.concatenate([[0, 1, num_samples], rng.integers(0, num_samples + 1, num - 3)])
    mask = np.stack([rng.permutation(num_samples) < c for c in counts])
    normals = rng.normal(size=(num, num_samples, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    raw = rng.uniform(0.1, 1.0, (num, num_samples))
    patch = ContactPatch(
        points=jnp.asarray(0.01 * rng.normal(size=(num, num_samples, 3)), dtype), normals=jnp.asarray(normals, dtype),
        areas=jnp.zeros((num, num_samples), dtype), weights=jnp.zeros((num, num_samples), dtype),
        deformation=jnp.zeros((num, num_samples), dtype), mask=jnp.asarray(mask),
        closing_direction=jnp.zeros((num, 3), dtype), travel=jnp.zeros(num, dtype), touches=jnp.asarray(counts > 0),
        too_wide=jnp.zeros(num, bool), culling_overflow=jnp.zeros(num, bool))
    return patch, jnp.asarray(raw, dtype)


def with_pressure(patch, raw):
    pressure = jnp.where(patch.mask, raw, 0.0)
    total = jnp.sum(pressure, -1, keepdims=True)
    return dataclasses.replace(patch, weights=pressure / jnp.where(total > 0, total, 1.0))


@pytest.mark.parametrize("group_size", [16, pytest.param(64, marks=pytest.mark.slow)])
def test_batch_friction_wrenches_equal_the_per_patch_ones_in_value_and_gradient(group_size):
    # 150 patches: groups of every budget, and a last group padded (150 is no multiple of either size).
    patch, raw = random_patches(150)
    twists = sample_screw_twists(32, dtype=jnp.float64)
    weights = jnp.asarray(np.random.default_rng(1).normal(size=(150, 32, 6)))

    def per_patch(points, normals, raw):
        p = with_pressure(dataclasses.replace(patch, points=points, normals=normals), raw)
        return jax.vmap(lambda q: friction_wrenches(q, twists, MU))(p)

    def batched(points, normals, raw):
        p = with_pressure(dataclasses.replace(patch, points=points, normals=normals), raw)
        return batch_friction_wrenches(p, twists, MU, group_size)

    args = (patch.points, patch.normals, raw)
    expected, got = jax.jit(per_patch)(*args), jax.jit(batched)(*args)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-13)
    assert float(jnp.max(jnp.abs(expected[0]))) == 0.0  # the patch without contact has no friction

    loss = lambda f: lambda *a: jnp.sum(weights * f(*a))  # noqa: E731
    expected_grads = jax.jit(jax.grad(loss(per_patch), argnums=(0, 1, 2)))(*args)
    got_grads = jax.jit(jax.grad(loss(batched), argnums=(0, 1, 2)))(*args)
    for g, e in zip(got_grads, expected_grads, strict=True):
        assert bool(jnp.all(jnp.isfinite(g)))
        np.testing.assert_allclose(g, e, rtol=0, atol=1e-11 * float(jnp.max(jnp.abs(e))))


def test_batch_limit_surfaces_equal_the_per_patch_fits():
    patch, raw = random_patches(40, seed=3)
    patch = with_pressure(patch, raw)
    twists = sample_screw_twists(64, dtype=jnp.float64)
    grid = jax.tree.map(lambda x: x.reshape((20, 2) + x.shape[1:]), patch)  # leading (grasp, jaw) axes
    got = jax.jit(lambda p: batch_limit_surfaces(p, twists, MU))(grid)
    expected = jax.jit(jax.vmap(jax.vmap(lambda p: patch_limit_surface(p, twists, MU))))(grid)
    assert got.A_scaled.shape == (20, 2, 6, 6)
    # Normwise per patch. The wrenches agree to 2e-15, but the fit's ridge (1e-9 relative) acts in the samples'
    # principal basis, which rounding can turn within near-equal eigenvalues: 3e-8 normwise seen on an AVX-512
    # CPU, where the two paths' sums round differently (entrywise, 1.7e-6 on a small entry beside 1.7e5 ones).
    scale = np.max(np.abs(expected.A_scaled), axis=(-2, -1), keepdims=True)
    assert np.all(np.abs(got.A_scaled - expected.A_scaled) <= 1e-6 * scale)
    np.testing.assert_array_equal(got.valid, expected.valid)
