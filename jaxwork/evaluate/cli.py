"""The command line of `jaxwork.evaluate`::

    python -m jaxwork.evaluate [DATASET] [--json] [--folds 5] [--seed 0] [--perturbations 20] [--roc FILE.png]
                               [--max-force N] [--no-progress] [--write-scores | --from-scores] [--keep-unsettled]

scores every trial of the dataset folder (default `DEFAULT_DATASET`), prints per arm the balanced accuracies,
the ROC AUCs, the failure mix and the paired differences against q_r and q_w (markdown) and, with ``--json``,
one JSON object as its last line (`report`). ``--write-scores`` also stores the scores in
``DATASET/scores.parquet`` (`stored.write_scores`); ``--from-scores`` reads them from there instead of scoring,
and imports no JAX. Bad input ends in one sentence on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from ..arguments import OneLineParser, int_at_least, non_negative_int, output_path
from ..errors import JaxworkError
from .dataset import DEFAULT_DATASET, DEFAULT_SQUEEZE_FORCE, PREDICTORS, Dataset, load_dataset
from .statistics import BOOTSTRAP_RESAMPLES
from .stored import SCORES_FILE, provenance, read_scores, write_scores
from .tables import (
    REFERENCES,
    evaluation,
    format_differences,
    format_failures,
    format_table,
    plot_roc,
)


def _parser() -> argparse.ArgumentParser:
    at_least_two = int_at_least(2)

    parser = OneLineParser(
        prog="python -m jaxwork.evaluate",
        description="Balanced accuracy of q_r, q_f, q_w against grasp outcomes (the paper's Table I).")
    parser.add_argument("dataset", nargs="?", help=f"dataset folder (default: {DEFAULT_DATASET})")
    parser.add_argument("--json", action="store_true", help="also print the results as one JSON object, last")
    parser.add_argument("--folds", type=at_least_two, default=5, help="cross-validation folds (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="fold, bootstrap and perturbation seed (default 0)")
    parser.add_argument("--perturbations", type=non_negative_int, default=None,
                        help="pose perturbations K (default: the paper's 20, jaxwork.gripper.DEFAULT_PERTURBATIONS)")
    parser.add_argument("--max-force", type=float, default=None,
                        help="the scoring gripper's force limit per jaw (N); default each trial's squeeze force")
    parser.add_argument("--roc", help="write the ROC curves to this .png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    stored = parser.add_mutually_exclusive_group()
    stored.add_argument("--write-scores", action="store_true",
                        help=f"store every trial's scores in DATASET/{SCORES_FILE}")
    stored.add_argument("--from-scores", action="store_true",
                        help=f"recompute the tables from DATASET/{SCORES_FILE} (no scoring, no JAX)")
    parser.add_argument("--keep-unsettled", action="store_true",
                        help="judge trials whose squeeze never settled too (default: leave them out)")
    return parser


def _json_safe(value):
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return None if isinstance(value, float) and not math.isfinite(value) else value


def report(dataset: Dataset, scores: dict, records: list[dict], differences: list[dict], *, folds: int, seed: int,
           keep_unsettled: bool, scored_by: dict) -> dict:
    """The ``--json`` object: the dataset and how it was judged, then per arm its records and differences.

    ``{"dataset", "trials", "successes", "skipped", "unsettled", "unsettled_rule" ("left out" or "kept"),
    "scores": {"version", "commit", "settings"}, "folds", "seed", "resamples", "predictors", "references",
    "floor_arm" (the arm squeezing at the fixed 20 N, or null), "arms": [{"arm", "squeeze_force", "cells",
    "objects", "tasks" (lists of `table` records), "pooled" (a record), "loo" (the per-object records),
    "loo_all" (a record or null), "differences" (rows of `differences`)}]}``."""
    labels, settled = dataset.labels(), dataset.settled()
    arms = []
    for arm in dict.fromkeys(r["arm"] for r in records):
        mine = [r for r in records if r["arm"] == arm]
        loo = [r for r in mine if r["kind"] == "loo"]
        arms.append({"arm": arm, "squeeze_force": mine[0]["squeeze_force"],
                     "cells": [r for r in mine if r["kind"] == "cell"],
                     "objects": [r for r in mine if r["kind"] == "object"],
                     "tasks": [r for r in mine if r["kind"] == "task"],
                     "pooled": next(r for r in mine if r["kind"] in ("all", "arm")),
                     "loo": [r for r in loo if r["object"] is not None],
                     "loo_all": next((r for r in loo if r["object"] is None), None),
                     "differences": [d for d in differences if d["arm"] == arm]})
    floor = next((a["arm"] for a in arms if a["squeeze_force"] == DEFAULT_SQUEEZE_FORCE), None)
    judged = labels if keep_unsettled else labels[settled]
    return _json_safe({
        "dataset": str(dataset.path), "trials": int(len(judged)), "successes": int(judged.sum()),
        "skipped": dataset.skipped, "unsettled": int((~settled).sum()),
        "unsettled_rule": "kept" if keep_unsettled else "left out", "scores": scored_by, "folds": folds,
        "seed": seed, "resamples": BOOTSTRAP_RESAMPLES,
        "predictors": [p for p in PREDICTORS if records and p in records[0]],
        "references": list(REFERENCES), "floor_arm": floor, "arms": arms})


def _print_tables(records: list[dict], differences: list[dict]) -> None:
    for arm in dict.fromkeys(r["arm"] for r in records):
        mine = [r for r in records if r["arm"] == arm]
        force = mine[0]["squeeze_force"]
        named = f" ({force:g} N)" if force is not None and arm != f"{force:g} N" else ""
        print(f"\n### arm {arm}{named}\n\nbalanced accuracy (95 % interval over planned grasps):\n")
        print(format_table(mine))
        print("\nROC AUC:\n")
        print(format_table(mine, measure="auc"))
        print("\nfailure mix:\n")
        print(format_failures(mine))
        rows = [d for d in differences if d["arm"] == arm]
        if rows:
            print("\npaired bootstrap differences (predictor − reference, 95 % interval over planned grasps):\n")
            print(format_differences(rows))


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.from_scores and (args.perturbations is not None or args.max_force is not None):
            raise JaxworkError("--from-scores reads the stored scores; --perturbations and --max-force only apply "
                               "when scoring.")
        if args.roc is not None:
            output_path(args.roc, (".png",), "ROC figure")
        start = time.perf_counter()
        dataset = load_dataset(args.dataset, objects=not args.from_scores)
        labels, settled = dataset.labels(), dataset.settled()
        rule = "judged too" if args.keep_unsettled else "left out of every accuracy"
        print(f"{dataset.path}: {len(dataset)} trials ({int(labels.sum())} successes) on "
              f"{len({row['object'] for row in dataset.rows})} objects, {dataset.skipped} skipped for simulation "
              f"errors, {int((~settled).sum())} unsettled ({rule}); {args.folds}-fold cross-validated thresholds")
        if args.from_scores:
            scores, meta = read_scores(dataset)
            scored_by = {"version": meta.get("version"), "commit": meta.get("commit"),
                         "settings": meta.get("settings", {})}
            print(f"scores from {dataset.path / SCORES_FILE} (jaxwork {scored_by['version']}, commit "
                  f"{scored_by['commit']}; {scored_by['settings']})")
        else:
            from ..gripper import DEFAULT_PERTURBATIONS
            from .dataset import score_dataset

            perturbations = DEFAULT_PERTURBATIONS if args.perturbations is None else args.perturbations
            settings = {"perturbations": perturbations, "seed": args.seed, "max_force": args.max_force}
            scores = score_dataset(dataset, num_perturbations=perturbations, seed=args.seed,
                                   max_force=args.max_force, progress=not args.no_progress)
            scored_by = {**provenance(), "settings": settings}
            print(f"scored with {perturbations} perturbations (jaxwork {scored_by['version']}, commit "
                  f"{scored_by['commit']})")
            if args.write_scores:
                print(f"wrote {write_scores(dataset, scores, settings)}")
        records, differences = evaluation(dataset, scores, folds=args.folds, seed=args.seed,
                                          keep_unsettled=args.keep_unsettled)
        _print_tables(records, differences)
        if args.roc is not None:
            plot_roc(dataset, scores, args.roc)
            print(f"\nwrote {args.roc}")
        print(f"\n{time.perf_counter() - start:.0f} s in all")
        if args.json:
            print(json.dumps(report(dataset, scores, records, differences, folds=args.folds, seed=args.seed,
                                    keep_unsettled=args.keep_unsettled, scored_by=scored_by)))
        return 0
    except JaxworkError as error:
        print(f"jaxwork.evaluate: error: {error}", file=sys.stderr)
        return 2
