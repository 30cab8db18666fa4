"""The `jaxwork` command: its main job runs, and bad input ends in one sentence and exit status 2."""

import json
import subprocess
import sys

import pytest


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "jaxwork.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def test_patches_on_the_built_in_cup_writes_json(tmp_path):
    out = tmp_path / "patches.json"
    result = run("patches", "--grasps", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "cup" in result.stdout and "centre of pressure" in result.stdout
    jaws = json.loads(out.read_text())["jaws"]
    assert len(jaws) == 4 and any(j["touches"] for j in jaws)


@pytest.mark.parametrize("make, needle", [
    (lambda d: str(d / "missing.obj"), "does not exist"),
    (lambda d: (d / "not_a_mesh.obj").write_text("this is not a mesh\n") and str(d / "not_a_mesh.obj"),
     "no triangle mesh"),
])
def test_bad_mesh_is_one_sentence_no_traceback_no_output(tmp_path, make, needle):
    out = tmp_path / "out.json"
    result = run("patches", make(tmp_path), "--out", str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in result.stderr
    assert not out.exists()


def test_bad_stiffness_file_is_one_sentence(tmp_path):
    bad = tmp_path / "stiffness.json"
    bad.write_text(json.dumps({"stiffness_locations": [[0, 0, 0]], "stiffness_map": [[-5.0]]}))
    mesh = tmp_path / "box.stl"
    import trimesh

    trimesh.creation.box(extents=(0.05, 0.05, 0.05)).export(mesh)
    result = run("patches", str(mesh), "--stiffness", str(bad))
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


def test_non_positive_mass_is_rejected():
    result = run("patches", "--mass", "0")
    assert result.returncode == 2 and "must be positive" in result.stderr
