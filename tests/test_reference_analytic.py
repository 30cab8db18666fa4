"""The slow reference scoring pipeline (`reference.reference_score`) and its numpy stiffness interpolation.

The scores are checked against the analytic two-pad lift of the built-in box (a grip of
``m g / μ``) with work and qualities worked out by hand from the metric definitions (Xu et al. 2020, Eq. 2–3), and the
stiffness against the JAX `StiffnessMap.stiffness_at` in float64.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import NO_PAPER_DATA, PAPER_DATA

from jaxwork.friction import sample_screw_twists
from jaxwork.gripper import ParallelJawGripper
from jaxwork.limit_surface import ellipsoid_directions
from jaxwork.objects import box, cup, paper_object
from jaxwork.reference import (
    reference_friction_wrenches,
    reference_patch,
    reference_score,
    reference_stiffness_at,
)
from jaxwork.sampling import poses_from_contacts
from jaxwork.stiffness import RIGID_STIFFNESS_VALUE, RIGID_THRESHOLD, StiffnessMap

MU, G = 0.5, 9.81
BOX_EXTENTS = (0.066, 0.041, 0.08)  # the built-in box's default
FACE_STIFFNESS = 3000.0  # the built-in box's measured value at the centre of a wide (±y) face; its smallest
EPSILON = 1e-4


@pytest.fixture(scope="module")
def setup():
    obj, gripper = box(), ParallelJawGripper()
    assert np.allclose(obj.mesh.extents, BOX_EXTENTS) and np.allclose(obj.center_of_mass, 0.0)
    # Grasp 0 closes along y onto the two large faces (66 × 80 mm), grasp 1 along x onto the narrow ones.
    h = np.array(BOX_EXTENTS) / 2
    poses, widths = poses_from_contacts(np.array([[0.0, -h[1], 0.0], [-h[0], 0.0, 0.0]]),
                                        np.array([[0.0, h[1], 0.0], [h[0], 0.0, 0.0]]), np.zeros(2))
    # Hyperplanes along the coordinate axes as well: the linearised friction set is then exact for the
    # pure tangential force the lift needs (with the 256 directions alone it overestimates friction ~11 %).
    directions = np.asarray(ellipsoid_directions(256, dtype=jnp.float64))
    axes = np.concatenate([np.eye(6), -np.eye(6)])
    twists = sample_screw_twists(128, dtype=jnp.float64)
    return obj, gripper, poses, widths, np.concatenate([directions, axes]), directions, twists


def _lift(obj, mass_factor=1.0):
    return np.array([0.0, 0.0, -mass_factor * obj.mass * G, 0.0, 0.0, 0.0])


def test_box_lift_matches_analytic(setup):
    obj, gripper, poses, widths, directions, plain, twists = setup
    s = reference_score(obj, poses[:1], widths[:1], np.zeros((1, 6)), _lift(obj)[None], gripper, MU,
                        twists=twists, directions=directions, epsilon=EPSILON)
    F_hand = obj.mass * G / MU
    assert s.resisted.all() and s.q_r[0] == 1.0
    assert s.total_force[0, 0, 0] == pytest.approx(F_hand, rel=0.03)
    F_j = s.forces[0, 0, 0]
    assert F_j == pytest.approx([F_hand / 2] * 2, rel=0.03)  # symmetric grasp: equal shares
    # Both centres of pressure are the face centres, where the map reproduces the measured 3000 N/m.
    assert s.contact_stiffness[0, 0] == pytest.approx([FACE_STIFFNESS] * 2, rel=1e-5)
    W_hand = np.sum(F_j * (F_j / FACE_STIFFNESS + EPSILON))
    F_total_max = 2 * gripper.max_force
    W_max_hand = F_total_max * (20.0 / FACE_STIFFNESS + EPSILON)  # 20 N over the softest map value
    assert s.F_total_max == F_total_max and s.W_max == pytest.approx(W_max_hand, rel=1e-12)
    assert s.work[0, 0, 0] == pytest.approx(W_hand, rel=1e-5)
    assert s.q_f[0] == pytest.approx(1 - s.total_force[0, 0, 0] / (2 * 235.0), rel=1e-12)
    assert s.q_f[0] == pytest.approx(1 - F_hand / 470.0, rel=1e-3)
    assert s.q_w[0] == pytest.approx(1 - W_hand / W_max_hand, rel=1e-8)

    # The paper's 256 hyperplanes alone contain the axis-augmented polytope: less force, never more.
    s256 = reference_score(obj, poses[:1], widths[:1], np.zeros((1, 6)), _lift(obj)[None], gripper, MU,
                           twists=twists, directions=plain, epsilon=EPSILON)
    assert 0.8 * F_hand < s256.total_force[0, 0, 0] <= s.total_force[0, 0, 0] + 1e-9


def test_unholdable_disturbance_scores_zero(setup):
    obj, gripper, poses, widths, directions, _, twists = setup
    s = reference_score(obj, poses[:1], widths[:1], np.zeros((1, 6)), np.array([[0.0, 0.0, -1e4, 0, 0, 0]]),
                        gripper, MU, twists=twists, directions=directions)
    assert not s.resisted.any()
    assert s.q_r[0] == 0.0 and s.q_f[0] == 0.0 and s.q_w[0] == 0.0
    for field in ("q_r", "q_f", "q_w", "total_force", "forces", "work", "contact_stiffness"):
        assert np.all(np.isfinite(getattr(s, field))), field
    assert np.isfinite(s.W_max) and np.isfinite(s.F_total_max)


def test_grasp_quality_is_the_minimum_over_poses(setup):
    obj, gripper, poses, widths, directions, _, twists = setup
    rng = np.random.default_rng(0)
    tangents = rng.normal(size=(2, 6)) * np.array([0.001] * 3 + [0.02] * 3)
    lift, heavy, unholdable = _lift(obj), _lift(obj, 3.0), np.array([0.0, 0.0, -1e4, 0, 0, 0])

    def score(*ts):
        return reference_score(obj, poses, widths, tangents, np.stack(ts), gripper, MU, twists=twists,
                               directions=directions)

    alone = [score(t) for t in (lift, heavy)]
    both = score(lift, heavy)
    for name in ("q_r", "q_f", "q_w"):
        single = np.stack([getattr(a, name) for a in alone])  # (2 poses, n grasps)
        np.testing.assert_allclose(getattr(both, name), single.min(axis=0), rtol=1e-7, atol=1e-12)
    assert np.all(both.q_f < alone[0].q_f) and np.all(both.q_w < alone[0].q_w)  # the heavier lift decides
    # Per pose the quality is the mean over perturbations, from the per-perturbation results.
    r = both.resisted.astype(float)
    q_f = (r * (1 - both.total_force / both.F_total_max)).mean(axis=1)
    q_w = (r * np.maximum(0, 1 - both.work / both.W_max)).mean(axis=1)
    np.testing.assert_allclose(both.q_f, q_f.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(both.q_w, q_w.min(axis=1), rtol=1e-12)

    worst = score(lift, unholdable)
    assert np.all(worst.q_r == 0) and np.all(worst.q_f == 0) and np.all(worst.q_w == 0)
    assert worst.resisted[:, :, 0].all() and not worst.resisted[:, :, 1].any()


def test_vectorised_friction_wrenches_match_the_loops(setup):
    obj, gripper, poses, widths, _, _, _ = setup
    tw = sample_screw_twists(32, dtype=jnp.float64)
    twists = (np.asarray(tw.directions), np.asarray(tw.offsets), np.asarray(tw.pitch_angles))
    tilt = poses[0].copy()
    tilt[:3, 3] += [0.02, 0.0, 0.03]  # near a corner: a patch with uneven pressure
    p = reference_patch(obj.mesh, gripper, tilt, widths[0], 0)
    fast, L_fast = reference_friction_wrenches(p.points, p.normals, p.weights, *twists, MU)
    slow, L_slow = reference_friction_wrenches(p.points, p.normals, p.weights, *twists, MU, loop_points=True)
    assert L_fast == L_slow
    np.testing.assert_allclose(fast, slow, rtol=1e-12, atol=1e-12 * np.abs(slow).max())


def _jax_stiffness(smap, points):
    smap64 = StiffnessMap(jnp.asarray(np.asarray(smap.locations), jnp.float64),
                          jnp.asarray(np.asarray(smap.stiffness), jnp.float64), smap.power)
    return np.asarray(jax.jit(jax.vmap(smap64.stiffness_at))(jnp.asarray(points, jnp.float64)))


def test_stiffness_matches_jax_on_the_cup():
    obj = cup()
    surface, _ = trimesh.sample.sample_surface(obj.mesh, 300, seed=0)
    points = np.concatenate([surface, np.asarray(obj.stiffness.locations)])
    ours = reference_stiffness_at(obj.stiffness, points)
    np.testing.assert_allclose(ours, _jax_stiffness(obj.stiffness, points), rtol=1e-9)
    # At a measured location the map reproduces the measurement (neighbours ≥ 1 cm away, d0 = 0.1 mm).
    np.testing.assert_allclose(ours[len(surface):], np.asarray(obj.stiffness.stiffness), rtol=1e-4)


def test_stiffness_at_rigid_points_of_the_paper_box():
    if not PAPER_DATA.is_dir():
        pytest.skip(NO_PAPER_DATA)
    smap = paper_object("box", data_dir=PAPER_DATA).stiffness
    values = np.asarray(smap.stiffness)
    rigid = np.asarray(smap.locations)[values >= RIGID_THRESHOLD]
    assert len(rigid) == 8
    ours = reference_stiffness_at(smap, rigid)
    np.testing.assert_allclose(ours, _jax_stiffness(smap, rigid), rtol=1e-9)
    # Soft locations a few cm away still leave a little compliance: rigid, but not the cap.
    assert np.all(ours >= RIGID_THRESHOLD)
    # Where only rigid locations count the compliance is 0 and the stiffness is the finite cap.
    only_rigid = StiffnessMap.from_points(rigid, values[values >= RIGID_THRESHOLD])
    assert np.all(reference_stiffness_at(only_rigid, rigid) == RIGID_STIFFNESS_VALUE)
    assert np.all(_jax_stiffness(only_rigid, rigid) == RIGID_STIFFNESS_VALUE)
