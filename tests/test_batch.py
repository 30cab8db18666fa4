"""`jaxwork batch`: the manifest's checks (fast), and the scored dataset (slow tier): the same table as
`score_tasks` object by object, a bad row that leaves the others done, a run killed by SIGKILL that resumes
without recomputing what it finished, and Ray's table equal to the local run's."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxwork import batch, cli
from jaxwork.errors import JaxworkError

SMALL = dict(grasps=8, perturbations=2)


@pytest.fixture(scope="module")
def cup_mesh(tmp_path_factory):
    from jaxwork.objects import cup

    path = tmp_path_factory.mktemp("meshes") / "cup.obj"
    cup().mesh.export(path)
    return path


def _manifest(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_manifest_rows_are_checked_one_by_one(tmp_path, cup_mesh):
    csv = tmp_path / "m.csv"
    csv.write_text("mesh,name,mass,tasks,grasps,seed\n"
                   f"{cup_mesh},a,0.1,lift;lift-rotate,12,3\n"
                   f"{cup_mesh},b,-1,,,\n"
                   f"{cup_mesh},c,,lift;spin,,\n"
                   f"{cup_mesh},a,,,,\n"
                   ",nomesh,,,,\n"
                   f"{cup_mesh},d,,,grasps.csv,x\n")
    rows = batch.read_manifest(csv)
    good, *bad = rows
    assert isinstance(good, batch.ObjectJob)
    assert (good.mass, good.tasks, good.grasps, good.seed, good.friction) == (0.1, ("lift", "lift-rotate"), 12, 3, 0.5)
    assert all(isinstance(r, batch.BadRow) for r in bad)
    reasons = [r.reason for r in bad]
    assert "mass must be a positive number" in reasons[0]
    assert "tasks must be" in reasons[1]
    assert "repeats the name 'a'" in reasons[2]
    assert "has no mesh" in reasons[3]
    assert "seed must be a whole number" in reasons[4]
    for reason in reasons:
        assert reason.endswith(".") and "\n" not in reason


def test_a_manifest_that_cannot_be_read_is_one_sentence(tmp_path):
    with pytest.raises(JaxworkError, match="does not exist"):
        batch.read_manifest(tmp_path / "none.csv")
    (tmp_path / "m.txt").write_text("mesh\nx.obj\n")
    with pytest.raises(JaxworkError, match=r"\.csv or \.jsonl"):
        batch.read_manifest(tmp_path / "m.txt")
    (tmp_path / "m.csv").write_text("mesh,colour\nx.obj,red\n")
    with pytest.raises(JaxworkError, match="unknown column"):
        batch.read_manifest(tmp_path / "m.csv")
    (tmp_path / "e.csv").write_text("mesh\n")
    with pytest.raises(JaxworkError, match="no rows"):
        batch.read_manifest(tmp_path / "e.csv")


def test_bad_rows_alone_fail_with_their_reasons(tmp_path, capsys):
    manifest = _manifest(tmp_path / "m.jsonl", [{"mesh": str(tmp_path / "missing.obj"), "name": "gone"},
                                                {"mesh": "x.obj", "name": "heavy", "mass": "lots"}])
    assert cli.main(["batch", str(manifest), "--out", str(tmp_path / "out")]) == 1
    out = capsys.readouterr().out
    assert "failed  gone:" in out and "failed  heavy:" in out and "2 failed" in out
    record = json.loads((tmp_path / "out" / "run.json").read_text())
    assert (record["done"], record["failed"]) == (0, 2)
    reason = json.loads((tmp_path / "out" / "failed" / "gone.json").read_text())["reason"]
    assert "missing.obj" in reason and reason.endswith(".")
    assert not list((tmp_path / "out" / "objects").glob("*.parquet"))


# --------------------------------------------------------------------------------------------- slow tier


def _read(out_dir):
    import pyarrow.dataset as ds

    return ds.dataset(Path(out_dir) / "objects", format="parquet").to_table().to_pandas()


@pytest.mark.slow
def test_batch_writes_score_tasks_results_and_resumes(tmp_path, cup_mesh):
    import jax.numpy as jnp

    from jaxwork import load_object, sample_grasps, score_tasks
    from jaxwork.tasks import Task

    rows = [{"mesh": str(cup_mesh), "name": "cup_a", "tasks": "lift;lift-rotate", **SMALL, "seed": 1},
            {"mesh": str(cup_mesh), "name": "cup_b", "mass": 0.3, "friction": 0.4, **SMALL, "seed": 2},
            {"mesh": str(tmp_path / "nope.obj"), "name": "broken"}]
    manifest = _manifest(tmp_path / "m.jsonl", rows)
    out = tmp_path / "out"
    record = batch.run_batch(manifest, out, progress=False)
    assert (record["done"], record["skipped"], record["failed"]) == (2, 0, 1)
    table = _read(out)
    assert sorted(set(zip(table.object, table.task, strict=True))) == [
        ("cup_a", "lift"), ("cup_a", "lift-rotate"), ("cup_b", "lift")]
    # The same numbers as scoring each object directly.
    obj = load_object(cup_mesh, mass=0.2, name="cup_a")
    grasps = sample_grasps(obj, 8, seed=1, friction=0.5)
    direct = score_tasks(obj, grasps, [Task.lift(), Task.lift_and_rotate()], num_perturbations=2, seed=1,
                         dtype=jnp.float32, progress=False)
    for task, scores in direct.items():
        part = table[(table.object == "cup_a") & (table.task == task)].sort_values("grasp")
        np.testing.assert_array_equal(part.q_w.to_numpy(), np.asarray(scores.q_w))
        np.testing.assert_array_equal(part.q_r.to_numpy(), np.asarray(scores.q_r))
    # Again: nothing is scored again; a changed row is, and only it.
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "objects").glob("*.parquet")}
    again = batch.run_batch(manifest, out, progress=False)
    assert (again["done"], again["skipped"], again["failed"]) == (0, 2, 1)
    rows[1]["seed"] = 5
    third = batch.run_batch(_manifest(manifest, rows), out, progress=False)
    assert (third["done"], third["skipped"]) == (1, 1)
    now = {p.name: p.stat().st_mtime_ns for p in (out / "objects").glob("*.parquet")}
    assert now["cup_a.parquet"] == stamps["cup_a.parquet"] and now["cup_b.parquet"] != stamps["cup_b.parquet"]


@pytest.mark.slow
def test_a_killed_run_resumes_without_losing_or_redoing_finished_objects(tmp_path, cup_mesh):
    rows = [{"mesh": str(cup_mesh), "name": f"cup{i}", "grasps": 48, "perturbations": 8, "seed": i} for i in range(3)]
    manifest = _manifest(tmp_path / "m.jsonl", rows)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "jaxwork.cli", "batch", str(manifest), "--out", str(out)]
    driver = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    first = out / "objects" / "cup0.parquet"
    deadline = time.time() + 600
    while not first.exists() and driver.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    assert driver.poll() is None, "the run ended before it could be killed"
    os.kill(driver.pid, signal.SIGKILL)
    driver.wait()
    finished = {p.name: p.stat().st_mtime_ns for p in (out / "objects").glob("*.parquet")}
    assert "cup0.parquet" in finished and len(finished) < 3
    assert not (out / "run.json").exists()
    assert _read(out).object.nunique() == len(finished)  # every file present is whole
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    record = json.loads((out / "run.json").read_text())
    assert (record["skipped"], record["done"]) == (len(finished), 3 - len(finished))
    for name, stamp in finished.items():
        assert (out / "objects" / name).stat().st_mtime_ns == stamp
    assert sorted(_read(out).object.unique()) == ["cup0", "cup1", "cup2"]


@pytest.mark.slow
def test_ray_writes_the_local_table(tmp_path, cup_mesh):
    pytest.importorskip("ray")
    import ray

    rows = [{"mesh": str(cup_mesh), "name": f"cup{i}", **SMALL, "seed": i, "tasks": "lift;lift-rotate"}
            for i in range(3)]
    manifest = _manifest(tmp_path / "m.jsonl", rows)
    local = batch.run_batch(manifest, tmp_path / "local", progress=False)
    try:
        remote = batch.run_batch(manifest, tmp_path / "ray", ray_address="local", ray_workers=2, progress=False)
    finally:
        ray.shutdown()
    assert local["done"] == remote["done"] == 3
    a, b = (_read(tmp_path / d).sort_values(["object", "task", "grasp"]).reset_index(drop=True)
            for d in ("local", "ray"))
    assert list(a.columns) == list(b.columns) and len(a) == len(b) == 3 * 2 * 8
    # Ray's workers compile their own programs (with this process's XLA flags, but without the tests' float64
    # switch, which changes how the host's arrays reach float32), so float32 rounding may differ: forces to
    # the float32 solver's accuracy (1e-3), the verdicts exactly.
    np.testing.assert_array_equal(b.q_r, a.q_r)
    for column in a.columns:
        if a[column].dtype.kind == "f":
            np.testing.assert_allclose(b[column], a[column], rtol=1e-3, atol=1e-6, err_msg=column)
        else:
            assert (a[column] == b[column]).all(), column
