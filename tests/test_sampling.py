"""The antipodal sampler's collision checks (`sampling.check_grasps`) against independent brute force: the
Embree reference patch (`reference.reference_patch`), dense surface points inside the swept finger boxes,
analytic cases on a two-box "mushroom", and the JAX contact patches; plus `sample_grasps`."""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
import trimesh

from jaxwork.contact import baked_geometry, grasp_patches
from jaxwork.errors import JaxworkError
from jaxwork.gripper import JAW_SIDES, Grasp, ParallelJawGripper
from jaxwork.objects import cup
from jaxwork.reference import reference_patch
from jaxwork.sampling import (
    DEFAULT_CHECKS,
    CollisionChecks,
    check_grasps,
    grasp_frames,
    sample_antipodal_grasps,
    sample_grasps,
)

GRIPPER = ParallelJawGripper()
NUM_CUP = 150


@pytest.fixture(scope="module")
def cup_obj():
    return cup()


@pytest.fixture(scope="module")
def cup_grasps(cup_obj):
    return sample_antipodal_grasps(cup_obj.mesh, NUM_CUP, GRIPPER, seed=0)


def test_sampled_poses_are_grasp_from_axis(cup_grasps):
    """Each pose is `Grasp.from_axis(centre, p2 − p1, angle, width)` for the approach angle it shows."""
    poses, widths, contacts = cup_grasps
    p1, p2 = contacts[:, 0], contacts[:, 1]
    axis = p2 - p1
    z0 = grasp_frames(axis, np.zeros(len(axis)))[:, :, 2]  # approach at angle 0
    x = poses[:, :3, 0]
    z = poses[:, :3, 2]
    angles = np.arctan2(np.sum(z * np.cross(x, z0), axis=1), np.sum(z * z0, axis=1))
    built = jax.jit(jax.vmap(Grasp.from_axis))(jnp.asarray(0.5 * (p1 + p2)), jnp.asarray(axis), jnp.asarray(angles),
                                      jnp.asarray(widths))
    np.testing.assert_allclose(np.asarray(built.T_object_gripper.as_matrix()), poses, atol=1e-12)
    np.testing.assert_allclose(widths, np.linalg.norm(axis, axis=1) + 0.01, atol=1e-12)
    assert len(np.unique(np.round(angles, 6))) == len(angles)  # approach angles vary


def test_deterministic_in_seed(cup_obj):
    a = sample_antipodal_grasps(cup_obj.mesh, 20, GRIPPER, seed=7)
    b = sample_antipodal_grasps(cup_obj.mesh, 20, GRIPPER, seed=7)
    c = sample_antipodal_grasps(cup_obj.mesh, 20, GRIPPER, seed=8)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a[0].shape == (20, 4, 4) and not np.allclose(a[0], c[0])


def _points_in_swept_fingers(points, poses, widths, checks, tol=3e-4):
    """Brute force: per grasp, whether any point ``(M, 3)`` lies inside either jaw's swept pad-and-finger box
    (`CollisionChecks`), shrunk by ``tol`` on every side."""
    g = GRIPPER
    checks = checks.resolved(g)
    z_lo = -0.5 * g.pad_height - checks.finger_length - checks.approach_distance
    hits = np.zeros(len(poses), dtype=bool)
    for i, (T, w) in enumerate(zip(poses, widths, strict=True)):
        local = (points - T[:3, 3]) @ T[:3, :3]  # gripper frame
        for side in JAW_SIDES:
            out = side * local[:, 0] - 0.5 * w  # depth behind the pad face
            inside = ((out >= tol) & (out <= checks.finger_thickness - tol)
                      & (np.abs(local[:, 1]) <= 0.5 * g.pad_width - tol)
                      & (local[:, 2] >= z_lo + tol) & (local[:, 2] <= 0.5 * g.pad_height - tol))
            hits[i] |= bool(inside.any())
    return hits


def test_sampled_grasps_pass_brute_force_checks(cup_obj, cup_grasps):
    poses, widths, _ = cup_grasps
    assert len(poses) == NUM_CUP
    refs = [[reference_patch(cup_obj.mesh, GRIPPER, T, w, jaw) for jaw in (0, 1)]
            for T, w in zip(poses, widths, strict=True)]
    assert all(r.touches and not r.too_wide for pair in refs for r in pair)
    points = np.concatenate([trimesh.sample.sample_surface_even(cup_obj.mesh, 50_000, seed=0)[0],
                             cup_obj.mesh.vertices])
    assert not _points_in_swept_fingers(points, poses, widths, DEFAULT_CHECKS).any()

    # The brute force can fail: without the checks, about half the grasps start a pad inside the cup,
    # and the same point test sees the fingers collide.
    raw_poses, raw_widths, _ = sample_antipodal_grasps(cup_obj.mesh, 40, GRIPPER, seed=0, checks=None)
    wide = [any(reference_patch(cup_obj.mesh, GRIPPER, T, w, jaw).too_wide for jaw in (0, 1))
            for T, w in zip(raw_poses, raw_widths, strict=True)]
    collide = _points_in_swept_fingers(points, raw_poses, raw_widths, DEFAULT_CHECKS)
    assert 0.2 <= np.mean(wide) <= 0.8 and collide.mean() >= 0.2
    result = check_grasps(cup_obj.mesh, GRIPPER, raw_poses, raw_widths)
    np.testing.assert_array_equal(result.pads_outside, ~np.asarray(wide))
    assert not np.any(result.approach_free & collide)


def test_jax_patches_agree_on_cup(cup_obj, cup_grasps):
    poses, widths, _ = cup_grasps
    geometry = baked_geometry(cup_obj, GRIPPER)
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses)), jnp.asarray(widths))
    patches = jax.jit(jax.vmap(lambda geo, g: grasp_patches(geo, GRIPPER, g), in_axes=(None, 0)))(geometry, grasps)
    good = np.asarray(patches.touches).all(axis=1) & ~np.asarray(patches.too_wide).any(axis=1)
    assert good.mean() >= 0.98


def _mushroom():
    """A 2 × 2 × 5 cm stem (z from 0 to 5 cm) under a 10 × 10 × 2 cm cap (z from 5 to 7 cm)."""
    stem = trimesh.creation.box((0.02, 0.02, 0.05), trimesh.transformations.translation_matrix([0, 0, 0.025]))
    cap = trimesh.creation.box((0.1, 0.1, 0.02), trimesh.transformations.translation_matrix([0, 0, 0.06]))
    return trimesh.util.concatenate([stem, cap])


def test_checks_on_analytic_cases():
    mesh = _mushroom()
    # Closing along x across the stem at z = 2 cm; the pads span z in [0.2, 3.8] cm.
    from_above = grasp_frames(np.array([[1.0, 0.0, 0.0]]), np.array([0.0]))[0]  # approach z = object -z
    from_below = grasp_frames(np.array([[1.0, 0.0, 0.0]]), np.array([np.pi]))[0]
    assert from_above[2, 2] == pytest.approx(-1.0) and from_below[2, 2] == pytest.approx(1.0)

    def pose(R, center):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, center
        return T

    poses = np.stack([pose(from_above, [0, 0, 0.02]), pose(from_below, [0, 0, 0.02]),
                      pose(from_below, [0, 0, 0.02]), pose(from_below, [0.2, 0, 0.02])])
    widths = np.array([0.03, 0.03, 0.015, 0.03])
    result = check_grasps(mesh, GRIPPER, poses, widths)
    # Coming down, the fingers (x = ±1.5 cm) pass through the cap; from below they meet nothing, unless the
    # pads start inside the stem.
    np.testing.assert_array_equal(result.approach_free, [False, True, False, True])
    # A 1.5 cm opening puts both pads inside the 2 cm stem.
    np.testing.assert_array_equal(result.pads_outside, [True, True, False, True])
    # Far from the object neither jaw touches.
    np.testing.assert_array_equal(result.both_touch, [True, True, True, False])
    np.testing.assert_array_equal(result.passed, [False, True, False, False])
    # A shorter approach from above stops below the cap (pad top at 3.8 cm, the cap at 5 cm).
    short = CollisionChecks(approach_distance=0.0, finger_length=0.01)
    assert check_grasps(mesh, GRIPPER, poses[:1], widths[:1], short).approach_free[0]
    # No grasps, or none that survive the first check (the sampler's cascade), give empty / False results.
    assert check_grasps(mesh, GRIPPER, poses[:0], widths[:0]).passed.shape == (0,)
    assert sample_antipodal_grasps(cup().mesh, 2, GRIPPER, seed=0)[0].shape == (2, 4, 4)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_sample_grasps_returns_batched_grasp(cup_obj, dtype):
    grasps = sample_grasps(cup_obj, 6, seed=3, dtype=dtype)
    assert isinstance(grasps, Grasp) and isinstance(grasps.T_object_gripper, jaxlie.SE3)
    assert grasps.T_object_gripper.wxyz_xyz.shape == (6, 7) and grasps.width.shape == (6,)
    assert grasps.T_object_gripper.wxyz_xyz.dtype == dtype and grasps.width.dtype == dtype
    poses, widths, _ = sample_antipodal_grasps(cup_obj.mesh, 6, GRIPPER, seed=3)
    np.testing.assert_allclose(np.asarray(grasps.T_object_gripper.as_matrix(), np.float64), poses, atol=1e-6)
    np.testing.assert_allclose(np.asarray(grasps.width, np.float64), widths, atol=1e-7)


def test_bad_input_errors(cup_obj):
    with pytest.raises(JaxworkError, match="num"):
        sample_grasps(cup_obj, 0)
    with pytest.raises(JaxworkError, match="friction"):
        sample_grasps(cup_obj, 5, friction=0.0)
    with pytest.raises(JaxworkError, match="ObjectModel"):
        sample_grasps(cup_obj.mesh, 5)
    with pytest.raises(JaxworkError, match="friction"):
        sample_antipodal_grasps(cup_obj.mesh, 5, friction=-1.0)
    with pytest.raises(JaxworkError, match="approach_tries"):
        sample_antipodal_grasps(cup_obj.mesh, 5, approach_tries=0)
    with pytest.raises(JaxworkError, match="finger_length"):
        CollisionChecks(finger_length=-0.01)
    with pytest.raises(JaxworkError, match="approach_distance"):
        CollisionChecks(approach_distance=float("nan"))


def _cavity_jaw(poses, widths, z0, z1, r_base, r_rim, wall):
    """Per grasp, whether a pad centre lies inside the open cup's cavity (below the rim, inside the inner wall,
    from the cup's analytic radii: independent of the sampler's ray casts), and that pad's depth below the rim."""
    x = poses[:, :3, 0]
    centres = poses[:, None, :3, 3] + 0.5 * widths[:, None, None] * np.array([-1.0, 1.0])[None, :, None] * x[:, None]
    z = centres[..., 2]
    alpha = np.arctan2(r_rim - r_base, z1 - z0)
    inner = r_base + (r_rim - r_base) * (z - z0) / (z1 - z0) - wall / np.cos(alpha)
    in_cavity = (np.linalg.norm(centres[..., :2], axis=-1) < inner) & (z < z1) & (z > z0 + wall)
    return in_cavity.any(axis=1), np.where(in_cavity, z1 - z, 0.0).max(axis=1)


def test_pinches_put_one_finger_inside_an_open_cup():
    from jaxwork.mesh_geometry import bake_mesh
    from jaxwork.objects import thin_cup_mesh

    shape = (0.0, 0.1, 0.03, 0.04, 0.001)
    mesh = thin_cup_mesh(*shape)
    # Without pinches a jaw meets its contact first from max_opening away along the axis, so a jaw in the cavity
    # must look out over the rim: its depth below the rim is less than max_opening · |axis · z|.
    deep = {}
    for pinches in (False, True):
        poses, widths, _ = sample_antipodal_grasps(mesh, 120, GRIPPER, 0.5, seed=0, pinches=pinches)
        inside, depth = _cavity_jaw(poses, widths, *shape)
        over_rim = GRIPPER.max_opening * np.abs(poses[:, 2, 0])
        deep[pinches] = inside & (depth > over_rim + 1e-3)
        if pinches:
            poses, widths, depth = poses[deep[pinches]], widths[deep[pinches]], depth[deep[pinches]]
    assert not deep[False].any() and deep[True].sum() >= 5
    # The hand stays out: no pad lies deeper below the rim than the finger behind it is long.
    finger = DEFAULT_CHECKS.resolved(GRIPPER).finger_length
    assert np.all(depth * 1.0 <= 0.5 * GRIPPER.pad_height + finger + 1e-3)
    assert check_grasps(mesh, GRIPPER, poses, widths).passed.all()
    assert np.all(poses[:, :3, 2] @ np.array([0.0, 0.0, -1.0]) > 0.5)  # the fingers come in from above the rim
    # Both pads close onto the wall (the inner one onto its inner side), in the JAX patches as in Embree's.
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, jnp.float32)), jnp.asarray(widths, jnp.float32))
    geometry = bake_mesh(mesh, GRIPPER)
    touches = jax.vmap(lambda g: grasp_patches(geometry, GRIPPER, g).touches)(grasps)
    assert bool(np.asarray(touches).all())
    for T, w in zip(poses[:3], widths[:3], strict=True):
        for jaw in (0, 1):
            assert reference_patch(mesh, GRIPPER, T, w, jaw).mask.any()
