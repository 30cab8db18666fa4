"""Does refinement pay? Issue 5's must-show study, on the built-in cup and the paper's objects, both tasks.

Per object: 64 antipodal grasps (seed 0) are refined for 50 steps (`jaxwork.refine`, its defaults: K = 20
fixed perturbations from the refinement stream of seed 0); the starting and refined grasps are re-scored by
`score` on fresh perturbations (seed 0's scoring stream). A pool of sampled grasps (seed 1) is scored the
same way, and:

- best of 1,024: the best q_w among the pool's first 1,024 grasps;
- equal compute: the refinement's wall time (its steps, compile excluded) buys ``N = time / (sampling + scoring
  time per grasp)`` sampled grasps (compile excluded); the best q_w among the first N of the pool, or among
  the whole pool as a lower bound on it when N is larger;
- ablation (``--ablate``): the same run without the gradient (``learning_rate=0``: exploration noise and the
  elitist selection alone), re-scored the same way: what the gradient adds;
- second opinion: the best refined grasp and the best of 1,024 re-scored on `CONFIRM_PERTURBATIONS` draws of
  another seed. Each "best" is the maximum of noisy 20-draw estimates, the pool's over 16× as many grasps, so
  it is the more inflated by the noise (winner's curse); the many-draw scores say which grasp is better;
- reference check (lift only): the slow exact pipeline (`reference.reference_score`, HiGHS LP with the
  paper's linearised friction) on the scoring perturbations for the grasps that improved most and their
  starts: does it see the same improvement?

``--replicate R`` repeats the study on other draws: starting grasps of seed ``2R``, the pool of seed ``2R + 1``,
refinement and scoring seed ``R`` (``R = 0`` is the study above), to tell a systematic miss from the noise of
one draw of 64 grasps.

Run:  python benchmarks/refine_study.py [--objects cup plastic_cup shampoo box] [--tasks lift lift-rotate]
      [--pool 2048] [--ablate lift] [--replicate R] [--skip-reference] [--json]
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
from jaxwork import reference  # noqa: E402
from jaxwork.gripper import sample_perturbations  # noqa: E402
from jaxwork.scoring import ROTATION_STD, TRANSLATION_STD  # noqa: E402

GRASPS, STEPS, PERTURBATIONS = 64, 50, 20
REPLICATE = 0  # --replicate R: the same study on other seeds (below)
REFERENCE_GRASPS = 4
CONFIRM_PERTURBATIONS, CONFIRM_SEED = 200, 1000  # the second opinion on the two best grasps


def load(name):
    return jw.cup() if name == "cup" else jw.paper_object(name)


def timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    jax.block_until_ready(jax.tree.leaves(out))
    return out, time.perf_counter() - start


def study(name: str, pool_size: int, task_names=("lift", "lift-rotate"), ablate=(),
          reference_subset=True) -> list[dict]:
    obj = load(name)
    print(f"{name}: sampling", flush=True)
    start = jw.sample_grasps(obj, GRASPS, seed=2 * REPLICATE)
    pool, sample_s = timed(jw.sample_grasps, obj, pool_size, seed=2 * REPLICATE + 1)
    tasks = [jw.Task.named(t) for t in task_names]
    records = []
    for task in tasks:
        kwargs = dict(num_perturbations=PERTURBATIONS, seed=REPLICATE, progress=False)
        warm = jax.tree.map(lambda x: x[:102], pool)  # the pool's chunk shape, so the timed run is compiled
        timed(jw.score, obj, warm, task, **kwargs)
        pool_scores, score_s = timed(jw.score, obj, pool, task, **kwargs)
        per_grasp_s = (sample_s + score_s) / pool_size

        result, refine_s = timed(jw.refine, obj, start, task, steps=STEPS, num_perturbations=PERTURBATIONS,
                                 seed=REPLICATE, progress=False)
        before, after = np.asarray(result.before.q_w, np.float64), np.asarray(result.after.q_w, np.float64)
        pool_q = np.asarray(pool_scores.q_w, np.float64)
        steps_s = STEPS * result.step_s  # median step × steps: the search's cost, compile apart
        n_equal = int(steps_s / per_grasp_s)
        best_equal = float(pool_q[:n_equal].max())
        record = {
            "object": name, "task": task.name, "replicate": REPLICATE, "grasps": int(before.size), "steps": STEPS,
            "perturbations": PERTURBATIONS, "dtype": "float32",
            "mean_q_w_before": float(before.mean()), "mean_q_w_after": float(after.mean()),
            "median_q_w_before": float(np.median(before)), "median_q_w_after": float(np.median(after)),
            "improved_fraction": float(np.mean(after > before)), "worse_fraction": float(np.mean(after < before)),
            "kept_start_fraction": float(np.mean(np.asarray(result.chosen_step) == 0)),
            "mean_q_r_before": float(np.mean(result.before.q_r)), "mean_q_r_after": float(np.mean(result.after.q_r)),
            "best_refined_q_w": float(after.max()), "best_start_q_w": float(before.max()),
            "best_of_1024_q_w": float(pool_q[:1024].max()),
            "refined_best_ge_best_of_1024": bool(after.max() >= pool_q[:1024].max()),
            "accepted_step_fraction": float(np.mean(result.accepted)),
            "step_s": result.step_s, "compile_s": result.compile_s, "refine_total_s": refine_s,
            "refine_steps_s": steps_s, "sample_and_score_s_per_grasp": per_grasp_s,
            "equal_compute_grasps": n_equal, "pool": pool_size,
            "best_of_equal_compute_q_w": best_equal,
            "equal_compute_is_lower_bound": n_equal > pool_size,
            "equal_compute_winner": ("refinement" if after.max() > best_equal and n_equal <= pool_size
                                     else "sampling" if after.max() < best_equal
                                     else "refinement (vs the whole pool, a lower bound on best-of-N)"
                                     if after.max() > best_equal else "tie"),
            "any_nan": bool(not np.all(np.isfinite(np.asarray(result.objective)))),
            "device": jax.devices()[0].device_kind,
        }
        record.update(best_by_training_objective(obj, result, task))
        record.update(second_opinion(obj, result.grasps, int(np.argmax(after)), pool, int(np.argmax(pool_q[:1024])),
                                     task))
        if task.name in ablate:
            record.update(without_gradient(obj, start, task, before))
        if task.name == "lift" and reference_subset:
            record.update(reference_check(obj, result, task))
        records.append(record)
        print("  ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()),
              flush=True)
    return records


def best_by_training_objective(obj, result, task) -> dict:
    """The selection `refine(..., candidates=1)` would make (best passing pose by the run's own objective,
    else the start), re-scored the same way: what the validation selection changes."""
    shortfall = 1.0 - np.asarray(result.objective)
    passed = np.asarray(result.collision_free)
    masked = np.where(passed, shortfall, np.inf)
    masked[0] = np.where(passed[0], masked[0], shortfall[0])  # the start is the fallback
    chosen = np.argmin(masked, axis=0)
    n = chosen.size
    poses = np.asarray(result.trajectory)[chosen, np.arange(n)]
    widths = np.asarray(result.widths)[chosen, np.arange(n)]
    import jaxlie

    grasps = jw.Grasp(jaxlie.SE3(jnp.asarray(poses, jnp.float32)), jnp.asarray(widths, jnp.float32))
    q = np.asarray(jw.score(obj, grasps, task, num_perturbations=PERTURBATIONS, seed=REPLICATE,
                            progress=False).q_w, np.float64)
    before = np.asarray(result.before.q_w, np.float64)
    return {"c1_mean_q_w_after": float(q.mean()), "c1_improved_fraction": float(np.mean(q > before)),
            "c1_worse_fraction": float(np.mean(q < before)), "c1_best_refined_q_w": float(q.max()),
            "c1_kept_start_fraction": float(np.mean(chosen == 0))}


def second_opinion(obj, refined, i, pool, j, task) -> dict:
    """The best refined grasp (``refined[i]``) and the best of 1,024 (``pool[j]``) scored on
    `CONFIRM_PERTURBATIONS` fresh draws of `CONFIRM_SEED` (neither refinement, selection nor scoring saw them)."""
    both = jax.tree.map(lambda a, b: jnp.stack([a[i], b[j]]), refined, pool)
    q = np.asarray(jw.score(obj, both, task, num_perturbations=CONFIRM_PERTURBATIONS, seed=CONFIRM_SEED,
                            progress=False).q_w, np.float64)
    return {"confirm_perturbations": CONFIRM_PERTURBATIONS, "best_refined_q_w_confirm": float(q[0]),
            "best_of_1024_q_w_confirm": float(q[1]), "refined_best_ge_best_of_1024_confirm": bool(q[0] >= q[1])}


def without_gradient(obj, start, task, before) -> dict:
    """The same refinement with ``learning_rate=0``: exploration and the elitist selection, no gradient."""
    result = jw.refine(obj, start, task, steps=STEPS, num_perturbations=PERTURBATIONS, seed=REPLICATE,
                       learning_rate=0.0, progress=False)
    q = np.asarray(result.after.q_w, np.float64)
    return {"no_gradient_mean_q_w_after": float(q.mean()), "no_gradient_improved_fraction": float(np.mean(q > before)),
            "no_gradient_worse_fraction": float(np.mean(q < before)), "no_gradient_best_refined_q_w": float(q.max())}


def reference_check(obj, result, task) -> dict:
    gain = np.asarray(result.after.q_w, np.float64) - np.asarray(result.before.q_w, np.float64)
    pick = np.argsort(-gain)[:REFERENCE_GRASPS]
    tangents = np.asarray(sample_perturbations(jax.random.key(REPLICATE), PERTURBATIONS, TRANSLATION_STD, ROTATION_STD,
                                               jnp.float32), np.float64)

    def ref(grasps):
        g = jax.tree.map(lambda x: np.asarray(x)[pick], grasps)
        return reference.reference_score(obj, _matrices(g), np.asarray(g.width, np.float64), tangents,
                                         task.disturbances(obj.mass), jw.ParallelJawGripper(), friction=0.5)

    ref_before, ref_after = ref(result.initial), ref(result.grasps)
    return {"reference_grasps": pick.tolist(),
            "jax_q_w_before": np.asarray(result.before.q_w, np.float64)[pick].tolist(),
            "jax_q_w_after": np.asarray(result.after.q_w, np.float64)[pick].tolist(),
            "reference_q_w_before": ref_before.q_w.tolist(), "reference_q_w_after": ref_after.q_w.tolist(),
            "reference_confirms": bool(np.all(ref_after.q_w >= ref_before.q_w)),
            "reference_improved": int(np.sum(ref_after.q_w > ref_before.q_w))}


def _matrices(grasps):
    import jaxlie

    return np.asarray(jaxlie.SE3(jnp.asarray(grasps.T_object_gripper.wxyz_xyz, jnp.float64)).as_matrix())


def main(argv=None):
    global STEPS, GRASPS, REPLICATE
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", nargs="+", default=["cup", "plastic_cup", "shampoo", "box"])
    parser.add_argument("--pool", type=int, default=2048, help="sampled grasps scored for the comparisons")
    parser.add_argument("--steps", type=int, default=STEPS, help="refinement steps (50; fewer for a smoke run)")
    parser.add_argument("--grasps", type=int, default=GRASPS, help="grasps refined (64; fewer for a smoke run)")
    parser.add_argument("--tasks", nargs="+", default=["lift", "lift-rotate"], choices=["lift", "lift-rotate"])
    parser.add_argument("--ablate", nargs="*", default=[], choices=["lift", "lift-rotate"],
                        help="tasks on which to rerun without the gradient (learning_rate=0)")
    parser.add_argument("--replicate", type=int, default=0,
                        help="R: starting grasps of seed 2R, the pool of seed 2R + 1, refinement and scoring seed R "
                             "(default 0: the study)")
    parser.add_argument("--skip-reference", action="store_true", help="no reference check (lift)")
    parser.add_argument("--json", action="store_true")
    _common.add_device_argument(parser)
    args = parser.parse_args(argv)
    _common.use_device(args.device)
    STEPS, GRASPS, REPLICATE = args.steps, args.grasps, args.replicate
    records = []
    for name in args.objects:
        records += study(name, args.pool, args.tasks, args.ablate, not args.skip_reference)
    _common.emit({"benchmark": "refine_study", "environment": _common.environment(),
                  "code": _common.code_version(), "records": records}, args.json)


if __name__ == "__main__":
    main()
