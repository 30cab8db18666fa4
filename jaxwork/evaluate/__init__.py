"""How well do q_r, q_f and q_w predict grasp outcomes? The paper's Table I, on a dataset of grasp trials.

Xu et al. (ICRA 2020), "Physical experiments" and Table I: each quality metric predicts success when it is at least a
threshold, and the prediction is scored by **balanced accuracy** against the observed outcomes, the mean of
the true positive and true negative rates ("the raw accuracy normalized by the number of successful and
failed grasps"), so that a metric cannot look good by predicting the majority outcome. On 460 real grasps
(46 poses on three objects, five repeats, two tasks) the paper reports, over all vertical-lifting grasps,
q_w 74.2 %, q_f 61.5 % and q_r 50.0 %.

The paper does not say how its thresholds were chosen. Here a threshold is never fitted on the grasps it is
judged on: `cross_validated_predictions` picks it on the training folds of a stratified k-fold split (the
balanced-accuracy-maximising `best_threshold`) and applies it to the held-out fold, so the numbers estimate
how a metric would do on new grasps, not how well one number can be fitted in hindsight.

The package's modules, each one step:

- `jaxwork.evaluate.dataset`: the dataset folder's format, `load_dataset` and `score_dataset`;
- `jaxwork.evaluate.statistics`: balanced accuracy, thresholds, folds, bootstrap, paired differences, ROC
  (pure numpy);
- `jaxwork.evaluate.tables`: `table` (Table I per arm), `differences` (paired bootstrap against q_r and q_w),
  `format_table`, `format_differences`, `format_failures`, `plot_roc`;
- `jaxwork.evaluate.stored`: the scores stored with the trials (``DATASET/scores.parquet``);
- `jaxwork.evaluate.cli`: ``python -m jaxwork.evaluate [DATASET] [--json] [--write-scores | --from-scores]
  ...``, which scores every trial (or reads the stored scores), prints the tables (markdown) and, with
  ``--json``, one JSON object as its last line (`report`).

Every public name of those modules is importable from here (``from jaxwork.evaluate import table``). Nothing
here imports JAX until `score_dataset` runs, so the tables can be recomputed from stored scores without it.
"""

from ..tasks import TASK_NAMES as TASKS  # the task names a trial may carry; their home is `jaxwork.tasks`
from .cli import main, report
from .dataset import (
    BASELINES,
    DEFAULT_DATASET,
    DEFAULT_SQUEEZE_FORCE,
    DIAGNOSTICS,
    METRICS,
    OBJECT_IDENTITY,
    ORACLE_DATASET,
    PREDICTORS,
    VARIANTS,
    Dataset,
    load_dataset,
    score_dataset,
)
from .statistics import (
    BOOTSTRAP_RESAMPLES,
    balanced_accuracy,
    best_threshold,
    bootstrap_interval,
    checked_labels,
    checked_scores,
    cross_validated_predictions,
    cross_validated_rates,
    paired_difference,
    roc_auc,
    roc_curve,
    stratified_folds,
    training_rates,
)
from .stored import SCORES_FILE, provenance, read_scores, trials_digest, write_scores
from .tables import (
    FAILURES,
    REFERENCES,
    UNDEFINED,
    differences,
    evaluation,
    format_differences,
    format_failures,
    format_table,
    plot_roc,
    table,
)

__all__ = [  # sorted
    "BASELINES", "BOOTSTRAP_RESAMPLES", "DEFAULT_DATASET", "DEFAULT_SQUEEZE_FORCE", "DIAGNOSTICS", "Dataset",
    "FAILURES", "METRICS", "OBJECT_IDENTITY", "ORACLE_DATASET", "PREDICTORS", "REFERENCES", "SCORES_FILE", "TASKS",
    "UNDEFINED", "VARIANTS", "balanced_accuracy", "best_threshold", "bootstrap_interval", "checked_labels",
    "checked_scores", "cross_validated_predictions", "cross_validated_rates", "differences", "evaluation",
    "format_differences", "format_failures", "format_table", "load_dataset", "main", "paired_difference",
    "plot_roc", "provenance", "read_scores", "report", "roc_auc", "roc_curve", "score_dataset", "stratified_folds",
    "table", "training_rates", "trials_digest", "write_scores",
]
