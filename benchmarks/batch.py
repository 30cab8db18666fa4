"""`jaxwork batch` against plain `score_tasks` calls on the same objects, locally and through a local Ray cluster.

    python benchmarks/batch.py [--json] [--objects 8] [--grasps 500] [--perturbations 20] [--workers 2]

The objects are the built-in cup and bottle written as mesh and stiffness files, each at ``--objects / 2``
masses (so that two geometries are compiled), scored for lifting-and-rotating (3 poses) in float32. In one
process, with one CPU device per core (`_common.use_device`):

* ``plain``: a loop of `load_object`, `sample_grasps`, `score_tasks` per object, the results kept in memory;
* ``local``: `batch.run_batch` on a manifest of the same objects, into a fresh folder (Parquet files, the
  run record);
* ``ray_cold`` and ``ray_warm``: the same through a local Ray cluster of ``--workers`` CPUs (one CPU device per
  worker), into a fresh folder each; the first run's workers start and compile, the second's are warm.

A warm-up scores the first object of each geometry first, so ``plain`` and ``local`` run warm; the overhead of
a batch run is its time over ``plain``'s. Evaluations = grasps × perturbations × task poses. The last line with
--json is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, code_version, emit, environment, use_device  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork import batch  # noqa: E402


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def manifest_rows(folder: Path, count: int, grasps: int, perturbations: int) -> list[dict]:
    rows = []
    for kind, obj in (("cup", jw.cup()), ("bottle", jw.bottle())):
        path, stiffness = folder / f"{kind}.obj", folder / f"{kind}.json"
        obj.mesh.export(path)
        jw.stiffness.write_stiffness_json(obj.stiffness, stiffness)
        for i in range(count // 2):
            rows.append({"mesh": str(path), "stiffness": str(stiffness), "name": f"{kind}{i}",
                         "mass": round(0.1 + 0.1 * i, 3),
                         "tasks": "lift-rotate", "grasps": grasps, "perturbations": perturbations, "seed": i})
    return rows


def plain(rows) -> float:
    start = time.perf_counter()
    for row in rows:
        obj = jw.load_object(row["mesh"], mass=row["mass"], stiffness=row["stiffness"], name=row["name"])
        grasps = jw.sample_grasps(obj, row["grasps"], seed=row["seed"], friction=0.5)
        scores = jw.score_tasks(obj, grasps, [jw.Task.lift_and_rotate()], num_perturbations=row["perturbations"],
                                seed=row["seed"], progress=False)
        next(iter(scores.values())).q_w.block_until_ready()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--objects", type=int, default=8)
    parser.add_argument("--grasps", type=int, default=500)
    parser.add_argument("--perturbations", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-ray", action="store_true")
    add_device_argument(parser)
    args = parser.parse_args()
    use_device(args.device)
    jw.runtime.synchronous_cpu_dispatch()

    work = Path(tempfile.mkdtemp(prefix="jaxwork-batch-bench-"))
    rows = manifest_rows(work, args.objects, args.grasps, args.perturbations)
    manifest = work / "manifest.jsonl"
    manifest.write_text("".join(json.dumps(r) + "\n" for r in rows))
    log(f"{len(rows)} objects in {work}")

    start = time.perf_counter()
    plain([r for r in rows if r["name"] in ("cup0", "bottle0")])
    warm_s = time.perf_counter() - start
    log(f"warm-up {warm_s:.1f} s")
    times = {"plain": plain(rows)}
    log(f"plain {times['plain']:.1f} s")
    start = time.perf_counter()
    local = batch.run_batch(manifest, work / "local", progress=False)
    times["local"] = time.perf_counter() - start
    log(f"local {times['local']:.1f} s")
    evaluations = sum(o["evaluations"] for o in local["objects"])
    records = []
    if not args.no_ray:
        import ray

        for label in ("ray_cold", "ray_warm"):
            start = time.perf_counter()
            run = batch.run_batch(manifest, work / label, ray_address="local", ray_workers=args.workers,
                                  progress=False)
            times[label] = time.perf_counter() - start
            log(f"{label} {times[label]:.1f} s ({run['done']} done, {run['failed']} failed)")
        ray.shutdown()
    for label, seconds in times.items():
        records.append({"run": label, "objects": len(rows), "grasps": args.grasps, "perturbations": args.perturbations,
                        "task": "lift-rotate", "evaluations": evaluations, "seconds": seconds,
                        "objects_per_hour": 3600 * len(rows) / seconds, "evaluations_per_s": evaluations / seconds,
                        "overhead_vs_plain": seconds / times["plain"] - 1,
                        "workers": args.workers if label.startswith("ray") else None})
    result = {"benchmark": "batch", "environment": {**environment(), **code_version()}, "warm_up_s": warm_s,
              "records": records}
    emit(result, args.json)


if __name__ == "__main__":
    main()
