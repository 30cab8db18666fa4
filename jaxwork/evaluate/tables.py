"""The paper's Table I from scored trials: balanced accuracies per group, the failure mix, and ROC curves.

`table` cross-validates every predictor within each group of trials (cell, object, task, arm, all; and
leave-one-object-out), `format_table` and `format_failures` print its records as markdown, `plot_roc` draws the
ROC curves. Host side (numpy, matplotlib).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..arguments import checked_int, output_path
from ..errors import JaxworkError
from ..tasks import TASK_NAMES
from .dataset import METRICS, PREDICTORS, Dataset
from .statistics import (
    balanced_accuracy,
    best_threshold,
    bootstrap_interval,
    checked_scores,
    cross_validated_predictions,
    roc_auc,
    roc_curve,
)

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    import matplotlib.figure

FAILURES = {"dropped": ("held", False), "crushed": ("intact", False), "not_recovered": ("recovered", False),
            "spilled": ("spilled", True)}
"""The failure mix `table` counts: a failure mode -> the trial field and the value that marks it (a trial may
fail in several ways; rows without the field count in none)."""


def _cells(dataset: Dataset) -> dict[tuple[str, str], np.ndarray]:
    """(object, task) -> row indices, objects in order of appearance and tasks in `TASK_NAMES` order."""
    cells: dict[tuple[str, str], list[int]] = {}
    for i, row in enumerate(dataset.rows):
        cells.setdefault((row["object"], row["task"]), []).append(i)
    names = list(dict.fromkeys(row["object"] for row in dataset.rows))
    keys = sorted(cells, key=lambda k: (names.index(k[0]), TASK_NAMES.index(k[1])))
    return {k: np.array(cells[k], dtype=np.int64) for k in keys}



def table(dataset: Dataset, scores: dict, *, folds: int = 5, seed: int = 0) -> list[dict]:
    """Balanced accuracies of every predictor (`PREDICTORS`: the paper's q_r, q_f, q_w and the others the
    scores hold), each cross-validated (`cross_validated_predictions`) **within** a group of trials, so every
    group gets its own thresholds, as each cell of the paper's Table I; folds hold whole planned grasps
    (`Dataset.planned_grasps`), so repeats never straddle training and test.

    Groups, in this order: each (object, task) cell (``"plastic_cup/lift"``), each object (``"plastic_cup"``,
    both tasks), each task (``"lift"``, all objects), each arm when there are several (`Dataset.arms`) and
    ``"all"``; then, with several objects, **leave-one-object-out** records (kind ``"loo"``): each object's trials
    predicted by thresholds fitted on every other object's (``"loo:NAME"``), and all of those predictions
    together (``"loo:all"``). A record holds ``group``, ``kind`` (``"cell"``, ``"object"``, ``"task"``,
    ``"arm"``, ``"all"`` or ``"loo"``), ``object``, ``task`` and ``arm`` (None where pooled), ``trials``,
    ``successes``, the failure mix (a count per `FAILURES` mode), ``unsettled`` (trials whose squeeze had not
    settled when the lift began), each predictor's balanced accuracy in [0, 1] and its 95 % interval
    ``PREDICTOR_ci`` (`bootstrap_interval` over planned grasps, ``[low, high]``); a group of fewer than two
    planned grasps cannot be cross-validated and gets NaN.
    """
    checked = {}
    for metric in METRICS:
        if metric not in scores:
            raise JaxworkError(f"The scores lack {metric}.")
    for metric in _columns(scores):
        checked[metric] = checked_scores(scores[metric], len(dataset.rows))
    labels = dataset.labels()
    planned = dataset.planned_grasps()
    objects = list(dict.fromkeys(row["object"] for row in dataset.rows))
    tasks = [t for t in TASK_NAMES if any(row["task"] == t for row in dataset.rows)]
    arms = list(dict.fromkeys(dataset.arms()))
    of_object = np.array([row["object"] for row in dataset.rows])
    of_task = np.array([row["task"] for row in dataset.rows])
    of_arm = np.array(dataset.arms())

    groups = [(f"{name}/{task}", "cell", name, task, None, index) for (name, task), index in _cells(dataset).items()]
    groups += [(name, "object", name, None, None, np.flatnonzero(of_object == name)) for name in objects]
    groups += [(task, "task", None, task, None, np.flatnonzero(of_task == task)) for task in tasks]
    if len(arms) > 1:
        groups += [(f"arm:{arm}", "arm", None, None, arm, np.flatnonzero(of_arm == arm)) for arm in arms]
    groups.append(("all", "all", None, None, None, np.arange(len(labels))))

    def record_of(group, kind, name, task, arm, index, predict):
        record = {"group": group, "kind": kind, "object": name, "task": task, "arm": arm, "trials": int(len(index)),
                  "successes": int(labels[index].sum())}
        for mode, (field, value) in FAILURES.items():
            record[mode] = sum(1 for i in index if dataset.rows[i].get(field) is not None  # None: not measured
                               and bool(dataset.rows[i][field]) == value)
        record["unsettled"] = sum(1 for i in index if dataset.rows[i].get("settled") is False)
        for metric in checked:
            predicted = predict(metric)
            if predicted is None:
                record[metric], record[f"{metric}_ci"] = float("nan"), [float("nan")] * 2
                continue
            record[metric] = balanced_accuracy(labels[index], predicted)
            record[f"{metric}_ci"] = list(bootstrap_interval(labels[index], predicted, planned[index], seed=seed))
        return record

    records = []
    for group, kind, name, task, arm, index in groups:
        def within(metric, index=index):
            if len(np.unique(planned[index])) < 2:
                return None
            return cross_validated_predictions(checked[metric][index], labels[index], folds=folds, seed=seed,
                                               groups=planned[index])

        records.append(record_of(group, kind, name, task, arm, index, within))
    if len(objects) > 1:
        held_out = {metric: np.zeros(len(labels), dtype=bool) for metric in checked}
        for metric in checked:
            for name in objects:
                test = of_object == name
                threshold = best_threshold(checked[metric][~test], labels[~test])
                held_out[metric][test] = checked[metric][test] >= threshold
        for name in objects:
            index = np.flatnonzero(of_object == name)
            records.append(record_of(f"loo:{name}", "loo", name, None, None, index,
                                     lambda metric, index=index: held_out[metric][index]))
        records.append(record_of("loo:all", "loo", None, None, None, np.arange(len(labels)),
                                 lambda metric: held_out[metric]))
    return records


def _columns(scores) -> list[str]:
    """The `PREDICTORS` present in ``scores`` (a dict of columns, or a `table` record), in their order."""
    return [metric for metric in PREDICTORS if metric in scores]


def format_table(records: list[dict]) -> str:
    """A markdown table like the paper's Table I: a row per group with its trials and successes, a column per
    predictor with the balanced accuracy (and its 95 % interval where the record has one); the best of each row
    in bold (all tied ones), n/a for NaN."""
    columns = _columns(records[0]) if records else list(METRICS)
    lines = ["| group | trials | successes | " + " | ".join(columns) + " |",
             "|---|---:|---:|" + "---:|" * len(columns)]
    for record in records:
        values = [record[metric] for metric in columns]
        finite = [v for v in values if v is not None and math.isfinite(v)]
        best = max(finite) if finite else None
        cells = []
        for metric, v in zip(columns, values, strict=True):
            if v is None or not math.isfinite(v):
                cells.append("n/a")
                continue
            text = f"{v:.3f}"
            # Bold only a best that stands out: a row of equal accuracies has no winner.
            text = f"**{text}**" if best is not None and len(set(finite)) > 1 and v == best else text
            low, high = record.get(f"{metric}_ci") or (None, None)
            if low is not None and high is not None and math.isfinite(low) and math.isfinite(high):
                text += f" ({low:.2f}–{high:.2f})"
            cells.append(text)
        lines.append(f"| {record['group']} | {record['trials']} | {record['successes']} | " + " | ".join(cells)
                     + " |")
    return "\n".join(lines)


def format_failures(records: list[dict]) -> str:
    """A markdown table of each group's failure mix (`FAILURES`, a trial may count in several modes) and its
    unsettled squeezes, beside its trials and successes (records from `table`, the leave-one-out ones left out)."""
    modes = [*FAILURES, "unsettled"]
    lines = ["| group | trials | successes | " + " | ".join(mode.replace("_", " ") for mode in modes) + " |",
             "|---|---:|---:|" + "---:|" * len(modes)]
    for record in records:
        if record.get("kind") == "loo":
            continue
        lines.append(f"| {record['group']} | {record['trials']} | {record['successes']} | "
                     + " | ".join(str(record.get(mode, 0)) for mode in modes) + " |")
    return "\n".join(lines)



# ---------------------------------------------------------------------------------------------- ROC figure


def plot_roc(dataset: Dataset, scores: dict, path=None, *, dpi: int = 120) -> matplotlib.figure.Figure:
    """ROC curves of q_r, q_f and q_w over all trials (and of the `VARIANTS` and ``stiffness`` where ``scores``
    hold them), and a panel per task when there are several tasks; the AUC of each curve is in
    the legend. A panel whose trials lack a class says so instead of drawing.

    Axes carry labels ``"roc:all"`` and ``"roc:<task>"`` (`ax.get_label()`). The figure is on an Agg canvas
    (`pyplot` and the global backend are not touched); with ``path`` the PNG is written atomically.
    """
    from ..viz import METRIC_LABELS, new_figure, save_png

    dpi = checked_int(dpi, "dpi", minimum=1)
    path = None if path is None else output_path(path, what="figure")
    if any(metric not in scores for metric in METRICS):
        raise JaxworkError(f"The scores must hold {', '.join(METRICS)}.")
    drawn = [metric for metric in _columns(scores) if metric != "intact"]  # the oracle's flag is no score
    checked = {metric: checked_scores(scores[metric], len(dataset.rows)) for metric in drawn}
    labels = dataset.labels()
    of_task = np.array([row["task"] for row in dataset.rows])
    tasks = [t for t in TASK_NAMES if np.any(of_task == t)]
    panels = [("all", np.ones(len(labels), dtype=bool))]
    if len(tasks) > 1:
        panels += [(task, of_task == task) for task in tasks]

    fig = new_figure(figsize=(4.0 * len(panels), 4.0), dpi=dpi)
    colors = {"q_r": "tab:gray", "q_f": "tab:blue", "q_w": "tab:red", "q_w_applied": "tab:orange",
              "q_w_squeeze": "tab:brown", "applied_work": "tab:green", "stiffness": "tab:purple"}
    for k, (name, mask) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        ax.set_label(f"roc:{name}")
        y = labels[mask]
        ax.plot([0, 1], [0, 1], color="0.7", linestyle="--", linewidth=1, label="chance")
        if y.all() or not y.any():
            ax.text(0.5, 0.5, "needs successes and failures", ha="center", va="center", transform=ax.transAxes)
        else:
            for metric in drawn:
                fpr, tpr = roc_curve(checked[metric][mask], y)
                auc = roc_auc(checked[metric][mask], y)
                ax.plot(fpr, tpr, color=colors[metric], linewidth=1.8, linestyle="-" if metric in METRICS else "--",
                        label=f"{METRIC_LABELS.get(metric, metric)}, AUC {auc:.3f}")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.01)
        ax.set_aspect("equal")
        ax.set_xlabel("false positive rate")
        ax.set_ylabel("true positive rate")
        ax.set_title(f"{name}: {int(mask.sum())} trials, {int(y.sum())} successes", fontsize=10)
        ax.legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    if path is not None:
        save_png(fig, path, dpi)
    return fig
