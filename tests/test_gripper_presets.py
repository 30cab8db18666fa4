"""Gripper presets, gripper files, disk pads (against the analytic flat disk) and the hand-frame convention."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxwork.contact import bake_mesh, grasp_patches
from jaxwork.errors import JaxworkError
from jaxwork.friction import ScrewTwists, friction_wrenches, patch_length
from jaxwork.gripper import (
    PRESETS,
    Grasp,
    ParallelJawGripper,
    gripper_preset,
    gripper_to_hand,
    hand_to_gripper,
    load_gripper,
)

MU = 0.5


def test_the_default_is_the_2f85_preset_unchanged():
    g = gripper_preset("robotiq-2f85")
    assert g == ParallelJawGripper()
    assert (g.pad_width, g.pad_height, g.grid, g.max_opening, g.min_force, g.max_force, g.contact_depth) == (
        0.022, 0.036, (8, 12), 0.085, 20.0, 235.0, 0.002)
    assert g.cell_area == pytest.approx(0.022 * 0.036 / 96)


def test_presets_hold_their_datasheet_numbers():
    assert (PRESETS["robotiq-2f140"].max_opening, PRESETS["robotiq-2f140"].min_force,
            PRESETS["robotiq-2f140"].max_force) == (0.140, 10.0, 125.0)
    franka = PRESETS["franka"]
    assert (franka.max_opening, franka.max_force, franka.pad_width, franka.pad_height, franka.pad_offset) == (
        0.080, 70.0, 0.018, 0.020, 0.1034)
    assert (PRESETS["robotiq-hand-e"].max_opening, PRESETS["robotiq-hand-e"].min_force,
            PRESETS["robotiq-hand-e"].max_force) == (0.050, 20.0, 185.0)
    yumi = PRESETS["yumi"]
    assert (yumi.pad_shape, yumi.pad_width, yumi.max_force, yumi.friction) == ("disk", 0.020, 20.0, 0.3)
    assert all(g.name == name for name, g in PRESETS.items())


def test_disk_pad_masks_the_corners_and_keeps_its_area():
    g = ParallelJawGripper(pad_width=0.02, pad_shape="disk", grid=(20, 20))
    assert g.pad_height == 0.02 and g.num_samples == 400
    inside = g.pad_mask
    assert np.all(np.linalg.norm(g.pad_samples[inside], axis=1) <= 0.01)
    assert np.all(np.linalg.norm(g.pad_samples[~inside], axis=1) > 0.01)
    assert g.cell_area * inside.sum() == pytest.approx(np.pi * 0.01**2)


def _pure_twists():
    return ScrewTwists(directions=jnp.asarray([[0.0, 1, 0], [0, 0, 1.0], [1.0, 0, 0]]),
                       offsets=jnp.zeros((3, 3)), pitch_angles=jnp.asarray([np.pi / 2, np.pi / 2, 0.0]))


def test_a_disk_pad_on_a_flat_face_carries_mu_n_and_two_thirds_mu_n_r_of_torsion():
    """A flat disk patch with uniform pressure: friction at most μN, torsion at most (2/3)μNR."""
    radius = 0.01
    gripper = ParallelJawGripper(pad_width=2 * radius, pad_shape="disk", grid=(40, 40))
    mesh = trimesh.creation.box(extents=(0.05, 0.06, 0.08))
    geometry = bake_mesh(mesh, gripper)
    grasp = Grasp.from_axis(jnp.zeros(3), jnp.asarray([1.0, 0.0, 0.0]), 0.0, 0.07)
    patches = jax.jit(grasp_patches, static_argnums=1)(geometry, gripper, grasp)
    assert bool(patches.touches.all()) and not bool(patches.too_wide.any())
    np.testing.assert_array_equal(np.asarray(patches.mask[0]), gripper.pad_mask)
    np.testing.assert_allclose(patches.area, np.pi * radius**2, rtol=1e-9)
    np.testing.assert_allclose(patches.center_of_pressure, [[-0.025, 0, 0], [0.025, 0, 0]], atol=1e-9)
    patch = jax.tree.map(lambda x: x[0], patches)
    w = np.asarray(friction_wrenches(patch, _pure_twists(), MU))
    np.testing.assert_allclose(np.linalg.norm(w[:2, :3], axis=1), MU, rtol=1e-6)  # translations: μN
    torsion = abs(w[2, 3]) * float(patch_length(patch))  # torsion about the closing axis x
    assert torsion == pytest.approx(2 / 3 * MU * radius, rel=2e-2)


@pytest.mark.parametrize("suffix", [".toml", ".yaml"])
def test_a_gripper_file_overrides_a_preset(tmp_path, suffix):
    path = tmp_path / f"mine{suffix}"
    if suffix == ".toml":
        path.write_text('preset = "franka"\nmax_force = 100.0\ngrid = [6, 6]\n')
    else:
        path.write_text("preset: franka\nmax_force: 100.0\ngrid: [6, 6]\n")
    g = load_gripper(path)
    assert g == dataclasses.replace(PRESETS["franka"], max_force=100.0, grid=(6, 6), name="mine")
    assert load_gripper("yumi") is PRESETS["yumi"]
    shape = tmp_path / "disk.toml"
    shape.write_text('pad_shape = "disk"\npad_width = 0.03\n')
    disk = load_gripper(shape)
    assert (disk.pad_shape, disk.pad_height, disk.grid) == ("disk", 0.03, (10, 10))


@pytest.mark.parametrize("text, match", [
    ('pad_widht = 0.02\n', "unknown field"),
    ('pad_width = "wide"\n', "pad_width must be a number"),
    ('pad_width = -0.02\n', "pad_width must be a positive"),
    ('min_force = 300.0\n', "min_force <= max_force"),
    ('preset = "robotiq-3f"\n', "unknown preset 'robotiq-3f'; the presets are robotiq-2f85"),
    ('grid = [4]\n', "grid must be two whole numbers"),
    ('pad_shape = "oval"\n', "pad_shape must be one of rectangle, disk"),
    ('pad_width = \n', "could not be read"),
])
def test_bad_gripper_files_say_why_in_one_sentence(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(JaxworkError, match=match) as error:
        load_gripper(path)
    assert str(error.value).count(". ") == 0 and str(error.value).endswith(".")


def test_unknown_preset_names_the_known_ones():
    with pytest.raises(JaxworkError, match="robotiq-2f85, robotiq-2f140, franka, robotiq-hand-e, yumi"):
        gripper_preset("panda")
    with pytest.raises(JaxworkError, match="name a preset"):
        load_gripper("panda")


def test_hand_frame_round_trip():
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, :3] = Rotation.random(5, random_state=1).as_matrix()
    T[:, :3, 3] = rng.normal(size=(5, 3))
    g = PRESETS["franka"]
    moved = hand_to_gripper(g, T)
    np.testing.assert_allclose(moved[:, :3, 3] - T[:, :3, 3], 0.1034 * T[:, :3, 2], atol=1e-15)
    np.testing.assert_allclose(gripper_to_hand(g, moved), T, atol=1e-12)
