"""The physics check of refinement: do refined grasps succeed more often than their starts in the oracle's trials?

For each object (acquired, in a dataset's ``objects/``) it samples starting grasps as the trial plan does (antipodal,
clear of the table, from the shell's regions in turn), refines them for each task on the object's jaxwork model
(`jaxwork.refine` on its default objective, the squeeze-normalised applied-force work, which the squeeze at the
gripper's 20 N makes right), and plans trials of both, at the 20 N of the paper's robot, each grasp executed
``repeats`` times with the same pose errors for a start and its refined grasp (paired; an error is drawn again
while either pad starts inside the wall). The trials run with `runner.run_trials`; `summarize` gives the success
rates with 95 % intervals.

A refined pose whose pads would touch the table (the jaxwork model has none) is replaced by its start, and the
rows say so (``reverted``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from ..errors import JaxworkError
from ..tasks import TASK_NAMES
from . import runner

VARIANTS = ("start", "refined")


def _copy_object(source: Path, folder: Path, name: str) -> None:
    objects = folder / "objects"
    objects.mkdir(parents=True, exist_ok=True)
    found = sorted((source / "objects").glob(f"{name}.*"))
    if not found:
        raise JaxworkError(f"No object {name!r} in {source / 'objects'}.")
    for path in found:
        if not (objects / path.name).exists():
            shutil.copyfile(path, objects / path.name)


def plan_refinement_check(folder, source, names, *, grasps: int = 16, repeats: int = 5, tasks=TASK_NAMES,
                          steps: int = 30, squeeze_force: float = 20.0, seed: int = 0,
                          progress: bool = True) -> int:
    """Plan the trials of ``grasps`` starting grasps per object of ``source`` (a dataset folder) and their
    refinements, both tasks, ``repeats`` noisy executions each, into ``folder/plan.jsonl``. Returns the count."""
    import jax.numpy as jnp
    import jaxlie

    from ..gripper import ROTATION_STD, TRANSLATION_STD, Grasp, ParallelJawGripper
    from ..refinement import refine
    from .scene import Scene

    folder, source = Path(folder), Path(source)
    if grasps < 1 or repeats < 1:
        raise JaxworkError(f"grasps and repeats must be at least 1, got {grasps} and {repeats}.")
    unknown = [t for t in tasks if t not in TASK_NAMES]
    if unknown:
        raise JaxworkError(f"Unknown tasks {unknown}; choose from {', '.join(TASK_NAMES)}.")
    gripper = ParallelJawGripper()
    noise = np.random.default_rng(seed)
    rows = []
    for name in names:
        _copy_object(source, folder, name)
        shell = runner.load_shell(folder, name)
        obj = runner.load_object_model(folder, name)
        starts = runner.plan_grasps(shell, grasps, seed, gripper)
        start_T = np.array([s[0] for s in starts])
        start_w = np.array([s[1] for s in starts])
        batch = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(start_T, jnp.float32)), jnp.asarray(start_w, jnp.float32))
        scene = Scene(shell)
        for task in tasks:
            result = refine(obj, batch, task, steps=steps, seed=seed, friction=shell.friction, progress=progress)
            refined_T = np.asarray(result.grasps.T_object_gripper.as_matrix(), np.float64)
            refined_w = np.asarray(result.grasps.width, np.float64)
            before, after = (np.asarray(s.q_w, np.float64) for s in (result.before, result.after))
            for k, (T0, w0, region) in enumerate(starts):
                T1, w1 = refined_T[k], float(refined_w[k])
                reverted = not runner.pads_clear_table(T1, w1, gripper)
                if reverted:
                    T1, w1 = T0, w0
                variants = {"start": (T0, w0, before[k]), "refined": (T1, w1, before[k] if reverted else after[k])}
                for r in range(repeats):
                    twist, executed_poses, _ = runner.draw_execution(
                        noise, [(T, width) for T, width, _ in variants.values()], (TRANSLATION_STD, ROTATION_STD),
                        scene)
                    for (variant, (T, width, quality)), executed in zip(variants.items(), executed_poses,
                                                                         strict=True):
                        rows.append({"id": f"{name}-{k:03d}-{task}-{variant}-{r}", "object": name, "task": task,
                                     "grasp": k, "region": region, "variant": variant, "repeat": r, "arm": "floor",
                                     "T_object_gripper": runner.pose_to_params(T), "width": float(width),
                                     "squeeze_force": float(squeeze_force), "force_range": None,
                                     "executed_T_object_gripper": runner.pose_to_params(executed),
                                     "execution_twist": twist.tolist(), "q_w": float(quality),
                                     "moved": bool(int(np.asarray(result.chosen_step)[k]) > 0 and not reverted),
                                     "reverted": bool(reverted)})
    path = folder / "plan.jsonl"
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)
    return len(rows)


def _rate(successes: int, trials: int) -> dict:
    from scipy.stats import binomtest

    low, high = binomtest(successes, trials).proportion_ci(0.95, method="wilson") if trials else (np.nan, np.nan)
    return {"trials": trials, "successes": successes, "rate": successes / trials if trials else float("nan"),
            "interval": [float(low), float(high)]}


def summarize(folder, *, resamples: int = 2000, seed: int = 0) -> list[dict]:
    """Success rates of starts and refined grasps per object and task (and over all), Wilson 95 % intervals, and
    the paired difference (refined − start) with a bootstrap 95 % interval over grasps (a grasp's executions and
    its two variants are resampled together). Trials whose squeeze did not settle (not lifted, no outcome:
    ``settled`` false and ``held`` None, `trials.run_trial`) are left out."""
    rows = [json.loads(line) for line in (Path(folder) / "trials.jsonl").read_text().splitlines() if line.strip()]
    rows = [r for r in rows if "success" in r and not (r.get("settled") is False and r.get("held") is None)]
    if not rows:
        raise JaxworkError(f"No finished trials in {folder}.")
    rng = np.random.default_rng(seed)
    groups = [("all", "all")] + sorted({(r["object"], r["task"]) for r in rows})
    out = []
    for name, task in groups:
        part = [r for r in rows if name in ("all", r["object"]) and task in ("all", r["task"])]
        record = {"object": name, "task": task}
        for variant in VARIANTS:
            chosen = [r for r in part if r["variant"] == variant]
            record[variant] = _rate(sum(bool(r["success"]) for r in chosen), len(chosen))
        keys = sorted({(r["object"], r["task"], r["grasp"]) for r in part})
        index = {key: i for i, key in enumerate(keys)}
        tally = np.zeros((len(keys), 2, 2))  # grasp, variant, (successes, trials)
        for r in part:
            tally[index[r["object"], r["task"], r["grasp"]], VARIANTS.index(r["variant"])] += [bool(r["success"]), 1]
        draws = rng.integers(0, len(keys), (resamples, len(keys)))
        sums = tally[draws].sum(axis=1)  # (resamples, variant, 2)
        with np.errstate(invalid="ignore", divide="ignore"):
            diffs = sums[:, 1, 0] / sums[:, 1, 1] - sums[:, 0, 0] / sums[:, 0, 1]
        record["difference"] = record["refined"]["rate"] - record["start"]["rate"]
        record["difference_interval"] = [float(np.nanpercentile(diffs, 2.5)), float(np.nanpercentile(diffs, 97.5))]
        refined = {(r["object"], r["task"], r["grasp"]): r for r in part if r["variant"] == "refined"}
        record["grasps"] = len(refined)  # moved and reverted count grasps, not trials
        record["moved"] = sum(bool(r.get("moved")) for r in refined.values())
        record["reverted"] = sum(bool(r.get("reverted")) for r in refined.values())
        out.append(record)
    return out


def format_summary(summary: list[dict]) -> str:
    """The `summarize` records as a table: success rates of starts and refined grasps, and their difference."""
    lines = [f"{'object':<12} {'task':<12} {'start':>22} {'refined':>22} {'difference (95 %)':>26} grasps moved"]
    for r in summary:
        cells = []
        for variant in VARIANTS:
            v = r[variant]
            cells.append(f"{v['successes']:>3}/{v['trials']:<3} {v['rate']:.2f} ({v['interval'][0]:.2f}-"
                         f"{v['interval'][1]:.2f})")
        low, high = r["difference_interval"]
        lines.append(f"{r['object']:<12} {r['task']:<12} {cells[0]:>22} {cells[1]:>22} "
                     f"{r['difference']:+.2f} ({low:+.2f} to {high:+.2f}) {r['moved']:>3}/{r['grasps']}")
    return "\n".join(lines)
