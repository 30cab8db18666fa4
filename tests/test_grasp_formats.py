"""Grasp files from the field: each format written in its own layout, read, converted to jaxwork's gripper frame
(checked by where the jaws land on a box), scored and written back; bad input through the command line."""

import dataclasses
import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

import jaxwork as jw
from jaxwork.cli import main
from jaxwork.contact import baked_geometry, grasp_patches
from jaxwork.errors import JaxworkError
from jaxwork.grasp_formats import (
    GRASP_FORMATS,
    load_scaled_mesh,
    read_grasps,
    write_acronym_scores,
    write_grasps,
)
from jaxwork.gripper import PRESETS

FRANKA = PRESETS["franka"]
OFFSET = 0.1034  # the Panda's pad centre along its hand's approach axis


def _random_poses(n=6, seed=0):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = np.random.default_rng(seed).normal(scale=0.05, size=(n, 3))
    return T


WRITABLE = [f for f in GRASP_FORMATS if f != "table"]
SUFFIX = {"acronym": ".h5", "graspgen-json": ".json", "isaac-grasp": ".yaml", "graspnet": ".npy",
          "defgraspsim": ".h5"}


@pytest.mark.parametrize("fmt", WRITABLE)
def test_round_trip_reproduces_the_poses(tmp_path, fmt):
    T = _random_poses()
    widths = np.linspace(0.03, 0.07, len(T))
    path = write_grasps(tmp_path / f"g{SUFFIX[fmt]}", (T, widths), fmt, FRANKA, labels={"score": np.arange(6.0)}
                        if fmt == "graspnet" else None)
    got = read_grasps(path, gripper=FRANKA)
    assert got.format == fmt and fmt in got.note and len(got.note.splitlines()) == 1
    np.testing.assert_allclose(got.T_object_gripper, T, atol=1e-9)
    if fmt in ("acronym", "graspgen-json", "graspnet"):  # the formats that keep an opening per grasp
        np.testing.assert_allclose(got.widths, widths, atol=1e-12)
    again = write_grasps(tmp_path / f"again{SUFFIX[fmt]}", got, fmt)
    np.testing.assert_allclose(read_grasps(again, gripper=FRANKA).T_object_gripper, T, atol=1e-9)


def _box_grasp():
    """A Franka grasp on `jw.box` whose jaws close on known points of its ±y faces: jaxwork frame (4, 4)."""
    p1, p2 = np.array([0.005, -0.0205, 0.01]), np.array([0.005, 0.0205, 0.01])
    g = jw.Grasp.from_contacts(jnp.asarray(p1), jnp.asarray(p2), approach_angle=0.3)
    return np.asarray(g.T_object_gripper.as_matrix(), np.float64), p1, p2


def _native_file(tmp_path, fmt, T_gripper):
    """One grasp ``T_gripper`` (jaxwork frame) written in the format's own layout, by the format's rules."""
    T_hand = T_gripper.copy()
    T_hand[:3, 3] -= OFFSET * T_hand[:3, 2]  # the Panda hand frame sits OFFSET behind the pad centre
    q = Rotation.from_matrix(T_hand[:3, :3]).as_quat()  # x, y, z, w
    path = tmp_path / f"native{SUFFIX[fmt]}"
    if fmt == "acronym":
        with h5py.File(path, "w") as f:
            f["grasps/transforms"] = T_hand[None]
            f["grasps/qualities/flex/object_in_gripper"] = np.array([1])
            f["gripper/type"], f["gripper/configuration"] = "panda", np.array([0.04])
            f["object/file"], f["object/scale"] = "box.obj", 1.0
    elif fmt == "graspgen-json":
        path.write_text(json.dumps({"object": {"file": "box.obj", "scale": 1.0},
                                    "gripper": {"name": "franka_panda"},
                                    "grasps": {"transforms": [T_hand.tolist()], "object_in_gripper": [1]}}))
    elif fmt == "isaac-grasp":
        path.write_text(yaml.safe_dump({"format": "isaac_grasp", "format_version": 1.0, "grasps": {
            "grasp_0": {"confidence": 0.9, "position": T_hand[:3, 3].tolist(),
                        "orientation": {"w": float(q[3]), "xyz": q[:3].tolist()}}}}))
    elif fmt == "graspnet":
        R_net = T_gripper[:3, :3][:, [2, 0, 1]]  # graspnet's x: approach, y: closing, z: height
        row = np.concatenate([[0.7, 0.06, 0.02, 0.02], R_net.ravel(), T_gripper[:3, 3], [3]])
        np.save(path, row[None])
    else:  # defgraspsim
        with h5py.File(path, "w") as f:
            f["poses"] = np.concatenate([T_hand[:3, 3], [q[3], *q[:3]]])[None]
    return path


@pytest.fixture(scope="module")
def box():
    obj = jw.box()
    return obj, baked_geometry(obj, FRANKA)


@pytest.mark.parametrize("fmt", WRITABLE)
def test_a_grasp_in_the_formats_own_frame_lands_its_jaws_on_its_contacts(tmp_path, fmt, box):
    obj, geometry = box
    T, p1, p2 = _box_grasp()
    # ACRONYM, GraspGen and DefGraspSim files name (or imply) the Panda; isaac_grasp and graspnet files are told.
    gripper = FRANKA if fmt in ("isaac-grasp", "graspnet") else None
    got = read_grasps(_native_file(tmp_path, fmt, T), gripper=gripper)
    assert got.gripper.name == "franka"
    np.testing.assert_allclose(got.T_object_gripper[0], T, atol=1e-9)
    grasp = jax.tree.map(lambda x: x[0], got.grasps(jnp.float64))
    patches = grasp_patches(geometry, FRANKA, grasp)
    assert bool(patches.touches.all()) and not bool(patches.too_wide.any())
    np.testing.assert_allclose(np.asarray(patches.center_of_pressure), [p1, p2], atol=1e-3)
    if fmt == "acronym":
        assert got.object_file == str(tmp_path / "box.obj") and got.scale == 1.0
        assert set(got.labels) == {"flex/object_in_gripper"}


def test_score_writes_an_acronym_copy_with_jaxwork_labels_beside_the_originals(tmp_path, capsys):
    cup = jw.cup()
    mm = cup.mesh.copy()
    mm.apply_scale(1000.0)
    mm.export(tmp_path / "cup_mm.obj")
    grasps = jw.sample_grasps(cup, 3, seed=0, gripper=FRANKA)
    source = write_grasps(tmp_path / "cup.h5", grasps, "acronym", FRANKA, object_file="cup_mm.obj", scale=0.001,
                          labels={"flex/object_in_gripper": np.array([1, 0, 1])})
    before = source.read_bytes()
    out = tmp_path / "scored.h5"
    code = main(["score", "--grasps-file", str(source), "--perturbations", "2", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "as acronym" in captured.out and "franka" in captured.out and "--scale" not in captured.err
    assert source.read_bytes() == before  # the input is left alone
    with h5py.File(out) as f:
        np.testing.assert_array_equal(f["grasps/qualities/flex/object_in_gripper"][()], [1, 0, 1])
        ours = f["grasps/qualities/jaxwork"]
        assert ours["q_w"].shape == (3,) and np.all(np.isfinite(ours["q_w"][()]))
        assert ours.attrs["task"] == "lift" and ours.attrs["perturbations"] == 2
        assert json.loads(ours.attrs["gripper"])["name"] == "franka"
        np.testing.assert_allclose(f["grasps/transforms"][()], h5py.File(source)["grasps/transforms"][()])


def test_scores_json_records_the_gripper(tmp_path):
    cup = jw.cup()
    wide = dataclasses.replace(PRESETS["yumi"], max_opening=0.085)  # the cup is wider than YuMi's 50 mm stroke
    grasps = jw.sample_grasps(cup, 2, seed=0, gripper=wide)
    scores = jw.score(cup, grasps, "lift", num_perturbations=1, gripper=wide, progress=False)
    scores.save(tmp_path / "s.json")
    meta = json.loads((tmp_path / "s.json").read_text())["meta"]
    assert meta["gripper"]["name"] == "yumi" and meta["gripper"]["pad_shape"] == "disk"


def _one_error(code, err):
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxwork: error: ") and lines[0].endswith("."), err
    return lines[0]


def test_bad_input_is_one_sentence_exit_2_nothing_written(tmp_path, capsys):
    jw.cup().mesh.export(tmp_path / "cup.obj")
    out = tmp_path / "out.json"
    no_poses = tmp_path / "no_poses.h5"
    with h5py.File(no_poses, "w") as f:
        f["grasps/qualities/flex/object_in_gripper"] = np.array([1, 0])
    bad_gripper = tmp_path / "bad.toml"
    bad_gripper.write_text("min_force = 300.0\n")
    cases = [
        (["--grasps-file", str(no_poses)], "no grasps/transforms"),
        (["--gripper", "robotiq-3f"], "Unknown gripper 'robotiq-3f'"),
        (["--gripper", str(bad_gripper)], "min_force <= max_force"),
    ]
    for extra, needle in cases:
        grasps = [] if "--grasps-file" in extra else ["--grasps", "2"]
        code = main(["score", str(tmp_path / "cup.obj"), "--perturbations", "1", *grasps, "--out", str(out), *extra])
        assert needle in _one_error(code, capsys.readouterr().err)
        assert not out.exists()
    empty = tmp_path / "empty.h5"
    with h5py.File(empty, "w") as f:
        f["object/file"] = "cup.obj"
    code = main(["score", "--grasps-file", str(empty), "--out", str(out)])
    assert "neither grasps/transforms" in _one_error(code, capsys.readouterr().err) and not out.exists()


def test_a_mesh_in_mm_without_scale_warns_in_one_line_naming_scale(tmp_path, capsys):
    mm = jw.cup().mesh.copy()
    mm.apply_scale(1000.0)
    mm.export(tmp_path / "cup_mm.obj")
    with pytest.warns(UserWarning, match="--scale"):
        load_scaled_mesh(tmp_path / "cup_mm.obj")
    # Through the command line: the warning, one line, then (here) the error of a missing stiffness map.
    code = main(["score", "--mesh", str(tmp_path / "cup_mm.obj"), "--stiffness", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "out.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 2 and err[0].startswith("jaxwork: warning: ") and "--scale 0.001" in err[0]
    assert not (tmp_path / "out.json").exists()


def test_unknown_format_and_mismatched_scores_are_errors(tmp_path):
    with pytest.raises(JaxworkError, match="Unknown grasp format 'dexnet'"):
        read_grasps(tmp_path / "x.h5", format="dexnet")
    T = _random_poses(2)
    path = write_grasps(tmp_path / "g.h5", (T, np.full(2, 0.05)), "acronym", FRANKA)
    with pytest.raises(JaxworkError, match="grasp file itself"):
        write_acronym_scores(path, path, None)
