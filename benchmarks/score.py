"""End-to-end scoring: `jaxwork.score` (batched JAX) against `reference.reference_score` (one grasp at a time).

    python benchmarks/score.py [--json] [--grasps 1000] [--perturbations 20] [--reference-grasps 20]
                               [--objects plastic_cup cup] [--models ellipsoid linearized] [--dtype float32]
                               [--memory-check 100000]

For each object (the paper's ``plastic_cup`` from ../shared/data and the built-in ``cup``), ``--grasps``
antipodal grasps (`sample_grasps`, seed 0) are scored with ``--perturbations`` pose perturbations for the
lifting task (one pose) and the lifting-and-rotation task (three poses), per friction model. One evaluation is
one grasp × one perturbation × one task pose. JAX: a warm-up call on the first 200 grasps compiles the chunk
shapes (``compile_s`` is its time, compilation and a fifth of the work), then the full call is timed
``--repeats`` times (default 5; every time in ``runs_s``), median -> ``evaluations_per_s``
(wall clock, everything a user waits for: perturbation, contact, friction, fit, solve, work, reduction and
the host loop over chunks).

Reference: `reference.reference_score` (Embree patches, numpy friction and fit, HiGHS LP with the paper's
M = 256 hyperplanes, numpy metrics) on the first ``--reference-grasps`` grasps with the same perturbation
twists, timed once -> ``reference_evaluations_per_s``; ``speedup`` is the ratio. ``spearman_q_w`` (and
``_q_f``) rank-correlate JAX and reference qualities on that subset; ``q_r_agreement`` is the fraction of
subset grasps with equal q_r. ``mean_stiffness_best10_*`` is the mean stiffness at the nominal contacts of the
ten best grasps under each metric (all grasps), ``spearman_q_f_vs_q_w`` how alike the two rankings are.
``best10_q_w`` and ``q_w_ranking_sha1`` (the ten best grasps by q_w, and a digest of the whole ranking) tell
whether two code versions rank the same grasps alike on the same seeds.
``peak_rss_mb`` is the process's peak resident memory after the record.

``--memory-check N`` also scores N grasp-perturbations (N / K grasps, lift) in a fresh subprocess and records
its peak RSS. The last line with --json is one JSON object.
"""

from __future__ import annotations

import argparse
import hashlib
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import spearmanr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, code_version, emit, environment, use_device  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork import reference  # noqa: E402
from jaxwork.gripper import sample_perturbations  # noqa: E402
from jaxwork.limit_surface import ellipsoid_directions  # noqa: E402
from jaxwork.scoring import ROTATION_STD, TRANSLATION_STD  # noqa: E402


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (all configurations before it included)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def load(name: str):
    return jw.cup() if name == "cup" else jw.paper_object(name)


def reference_run(obj, grasps, tangents, task, model_directions):
    poses = np.asarray(grasps.T_object_gripper.as_matrix(), np.float64)
    widths = np.asarray(grasps.width, np.float64)
    start = time.perf_counter()
    ref = reference.reference_score(obj, poses, widths, tangents, task.disturbances(obj.mass), jw.ParallelJawGripper(),
                                    friction=0.5, directions=model_directions)
    return ref, time.perf_counter() - start


def memory_check(count: int, perturbations: int) -> dict:
    """Peak RSS of a fresh process that scores ``count`` grasp-perturbations of the built-in cup."""
    code = f"""
import time, jax
import jaxwork as jw
jw.runtime.use_cpu_cores()
jw.runtime.synchronous_cpu_dispatch()
cup = jw.cup()
grasps = jw.sample_grasps(cup, {max(1, count // max(perturbations, 1))}, seed=0)
start = time.perf_counter()
s = jw.score(cup, grasps, "lift", num_perturbations={perturbations}, progress=False)
s.q_w.block_until_ready()
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the parent across fork and exec.
hwm = [line for line in open("/proc/self/status") if line.startswith("VmHWM")][0].split()[1]
print(grasps.width.shape[0] * {perturbations}, time.perf_counter() - start, int(hwm) / 1024.0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    return {"grasp_perturbations": int(out[0]), "seconds": float(out[1]), "peak_rss_mb": float(out[2])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--grasps", type=int, default=1000)
    parser.add_argument("--perturbations", type=int, default=20)
    parser.add_argument("--reference-grasps", type=int, default=20)
    parser.add_argument("--objects", nargs="+", default=["plastic_cup", "cup"])
    parser.add_argument("--models", nargs="+", default=["ellipsoid", "linearized"])
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--chunk-size", type=int, default=1024)
    parser.add_argument("--memory-check", type=int, default=0)
    add_device_argument(parser)
    args = parser.parse_args()
    use_device(args.device)
    jw.runtime.synchronous_cpu_dispatch()  # jaxlib 0.10 CPU: see jaxwork.runtime
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = jnp.dtype(args.dtype)

    directions = np.asarray(ellipsoid_directions(256, dtype=jnp.float32), np.float64)
    tangents = sample_perturbations(jax.random.key(0), args.perturbations, TRANSLATION_STD, ROTATION_STD, dtype)
    tasks = [jw.Task.lift(), jw.Task.lift_and_rotate()]
    records = []
    for name in args.objects:
        obj = load(name)
        grasps = jw.sample_grasps(obj, args.grasps, seed=0, dtype=dtype)
        n = grasps.width.shape[0]
        subset = jax.tree.map(lambda x: x[:args.reference_grasps], grasps)
        # The warm-up compiles what the timed runs use: 200 grasps make chunks of the same shape as 1,000, and
        # most of the second-pass batch sizes (powers of two) of the solver.
        warm = jax.tree.map(lambda x: x[:200], grasps)
        for task in tasks:
            log(f"{name} {task.name}: reference on {args.reference_grasps} grasps")
            ref, ref_s = reference_run(obj, subset, np.asarray(tangents, np.float64), task, directions)
            ref_evals = subset.width.shape[0] * args.perturbations * task.num_poses
            for model in args.models:
                options = jw.SolverOptions(model=model)
                kwargs = dict(num_perturbations=args.perturbations, solver_options=options, seed=0,
                              chunk_size=args.chunk_size, progress=False)
                start = time.perf_counter()
                jw.score(obj, warm, task, **kwargs).q_w.block_until_ready()
                compile_s = time.perf_counter() - start
                runs = []
                for _ in range(args.repeats):
                    start = time.perf_counter()
                    scores = jw.score(obj, grasps, task, **kwargs)
                    scores.q_w.block_until_ready()
                    runs.append(time.perf_counter() - start)
                run_s = statistics.median(runs)
                log(f"{name} {task.name} {model}: runs {[round(r, 2) for r in runs]} s")
                evals = n * args.perturbations * task.num_poses
                k = subset.width.shape[0]
                q = {m: np.asarray(getattr(scores, m), np.float64)[:k] for m in ("q_r", "q_f", "q_w")}
                stiffness = np.asarray(scores.contact_stiffness, np.float64)
                record = {
                    "object": name, "task": task.name, "batch_size": n, "perturbations": args.perturbations,
                    "poses": task.num_poses, "dtype": args.dtype, "model": model,
                    "evaluations_per_s": evals / run_s,
                    "reference_evaluations_per_s": ref_evals / ref_s,
                    "speedup": (evals / run_s) / (ref_evals / ref_s),
                    "spearman_q_w": float(spearmanr(q["q_w"], ref.q_w).statistic),
                    "spearman_q_f": float(spearmanr(q["q_f"], ref.q_f).statistic),
                    "q_r_agreement": float(np.mean(np.abs(q["q_r"] - ref.q_r) < 1e-6)),
                    "reference_grasps": k, "reference_model": "linearized LP M=256 (HiGHS)",
                    "compile_s": compile_s, "run_s": run_s, "runs_s": runs, "reference_s": ref_s,
                    "resisted_fraction": float(np.mean(np.asarray(scores.resisted))),
                    # What the metrics prefer (all n grasps): stiffness at the nominal contacts of the ten best.
                    **{f"mean_stiffness_best10_{m}": float(stiffness[scores.best(m, 10)].mean())
                       for m in ("q_r", "q_f", "q_w")},
                    "mean_stiffness_all": float(stiffness.mean()),
                    "spearman_q_f_vs_q_w": float(spearmanr(np.asarray(scores.q_f), np.asarray(scores.q_w)).statistic),
                    # The q_w ranking of all n grasps (ties broken as `Scores.best` does), to compare code versions.
                    "best10_q_w": [int(i) for i in scores.best("q_w", 10)],
                    "q_w_ranking_sha1": hashlib.sha1(scores.best("q_w", n).astype(np.int64).tobytes()).hexdigest(),
                    "peak_rss_mb": peak_rss_mb(), "device": jax.devices()[0].platform,
                }
                records.append(record)
                log("  " + "  ".join(f"{a}={b:.4g}" if isinstance(b, float) else f"{a}={b}" for a, b in record.items()))
    result = {"benchmark": "score", "environment": {**environment(), **code_version()}, "records": records}
    if args.memory_check:
        log(f"memory check: {args.memory_check} grasp-perturbations in a fresh process")
        result["memory_check"] = memory_check(args.memory_check, args.perturbations)
    emit(result, args.json)


if __name__ == "__main__":
    main()
