"""The command line of `jaxwork.evaluate`::

    python -m jaxwork.evaluate [DATASET] [--json] [--folds 5] [--seed 0] [--perturbations 20] [--roc FILE.png]
                               [--max-force N] [--no-progress]

scores every trial of the dataset folder (default `DEFAULT_DATASET`), prints the table (markdown) and the failure
mix and, with ``--json``, one JSON object as its last line. Bad input ends in one sentence on stderr and exit
status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from ..arguments import OneLineParser, int_at_least, non_negative_int, output_path
from ..errors import JaxworkError
from .dataset import DEFAULT_DATASET, load_dataset, score_dataset
from .tables import format_failures, format_table, plot_roc, table


def _parser() -> argparse.ArgumentParser:
    at_least_two = int_at_least(2)

    parser = OneLineParser(
        prog="python -m jaxwork.evaluate",
        description="Balanced accuracy of q_r, q_f, q_w against grasp outcomes (the paper's Table I).")
    parser.add_argument("dataset", nargs="?", help=f"dataset folder (default: {DEFAULT_DATASET})")
    parser.add_argument("--json", action="store_true", help="also print the results as one JSON object, last")
    parser.add_argument("--folds", type=at_least_two, default=5, help="cross-validation folds (default 5)")
    parser.add_argument("--seed", type=int, default=0, help="fold and perturbation seed (default 0)")
    parser.add_argument("--perturbations", type=non_negative_int, default=20, help="pose perturbations K (20)")
    parser.add_argument("--max-force", type=float, default=None,
                        help="the scoring gripper's force limit per jaw (N); default each trial's squeeze force")
    parser.add_argument("--settled-only", action="store_true",
                        help="leave out the trials whose squeeze did not settle (rows with settled: false)")
    parser.add_argument("--roc", help="write the ROC curves to this .png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def _json_safe(record: dict) -> dict:
    def safe(v):
        if isinstance(v, list):
            return [safe(x) for x in v]
        return None if isinstance(v, float) and not math.isfinite(v) else v

    return {k: safe(v) for k, v in record.items()}


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.roc is not None:
            output_path(args.roc, (".png",), "ROC figure")
        start = time.perf_counter()
        dataset = load_dataset(args.dataset)
        if args.settled_only:
            dataset = dataset.only_settled()
        labels = dataset.labels()
        why = "simulation errors" + (" or unsettled squeezes" if args.settled_only else "")
        print(f"{dataset.path}: {len(dataset)} trials ({int(labels.sum())} successes) on "
              f"{len(dataset.objects)} objects, {dataset.skipped} skipped for {why}; "
              f"{args.perturbations} perturbations, {args.folds}-fold cross-validated thresholds")
        scores = score_dataset(dataset, num_perturbations=args.perturbations, seed=args.seed,
                               max_force=args.max_force, progress=not args.no_progress)
        records = table(dataset, scores, folds=args.folds, seed=args.seed)
        print()
        print(format_table(records))
        print()
        print(format_failures(records))
        if args.roc is not None:
            plot_roc(dataset, scores, args.roc)
            print(f"\nwrote {args.roc}")
        print(f"\n{time.perf_counter() - start:.0f} s in all")
        if args.json:
            safe = [_json_safe(r) for r in records]
            print(json.dumps({"dataset": str(dataset.path), "table": safe,
                              "all": next(r for r in safe if r["group"] == "all"), "skipped": dataset.skipped}))
        return 0
    except JaxworkError as error:
        print(f"jaxwork.evaluate: error: {error}", file=sys.stderr)
        return 2
