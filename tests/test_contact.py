"""REACH contact patches: analytic cases, invariances, degenerate input, gradients, no NaN."""

import dataclasses
import functools
import os

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
import trimesh
from conftest import RUN_TIME_COMPILER_OPTIONS
from helpers import assert_one_sentence
from jax.test_util import check_grads

from jaxwork import contact, objects
from jaxwork._numerics import compact_positions
from jaxwork.contact import bake_mesh, grasp_patches
from jaxwork.errors import JaxworkError
from jaxwork.friction import sample_screw_twists
from jaxwork.gripper import Grasp, ParallelJawGripper
from jaxwork.limit_surface import patch_limit_surface

GRIPPER = ParallelJawGripper()


@functools.cache
def baked(name):
    meshes = {
        "box": lambda: trimesh.creation.box(extents=(0.05, 0.06, 0.08)),
        "sphere": lambda: trimesh.creation.icosphere(subdivisions=5, radius=0.03),
        "cup": lambda: objects.cup().mesh,
    }
    mesh = meshes[name]()
    return mesh, bake_mesh(mesh, GRIPPER)


# One compiled program per mesh shape and gripper, shared by the tests (the geometry is an argument, not a constant).
_patches = jax.jit(grasp_patches, static_argnums=1)


def patches_of(geometry, grasp, gripper=GRIPPER):
    return _patches(geometry, gripper, grasp)


def x_grasp(center=(0.0, 0.0, 0.0), width=0.085, dtype=jnp.float64):
    return Grasp.from_axis(jnp.asarray(center, dtype), jnp.asarray([1.0, 0.0, 0.0], dtype), 0.0, width)


def test_flat_box_face_gives_full_pad_uniform_patch():
    _, geometry = baked("box")
    p = patches_of(geometry, x_grasp())
    assert bool(p.touches.all()) and not bool(p.too_wide.any()) and not bool(p.culling_overflow.any())
    np.testing.assert_allclose(p.area, GRIPPER.pad_width * GRIPPER.pad_height, rtol=1e-9)
    np.testing.assert_allclose(p.center_of_pressure, [[-0.025, 0, 0], [0.025, 0, 0]], atol=1e-9)
    np.testing.assert_allclose(p.mean_normal, [[1, 0, 0], [-1, 0, 0]], atol=1e-9)
    np.testing.assert_allclose(p.weights, 1 / GRIPPER.num_samples, rtol=1e-9)
    np.testing.assert_allclose(p.travel, 0.0425 - 0.025, atol=1e-12)
    np.testing.assert_allclose(p.weights.sum(-1), 1.0)
    np.testing.assert_allclose(p.normal_wrench()[:, 3:], 0.0, atol=1e-12)  # uniform: no torque about the CoP


def test_sphere_patch_is_the_reach_spherical_cap():
    """A pad pressing δ into a sphere of radius R contacts a cap of area 2πRδ, centred on the pole."""
    fine = ParallelJawGripper(grid=(22, 36))
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=0.03)
    geometry = bake_mesh(mesh, fine, calibration_placements=32)
    p = patches_of(geometry, x_grasp(), fine)
    radius, depth = 0.03, fine.contact_depth
    np.testing.assert_allclose(p.area, 2 * np.pi * radius * depth, rtol=0.05)
    # Weights ∝ δ − s with the sagitta s uniform on [0, δ] over the pad: the CoP sits δ/3 below the pole.
    np.testing.assert_allclose(p.center_of_pressure[:, 0], [-(radius - depth / 3), radius - depth / 3], atol=2e-5)
    np.testing.assert_allclose(np.abs(p.center_of_pressure[:, 1:]), 0, atol=2e-4)
    np.testing.assert_allclose(p.mean_normal, [[1, 0, 0], [-1, 0, 0]], atol=1e-3)
    # Pressure grows linearly with pad deformation: the pole sample carries the most.
    assert float(p.deformation.max()) == pytest.approx(depth, rel=0.05)


def test_thin_cup_wall_meets_the_outer_wall_not_the_inner():
    mesh, geometry = baked("cup")
    p = patches_of(geometry, x_grasp(center=(0.0, 0.0, 0.0)))
    r_outer = np.linalg.norm(np.asarray(p.center_of_pressure)[:, :2], axis=1)
    hits, _, _ = mesh.ray.intersects_location([[-0.1, 0, 0]], [[1.0, 0, 0]], multiple_hits=False)
    assert bool(p.touches.all()) and not bool(p.too_wide.any())
    np.testing.assert_allclose(r_outer, abs(hits[0, 0]), atol=1e-3)


@pytest.mark.parametrize("density", [0.0, 0.01, 0.3, 1.0])
@pytest.mark.parametrize("size", [1, 40, 500])
def test_compact_finds_the_first_true_entries_in_order(density, size):
    mask = np.random.default_rng(int(density * 100) + size).random(400) < density
    position, filled, overflow = jax.jit(compact_positions, static_argnums=1)(jnp.asarray(mask), size)
    expected = np.flatnonzero(mask)[:size]
    assert position.shape == (size,) and position.dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(filled), np.arange(size) < len(expected))
    np.testing.assert_array_equal(np.asarray(position)[:len(expected)], expected)
    assert 0 <= int(position.min()) and int(position.max()) < len(mask)
    assert bool(overflow) == (mask.sum() > size)


@pytest.mark.slow  # three compiles of the raster; the patches themselves are checked fast against Embree
def test_compacted_raster_equals_scattering_every_pair(monkeypatch):
    """Only hitting (triangle, sample) pairs enter the scatter-mins: with room for every pair (the uncompacted
    raster) the patches are bit for bit the same; with room for one hit a sample, a thin wall's two faces
    overflow and the patch says so."""
    _, geometry = baked("cup")
    grasps = jax.vmap(lambda z: x_grasp(center=(0.0, 0.0, 0.0)).perturbed(jnp.array([0, 0, z, 0, 0.2 * z, 0])))(
        jnp.linspace(-0.02, 0.02, 5))

    geometry = geometry.with_backend("raster")  # the compaction is the raster's

    def batch():  # traced anew each call, so it reads the current HITS_PER_SAMPLE
        return jax.jit(jax.vmap(lambda g: grasp_patches(geometry, GRIPPER, g)))(grasps)

    default = batch()
    assert bool(default.touches.all()) and not bool(default.culling_overflow.any())
    monkeypatch.setattr(contact, "HITS_PER_SAMPLE", 10**6)
    every_pair = batch()
    for a, b in zip(jax.tree.leaves(default), jax.tree.leaves(every_pair), strict=True):
        np.testing.assert_array_equal(a, b)
    monkeypatch.setattr(contact, "HITS_PER_SAMPLE", 1)
    assert bool(batch().culling_overflow.all())


def test_miss_gives_flags_and_finite_numbers():
    _, geometry = baked("cup")
    p = patches_of(geometry, x_grasp(center=(0.0, 0.3, 0.0)))
    assert not bool(p.touches.any())
    for leaf in jax.tree.leaves(p):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    np.testing.assert_allclose(p.weights, 0.0)
    np.testing.assert_allclose(p.mean_normal, p.closing_direction)


def test_object_wider_than_opening_is_flagged():
    _, geometry = baked("box")
    p = patches_of(geometry, x_grasp(width=0.04))  # the box is 0.05 wide along x
    assert bool(p.too_wide.all())


def test_swapping_the_jaws_changes_nothing():
    _, geometry = baked("cup")
    g = Grasp.from_axis(jnp.asarray([0.002, -0.001, 0.01]), jnp.asarray([1.0, 0.3, 0.1]), 0.4, 0.085)
    flipped = Grasp(g.T_object_gripper @ jaxlie.SE3.from_rotation(jaxlie.SO3.from_z_radians(jnp.pi)), g.width)
    a, b = patches_of(geometry, g), patches_of(geometry, flipped)
    np.testing.assert_allclose(a.area, b.area[::-1], rtol=1e-6)
    np.testing.assert_allclose(a.center_of_pressure, b.center_of_pressure[::-1], atol=1e-7)
    np.testing.assert_allclose(a.mean_normal, b.mean_normal[::-1], atol=1e-6)


def test_moving_object_and_grasp_together_changes_nothing():
    mesh, geometry = baked("cup")
    T = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_rpy_radians(0.3, -0.2, 1.1),
                                                 jnp.asarray([0.1, -0.05, 0.2]))
    moved = mesh.copy()
    moved.apply_transform(np.asarray(T.as_matrix()))
    moved_geometry = bake_mesh(moved, GRIPPER)
    g = Grasp.from_axis(jnp.asarray([0.0, 0.001, -0.02]), jnp.asarray([0.2, 1.0, 0.0]), 0.7, 0.08)
    a = patches_of(geometry, g)
    b = patches_of(moved_geometry, Grasp(T @ g.T_object_gripper, g.width))
    np.testing.assert_allclose(a.area, b.area, rtol=1e-6)
    np.testing.assert_allclose(T.apply(a.center_of_pressure), b.center_of_pressure, atol=1e-7)
    np.testing.assert_allclose(T.rotation().apply(a.mean_normal), b.mean_normal, atol=1e-6)


def _pose_features(geometry, grasp, tangent):
    """Centre of pressure, normal wrench and fitted A of both jaws, as a function of a pose tangent."""
    p = grasp_patches(geometry, GRIPPER, grasp.perturbed(tangent))
    twists = sample_screw_twists(64, dtype=tangent.dtype)
    surfaces = jax.vmap(lambda patch: patch_limit_surface(patch, twists, 0.5))(p)
    return p.center_of_pressure, p.normal_wrench(), surfaces.A_scaled


def test_check_grads_wrt_grasp_pose():
    """Centres of pressure, normal wrenches and fitted limit surfaces of both jaws (one program, both modes)."""
    _, geometry = baked("cup")
    grasp = Grasp.from_axis(jnp.asarray([0.0, 0.0, 0.005]), jnp.asarray([1.0, 0.2, 0.0]), 0.3, 0.085)
    f = jax.jit(lambda t: _pose_features(geometry, grasp, t))
    check_grads(f, (jnp.zeros(6),), order=1, modes=("fwd", "rev"), eps=1e-7, atol=1e-4, rtol=1e-4)


def test_random_poses_give_no_nan():
    """Fast: 128 random poses in float32 (misses, grazing contacts, too-narrow openings), values and gradients
    finite (one compiled program); the slow tier sweeps 10,000 in both dtypes."""
    _random_poses_give_no_nan(jnp.float32, 128, grad_every=1, compiler_options=None)


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_ten_thousand_random_poses_give_no_nan(dtype):
    """Misses, grazing contacts, too-narrow openings: values and gradients stay finite."""
    n = int(os.environ.get("JAXWORK_NAN_POSES", 10_000))
    # Run time, not compile time, dominates here: compiled with XLA's defaults (conftest.py compiles the rest of
    # the suite for compile speed).
    _random_poses_give_no_nan(dtype, n, grad_every=40, compiler_options=RUN_TIME_COMPILER_OPTIONS)


def _random_poses_give_no_nan(dtype, n, grad_every, compiler_options):
    _, geometry = baked("cup")
    geometry = geometry.astype(dtype)
    rng = np.random.default_rng(0)
    centers = jnp.asarray(rng.uniform(-0.07, 0.07, size=(n, 3)), dtype)
    rotations = jax.vmap(jaxlie.SO3.exp)(jnp.asarray(rng.normal(size=(n, 3)) * 2, dtype))
    widths = jnp.asarray(rng.uniform(0.0, 0.085, size=n), dtype)
    twists = sample_screw_twists(32, dtype=dtype)

    def scalar(tangent, center, rotation, width):
        g = Grasp(jaxlie.SE3.from_rotation_and_translation(rotation, center), width).perturbed(tangent)
        p = grasp_patches(geometry, GRIPPER, g)
        s = jax.vmap(lambda patch: patch_limit_surface(patch, twists, 0.5))(p)
        return (jnp.sum(p.center_of_pressure) + jnp.sum(p.normal_wrench()) + jnp.sum(s.A_scaled) * 1e-3
                + jnp.sum(p.area))

    # Values for all poses in vmapped chunks; gradients of every `grad_every`-th pose (at 10,000 poses, 250 per
    # dtype keep the slow tier within budget) as one vmapped batch (the limit-surface fit's single eigh keeps the
    # batched chain clear of the jaxlib 0.10.2 LAPACK deadlock; see tests/conftest.py).
    def compiled(fn, *args):
        return jax.jit(fn).lower(*args).compile(compiler_options=compiler_options)

    zero = jnp.zeros(6, dtype)
    if grad_every == 1:  # values and gradients of every pose, in one program
        both = compiled(jax.vmap(jax.value_and_grad(scalar), in_axes=(None, 0, 0, 0)), zero, centers, rotations,
                        widths)
        v, g = both(zero, centers, rotations, widths)
        assert v.dtype == g.dtype == dtype and g.shape == (n, 6)
        assert bool(jnp.all(jnp.isfinite(v))) and bool(jnp.all(jnp.isfinite(g))), np.flatnonzero(
            ~np.all(np.isfinite(np.asarray(g)), axis=1))
        return
    size = min(n, 1000)
    pad = -n % size  # rows repeated from the start so that every chunk is whole: one compiled program
    poses = jax.tree.map(lambda x: jnp.concatenate([x, x[:pad]]), (centers, rotations, widths))
    values = compiled(jax.vmap(scalar, in_axes=(None, 0, 0, 0)), zero, *jax.tree.map(lambda x: x[:size], poses))
    for start in range(0, n, size):
        v = values(zero, *jax.tree.map(lambda x, s=start: x[s:s + size], poses))
        assert v.dtype == dtype and bool(jnp.all(jnp.isfinite(v)))
    sparse = jax.tree.map(lambda x: x[::grad_every], (centers, rotations, widths))
    g = compiled(jax.vmap(jax.grad(scalar), in_axes=(None, 0, 0, 0)), zero, *sparse)(zero, *sparse)
    assert g.dtype == dtype and g.shape == (len(range(0, n, grad_every)), 6)
    assert bool(jnp.all(jnp.isfinite(g))), np.flatnonzero(~np.all(np.isfinite(np.asarray(g)), axis=1)) * grad_every


def test_float32_patches_match_float64():
    from jaxwork.sampling import sample_antipodal_grasps

    mesh, geometry = baked("cup")
    poses, widths, _ = sample_antipodal_grasps(mesh, 100, GRIPPER, seed=3)
    out = {}
    for dtype in (jnp.float32, jnp.float64):
        grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, dtype)), jnp.asarray(widths, dtype))
        out[dtype] = jax.jit(jax.vmap(lambda g, d=dtype: grasp_patches(geometry.astype(d), GRIPPER, g)))(grasps)
    a32, a64 = (np.asarray(out[d].area, np.float64) for d in (jnp.float32, jnp.float64))
    touch = np.asarray(out[jnp.float64].touches)
    assert np.array_equal(np.asarray(out[jnp.float32].touches), touch)
    assert np.percentile(np.abs(a32 - a64)[touch] / a64[touch], 95) < 1e-3
    cop = np.linalg.norm(np.asarray(out[jnp.float32].center_of_pressure, np.float64)
                         - np.asarray(out[jnp.float64].center_of_pressure), axis=-1)[touch]
    assert np.percentile(cop, 95) < 1e-5  # 10 µm
    cos = np.sum(np.asarray(out[jnp.float32].mean_normal, np.float64) * np.asarray(out[jnp.float64].mean_normal),
                 axis=-1)[touch]
    assert np.percentile(np.degrees(np.arccos(np.clip(cos, -1, 1))), 95) < 0.1


# ---------------------------------------------------------------------------------------------- backends

PATCH_FIELDS = ("points", "normals", "areas", "weights", "deformation", "travel")
FLAG_FIELDS = ("mask", "touches", "too_wide")


def _random_grasps(n, dtype, seed=0):
    """Random poses about the cup (misses, grazing contacts, pads starting inside the wall: too wide)."""
    rng = np.random.default_rng(seed)
    centers = jnp.asarray(rng.uniform(-0.07, 0.07, size=(n, 3)), dtype)
    rotations = jax.vmap(jaxlie.SO3.exp)(jnp.asarray(rng.normal(size=(n, 3)) * 2, dtype))
    widths = jnp.asarray(rng.uniform(0.0, 0.085, size=n), dtype)
    return Grasp(jaxlie.SE3.from_rotation_and_translation(rotations, centers), widths)


def _cup_grasps(dtype):
    """Random poses, the suite's antipodal grasps and axis-aligned grasps through the centre (misses and
    narrow openings among them), one batch."""
    from jaxwork.sampling import sample_antipodal_grasps

    mesh, _ = baked("cup")
    poses, widths, _ = sample_antipodal_grasps(mesh, 48, GRIPPER, seed=3)
    antipodal = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, dtype)), jnp.asarray(widths, dtype))
    axes = [x_grasp(center=c, width=w, dtype=dtype) for c in [(0, 0, 0), (0, 0, 0.03), (0, 0.3, 0)]
            for w in (0.085, 0.03)]
    aligned = jax.tree.map(lambda *xs: jnp.stack(xs), *axes)
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), _random_grasps(200, dtype), antipodal, aligned)


def _both_backends(geometry, grasps):
    return {backend: jax.jit(jax.vmap(lambda g, b=backend: grasp_patches(geometry.with_backend(b), GRIPPER, g)))(
        grasps) for backend in ("host", "raster")}


def test_auto_backend_is_the_host_on_cpu_and_names_are_checked():
    _, geometry = baked("cup")
    assert geometry.backend == "auto" and geometry.uses_host == (jax.default_backend() == "cpu")
    assert not geometry.with_backend("raster").uses_host
    assert geometry.astype(jnp.float32).host_scene is geometry.host_scene  # one scene per baked geometry
    with pytest.raises(JaxworkError) as error:
        geometry.with_backend("embree")
    assert_one_sentence(error, "backend", "embree")
    bare = contact.MeshGeometry(*(getattr(geometry, f) for f in ("triangles", "valid", "cluster_centers",
                                                                 "cluster_radii", "group_centers", "group_radii")),
                                max_groups=geometry.max_groups, max_clusters=geometry.max_clusters)
    assert not bare.uses_host
    with pytest.raises(JaxworkError) as error:
        bare.with_backend("host")
    assert_one_sentence(error, "host", "bake_mesh")


def test_host_and_raster_backends_give_the_same_patches():
    """Exact to float rounding on the cup: random poses (about half miss, a fifth start inside the wall),
    antipodal grasps, axis-aligned grasps through the centre."""
    _, geometry = baked("cup")
    grasps = _cup_grasps(jnp.float64)
    out = _both_backends(geometry, grasps)
    host, raster = out["host"], out["raster"]
    kept = ~np.asarray(raster.culling_overflow)  # the raster may miss what it did not gather; the host sees all
    assert kept.mean() > 0.99 and not bool(host.culling_overflow.any())
    touches, too_wide = np.asarray(raster.touches)[kept], np.asarray(raster.too_wide)[kept]
    assert 0.2 < touches.mean() < 0.9 and too_wide.any() and (too_wide != touches).any()
    for name in FLAG_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(host, name))[kept], np.asarray(getattr(raster, name))[kept],
                                      err_msg=name)
    for name in PATCH_FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(host, name))[kept], np.asarray(getattr(raster, name))[kept],
                                   rtol=0, atol=1e-12, err_msg=name)


def test_hits_found_before_the_compiled_step_give_the_same_patches():
    """`contact.grasp_hits` (the host's share outside any compiled program, as scoring does it) against the
    host call inside the program."""
    _, geometry = baked("cup")
    grasps = jax.tree.map(lambda x: x[::4], _cup_grasps(jnp.float64))
    inside = jax.jit(jax.vmap(lambda g: grasp_patches(geometry, GRIPPER, g)))(grasps)
    hits = contact.grasp_hits(geometry, GRIPPER, grasps)
    outside = jax.jit(jax.vmap(lambda g, h: grasp_patches(geometry, GRIPPER, g, h)))(grasps, hits)
    assert bool(jnp.any(outside.touches))
    for a, b in zip(jax.tree.leaves(inside), jax.tree.leaves(outside), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_a_non_finite_grasp_finds_no_host_hits_and_leaves_the_others_alone():
    _, geometry = baked("cup")
    grasps = jax.tree.map(lambda x: x[:6], _cup_grasps(jnp.float64))
    clean = contact.grasp_hits(geometry, GRIPPER, grasps)
    broken = dataclasses.replace(grasps, width=grasps.width.at[2].set(jnp.nan))
    hits = contact.grasp_hits(geometry, GRIPPER, broken)
    assert not bool(hits.has_front[2].any() or hits.inside[2].any())
    keep = np.arange(6) != 2
    for a, b in zip(jax.tree.leaves(hits), jax.tree.leaves(clean), strict=True):
        np.testing.assert_array_equal(np.asarray(a)[keep], np.asarray(b)[keep])


def test_host_and_raster_backends_give_the_same_pose_gradients():
    _, geometry = baked("cup")
    grasps = jax.tree.map(lambda x: x[200:212], _cup_grasps(jnp.float64))  # antipodal: in contact

    def features(geometry, grasp, tangent):
        p = grasp_patches(geometry, GRIPPER, grasp.perturbed(tangent))
        return jnp.concatenate([p.center_of_pressure.ravel(), p.normal_wrench().ravel(), p.area])

    jacobians = {b: jax.jit(jax.vmap(jax.jacfwd(lambda g, t, b=b: features(geometry.with_backend(b), g, t),
                                                argnums=1), in_axes=(0, None)))(grasps, jnp.zeros(6))
                 for b in ("host", "raster")}
    assert float(jnp.abs(jacobians["raster"]).max()) > 1e-3
    np.testing.assert_allclose(jacobians["host"], jacobians["raster"], rtol=0, atol=1e-10)
    assert bool(jnp.all(jnp.isfinite(jax.jit(jax.grad(lambda t: jnp.sum(features(geometry.with_backend("host"),
        x_grasp(center=(0.0, 0.3, 0.0)), t))))(jnp.zeros(6)))))  # a miss: finite, zero


def test_host_backend_works_in_float32():
    """Float32: the same patches as the float32 raster up to rounding (a pad origin within float32 noise of the
    surface may count a sample inside or not), and close to float64."""
    _, geometry = baked("cup")
    out = _both_backends(geometry.astype(jnp.float32), _cup_grasps(jnp.float32))
    host, raster = out["host"], out["raster"]
    assert all(getattr(host, name).dtype == jnp.float32 for name in PATCH_FIELDS)
    for leaf in jax.tree.leaves(host):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float)))
    same = np.all(np.asarray(host.mask) == np.asarray(raster.mask), axis=-1) & ~np.asarray(raster.culling_overflow)
    assert same.mean() > 0.98
    np.testing.assert_array_equal(np.asarray(host.touches), np.asarray(raster.touches))
    for name in PATCH_FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(host, name))[same], np.asarray(getattr(raster, name))[same],
                                   rtol=0, atol=1e-5, err_msg=name)


def test_host_backend_calls_the_host_once_per_batch(monkeypatch):
    """Under jit(vmap) over 1000 grasps the host runs once, for all 1000 × 2 pads."""
    _, geometry = baked("cup")
    calls = []
    first_hits = contact.HostScene.first_hits

    def counted(self, origins, rows, travel, samples):
        calls.append(travel.shape)
        return first_hits(self, origins, rows, travel, samples)

    monkeypatch.setattr(contact.HostScene, "first_hits", counted)
    grasps = _random_grasps(1000, jnp.float64, seed=1)
    patches = jax.jit(jax.vmap(lambda g: grasp_patches(geometry.with_backend("host"), GRIPPER, g)))(grasps)
    jax.block_until_ready(patches)
    assert calls == [(1000, 2)]
