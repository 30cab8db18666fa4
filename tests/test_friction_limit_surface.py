"""Friction wrenches and limit surfaces against analytic results (a uniform flat disk) and exact ellipsoids."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxwork.contact import ContactPatch
from jaxwork.friction import ScrewTwists, friction_wrenches, patch_length, sample_screw_twists
from jaxwork.limit_surface import ellipsoid_directions, fit_limit_surface, linearize, patch_limit_surface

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
