"""The `jaxwork` command: its main job runs, and bad input ends in one sentence and exit status 2.

The fast tier calls `jaxwork.cli.main` in process; the slow tier runs the same cases through the entry point
(``python -m jaxwork.cli`` in a subprocess: a fresh interpreter, jax import and compile each)."""

import json
import os
import subprocess
import sys
import tempfile

import numpy as np
import pytest

from jaxwork.cli import main

CACHE = tempfile.mkdtemp(prefix="jaxwork-test-cache-")  # compiled programs shared by the runs below


@pytest.fixture(params=["in_process", pytest.param("subprocess", marks=pytest.mark.slow)])
def run(request, capsys, monkeypatch):
    """``run(*args, cwd=None) -> (exit status, stdout, stderr)`` of the `jaxwork` command: `main` in this process
    (fast), or ``python -m jaxwork.cli`` in a subprocess (slow tier)."""
    def call(*args, cwd=None):
        if request.param == "subprocess":
            env = {**os.environ, "JAX_COMPILATION_CACHE_DIR": CACHE}
            result = subprocess.run([sys.executable, "-m", "jaxwork.cli", *args], capture_output=True, text=True,
                                    cwd=cwd, timeout=600, env=env)
            return result.returncode, result.stdout, result.stderr
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as exit_:  # argparse
            code = exit_.code
        captured = capsys.readouterr()
        return code, captured.out, captured.err

    return call


def test_patches_on_the_built_in_cup_writes_json(tmp_path, run):
    out = tmp_path / "patches.json"
    code, stdout, stderr = run("patches", "--grasps", "2", "--out", str(out))
    assert code == 0, stderr
    assert "cup" in stdout and "centre of pressure" in stdout
    jaws = json.loads(out.read_text())["jaws"]
    assert len(jaws) == 4 and any(j["touches"] for j in jaws)


@pytest.mark.parametrize("make, needle", [
    (lambda d: str(d / "missing.obj"), "does not exist"),
    (lambda d: (d / "not_a_mesh.obj").write_text("this is not a mesh\n") and str(d / "not_a_mesh.obj"),
     "no triangle mesh"),
])
def test_bad_mesh_is_one_sentence_no_traceback_no_output(tmp_path, run, make, needle):
    out = tmp_path / "out.json"
    code, _, stderr = run("patches", make(tmp_path), "--out", str(out))
    assert code == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in stderr
    assert not out.exists()


def test_bad_stiffness_file_is_one_sentence(tmp_path, run):
    bad = tmp_path / "stiffness.json"
    bad.write_text(json.dumps({"stiffness_locations": [[0, 0, 0]], "stiffness_map": [[-5.0]]}))
    mesh = tmp_path / "box.stl"
    import trimesh

    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(mesh)
    code, _, stderr = run("patches", str(mesh), "--stiffness", str(bad))
    assert code == 2
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr


def test_non_positive_mass_is_rejected(run):
    code, _, stderr = run("patches", "--mass", "0")
    assert code == 2 and "must be positive" in stderr


def test_demo_prints_the_best_grasps_and_writes_the_figure(tmp_path, capsys):
    # In process (the entry point itself is exercised by the slow tier's subprocess runs above and below): the
    # demo and the score run share their solver programs (24 grasps × 2 perturbations, both tasks).
    figure = tmp_path / "demo.png"
    assert main(["demo", "--grasps", "24", "--perturbations", "2", "--figure", str(figure)]) == 0
    out = capsys.readouterr().out
    for needle in ("lift:", "lift-rotate:", "by q_r", "by q_f", "by q_w", "mean stiffness"):
        assert needle in out
    assert figure.stat().st_size > 10_000


def test_score_writes_a_table_that_reads_back(tmp_path, capsys):
    import trimesh

    mesh = tmp_path / "box.stl"
    trimesh.creation.box(extents=(0.05, 0.04, 0.08)).export(mesh)
    out = tmp_path / "scores.csv"
    assert main(["score", str(mesh), "--mass", "0.2", "--grasps", "24", "--perturbations", "2",
                 "--out", str(out)]) == 0
    assert "by q_w" in capsys.readouterr().out
    header, *rows = out.read_text().splitlines()
    assert len(rows) >= 1 and "q_w" in header.split(",")
    assert main(["score", str(mesh), "--mass", "0.2", "--grasps-file", str(out), "--perturbations", "2",
                 "--task", "lift-rotate", "--work-forces", "applied", "--work-normalization", "squeeze"]) == 0
    assert "by q_w" in capsys.readouterr().out


@pytest.mark.parametrize("args, needle", [
    (["score", "missing.obj"], "does not exist"),
    (["score", "MESH", "--mass", "-1"], "must be positive"),
    (["score", "MESH", "--friction", "0"], "must be positive"),
    (["score", "MESH", "--grasps-file", "EMPTY"], "holds no grasps"),
    (["score", "MESH", "--out", "scores.txt"], "must end in"),
    (["score", "MESH", "--stiffness", "BADMAP"], "Stiffness file"),
])
def test_score_bad_input_is_one_sentence_and_writes_nothing(tmp_path, run, args, needle):
    import trimesh

    trimesh.creation.box(extents=(0.05, 0.04, 0.08)).export(tmp_path / "box.stl")
    (tmp_path / "empty.csv").write_text("pose_qw,pose_qx,pose_qy,pose_qz,pose_x,pose_y,pose_z,width\n")
    (tmp_path / "bad.json").write_text("{not json")
    names = {"MESH": "box.stl", "EMPTY": "empty.csv", "BADMAP": "bad.json"}
    before = sorted(p.name for p in tmp_path.iterdir())
    extra = () if "--out" in args else ("--out", "scores.json")
    code, stdout, stderr = run(*[names.get(a, a) for a in args], *extra, cwd=tmp_path)
    assert code == 2, stdout
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[-1] and "Traceback" not in stderr, stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_stiffness_bad_input_is_one_sentence_and_exit_2(run, tmp_path):
    not_a_mesh = tmp_path / "notes.obj"
    not_a_mesh.write_text("this is not a mesh\n")
    out = tmp_path / "map.json"
    code, _, err = run("stiffness", str(not_a_mesh), "--wall", "0.0004", "--young", "2.7e9", "--out", str(out))
    assert code == 2 and err.count("\n") == 1 and "error:" in err and not out.exists()
    code, _, err = run("stiffness", str(not_a_mesh), "--wall", "-0.0004", "--young", "2.7e9", "--out", str(out))
    assert code == 2 and err.count("\n") == 1 and "--wall" in err


def test_stiffness_without_mujoco_says_so_in_one_sentence(tmp_path, capsys, monkeypatch):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "mujoco" else find_spec(name, *a))
    code = main(["stiffness", str(tmp_path / "cup.obj"), "--wall", "0.0004", "--young", "2.7e9",
                 "--out", str(tmp_path / "map.json")])
    err = capsys.readouterr().err
    assert code == 2 and "MuJoCo" in err and err.count("\n") == 1


def test_score_without_a_map_says_it_assumes_a_uniform_stiffness(tmp_path, capsys, monkeypatch):
    import trimesh

    import jaxwork.scoring
    from jaxwork.errors import JaxworkError

    def stop(*args, **kwargs):
        raise JaxworkError("stopped before scoring.")

    monkeypatch.setattr(jaxwork.scoring, "score", stop)
    mesh = tmp_path / "box.obj"
    trimesh.creation.box([0.05, 0.05, 0.08]).export(mesh)
    assert main(["score", str(mesh), "--grasps", "4"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert any("uniform stiffness" in line and "q_w ranks grasps as q_f" in line for line in lines)


@pytest.mark.sim
def test_stiffness_on_a_small_mesh_writes_a_map_score_reads(tmp_path, capsys):
    pytest.importorskip("mujoco")
    from jaxwork import objects
    from jaxwork.stiffness import read_stiffness_json

    mesh = tmp_path / "cup.obj"
    objects.cup().mesh.export(mesh)
    out = tmp_path / "map.json"
    assert main(["stiffness", str(mesh), "--wall", "0.0005", "--young", "2.5e9", "--points", "4", "--repeats", "1",
                 "--sections", "16", "--out", str(out), "--no-progress"]) == 0
    assert "stiffness probes" in capsys.readouterr().out
    smap = read_stiffness_json(out)
    values = np.asarray(smap.stiffness)
    assert len(values) >= 2 and np.all(np.isfinite(values)) and np.all(values > 0)
    smap.validate_on_mesh(objects.load_object(mesh, mass=0.1).mesh, tolerance=0.004)
