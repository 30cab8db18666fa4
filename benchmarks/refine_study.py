"""Does refinement pay? Sample-then-refine against sampling alone, at equal wall time (issue 26's must-show).

Per object (the built-in cup and the paper's objects) and task, for each seed:

- **sample then refine** (`jaxwork.search`): sample and score a pool of ``--pool`` grasps, refine its best
  ``--top`` for ``--steps`` steps on ``--objective`` (default `search`'s, the squeeze-normalised applied-force
  work); its wall time ``T``
  (sampling, scoring, refinement steps, selection, re-scoring; compilation apart: every case is run once first,
  untimed, with the same shapes);
- **sampling alone**: `search` without refinement (``top=0``) on grasps of another seed for about the same time
  ``T``: ``N`` grasps from the rate the search's own sampling and scoring ran at; its own time is recorded
  (``time_ratio``). Both pick their best the same way, on `search`'s final draws;
- **the finalists**: the best grasp of each re-scored on `CONFIRM_PERTURBATIONS` draws of `CONFIRM_SEED` that
  neither saw (each "best" is still the maximum of noisy estimates: the many-draw scores say which grasp is
  better). Quality: the objective's ``q_w`` (`refinement.objective_quality`: by default
  ``QualitySpec(forces="applied", normalization="squeeze")``).
- **refined grasps against their starts**: the ``--top`` starts and their refined poses on the same confirm
  draws: the fractions that improve and that get worse.

For the first seed it also records the **equal-time curve** (``curve``): best quality against wall time for both
strategies. Sampling alone: the best of its first ``i`` grasps at ``i`` grasps' share of its time. Sample then
refine: the pool's best until the pool is scored, then after each refinement step (at the median step's pace) the
best of the pool and of each refined grasp's best pose so far (by the run's own objective, passing the host
checks, as ``refine(candidates=1)`` would return it), and last the grasp `search` returns, at its wall time.
Every point is re-scored on the confirm draws after the timed runs, so the curve costs no time on its own clock.

A case is ``refine_ahead`` when the finalists' difference, averaged over the seeds, is positive and larger than
its spread (the sample standard deviation over the seeds).

Run:  python benchmarks/refine_study.py [--objects cup plastic_cup shampoo box] [--tasks lift lift-rotate]
      [--seeds 0 1 2] [--pool 1024] [--top 8] [--steps 30] [--json]
The last line with --json is one JSON object with a record per object and task.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax

from jaxwork.runtime import synchronous_cpu_dispatch

synchronous_cpu_dispatch()  # jaxlib 0.10 CPU: see jaxwork.runtime

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork.refinement import OBJECTIVES, objective_quality  # noqa: E402

PERTURBATIONS = 20
CONFIRM_PERTURBATIONS, CONFIRM_SEED = 200, 1000
SAMPLING_SEED_OFFSET = 100  # sampling alone draws its grasps from seed + this, apart from the search's pool


def load(name):
    return jw.cup() if name == "cup" else jw.paper_object(name)


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    jax.block_until_ready(jax.tree.leaves(out))
    return out, time.perf_counter() - start


def confirm(obj, grasps, task, objective: str) -> np.ndarray:
    """``q_w`` of ``objective`` (`refinement.objective_quality`) on the confirm draws, float64 ``(n,)``."""
    scores = jw.score(obj, grasps, task, num_perturbations=CONFIRM_PERTURBATIONS, seed=CONFIRM_SEED,
                      progress=False, quality=objective_quality(objective))
    return np.nan_to_num(np.asarray(scores.q_w, np.float64), nan=0.0)


def sampling_alone(obj, task, budget_s: float, per_grasp_s: float, final_s: float, seed: int, args):
    """`search` without refinement (``top=0``, the same final re-scoring of the pool's best) for about
    ``budget_s`` seconds: ``N`` grasps at the search's own sampling and scoring rate, the final re-scoring (half
    the search's candidates) apart; returns the result and its wall time."""
    n = max(1, int((budget_s - final_s / 2) / per_grasp_s))
    return timed(jw.search, obj, task, pool=n, top=0, num_perturbations=PERTURBATIONS, seed=seed, progress=False,
                 objective=args.objective)


def curve(obj, task, name, result, total_s, alone, alone_s, points: int = 16) -> dict:
    """The equal-time curve (module docstring) on the confirm draws, with the quality of objective ``name``."""
    import jaxlie

    refinement = result.refinement
    pool_s = result.sample_s + result.score_s
    pool_best = jax.tree.map(lambda x: x[int(result.top[0]):int(result.top[0]) + 1], result.pool.grasps)
    q_pool = float(confirm(obj, pool_best, task, name)[0])
    objective = np.asarray(refinement.objective)  # (S + 1, k)
    passed = np.asarray(refinement.collision_free)
    masked = np.where(passed, objective, -np.inf)
    masked[0] = objective[0]
    steps = objective.shape[0] - 1
    step_s = float(refinement.step_s) if np.isfinite(refinement.step_s) else result.refine_s / max(steps, 1)
    times, best = [pool_s], [q_pool]
    for s in range(1, steps + 1):  # each grasp's best pose so far at step s
        chosen = np.argmax(masked[:s + 1], axis=0)
        k = chosen.size
        poses = np.asarray(refinement.trajectory)[chosen, np.arange(k)]
        widths = np.asarray(refinement.widths)[chosen, np.arange(k)]
        grasps = jw.Grasp(jaxlie.SE3(jnp.asarray(poses, jnp.float32)), jnp.asarray(widths, jnp.float32))
        times.append(pool_s + s * step_s)
        best.append(max(q_pool, float(confirm(obj, grasps, task, name).max())))
    times.append(total_s)  # the grasp `search` returns, after its selection and re-scoring
    best.append(float(confirm(obj, result.best, task, name)[0]))
    q_alone = np.nan_to_num(np.asarray(alone.pool.q_w, np.float64), nan=-np.inf)
    pool_alone_s = alone.sample_s + alone.score_s
    marks = np.unique(np.linspace(1, len(q_alone), points).astype(int))
    prefix_best = [int(np.argmax(q_alone[:m])) for m in marks]
    unique = sorted(set(prefix_best))
    picked = jax.tree.map(lambda x: x[jnp.asarray(unique)], alone.pool.grasps)
    confirmed = dict(zip(unique, confirm(obj, picked, task, name), strict=True))
    return {"search_s": [float(t) for t in times], "search_best": best,
            "sampling_s": [float(pool_alone_s * m / len(q_alone)) for m in marks] + [alone_s],
            "sampling_best": [float(confirmed[i]) for i in prefix_best]
            + [float(confirm(obj, alone.best, task, name)[0])],
            "search_total_s": total_s}


def one_seed(obj, task, seed: int, args, with_curve: bool = False) -> dict:
    result, total_s = timed(jw.search, obj, task, pool=args.pool, top=args.top, steps=args.steps,
                            num_perturbations=PERTURBATIONS, seed=seed, progress=False,
                            objective=args.objective)
    per_grasp_s = (result.sample_s + result.score_s) / len(result.pool)
    alone, alone_s = sampling_alone(obj, task, total_s, per_grasp_s, result.final_s, seed + SAMPLING_SEED_OFFSET,
                                    args)
    finalists = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), result.best, alone.best)
    q_refined, q_sampled = confirm(obj, finalists, task, args.objective)
    refinement = result.refinement
    starts, ends = (confirm(obj, g, task, args.objective) for g in (refinement.initial, refinement.grasps))
    return {
        "seed": seed, "search_s": total_s, "sample_s": result.sample_s, "score_s": result.score_s,
        "refine_s": result.refine_s, "steps_taken": result.steps_taken, "pool": len(result.pool),
        "final_s": result.final_s, "best_from": result.best_from, "search_best_final": result.best_quality,
        "pool_best_final": result.pool_best_quality, "sampled_alone_grasps": len(alone.pool),
        "sampled_alone_s": alone_s, "time_ratio": alone_s / total_s,
        "sampled_alone_best_final": alone.best_quality, "best_refined": float(q_refined),
        "best_sampled": float(q_sampled),
        "improved_fraction": float(np.mean(ends > starts)), "worse_fraction": float(np.mean(ends < starts)),
        "kept_start_fraction": float(np.mean(np.asarray(refinement.chosen_step) == 0)),
        **({"curve": curve(obj, task, args.objective, result, total_s, alone, alone_s)} if with_curve else {}),
    }


def study(name: str, task_name: str, args) -> dict:
    obj = load(name)
    task = jw.Task.named(task_name)
    print(f"{name}, {task_name}: compiling (an untimed first run)", flush=True)
    warm = one_seed(obj, task, args.seeds[0], args)  # compiles the search, the sampling alone and the confirm
    runs = []
    for seed in args.seeds:
        runs.append(one_seed(obj, task, seed, args, with_curve=seed == args.seeds[0]))
        print("  " + "  ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                               for k, v in runs[-1].items() if k != "curve"), flush=True)
    refined = np.array([r["best_refined"] for r in runs])
    sampled = np.array([r["best_sampled"] for r in runs])
    diff = refined - sampled
    spread = float(np.std(diff, ddof=1)) if diff.size > 1 else 0.0
    return {
        "object": name, "task": task_name, "seeds": list(args.seeds), "pool": args.pool, "top": args.top,
        "steps": args.steps, "perturbations": PERTURBATIONS, "confirm_perturbations": CONFIRM_PERTURBATIONS,
        "objective": args.objective, "quality": f"q_w of {args.objective} ({objective_quality(args.objective).name})",
        "dtype": "float32",
        "best_refined": float(refined.mean()), "best_sampled": float(sampled.mean()),
        "difference": float(diff.mean()), "difference_spread": spread,
        "refine_ahead": bool(diff.mean() > 0 and diff.mean() > spread),
        "seeds_ahead": int(np.sum(diff > 0)),
        "improved_fraction": float(np.mean([r["improved_fraction"] for r in runs])),
        "worse_fraction": float(np.mean([r["worse_fraction"] for r in runs])),
        "search_s": float(np.mean([r["search_s"] for r in runs])),
        "first_run_s": warm["search_s"], "curve": runs[0].get("curve"),
        "runs": [{k: v for k, v in r.items() if k != "curve"} for r in runs], "device": jax.devices()[0].device_kind,
    }


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=["cup", "plastic_cup", "shampoo", "box"])
    parser.add_argument("--tasks", nargs="+", default=["lift", "lift-rotate"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--pool", type=int, default=1024)
    parser.add_argument("--top", type=int, default=8)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--objective", choices=OBJECTIVES, default="squeeze_work",
                        help="what the search climbs and the confirm draws score (default squeeze_work, search's)")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--note", default="")
    args = parser.parse_args(argv)
    records = []
    for name in args.objects:
        for task_name in args.tasks:
            records.append(study(name, task_name, args))
            r = records[-1]
            print(f"{name} {task_name}: refined {r['best_refined']:.6f} sampled {r['best_sampled']:.6f} "
                  f"difference {r['difference']:.2e} ± {r['difference_spread']:.1e} ahead={r['refine_ahead']} "
                  f"improved {r['improved_fraction']:.2f} worse {r['worse_fraction']:.2f} "
                  f"search {r['search_s']:.1f} s", flush=True)
    ahead = sum(r["refine_ahead"] for r in records)
    _common.emit({"benchmark": "refine_study", "environment": _common.environment(), "code": _common.code_version(),
                  "target": "refinement ahead on at least 6 of 8 cases at equal wall time", "cases_ahead": ahead,
                  "note": args.note, "records": records}, args.json)


if __name__ == "__main__":
    main()
