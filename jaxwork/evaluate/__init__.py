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
- `jaxwork.evaluate.statistics`: balanced accuracy, thresholds, folds, bootstrap, ROC (pure numpy);
- `jaxwork.evaluate.tables`: `table` (Table I), `format_table`, `format_failures`, `plot_roc`;
- `jaxwork.evaluate.cli`: ``python -m jaxwork.evaluate [DATASET] [--json] ...``, which scores every trial,
  prints the table (markdown) and, with ``--json``, one JSON object as its last line.

Every public name of those modules is importable from here (``from jaxwork.evaluate import table``).
"""

from ..tasks import TASK_NAMES as TASKS  # the task names a trial may carry; their home is `jaxwork.tasks`
from .cli import main
from .dataset import (
    BASELINES,
    DEFAULT_DATASET,
    DEFAULT_SQUEEZE_FORCE,
    DIAGNOSTICS,
    METRICS,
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
    roc_auc,
    roc_curve,
    stratified_folds,
)
from .tables import FAILURES, format_failures, format_table, plot_roc, table

__all__ = [  # sorted
    "BASELINES", "BOOTSTRAP_RESAMPLES", "DEFAULT_DATASET", "DEFAULT_SQUEEZE_FORCE", "DIAGNOSTICS", "FAILURES",
    "METRICS", "ORACLE_DATASET", "PREDICTORS", "TASKS", "VARIANTS", "Dataset", "balanced_accuracy", "best_threshold",
    "bootstrap_interval", "checked_labels", "checked_scores", "cross_validated_predictions", "format_failures",
    "format_table", "load_dataset", "main", "plot_roc", "roc_auc", "roc_curve", "score_dataset", "stratified_folds",
    "table",
]
