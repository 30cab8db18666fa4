"""How much does q_w_squeeze's balanced accuracy depend on the squeeze scale δ_0 (`metrics.SQUEEZE_SCALE`)?

On a dataset (default: the stored oracle trials), per arm: the cross-validated balanced accuracy of
``q_w_squeeze`` for each δ_0 of a grid, and a nested estimate in which each outer fold (grouped by planned
grasp, as `jaxwork.evaluate`) picks δ_0 by the inner cross-validated balanced accuracy on its training rows
only, fits the threshold there and predicts its held-out rows. The grasps are scored once; each δ_0 only
recomputes the qualities from the same outcomes.

Run:  python scripts/squeeze_scale_check.py [DATASET]     (about 2.5 minutes on 2 cores)
"""

import dataclasses
import sys

import numpy as np

import jaxwork.metrics as metrics
import jaxwork.scoring as scoring
from jaxwork import evaluate

GRID = (0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    dataset = evaluate.load_dataset(argv[0] if argv else evaluate.ORACLE_DATASET)
    scored, score_tasks = {}, scoring.score_tasks

    def score_once(obj, grasps, tasks, **options):  # the same outcomes for every δ_0
        quality = options["quality"]
        key = (obj.name, quality.forces, quality.exact, options["gripper"], tuple(t.name for t in tasks))
        if key not in scored:
            scored[key] = score_tasks(obj, grasps, tasks, **options)
        return scored[key]

    scoring.score_tasks = score_once
    default = metrics.QUALITY_VARIANTS["q_w_squeeze"]
    quality = {}
    try:  # evaluate reads the variant's spec when it scores: δ_0 swept through it, the outcomes scored once
        for scale in GRID:
            metrics.QUALITY_VARIANTS["q_w_squeeze"] = dataclasses.replace(default, squeeze_scale=scale)
            quality[scale] = evaluate.score_dataset(dataset, progress=False)["q_w_squeeze"]
    finally:
        metrics.QUALITY_VARIANTS["q_w_squeeze"], scoring.score_tasks = default, score_tasks
    labels, groups, arms = dataset.labels(), dataset.planned_grasps(), np.array(dataset.arms())
    for arm in dict.fromkeys(arms):
        rows = np.flatnonzero(arms == arm)
        y, g = labels[rows], groups[rows]

        def accuracy(scores, train=slice(None), seed=0, y=y, g=g):
            predicted = evaluate.cross_validated_predictions(scores[train], y[train], groups=g[train], seed=seed)
            return evaluate.balanced_accuracy(y[train], predicted)

        sweep = {scale: accuracy(quality[scale][rows]) for scale in GRID}
        outer = evaluate.stratified_folds(y, 5, 0, groups=g)
        predicted, chosen = np.zeros(len(rows), bool), []
        for fold in range(5):
            train, test = outer != fold, outer == fold
            best = max(GRID, key=lambda s, train=train: accuracy(quality[s][rows], train, seed=1))
            chosen.append(best)
            threshold = evaluate.best_threshold(quality[best][rows][train], y[train])
            predicted[test] = quality[best][rows][test] >= threshold
        print(f"arm {arm} ({len(rows)} trials): " + ", ".join(f"δ0 {s:g}: {a:.3f}" for s, a in sweep.items()))
        print(f"  nested (δ0 chosen on the training folds: {chosen}): {evaluate.balanced_accuracy(y, predicted):.3f}")


if __name__ == "__main__":
    main()
