"""`jaxwork batch` at scale: the bucket rule and padding that changes no value, a bounded number of compiled
programs over meshes of different sizes, an unwritable output folder or a full disk as one sentence and exit
status 2 with the files already written intact, and (slow tier) a run killed by SIGKILL at random moments
that resumes to exactly an uninterrupted run's dataset."""

import errno
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxwork import batch, cli
from jaxwork.chunking import bucket
from jaxwork.errors import JaxworkError


def _manifest(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def _read(out_dir):
    import pyarrow.dataset as ds

    return ds.dataset(Path(out_dir) / "objects", format="parquet").to_table().to_pandas()


def test_buckets_are_powers_of_two_and_three_halves_of_them():
    sizes = sorted({bucket(n) for n in range(1, 5000)})
    assert sizes[:12] == [1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64]
    assert len(sizes) <= 2 * np.log2(5000) + 1
    for n in range(1, 5000):
        assert n <= bucket(n) < 1.5 * n or n <= 2
    assert bucket(3, least=8) == 8


def test_a_padded_stiffness_map_interpolates_to_the_same_bits():
    import jax
    import jax.numpy as jnp

    from jaxwork.stiffness import StiffnessMap

    rng = np.random.default_rng(0)
    smap = StiffnessMap.from_points(rng.normal(size=(13, 3)) * 0.03, rng.uniform(300, 5000, 13))
    padded = smap.padded(24)
    assert len(padded) == 24
    points = jnp.asarray(rng.normal(size=(50, 3)) * 0.03)
    for dtype in (jnp.float32, jnp.float64):
        def field(m, dtype=dtype):
            m = jax.tree.map(lambda x: jnp.asarray(x, dtype), m)
            return jax.jit(jax.vmap(m.compliance_at))(points.astype(dtype))

        np.testing.assert_array_equal(np.asarray(field(padded)), np.asarray(field(smap)))
        grad = jax.grad(lambda p, m=padded: m.compliance_at(p))(points[0].astype(dtype))
        assert np.all(np.isfinite(np.asarray(grad)))
    with pytest.raises(JaxworkError):
        smap.padded(5)


@pytest.mark.slow
def test_a_padded_object_scores_identically_to_the_unpadded_one():
    import jax.numpy as jnp

    import jaxwork as jw
    from jaxwork.contact import baked_geometry
    from jaxwork.pipeline import bucket_shapes

    obj = jw.box()  # 20 groups and 100 stiffness points: both padded (to 24 and 128)
    geometry, smap = bucket_shapes(baked_geometry(obj), obj.stiffness)
    assert geometry.group_centers.shape[0] > baked_geometry(obj).group_centers.shape[0]
    assert len(smap) > len(obj.stiffness)
    grasps = jw.sample_grasps(obj, 12, seed=0)
    for dtype in (jnp.float32, jnp.float64):
        args = dict(num_perturbations=3, dtype=dtype, progress=False)
        tasks = [jw.Task.lift_and_rotate()]
        plain = jw.score_tasks(obj, grasps, tasks, **args)["lift-rotate"]
        padded = jw.score_tasks(obj, grasps, tasks, buckets=True, **args)["lift-rotate"]
        for name in ("q_r", "q_f", "q_w", "forces", "work", "squeeze", "resisted", "solver_result",
                     "contact_points", "contact_stiffness", "expected_force", "expected_work"):
            np.testing.assert_array_equal(np.asarray(getattr(padded, name)), np.asarray(getattr(plain, name)),
                                          err_msg=f"{dtype.__name__} {name}")


@pytest.mark.slow
def test_meshes_of_other_sizes_in_one_bucket_compile_nothing_new(tmp_path):
    import jaxwork as jw
    from jaxwork.contact import baked_geometry
    from jaxwork.objects import thin_cup_mesh
    from jaxwork.pipeline import bucket_shapes
    from jaxwork.runtime import compile_counts

    rows, shapes = [], set()
    for i, (sections, grasps) in enumerate(((40, 17), (44, 20), (46, 23))):  # grasps: one bucket (24)
        mesh = thin_cup_mesh(0.0, 0.09, 0.028, 0.034, 0.0006, sections=sections)
        path = tmp_path / f"cup{i}.obj"
        mesh.export(path)
        obj = jw.load_object(path, mass=0.1)
        geometry, smap = bucket_shapes(baked_geometry(obj), obj.stiffness)
        shapes.add((geometry.triangles.shape, len(smap)))
        rows.append({"mesh": str(path), "name": f"cup{i}", "grasps": grasps, "perturbations": 2, "seed": i})
    assert len(shapes) == 1, "the test's meshes should share a bucket"
    assert len({baked_geometry(jw.load_object(r["mesh"], mass=0.1)).num_triangles for r in rows}) == 3
    compile_counts()
    record = batch.run_batch(_manifest(tmp_path / "m.jsonl", rows), tmp_path / "out", progress=False)
    assert record["done"] == 3
    first, *others = record["objects"]
    assert first["compiles"] > 0
    assert [o["compiles"] for o in others] == [0, 0], "a mesh of another size in the same bucket compiled again"
    # The run's count: the first object's, and what preparing it compiled before its scoring began.
    assert first["compiles"] <= record["compile"]["programs"] <= first["compiles"] + 8
    for o in record["objects"]:
        assert set(batch.STAGES) <= set(o["timings"]) | {"stiffness"}


def _unwritable(folder: Path, monkeypatch):
    """Make ``folder`` unwritable: by its mode, or (as root, whom modes do not stop) by refusing to open files
    in it."""
    folder.chmod(0o555)
    if os.access(folder, os.W_OK):
        real_open = os.open

        def refusing(path, flags, *args, **kwargs):
            if Path(path).parent == folder and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
                raise PermissionError(errno.EACCES, "Permission denied", str(path))
            return real_open(path, flags, *args, **kwargs)

        monkeypatch.setattr(os, "open", refusing)


def test_an_unwritable_output_folder_is_one_sentence_and_exit_2(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    (out / "objects").mkdir(parents=True)
    written = out / "objects" / "earlier.parquet"
    written.write_bytes(b"an object file already written")
    manifest = _manifest(tmp_path / "m.jsonl", [{"mesh": str(tmp_path / "cup.obj"), "name": "cup"}])
    _unwritable(out / "objects", monkeypatch)
    try:
        assert cli.main(["batch", str(manifest), "--out", str(out)]) == 2
    finally:
        (out / "objects").chmod(0o755)
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxwork: error: Cannot write to the output folder")
    assert lines[0].endswith(".") and "Traceback" not in captured.err
    assert written.read_bytes() == b"an object file already written"
    assert sorted(p.name for p in (out / "objects").iterdir()) == ["earlier.parquet"]


def test_a_full_disk_is_one_sentence_and_exit_2(tmp_path, monkeypatch, capsys):
    import jaxwork.io

    out = tmp_path / "out"
    (out / "objects").mkdir(parents=True)
    written = out / "objects" / "earlier.parquet"
    written.write_bytes(b"whole")
    manifest = _manifest(tmp_path / "m.jsonl", [{"mesh": str(tmp_path / "missing.obj"), "name": "gone"}])
    real = jaxwork.io.atomic_open

    def full(path, *args, **kwargs):
        def failing():
            with real(path, *args, **kwargs) as f:
                yield f
                raise OSError(errno.ENOSPC, "No space left on device")

        import contextlib

        return contextlib.contextmanager(failing)()

    monkeypatch.setattr(batch, "atomic_open", full)
    assert cli.main(["batch", str(manifest), "--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if "jaxwork:" in line or "Traceback" in line]
    assert len(err) == 1 and "No space left on device" in err[0] and err[0].endswith(".")  # beside the bar
    assert written.read_bytes() == b"whole"
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]


# --------------------------------------------------------------------------------------------- slow tier


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    import jaxwork as jw

    folder = tmp_path_factory.mktemp("meshes")
    for name, obj in (("cup", jw.cup()), ("box", jw.box())):
        obj.mesh.export(folder / f"{name}.obj")
    return folder


def _command(manifest, out):
    return [sys.executable, "-m", "jaxwork.cli", "batch", str(manifest), "--out", str(out)]


@pytest.mark.slow
def test_a_run_killed_at_random_moments_resumes_to_the_uninterrupted_dataset(tmp_path, meshes):
    rows = [{"mesh": str(meshes / ("cup.obj" if i % 2 else "box.obj")), "name": f"object{i}", "grasps": 10 + 3 * i,
             "perturbations": 2, "seed": i, "tasks": "lift;lift-rotate"} for i in range(6)]
    manifest = _manifest(tmp_path / "m.jsonl", rows)
    # One cache for every run, so that restarts spend their time scoring rather than compiling.
    env = {**os.environ, "JAXWORK_CACHE": str(tmp_path / "cache")}
    whole = subprocess.run(_command(manifest, tmp_path / "whole"), env=env, capture_output=True, text=True,
                           timeout=900)
    assert whole.returncode == 0, whole.stderr[-2000:]
    full_run = float(json.loads((tmp_path / "whole" / "run.json").read_text())["seconds"])

    reference = _read(tmp_path / "whole").sort_values(["object", "task", "grasp"]).reset_index(drop=True)
    out, rng, kills = tmp_path / "out", random.Random(0), 0
    while kills < 5:
        driver = subprocess.Popen(_command(manifest, out), env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.5, 4.0 + full_run))  # start-up, scoring or writing: anywhere in the run
        if driver.poll() is not None:  # it finished first: start again (nothing is left to do, a quick run)
            if len(list((out / "objects").glob("*.parquet"))) == len(rows):
                for path in (out / "objects").glob("*.parquet"):
                    path.unlink()  # make it work again, from nothing
            continue
        os.kill(driver.pid, signal.SIGKILL)
        driver.wait()
        kills += 1
        if list((out / "objects").glob("*.parquet")):  # every file visible is whole: its object's rows, all
            present = _read(out).sort_values(["object", "task", "grasp"]).reset_index(drop=True)
            expected = reference[reference.object.isin(present.object.unique())].reset_index(drop=True)
            assert present.equals(expected)
    done = subprocess.run(_command(manifest, out), env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")], "a partial file was left behind"
    resumed = _read(out).sort_values(["object", "task", "grasp"]).reset_index(drop=True)
    assert not resumed.duplicated(["object", "task", "grasp"]).any()
    assert list(resumed.columns) == list(reference.columns)
    assert resumed.equals(reference), "the resumed dataset differs from the uninterrupted one"
    assert sorted(resumed.object.unique()) == sorted(r["name"] for r in rows)
