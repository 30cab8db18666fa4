"""Scoring many objects to a dataset on disk: a manifest in, one Parquet file per object out, resumable.

    jaxwork batch MANIFEST --out DIR [--ray ADDRESS | --ray local]

The manifest (CSV or JSONL) has one row per object; only ``mesh`` is required (`MANIFEST_COLUMNS`, defaults
as the ``score`` command's). Each object is scored by `scoring.score_tasks` for its tasks and written to
``DIR/objects/NAME.parquet``: one row per grasp and task, with the settings in the file's metadata. A file
is written whole or not at all, so a killed run loses at most the objects in flight; a later run with the
same settings skips every object whose file holds them. A bad row (a missing or unreadable mesh, a bad
stiffness map, no grasp that fits) is recorded in ``DIR/failed/NAME.json`` with its one-sentence reason and
the other rows go on. ``DIR/run.json`` records the run: package versions, commit, settings, and each object's
status. ``pyarrow.dataset.dataset(DIR / "objects")`` (or pandas, or DuckDB) reads every object as one table.

In this process a host thread prepares the next objects (`prepare_object`: load, bake, sample) while one
scores and a writer thread writes the finished ones, so that the devices do not wait for the host; every
object's shapes are padded to a few sizes (`pipeline.bucket_shapes`, `chunking.bucket`) so that a run over many
different meshes compiles a bounded number of programs, counted in ``run.json`` (``compile``). Each object's
summary says where its time went (``timings``, `STAGES`). A folder that cannot be written (or a full disk) is
a `JaxworkError` in one sentence, with the files already written whole.

With Ray (`run_batch` with ``ray_address``; the ``ray`` install extra) each object is one Ray task; a worker
process keeps its compiled programs for the next object, and every worker shares the persistent compilation
cache (the driver's ``JAXWORK_CACHE`` and ``XLA_FLAGS`` go to the workers).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from .errors import JaxworkError
from .friction import DEFAULT_FRICTION
from .io import atomic_open
from .tasks import TASK_NAMES

MANIFEST_COLUMNS = ("mesh", "name", "stiffness", "mass", "friction", "tasks", "grasps", "perturbations", "seed",
                    "gripper")
"""Columns a manifest may have (others are an error, so that a misspelt one is not silently ignored)."""

DEFAULTS = dict(mass=0.2, friction=DEFAULT_FRICTION, tasks=("lift",), grasps=100, perturbations=20, seed=0)
"""A manifest's defaults, as the ``score`` command's: 0.2 kg, friction `friction.DEFAULT_FRICTION`, lifting,
100 sampled grasps, K = 20 perturbations, seed 0 (and a uniform 2000 N/m stiffness map when none is given, and
the default gripper when the ``gripper`` column, a preset's name or a gripper file, is blank)."""

FORMAT = 1
"""The layout of an object's file; a change makes earlier files count as other settings."""


@dataclasses.dataclass(frozen=True)
class ObjectJob:
    """One manifest row, checked: paths resolved against the manifest's folder, numbers parsed."""

    name: str
    mesh: str
    stiffness: str | None
    mass: float
    friction: float
    tasks: tuple[str, ...]
    grasps: int | str  # a count to sample, or a grasps file (`grasp_formats.read_grasps`)
    perturbations: int
    seed: int
    row: int  # the manifest row (1-based), for messages
    gripper: str | None = None  # a preset's name or a gripper file (`gripper.load_gripper`); None: the default


@dataclasses.dataclass(frozen=True)
class BadRow:
    """A manifest row that cannot be scored, and why (one sentence)."""

    name: str
    row: int
    reason: str


# ---------------------------------------------------------------------------------------------------------
# The manifest


def read_manifest(path) -> list[ObjectJob | BadRow]:
    """The rows of a CSV or JSONL manifest, each an `ObjectJob` or, where a value is bad, a `BadRow`.

    Raises:
        JaxworkError: when the manifest itself cannot be read (missing, not CSV/JSONL, no rows, unknown columns).
    """
    path = Path(path)
    if not path.is_file():
        raise JaxworkError(f"Manifest {path} does not exist.")
    suffix = path.suffix.lower()
    try:
        with open(path, newline="") as f:
            if suffix == ".csv":
                records = [dict(r) for r in csv.DictReader(f)]
            elif suffix in (".jsonl", ".ndjson"):
                records = [json.loads(line) for line in f if line.strip()]
            else:
                raise JaxworkError(f"Manifest {path} must end in .csv or .jsonl.")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, csv.Error) as e:
        raise JaxworkError(f"Manifest {path} could not be read ({type(e).__name__}).") from None
    if not records:
        raise JaxworkError(f"Manifest {path} has no rows.")
    if not all(isinstance(r, dict) for r in records):
        raise JaxworkError(f"Manifest {path} must hold one JSON object per line.")
    unknown = sorted({k for r in records for k in r if k not in MANIFEST_COLUMNS})
    if unknown:
        raise JaxworkError(f"Manifest {path} has unknown column(s) {', '.join(unknown)}; the columns are "
                           f"{', '.join(MANIFEST_COLUMNS)}.")
    rows = [_job(r, i + 1, path.parent) for i, r in enumerate(records)]
    seen: dict[str, int] = {}
    for i, row in enumerate(rows):
        if row.name in seen:
            rows[i] = BadRow(row.name, row.row, f"Row {row.row} repeats the name {row.name!r} of row {seen[row.name]}.")
        else:
            seen[row.name] = row.row
    return rows


def _blank(value) -> bool:
    return value is None or (isinstance(value, str) and value.strip() == "")


def _job(record: dict, row: int, folder: Path) -> ObjectJob | BadRow:
    mesh = record.get("mesh")
    name = record.get("name")
    if _blank(name):
        name = Path(str(mesh)).stem if not _blank(mesh) else f"row{row}"
    name = str(name).strip()
    if _blank(mesh):
        return BadRow(name, row, f"Row {row} has no mesh.")
    if not all(c.isalnum() or c in "-_." for c in name) or name.startswith("."):
        return BadRow(name, row, f"Row {row}: the name {name!r} may hold only letters, digits, '-', '_' and '.'.")

    def resolve(value):
        p = Path(str(value).strip()).expanduser()
        return str(p if p.is_absolute() else folder / p)

    def number(key, kind, check, what):
        value = record.get(key)
        if _blank(value):
            return DEFAULTS[key]
        try:
            parsed = kind(float(value)) if kind is int and float(value) == int(float(value)) else kind(value)
        except (TypeError, ValueError):
            raise ValueError(f"Row {row}: {key} must be {what}, got {value!r}.") from None
        if not check(parsed):
            raise ValueError(f"Row {row}: {key} must be {what}, got {value!r}.")
        return parsed

    try:
        mass = number("mass", float, lambda v: np.isfinite(v) and v > 0, "a positive number (kg)")
        friction = number("friction", float, lambda v: np.isfinite(v) and v > 0, "a positive number")
        perturbations = number("perturbations", int, lambda v: v >= 0, "a non-negative whole number")
        seed = number("seed", int, lambda v: True, "a whole number")
        grasps_value = record.get("grasps")
        if _blank(grasps_value):
            grasps: int | str = DEFAULTS["grasps"]
        elif isinstance(grasps_value, int | float) or str(grasps_value).strip().isdigit():
            grasps = number("grasps", int, lambda v: v > 0, "a positive count or a grasps file")
        else:
            grasps = resolve(grasps_value)
        tasks_value = record.get("tasks")
        if _blank(tasks_value):
            tasks = DEFAULTS["tasks"]
        else:
            parts = tasks_value if isinstance(tasks_value, list) else str(tasks_value).split(";")
            tasks = tuple(str(t).strip() for t in parts if str(t).strip())
            bad = [t for t in tasks if t not in TASK_NAMES]
            if bad or not tasks or len(set(tasks)) != len(tasks):
                raise ValueError(f"Row {row}: tasks must be distinct names among {', '.join(TASK_NAMES)} "
                                 f"separated by ';', got {tasks_value!r}.")
    except ValueError as e:
        return BadRow(name, row, str(e))
    stiffness = None if _blank(record.get("stiffness")) else resolve(record["stiffness"])
    gripper = None
    if not _blank(record.get("gripper")):
        from .gripper import PRESETS, load_gripper

        value = str(record["gripper"]).strip()
        gripper = value if value in PRESETS else resolve(value)
        try:
            load_gripper(gripper)
        except JaxworkError as e:
            return BadRow(name, row, f"Row {row}: {str(e)[0].lower()}{str(e)[1:]}")
    return ObjectJob(name=name, mesh=resolve(mesh), stiffness=stiffness, mass=mass, friction=friction, tasks=tasks,
                     grasps=grasps, perturbations=perturbations, seed=seed, row=row, gripper=gripper)


# ---------------------------------------------------------------------------------------------------------
# One object


def _fingerprint(path: str | None) -> str | None:
    """SHA-1 of a file's bytes (``None`` for no file, or one that cannot be read: the load then says why)."""
    if path is None:
        return None
    try:
        return hashlib.sha1(Path(path).read_bytes()).hexdigest()
    except OSError:
        return None


def job_settings(job: ObjectJob, dtype: str) -> dict:
    """Everything an object's results depend on: the row's values, its files' contents, the dtype, the file
    layout and the library's version. An existing file with these settings is not scored again."""
    from .gripper import PRESETS, ParallelJawGripper, load_gripper
    from .version import __version__

    fields = {k: v for k, v in dataclasses.asdict(job).items() if k != "row"}
    fields["tasks"] = list(job.tasks)
    is_file = job.gripper is not None and job.gripper not in PRESETS
    files = {"mesh": _fingerprint(job.mesh), "stiffness": _fingerprint(job.stiffness),
             "grasps": _fingerprint(job.grasps) if isinstance(job.grasps, str) else None,
             "gripper": _fingerprint(job.gripper) if is_file else None}
    try:
        gripper = (load_gripper(job.gripper) if job.gripper else ParallelJawGripper()).describe()
    except JaxworkError:
        gripper = None  # scoring says why
    return {"job": fields, "files": files, "gripper": gripper, "dtype": dtype, "format": FORMAT,
            "jaxwork": __version__}


def object_path(out_dir, name: str) -> Path:
    return Path(out_dir) / "objects" / f"{name}.parquet"


def failure_path(out_dir, name: str) -> Path:
    return Path(out_dir) / "failed" / f"{name}.json"


def stored_settings(path: Path) -> dict | None:
    """The settings an object's file was written with, or ``None`` (no file, or not one of ours)."""
    import pyarrow.parquet as pq

    try:
        metadata = pq.read_schema(path).metadata or {}
        return json.loads(metadata[b"jaxwork.settings"])
    except (OSError, KeyError, ValueError):
        return None


def _table(job: ObjectJob, results: dict, obj):
    """One row per grasp and task, as a pyarrow table."""
    import pyarrow as pa

    columns: dict[str, list] = {}
    for task, scores in results.items():
        part = scores.table()
        n = len(scores)
        part = {"object": np.full(n, job.name), "task": np.full(n, task), **part,
                "mass": np.full(n, obj.mass), "friction": np.full(n, job.friction),
                "perturbations": np.full(n, job.perturbations), "seed": np.full(n, job.seed),
                "status": np.where(np.asarray(scores.q_r) > 0, "held", "not_held")}
        for k, v in part.items():
            columns.setdefault(k, []).append(np.asarray(v))
    return pa.table({k: np.concatenate(v) for k, v in columns.items()})


STAGES = ("load", "stiffness", "bake", "sample", "setup", "hits", "device", "transfer", "write")
"""Where an object's time goes, in a summary's ``timings`` (seconds): reading and repairing the mesh, its stiffness
map, baking the mesh for the pads, sampling grasps (with their collision checks), the scoring set-up, the host's
pad hits, the compiled steps, results back to the host, and building and writing its file. In a run in this
process, loading to sampling run ahead in a host thread and writing in another (`run_batch`), hits in scoring's
own thread: ``waited`` is the time the scoring thread waited for the object to be ready."""


@dataclasses.dataclass
class _Prepared:
    """An object made ready on the host for scoring: its model, grasps, gripper and tasks."""

    job: ObjectJob
    settings: dict
    obj: object
    grasps: object
    gripper: object
    tasks: list
    timings: dict


def _failure(job: ObjectJob, settings: dict, error: JaxworkError, out_dir, timings: dict) -> dict:
    _write_json(failure_path(out_dir, job.name), {"name": job.name, "row": job.row, "reason": str(error),
                                                  "settings": settings})
    object_path(out_dir, job.name).unlink(missing_ok=True)  # an earlier run's file of this row no longer stands
    return {"name": job.name, "status": "failed", "reason": str(error), "grasps": 0, "evaluations": 0,
            "seconds": sum(timings.values()), "gripper": job.gripper, "timings": timings}


def prepare_object(job: ObjectJob, dtype: str = "float32") -> _Prepared:
    """Host side, before scoring: load and check the mesh and its stiffness map, bake the mesh for the gripper's
    pads, sample (or read) the grasps. Raises `JaxworkError` (one sentence) for a row that cannot be scored."""
    from . import objects
    from .contact import baked_geometry
    from .grasp_formats import read_grasps
    from .gripper import ParallelJawGripper, load_gripper
    from .mesh_geometry import host_hits_by_default
    from .sampling import no_grasp_fits, sample_grasps
    from .tasks import Task

    timings: dict[str, float] = {}
    settings = job_settings(job, dtype)
    gripper = load_gripper(job.gripper) if job.gripper else ParallelJawGripper()
    start = time.perf_counter()
    obj = objects.load_object(job.mesh, mass=job.mass, stiffness=job.stiffness, name=job.name, timings=timings)
    timings["load"] = time.perf_counter() - start - timings.get("stiffness", 0.0)
    if isinstance(job.grasps, str):
        grasp_set = read_grasps(job.grasps, gripper=gripper if job.gripper else None)
        grasps, gripper = grasp_set.grasps(), grasp_set.gripper
    start = time.perf_counter()
    baked_geometry(obj, gripper, calibrate=not host_hits_by_default())  # kept with the object for scoring
    timings["bake"] = time.perf_counter() - start
    if not isinstance(job.grasps, str):
        start = time.perf_counter()
        grasps = sample_grasps(obj, job.grasps, seed=job.seed, friction=job.friction, gripper=gripper)
        timings["sample"] = time.perf_counter() - start
        if grasps.width.shape[0] == 0:
            raise no_grasp_fits(job.name)
    tasks = [Task.named(t) for t in job.tasks]
    return _Prepared(job=job, settings=settings, obj=obj, grasps=grasps, gripper=gripper, tasks=tasks,
                     timings=timings)


def _score_prepared(prepared: _Prepared, dtype: str, progress: bool) -> dict:
    import jax.numpy as jnp

    from .scoring import score_tasks

    job = prepared.job
    return score_tasks(prepared.obj, prepared.grasps, prepared.tasks, friction=job.friction,
                       num_perturbations=job.perturbations, seed=job.seed, dtype=jnp.dtype(dtype),
                       progress=progress, gripper=prepared.gripper, buckets=True, timings=prepared.timings)


def _write_object(prepared: _Prepared, results: dict, out_dir, *, waited: float = 0.0, compiles: int = 0) -> dict:
    """Write a scored object's file (whole or not at all) and return its summary; a file that cannot be
    written (a full disk, an unwritable folder) is a `JaxworkError`."""
    import pyarrow.parquet as pq

    job, timings = prepared.job, prepared.timings
    start = time.perf_counter()
    path = object_path(out_dir, job.name)
    table = _table(job, results, prepared.obj)
    table = table.replace_schema_metadata({b"jaxwork.settings": json.dumps(prepared.settings).encode()})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, binary=True, what="object file") as f:
            pq.write_table(table, f)
        failure_path(out_dir, job.name).unlink(missing_ok=True)
    except OSError as e:
        raise _write_error(path, e) from None
    timings["write"] = time.perf_counter() - start
    n = prepared.grasps.width.shape[0]
    evaluations = sum(n * max(job.perturbations, 1) * t.num_poses for t in prepared.tasks)
    return {"name": job.name, "status": "done", "reason": None, "grasps": int(n), "evaluations": int(evaluations),
            "seconds": sum(timings.values()), "gripper": prepared.gripper.describe(),
            "timings": {**timings, "waited": waited}, "compiles": compiles}


def _write_error(path, error: OSError) -> JaxworkError:
    reason = error.strerror or type(error).__name__
    return JaxworkError(f"Cannot write {path} ({reason}); the files already written are whole.")


def score_object(job: ObjectJob, out_dir, *, dtype: str = "float32", progress: bool = True) -> dict:
    """Score one manifest row and write its file (atomically), or its failure record: `prepare_object`, scoring
    (`scoring.score_tasks` with ``buckets=True``), the file, one after another. Returns a summary: ``name``,
    ``status`` (``"done"`` or ``"failed"``), ``reason``, ``grasps``, ``evaluations``, ``seconds``, ``timings``
    (`STAGES`) and ``compiles`` (programs compiled or loaded for it, `runtime.compile_counts`)."""
    from .runtime import compile_counts

    before = compile_counts()["programs"]
    try:
        prepared = prepare_object(job, dtype)
        results = _score_prepared(prepared, dtype, progress)
    except JaxworkError as error:
        return _failure(job, job_settings(job, dtype), error, out_dir, {})
    return _write_object(prepared, results, out_dir, compiles=compile_counts()["programs"] - before)


def _write_json(path: Path, record: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, what="record") as f:
            json.dump(record, f, indent=1)
    except OSError as e:
        raise _write_error(path, e) from None


# ---------------------------------------------------------------------------------------------------------
# The run


def _ray_score(job, out_dir, dtype):
    """A Ray task: one object, scored in a worker process with one CPU device (Ray gives each task a core)."""
    from .runtime import synchronous_cpu_dispatch, use_compilation_cache, use_cpu_cores

    use_cpu_cores(1)
    synchronous_cpu_dispatch()
    use_compilation_cache()
    return score_object(job, out_dir, dtype=dtype, progress=False)


PREFETCH = 2
"""Objects a run in this process prepares ahead of the one being scored (`run_batch`), and finished objects
that may wait for their file to be written."""


def run_batch(manifest, out_dir, *, dtype: str = "float32", ray_address: str | None = None,
              ray_workers: int | None = None, progress: bool = True, prefetch: int = PREFETCH) -> dict:
    """Score every row of ``manifest`` into ``out_dir`` (see the module docstring); returns the run record
    (also written to ``out_dir/run.json``), whose ``failed`` count says whether any row failed.

    ``ray_address``: ``None`` scores in this process, one object after another over every local device, while
    a host thread prepares the next ``prefetch`` objects (`prepare_object`: load, bake, sample) and another
    writes the finished ones; ``"local"`` starts a local Ray cluster with ``ray_workers`` CPUs (default: all);
    anything else is the address of a running cluster (``ray.init(address=...)``). Every object's shapes are
    padded to a few sizes (`scoring.score_tasks` with ``buckets=True``), so the run compiles a bounded number
    of programs; the record's ``compile`` counts them (`runtime.compile_counts`, this process's).

    Raises:
        JaxworkError: the manifest cannot be read, or the output folder cannot be written (an unwritable
            folder, a full disk): the files already written stay whole.
    """
    from tqdm import tqdm

    from .runtime import compile_counts

    rows = read_manifest(manifest)
    out_dir = Path(out_dir)
    _check_writable(out_dir)
    started, compiles = time.time(), compile_counts()
    summaries: dict[str, dict] = {}
    todo = []
    for row in rows:
        if isinstance(row, BadRow):
            _write_json(failure_path(out_dir, row.name), {"name": row.name, "row": row.row, "reason": row.reason})
            summaries[row.name] = {"name": row.name, "status": "failed", "reason": row.reason}
        elif stored_settings(object_path(out_dir, row.name)) == job_settings(row, dtype):
            summaries[row.name] = {"name": row.name, "status": "skipped", "reason": None}
        else:
            todo.append(row)
    bar = tqdm(total=len(todo), desc=f"scoring {len(todo)} of {len(rows)} objects", unit="object",
               disable=not progress or not todo)
    if ray_address is None:
        finished = _run_here(todo, out_dir, dtype, progress, max(1, int(prefetch)))
    else:
        finished = _run_on_ray(todo, out_dir, dtype, ray_address, ray_workers)
    try:
        for summary in finished:
            summaries[summary["name"]] = summary
            bar.set_postfix_str(summary["name"])
            bar.update()
    finally:
        bar.close()
    after = compile_counts()
    record = _run_record(manifest, out_dir, dtype, ray_address, rows, summaries, time.time() - started)
    record["compile"] = {k: after[k] - compiles[k] for k in after}
    _write_json(out_dir / "run.json", record)
    return record


def _check_writable(out_dir: Path) -> None:
    """The output folders made, a leftover temporary file of a killed run removed, and a file written and
    removed in each, or one sentence saying why not (before anything is scored)."""
    for folder in (out_dir, out_dir / "objects", out_dir / "failed"):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            for stale in folder.glob(".*.tmp"):  # `io.atomic_open`'s, of a run killed while writing
                stale.unlink(missing_ok=True)
            with tempfile.NamedTemporaryFile(dir=folder, prefix=".probe.", suffix=".tmp"):
                pass
        except OSError as e:
            raise JaxworkError(f"Cannot write to the output folder {folder} "
                               f"({e.strerror or type(e).__name__}).") from None


def _run_here(jobs, out_dir, dtype, progress, prefetch):
    """Score ``jobs`` in this process, in order: a host thread prepares up to ``prefetch`` objects ahead while
    this thread scores, and a writer thread writes the finished ones (at most ``prefetch`` waiting), so that
    the devices do not wait for the host. Yields each object's summary as its file is written."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from .runtime import compile_counts

    def prepare(job):
        try:
            return prepare_object(job, dtype)
        except JaxworkError as error:
            return error

    host = ThreadPoolExecutor(1, thread_name_prefix="jaxwork-prepare")
    writer = ThreadPoolExecutor(1, thread_name_prefix="jaxwork-write")
    queue, ahead, writes = iter(jobs), deque(), deque()
    try:
        def fill():
            while len(ahead) < prefetch:
                job = next(queue, None)
                if job is None:
                    return
                ahead.append((job, host.submit(prepare, job)))

        fill()
        while ahead:
            job, future = ahead.popleft()
            start = time.perf_counter()
            prepared = future.result()
            waited = time.perf_counter() - start
            fill()
            if isinstance(prepared, JaxworkError):
                writes.append(writer.submit(_failure, job, job_settings(job, dtype), prepared, out_dir, {}))
            else:
                before = compile_counts()["programs"]
                try:
                    results = _score_prepared(prepared, dtype, progress)
                except JaxworkError as error:
                    writes.append(writer.submit(_failure, job, prepared.settings, error, out_dir, prepared.timings))
                else:
                    writes.append(writer.submit(_write_object, prepared, results, out_dir, waited=waited,
                                                compiles=compile_counts()["programs"] - before))
            while writes and (writes[0].done() or len(writes) > prefetch):
                yield writes.popleft().result()  # a write's error ends the run
        while writes:
            yield writes.popleft().result()
    finally:
        host.shutdown(wait=True, cancel_futures=True)
        writer.shutdown(wait=True)  # files in flight are finished (each whole or not at all)


def _run_on_ray(jobs, out_dir, dtype, address, workers):
    try:
        import ray
    except ImportError:
        raise JaxworkError("--ray needs Ray: pip install -e \".[ray]\".") from None
    if not jobs:
        return
    if not ray.is_initialized():
        env = _worker_environment(local=address == "local")
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, runtime_env={"env_vars": env})
        else:
            ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": env})
    remote = ray.remote(num_cpus=1, max_retries=0)(_ray_score)
    # The first object alone: the programs it compiles go to the compilation cache, from which the other
    # workers then load them rather than all compiling the same ones at once.
    yield ray.get(remote.remote(jobs[0], str(out_dir), dtype))
    pending = [remote.remote(job, str(out_dir), dtype) for job in jobs[1:]]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def _worker_environment(local: bool) -> dict[str, str]:
    """What a Ray worker takes from this process's environment: XLA's flags (so that its programs are this
    process's) and the compilation cache's folder (`runtime.CACHE_ENV`; on a local cluster this process's
    folder, so that every worker loads what one compiled; on another cluster only where it is set, a folder
    every node can reach, else each node keeps its own default)."""
    from .runtime import CACHE_ENV, default_cache_dir

    env = {k: os.environ[k] for k in ("XLA_FLAGS", CACHE_ENV) if k in os.environ}
    if local:
        folder = default_cache_dir()
        env[CACHE_ENV] = str(folder) if folder is not None else "off"
    return env


def _run_record(manifest, out_dir, dtype, ray_address, rows, summaries, seconds) -> dict:
    import jax

    from .version import __version__, source_commit

    def version(module):
        try:
            return __import__(module).__version__
        except ImportError:
            return None

    commit = source_commit()
    objects_ = [summaries[r.name] for r in rows]
    counts = {s: sum(o["status"] == s for o in objects_) for s in ("done", "skipped", "failed")}
    return {"manifest": str(Path(manifest).resolve()), "out": str(out_dir.resolve()), "dtype": dtype,
            "ray": ray_address, "seconds": seconds, **counts,
            "versions": {"jaxwork": __version__, "jax": jax.__version__, "numpy": np.__version__,
                         "pyarrow": version("pyarrow"), "ray": version("ray"), "python": platform.python_version()},
            "commit": commit, "devices": [str(d) for d in jax.local_devices()], "host": platform.node(),
            "pid": os.getpid(), "objects": objects_}
