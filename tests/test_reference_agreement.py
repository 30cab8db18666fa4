"""The JAX contact / friction / limit-surface path against the independent numpy references in `reference.py`,
on antipodal grasps sampled by `sampling.py`: the fast tier on a few cup grasps, the slow tier (``reference``)
on 200 grasps of the built-in cup and of each of the paper's objects (../shared/data).

Run with ``pytest -s`` to see the measured agreement.
"""

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from helpers import object_named

from jaxwork.contact import bake_mesh, grasp_patches
from jaxwork.friction import friction_wrenches, patch_length, sample_screw_twists
from jaxwork.gripper import Grasp, ParallelJawGripper
from jaxwork.limit_surface import fit_limit_surface
from jaxwork.reference import (
    reference_fit_residual,
    reference_friction_wrenches,
    reference_grasp,
    reference_limit_surface,
    reference_patch,
)
from jaxwork.sampling import perturbed_poses, poses_from_contacts, sample_antipodal_grasps, se3_exp

NUM_GRASPS = 200  # per object, slow tier
NUM_FAST = 12  # the cup, fast tier


@pytest.fixture(scope="module")
def gripper():
    return ParallelJawGripper()


@pytest.fixture(scope="module")
def baked(gripper):
    """``baked(name) -> (ObjectModel, MeshGeometry)``, loaded and baked once per module."""
    cache = {}

    def get(name):
        if name not in cache:
            obj = object_named(name)  # skips without the shared data
            cache[name] = (obj, bake_mesh(obj.mesh, gripper))
        return cache[name]

    return get


def _as_grasps(poses, widths):
    return Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses)), jnp.asarray(widths))


def _angle_deg(a, b):
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def test_patches_of_a_few_cup_grasps_agree_with_embree_reference(baked, gripper):
    _compare_patches(*baked("cup"), gripper, "cup", NUM_FAST)


@pytest.mark.reference
@pytest.mark.parametrize("name", ["cup", "plastic_cup", "shampoo", "box"])
def test_patches_agree_with_embree_reference(baked, gripper, name):
    _compare_patches(*baked(name), gripper, name, NUM_GRASPS)


def _compare_patches(obj, geometry, gripper, name, num):
    """``num`` antipodal grasps and half of them perturbed twice: JAX patches against Embree's, jaw by jaw."""
    poses, widths, _ = sample_antipodal_grasps(obj.mesh, num, gripper, seed=0)
    assert len(poses) == num
    # Plus the kind of pose the scorer sees: two perturbations each of half of them.
    shaken, shaken_widths = perturbed_poses(poses[::2], 2, widths=widths[::2], seed=1)
    poses, widths = np.concatenate([poses, shaken]), np.concatenate([widths, shaken_widths])

    patches = jax.jit(jax.vmap(lambda g: grasp_patches(geometry, gripper, g)))(_as_grasps(poses, widths))
    refs = [[reference_patch(obj.mesh, gripper, T, w, jaw) for jaw in (0, 1)]
            for T, w in zip(poses, widths, strict=True)]

    def ref_field(f):
        return np.array([[f(r) for r in pair] for pair in refs])

    touch_jax, touch_ref = np.asarray(patches.touches), ref_field(lambda r: r.touches)
    both = touch_jax & touch_ref
    area_jax, area_ref = np.asarray(patches.area), ref_field(lambda r: r.area)
    area_err = np.abs(area_jax - area_ref)[both] / area_ref[both]
    cop_err = np.linalg.norm(np.asarray(patches.center_of_pressure)
                             - ref_field(lambda r: r.center_of_pressure), axis=-1)[both]
    normal_err = _angle_deg(np.asarray(patches.mean_normal), ref_field(lambda r: r.mean_normal))[both]
    travel_err = np.abs(np.asarray(patches.travel) - ref_field(lambda r: r.travel))[both]
    touch_agree = np.mean(touch_jax == touch_ref)
    wide_agree = np.mean(np.asarray(patches.too_wide) == ref_field(lambda r: r.too_wide))
    mask_agree = np.mean(np.asarray(patches.mask) == ref_field(lambda r: r.mask))
    overflow = np.mean(np.asarray(patches.culling_overflow))
    p95 = {k: float(np.percentile(v, 95)) for k, v in
           (("area", area_err), ("cop", cop_err), ("normal", normal_err), ("travel", travel_err))}
    print(f"\n[{name}] {len(poses)} grasps ({num} antipodal + perturbed), {both.sum()} jaws touching "
          f"in both; p95: area rel "
          f"{p95['area']:.2e}, CoP {p95['cop'] * 1e3:.2e} mm, mean normal {p95['normal']:.2e} deg, travel "
          f"{p95['travel'] * 1e3:.2e} mm; touch agreement {touch_agree:.4f}, too_wide agreement "
          f"{wide_agree:.4f}, sample mask agreement {mask_agree:.5f}, culling_overflow rate {overflow:.4f}, "
          f"too_wide rate {np.mean(np.asarray(patches.too_wide)):.3f}")

    assert both.sum() >= num  # most jaws touch: the comparison is not vacuous
    jaws = touch_jax.size
    allowed = max(0.01, 1.5 / jaws)  # 1 % (of 600 jaws), or one jaw of a few
    assert touch_agree >= 1 - allowed
    assert wide_agree >= 1 - allowed
    assert overflow <= allowed
    assert p95["area"] <= 0.05
    assert p95["cop"] <= 0.5e-3
    assert p95["normal"] <= 2.0


def _well_posed(W: np.ndarray) -> bool:
    """A fit whose answer is determined: the reference needs no positive-definite shift, and every principal
    direction of the wrenches is either null or clearly spanned (≥ 1e-8 of the largest)."""
    evals = np.linalg.eigvalsh(W.T @ W / len(W))
    ratio = evals / evals[-1]
    clear = np.all((ratio <= 100 * np.finfo(np.float64).eps) | (ratio >= 1e-8))
    return bool(clear and reference_limit_surface(W, return_shift=True)[1] == 0)


@pytest.fixture(scope="module")
def cup_fits(baked, gripper):
    """JAX patches, wrenches and fits for 24 cup grasps, and the twists (float64)."""
    obj, geometry = baked("cup")
    poses, widths, _ = sample_antipodal_grasps(obj.mesh, 24, gripper, seed=1)
    twists = sample_screw_twists(128, dtype=jnp.float64)

    def one(grasp):
        patches = grasp_patches(geometry, gripper, grasp)

        def per_jaw(patch):
            w = friction_wrenches(patch, twists, 0.5)
            length = patch_length(patch)
            return w, length, fit_limit_surface(w, length, patch.center_of_pressure, patch.touches)

        return patches, jax.vmap(per_jaw)(patches)

    patches, (wrenches, lengths, surfaces) = jax.jit(jax.vmap(one))(_as_grasps(poses, widths))
    return obj, poses, widths, twists, patches, np.asarray(wrenches), np.asarray(lengths), surfaces


def test_friction_wrenches_agree_with_reference(cup_fits):
    _, _, _, twists, patches, wrenches, lengths, _ = cup_fits
    touches = np.asarray(patches.touches)
    index = np.argwhere(touches)
    assert len(index) >= 10
    worst = 0.0
    for k, (i, j) in enumerate(index):
        fields = (np.asarray(a[i, j]) for a in (patches.points, patches.normals, patches.weights))
        W_ref, L_ref = reference_friction_wrenches(*fields, twists.directions, twists.offsets,
                                                   twists.pitch_angles, 0.5, loop_points=k < 2)
        worst = max(worst, np.abs(W_ref - wrenches[i, j]).max())
        np.testing.assert_allclose(wrenches[i, j], W_ref, atol=1e-6, rtol=0)
        np.testing.assert_allclose(lengths[i, j], L_ref, rtol=1e-9)
    print(f"\n[cup] friction wrenches of {len(index)} patches: max abs difference {worst:.2e}")


def test_limit_surface_fit_agrees_with_reference(cup_fits):
    _, _, _, _, patches, wrenches, _, surfaces = cup_fits
    index = [(i, j) for i, j in np.argwhere(np.asarray(patches.touches)) if _well_posed(wrenches[i, j])][:12]
    assert len(index) >= 10
    rows = []
    for i, j in index:
        A_ref = reference_limit_surface(wrenches[i, j])
        A_jax = np.asarray(surfaces.A_scaled[i, j])
        rel = np.linalg.norm(A_jax - A_ref) / np.linalg.norm(A_ref)
        rows.append((rel, reference_fit_residual(A_ref, wrenches[i, j]), float(surfaces.residual[i, j]),
                     float(surfaces.psd_shift[i, j])))
    rows = np.array(rows)
    print(f"\n[cup] limit surfaces of {len(index)} well-posed patches: |A_jax - A_ref|_F / |A_ref|_F "
          f"median {np.median(rows[:, 0]):.2e}, max {rows[:, 0].max():.2e}; fit residual reference "
          f"median {np.median(rows[:, 1]):.3f}, JAX median {np.median(rows[:, 2]):.3f} "
          f"(max {rows[:, 2].max():.3g}); JAX psd shifts {np.count_nonzero(rows[:, 3])}")
    assert rows[:, 0].max() <= 1e-4, (
        f"fitted A differs from the least-squares reference by up to {rows[:, 0].max():.2e} (relative, "
        f"Frobenius); per patch: {np.array2string(rows[:, 0], precision=2)}")


def test_reference_grasp_end_to_end(cup_fits, gripper):
    obj, poses, widths, twists, patches, wrenches, _, _ = cup_fits
    result = reference_grasp(obj.mesh, gripper, poses[0], widths[0], twists, 0.5)
    assert result.wrenches_scaled.shape == (2, 128, 6) and result.A_scaled.shape == (2, 6, 6)
    for jaw in (0, 1):
        assert result.patches[jaw].touches == bool(patches.touches[0, jaw])
        np.testing.assert_allclose(result.wrenches_scaled[jaw], wrenches[0, jaw], atol=1e-6)
        assert np.all(np.linalg.eigvalsh(result.A_scaled[jaw]) > 0)


def test_sampled_grasps_follow_grasp_convention(baked, gripper):
    obj, _ = baked("cup")
    poses, widths, contacts = sample_antipodal_grasps(obj.mesh, 32, gripper, seed=2)
    p1, p2 = contacts[:, 0], contacts[:, 1]
    np.testing.assert_allclose(poses[:, :3, 3], 0.5 * (p1 + p2), atol=1e-12)
    np.testing.assert_allclose(widths, np.linalg.norm(p2 - p1, axis=1) + 0.01, atol=1e-12)
    assert np.all(widths <= gripper.max_opening)
    axis = (p2 - p1) / np.linalg.norm(p2 - p1, axis=1, keepdims=True)
    np.testing.assert_allclose(poses[:, :3, 0], axis, atol=1e-12)  # jaw 0 (at -x) closes onto p1
    # The host poses are exactly Grasp.from_contacts.
    angles = np.linspace(0.0, 2 * np.pi, len(p1), endpoint=False)
    host, host_widths = poses_from_contacts(p1, p2, angles)
    grasps = jax.vmap(Grasp.from_contacts)(jnp.asarray(p1), jnp.asarray(p2), jnp.asarray(angles))
    np.testing.assert_allclose(host, np.asarray(grasps.T_object_gripper.as_matrix()), atol=1e-12)
    np.testing.assert_allclose(host_widths, np.asarray(grasps.width), atol=1e-12)


def test_perturbed_poses_match_grasp_perturbed():
    rng = np.random.default_rng(0)
    tangents = rng.normal(size=(64, 6)) * np.array([0.01] * 3 + [0.5] * 3)
    tangents[0, 3:] = 0.0  # the small-angle branch
    expected = np.asarray(jaxlie.SE3.exp(jnp.asarray(tangents)).as_matrix())
    np.testing.assert_allclose(se3_exp(tangents), expected, atol=1e-12)
    poses = np.asarray(jaxlie.SE3.exp(jnp.asarray(tangents[:3])).as_matrix())
    out, widths = perturbed_poses(poses, 5, widths=np.array([0.05, 0.06, 0.07]), seed=3)
    assert out.shape == (15, 4, 4)
    np.testing.assert_array_equal(widths, np.repeat([0.05, 0.06, 0.07], 5))
    # Row i·num + k is pose i times the k-th shared perturbation.
    delta = np.linalg.inv(poses[0]) @ out[2]
    np.testing.assert_allclose(np.linalg.inv(poses[1]) @ out[7], delta, atol=1e-12)
