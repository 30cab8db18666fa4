"""`jaxwork batch` over many varied objects: where each object's time goes, how many programs compile, and the
rate in objects per hour and evaluations per second, cold and warm, in this process and through Ray, beside
`benchmarks/score.py`'s one-object lift-rotate rate measured in the same run.

    python benchmarks/batch.py [--json] [--objects 8] [--grasps 500] [--perturbations 20] [--task lift-rotate]
                               [--workers 2] [--runs local_cold local_warm cli_warm ray_cold ray_warm]
                               [--breakdown-grasps 100 2000] [--seed 0] [--no-ray]

The lead's run (on quiet cores; about 6 M evaluations per run, so budget an hour or more on 2 cores):

    python benchmarks/batch.py --json --objects 200 --grasps 500 --perturbations 20 --task lift-rotate

Objects (`varied_objects`, from ``--seed``): procedural cups, tubs, bottles and boxes of random sizes, wall
thicknesses, mesh resolutions (so triangle counts differ from object to object) and random stiffness maps
(10–120 points, 400–8000 N/m, log-uniform), random masses, plus the paper's meshes and maps from
../shared/data/paper-objects where present, written as mesh and map files into a fresh folder with one
manifest (every row ``--grasps`` grasps, ``--perturbations`` perturbations, ``--task``, its own seed).

Runs (``--runs``), each into a fresh output folder; evaluations = grasps × perturbations × task poses:

* ``local_cold``: `batch.run_batch` in this process with an empty persistent compilation cache (its own
  ``JAXWORK_CACHE`` folder) and nothing compiled yet: every program it needs compiles;
* ``local_warm``: the same again in this process (its programs in memory);
* ``cli_warm``: ``jaxwork batch`` in a fresh process over the same cache: a later run, served by the cache;
* ``ray_cold``, ``ray_warm``: through a local Ray cluster of ``--workers`` CPUs (one CPU device each), first
  with fresh workers and a second empty cache, then again with the same (warm) workers.

Per run: seconds, objects per hour, evaluations per second, programs compiled and loaded from the cache
(`runtime.compile_counts`; for Ray the sum of what each worker reported per object), and the breakdown: each
stage's seconds (`batch.STAGES`: load, stiffness, bake, sample, setup, hits, device, transfer, write, and
``waited``, the scoring thread's wait for its next object) summed over objects and as a share of the run's
wall time (host stages overlap the device's in this process, so shares can sum past 1), and the ratio of
sampling time to scoring time (hits + device + transfer) of the same grasps.

``breakdown``: the same per-object stages for two objects of each ``--breakdown-grasps`` size (small and large),
scored in this process after the runs (warm), per object. ``score_rate``: `score_tasks` on the paper's plastic
cup (the built-in cup without the shared data) for ``--task`` with ``--grasps`` grasps, compiled first, then
the median of 3 timed calls: the one-object rate `benchmarks/score.py` reports. The last line with --json is
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from _common import add_device_argument, code_version, emit, environment, use_device  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork import batch  # noqa: E402
from jaxwork.objects import thin_cup_mesh  # noqa: E402
from jaxwork.runtime import CACHE_ENV, compile_counts, use_compilation_cache  # noqa: E402

PAPER = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "paper-objects"
RUNS = ("local_cold", "local_warm", "cli_warm", "ray_cold", "ray_warm")


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------------------
# The objects


def _bottle_mesh(rng) -> trimesh.Trimesh:
    radius = rng.uniform(0.022, 0.037)
    height = rng.uniform(0.14, 0.22)
    shoulder = rng.uniform(0.55, 0.75) * height
    neck_radius, neck = rng.uniform(0.01, 0.016), rng.uniform(0.02, 0.03)
    u = np.linspace(0.0, 1.0, int(rng.integers(8, 16)))
    top = height - neck
    profile = np.concatenate([
        np.linspace([0.0, 0.0], [radius, 0.0], 5)[:-1],
        np.linspace([radius, 0.0], [radius, shoulder], int(rng.integers(10, 30)))[:-1],
        np.stack([neck_radius + (radius - neck_radius) * (1 + np.cos(np.pi * u)) / 2,
                  shoulder + (top - shoulder) * u], axis=1)[:-1],
        np.linspace([neck_radius, top], [neck_radius, height], 4)[:-1],
        np.linspace([neck_radius, height], [0.0, height], 4),
    ])
    return trimesh.creation.revolve(profile, sections=int(rng.integers(24, 72)))


def _box_mesh(rng) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=[rng.uniform(0.03, 0.075), rng.uniform(0.03, 0.075), rng.uniform(0.05, 0.12)])
    for _ in range(int(rng.integers(3, 6))):
        mesh = mesh.subdivide()
    return mesh


def _shell_mesh(rng, tub: bool) -> trimesh.Trimesh:
    height = rng.uniform(0.05, 0.08) if tub else rng.uniform(0.07, 0.15)
    r_base = rng.uniform(0.03, 0.037) if tub else rng.uniform(0.022, 0.033)
    r_rim = min(0.04, r_base + rng.uniform(0.0, 0.008))
    return thin_cup_mesh(0.0, height, r_base, r_rim, rng.uniform(0.0004, 0.001), fillet=0.003,
                         sections=int(rng.integers(24, 72)))


def _random_map(mesh: trimesh.Trimesh, rng) -> jw.StiffnessMap:
    count = int(rng.integers(10, 121))
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=int(rng.integers(1 << 31)))
    return jw.StiffnessMap.from_points(points, np.exp(rng.uniform(np.log(400.0), np.log(8000.0), count)))


def varied_objects(folder: Path, count: int, seed: int = 0) -> list[dict]:
    """``count`` objects written into ``folder`` as ``NAME.obj`` and ``NAME.json`` (mesh and stiffness map),
    as manifest rows (mesh, stiffness, name, mass): the paper's three objects first where the shared data
    has them, then procedural cups, tubs, bottles and boxes in turn, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    rows = []
    for name in ("plastic_cup", "shampoo", "box"):
        mesh, stiffness = PAPER / "meshes" / f"{name}.obj", PAPER / "stiffness_maps" / f"{name}.json"
        if len(rows) < count and mesh.is_file() and stiffness.is_file():
            rows.append({"mesh": str(mesh), "stiffness": str(stiffness), "name": f"paper_{name}",
                         "mass": jw.objects.PAPER_MASSES[name]})
    makers = {"cup": lambda: _shell_mesh(rng, tub=False), "tub": lambda: _shell_mesh(rng, tub=True),
              "bottle": lambda: _bottle_mesh(rng), "box": lambda: _box_mesh(rng)}
    kinds = list(makers)
    i = 0
    while len(rows) < count:
        kind = kinds[i % len(kinds)]
        mesh = makers[kind]()
        name = f"{kind}{i:04d}"
        path, stiffness = folder / f"{name}.obj", folder / f"{name}.json"
        mesh.export(path)
        jw.stiffness.write_stiffness_json(_random_map(mesh, rng), stiffness)
        rows.append({"mesh": str(path), "stiffness": str(stiffness), "name": name,
                     "mass": round(float(rng.uniform(0.05, 0.4)), 3)})
        i += 1
    return rows


def write_manifest(path: Path, rows: list[dict], grasps: int, perturbations: int, task: str) -> Path:
    path.write_text("".join(json.dumps({**r, "grasps": grasps, "perturbations": perturbations, "tasks": task,
                                        "seed": i}) + "\n" for i, r in enumerate(rows)))
    return path


# ---------------------------------------------------------------------------------------------------------
# Measuring


def breakdown(objects: list[dict], seconds: float) -> dict:
    """Each stage's seconds summed over the objects, and as a share of the run's ``seconds``; sampling over
    scoring (hits + device + transfer) of the same grasps."""
    stages = (*batch.STAGES, "waited")
    total = {s: float(sum(o.get("timings", {}).get(s, 0.0) for o in objects)) for s in stages}
    scoring = total["hits"] + total["device"] + total["transfer"]
    return {"seconds": total, "share_of_run": {s: v / seconds for s, v in total.items()},
            "sample_over_score": total["sample"] / scoring if scoring else None}


def record_of(label: str, run: dict, seconds: float, args, compiles: dict | None) -> dict:
    done = [o for o in run["objects"] if o["status"] == "done"]
    evaluations = sum(o["evaluations"] for o in done)
    if compiles is None:  # Ray: what the workers reported, per object
        compiles = {"programs": sum(o.get("compiles", 0) for o in done)}
    return {"run": label, "objects": len(run["objects"]), "done": len(done), "failed": run["failed"],
            "grasps": args.grasps, "perturbations": args.perturbations, "task": args.task,
            "evaluations": evaluations, "seconds": seconds, "objects_per_hour": 3600 * len(done) / seconds,
            "evaluations_per_s": evaluations / seconds, "programs": compiles.get("programs"),
            "programs_from_cache": compiles.get("cache_hits"), "programs_compiled": compiles.get("compiled"),
            "compile_s": compiles.get("compile_s"), "workers": args.workers if label.startswith("ray") else None,
            "breakdown": breakdown(done, seconds)}


def score_rate(args) -> dict:
    """`score_tasks`' one-object rate, as `benchmarks/score.py` measures it (warm: compiled first)."""
    import jax.numpy as jnp

    obj = jw.paper_object("plastic_cup") if (PAPER / "meshes" / "plastic_cup.obj").is_file() else jw.cup()
    grasps = jw.sample_grasps(obj, args.grasps, seed=0, friction=0.5)
    task = jw.Task.named(args.task)

    def run():
        scores = jw.score_tasks(obj, grasps, [task], num_perturbations=args.perturbations, dtype=jnp.float32,
                                progress=False)
        scores[task.name].q_w.block_until_ready()

    start = time.perf_counter()
    run()
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(3):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    n = int(grasps.width.shape[0])
    evaluations = n * max(args.perturbations, 1) * task.num_poses
    return {"object": obj.name, "grasps": n, "task": task.name, "compile_s": compile_s,
            "runs_s": times, "evaluations_per_s": evaluations / statistics.median(times)}


def cli_run(manifest: Path, out: Path, cache: Path) -> tuple[float, dict]:
    env = {**os.environ, CACHE_ENV: str(cache), "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "jaxwork.cli", "batch", str(manifest), "--out", str(out)],
                          env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode not in (0, 1):
        raise SystemExit(f"jaxwork batch failed: {done.stderr[-2000:]}")
    return seconds, json.loads((out / "run.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--grasps", type=int, default=500)
    parser.add_argument("--perturbations", type=int, default=20)
    parser.add_argument("--task", default="lift-rotate", choices=jw.tasks.TASK_NAMES)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs", nargs="+", default=list(RUNS), choices=RUNS)
    parser.add_argument("--no-ray", action="store_true", help="leave out the Ray runs")
    parser.add_argument("--breakdown-grasps", type=int, nargs="*", default=[100, 2000])
    parser.add_argument("--seed", type=int, default=0)
    add_device_argument(parser)
    args = parser.parse_args()
    use_device(args.device)
    jw.runtime.synchronous_cpu_dispatch()
    runs = [r for r in args.runs if not (args.no_ray and r.startswith("ray"))]

    work = Path(tempfile.mkdtemp(prefix="jaxwork-batch-bench-"))
    local_cache, ray_cache = work / "cache-local", work / "cache-ray"
    # The persistent cache must be on before the first compilation; its folder is this run's own (empty).
    os.environ[CACHE_ENV] = str(local_cache)
    use_compilation_cache(local_cache)
    compile_counts()  # listening from here on
    start = time.perf_counter()
    rows = varied_objects(work, args.objects, args.seed)
    manifest = write_manifest(work / "manifest.jsonl", rows, args.grasps, args.perturbations, args.task)
    log(f"{len(rows)} objects in {work} ({time.perf_counter() - start:.1f} s to build)")

    records = []
    for label in runs:
        out = work / label
        if label.startswith("local"):
            before = compile_counts()
            start = time.perf_counter()
            run = batch.run_batch(manifest, out, progress=False)
            seconds = time.perf_counter() - start
            compiles = {k: v - before[k] for k, v in compile_counts().items()}
        elif label == "cli_warm":
            seconds, run = cli_run(manifest, out, local_cache)
            compiles = run.get("compile")
        else:
            import ray

            os.environ[CACHE_ENV] = str(ray_cache)  # the workers' own cache, empty for ray_cold
            start = time.perf_counter()
            run = batch.run_batch(manifest, out, ray_address="local", ray_workers=args.workers, progress=False)
            seconds = time.perf_counter() - start
            compiles = None
            os.environ[CACHE_ENV] = str(local_cache)
        records.append(record_of(label, run, seconds, args, compiles))
        log(f"{label}: {seconds:.1f} s, {run['done']} done, {run['failed']} failed, "
            f"{records[-1]['evaluations_per_s']:.0f} evaluations/s, {records[-1]['programs']} programs")
    if any(r.startswith("ray") for r in runs):
        import ray

        ray.shutdown()

    per_object = []
    for size in args.breakdown_grasps:
        sized = write_manifest(work / f"breakdown{size}.jsonl", rows[:2], size, args.perturbations, args.task)
        start = time.perf_counter()
        run = batch.run_batch(sized, work / f"breakdown{size}", progress=False)
        seconds = time.perf_counter() - start
        for o in run["objects"]:
            if o["status"] == "done":
                total = sum(o["timings"].values()) - o["timings"].get("waited", 0.0)
                per_object.append({"grasps_asked": size, "name": o["name"], "grasps": o["grasps"],
                                   "evaluations": o["evaluations"], "timings": o["timings"],
                                   "share": {k: v / total for k, v in o["timings"].items()} if total else None,
                                   "programs": o.get("compiles")})
        log(f"breakdown at {size} grasps: {seconds:.1f} s")
    rate = score_rate(args)
    log(f"score_tasks rate {rate['evaluations_per_s']:.0f} evaluations/s")
    for record in records:
        record["vs_score_rate"] = record["evaluations_per_s"] / rate["evaluations_per_s"]
    result = {"benchmark": "batch", "environment": {**environment(), **code_version()}, "work": str(work),
              "objects": [{k: r[k] for k in ("name", "mass")} for r in rows], "score_rate": rate,
              "breakdown": per_object, "records": records}
    emit({**result, "records": [{k: v for k, v in r.items() if k != "breakdown"} for r in records]}, False)
    if args.json:
        print(json.dumps(result, default=float))


if __name__ == "__main__":
    main()
