"""The paper's Table I from scored trials: balanced accuracies and ROC AUCs per group, the failure mix, the
paired differences against q_r and q_w, and ROC curves.

`table` cross-validates every predictor within each group of trials of each arm (cell, object, task, the arm
pooled; and leave-one-object-out), leaving out unsettled trials and marking groups of one outcome undefined;
`differences` compares every predictor with `REFERENCES` by a paired grasp-level bootstrap (`evaluation` gives
both from one pass); `format_table`, `format_differences` and `format_failures` print them as markdown,
`plot_roc` draws the ROC curves. Host side (numpy, matplotlib); no JAX.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from ..arguments import checked_int, output_path
from ..errors import JaxworkError
from ..tasks import TASK_NAMES
from .dataset import DEFAULT_SQUEEZE_FORCE, METRICS, OBJECT_IDENTITY, PREDICTORS, Dataset
from .statistics import (
    balanced_accuracy,
    best_threshold,
    bootstrap_interval,
    checked_scores,
    cross_validated_predictions,
    cross_validated_rates,
    paired_difference,
    roc_auc,
    roc_curve,
    training_rates,
)

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    import matplotlib.figure

FAILURES = {"dropped": ("held", False), "crushed": ("intact", False), "not_recovered": ("recovered", False),
            "spilled": ("spilled", True)}
"""The failure mix `table` counts: a failure mode -> the trial field and the value that marks it (a trial may
fail in several ways; rows without the field count in none)."""


REFERENCES = ("q_r", "q_w")
"""The predictors every other one is compared with (`differences`): the paper's weakest and its own."""

UNDEFINED = "—"
"""How `format_table` prints an accuracy that is undefined (the record's ``undefined`` says why)."""


def _arm_force(rows: list[dict]) -> float | None:
    """The squeeze force (N per pad) every row of an arm shares, or None where it varies or a row plans its own
    (``force_range``)."""
    forces = {float(row.get("squeeze_force", DEFAULT_SQUEEZE_FORCE)) for row in rows}
    if len(forces) != 1 or any(row.get("force_range") for row in rows):
        return None
    return forces.pop()


def _groups(dataset: Dataset):
    """Every group of `table`, in its order, per arm: ``(arm, name prefix, groups, loo)`` with ``groups`` a list
    of (name, kind, object, task, row mask) and ``loo`` the arm's (object, row mask) pairs when it has several
    objects (else empty)."""
    rows = dataset.rows
    of_object = np.array([row["object"] for row in rows])
    of_task = np.array([row["task"] for row in rows])
    of_arm = np.array(dataset.arms())
    arms = list(dict.fromkeys(of_arm.tolist()))
    objects = list(dict.fromkeys(of_object.tolist()))
    tasks = [t for t in TASK_NAMES if np.any(of_task == t)]
    out = []
    for arm in arms:
        prefix = "" if len(arms) == 1 else f"{arm}:"
        in_arm = of_arm == arm
        names = [o for o in objects if np.any(in_arm & (of_object == o))]
        groups = [(f"{prefix}{o}/{t}", "cell", o, t, in_arm & (of_object == o) & (of_task == t))
                  for o in names for t in tasks]
        groups = [g for g in groups if g[-1].any()]
        groups += [(f"{prefix}{o}", "object", o, None, in_arm & (of_object == o)) for o in names]
        groups += [(f"{prefix}{t}", "task", None, t, in_arm & (of_task == t)) for t in tasks
                   if np.any(in_arm & (of_task == t))]
        groups.append(("all" if len(arms) == 1 else f"arm:{arm}", "all" if len(arms) == 1 else "arm", None, None,
                       in_arm))
        loo = [(o, in_arm & (of_object == o)) for o in names] if len(names) > 1 else []
        out.append((arm, prefix, groups, loo))
    return out


def _undefined(labels: np.ndarray, planned: np.ndarray, cross_validated: bool) -> str | None:
    """Why no balanced accuracy is defined for these trials, or None when one is."""
    if labels.size == 0:
        return "no judged trials"
    if labels.all():
        return "only successes: balanced accuracy needs both outcomes"
    if not labels.any():
        return "only failures: balanced accuracy needs both outcomes"
    if cross_validated and len(np.unique(planned)) < 2:
        return "one planned grasp: nothing to cross-validate a threshold on"
    return None


def evaluation(dataset: Dataset, scores: dict, *, folds: int = 5, seed: int = 0, keep_unsettled: bool = False,
               compare: bool = True) -> tuple[list[dict], list[dict]]:
    """The records of `table` and, with ``compare``, the paired differences of `differences`, from one pass
    (the cross-validated predictions are made once for both)."""
    checked = {}
    for metric in METRICS:
        if metric not in scores:
            raise JaxworkError(f"The scores lack {metric}.")
    for metric in _columns(scores):
        if metric != OBJECT_IDENTITY:
            checked[metric] = checked_scores(scores[metric], len(dataset.rows))
    columns = [*checked, OBJECT_IDENTITY]
    labels = dataset.labels()
    planned = dataset.planned_grasps()
    settled = dataset.settled()
    judged = np.ones(len(labels), dtype=bool) if keep_unsettled else settled
    of_object = np.array([row["object"] for row in dataset.rows])

    def predict_within(index):
        """Each column's held-out scores and predictions on the rows ``index``, cross-validated within them."""
        out = {}
        for metric in columns:
            if metric == OBJECT_IDENTITY:
                # Predictions from the training folds' rates; the ROC ranks by each object's rate in the group
                # (no threshold is fitted, and out-of-fold rates would rank one object's trials against
                # themselves: the folds holding more successes get lower training rates).
                rates = training_rates(of_object[index], labels[index], np.ones(len(index), dtype=bool))
                out[metric] = (rates, cross_validated_rates(of_object[index], labels[index], folds=folds,
                                                            seed=seed, groups=planned[index])[1])
            else:
                out[metric] = (checked[metric][index],
                               cross_validated_predictions(checked[metric][index], labels[index], folds=folds,
                                                           seed=seed, groups=planned[index]))
        return out

    def record_of(group, kind, arm, force, name, task, mask, predict, cross_validated):
        index = np.flatnonzero(mask & judged)
        y = labels[index]
        record = {"group": group, "kind": kind, "arm": arm, "squeeze_force": force, "object": name, "task": task,
                  "trials": int(len(index)), "successes": int(y.sum())}
        for mode, (field, value) in FAILURES.items():
            record[mode] = sum(1 for i in index if field in dataset.rows[i] and bool(dataset.rows[i][field]) == value)
        record["unsettled"] = int(np.sum(mask & ~settled))
        record["undefined"] = _undefined(y, planned[index], cross_validated)
        held_out = None if record["undefined"] else predict(index)
        for metric in columns:
            if held_out is None:
                record[metric] = record[f"{metric}_ci"] = record[f"{metric}_auc"] = None
                continue
            held_scores, predicted = held_out[metric]
            record[metric] = balanced_accuracy(y, predicted)
            record[f"{metric}_ci"] = list(bootstrap_interval(y, predicted, planned[index], seed=seed))
            record[f"{metric}_auc"] = roc_auc(held_scores, y)
        return record, index, held_out

    records, compared = [], []
    for arm, prefix, groups, loo in _groups(dataset):
        force = _arm_force([row for row, a in zip(dataset.rows, dataset.arms(), strict=True) if a == arm])
        for group, kind, name, task, mask in groups:
            record, index, held_out = record_of(group, kind, arm, force, name, task, mask, predict_within, True)
            records.append(record)
            if kind in ("all", "arm") and held_out is not None:
                compared.append((group, arm, index, held_out))
        if not loo:
            continue
        in_arm = np.any([m for _, m in loo], axis=0)
        held = {metric: (np.zeros(len(labels)), np.zeros(len(labels), dtype=bool)) for metric in columns}
        for _, mask in loo:
            test, train = mask & judged, in_arm & judged & ~mask
            if not test.any() or not train.any():
                continue
            for metric in columns:
                s = training_rates(of_object, labels, train) if metric == OBJECT_IDENTITY else checked[metric]
                threshold = best_threshold(s[train], labels[train])
                held[metric][0][test], held[metric][1][test] = s[test], s[test] >= threshold

        def held_out_on(index, held=held):
            return {metric: (held[metric][0][index], held[metric][1][index]) for metric in columns}

        for name, mask in loo:
            records.append(record_of(f"{prefix}loo:{name}", "loo", arm, force, name, None, mask, held_out_on,
                                     False)[0])
        record, index, held_out = record_of(f"{prefix}loo:all", "loo", arm, force, None, None, in_arm,
                                            held_out_on, False)
        records.append(record)
        if held_out is not None:
            compared.append((record["group"], arm, index, held_out))

    rows = []
    for group, arm, index, held_out in compared if compare else ():
        for reference in REFERENCES:
            for metric in columns:
                if metric == reference:
                    continue
                rows.append({"group": group, "arm": arm, "predictor": metric, "reference": reference,
                             **paired_difference(labels[index], held_out[metric][1], held_out[metric][0],
                                                 held_out[reference][1], held_out[reference][0], planned[index],
                                                 seed=seed)})
    return records, rows


def table(dataset: Dataset, scores: dict, *, folds: int = 5, seed: int = 0, keep_unsettled: bool = False) -> list[dict]:
    """Balanced accuracies and ROC AUCs of every predictor (`PREDICTORS`: the paper's q_r, q_f, q_w and the
    others the scores hold, and always ``object_identity``), each cross-validated (`cross_validated_predictions`)
    **within** a group of trials, so every group gets its own thresholds, as each cell of the paper's Table I;
    folds hold whole planned grasps (`Dataset.planned_grasps`), so repeats never straddle training and test.

    The arms (`Dataset.arms`: the fixed 20 N squeeze, the planned force) are different grippers and are never
    pooled. Per arm, in this order: each (object, task) cell (``"plastic_cup/lift"``), each object
    (``"plastic_cup"``, both tasks), each task (``"lift"``), the arm pooled (``"all"``); then, with several
    objects, **leave-one-object-out** records (kind ``"loo"``): each object's trials predicted by thresholds
    fitted on the arm's other objects (``"loo:NAME"``), and all of those predictions together (``"loo:all"``).
    With several arms every name starts with the arm (``"floor:plastic_cup/lift"``, ``"floor:loo:all"``) and the
    pooled record is ``"arm:floor"`` (kind ``"arm"``).

    Trials whose squeeze never settled (``"settled": false``) are left out of every accuracy (``keep_unsettled``
    keeps them) and counted in the group's ``unsettled``; they are neither successes nor failures.

    A record holds ``group``, ``kind`` (``"cell"``, ``"object"``, ``"task"``, ``"all"``, ``"arm"`` or ``"loo"``),
    ``arm`` and ``squeeze_force`` (N per pad, None where the arm plans its force), ``object`` and ``task`` (None
    where pooled), ``trials`` (judged) and ``successes``, the failure mix (a count per `FAILURES` mode),
    ``unsettled``, ``undefined`` (None, or why no accuracy is defined: one outcome class, or one planned grasp to
    cross-validate on) and per predictor its balanced accuracy in [0, 1], its 95 % interval ``PREDICTOR_ci``
    (`bootstrap_interval` over planned grasps, ``[low, high]``) and ``PREDICTOR_auc`` (`roc_auc` of the held-out
    scores: the raw score; for ``object_identity`` its object's success rate among the group's trials, a
    constant within one object, and in leave-one-object-out the other objects' pooled rate); all None where
    undefined.
    """
    return evaluation(dataset, scores, folds=folds, seed=seed, keep_unsettled=keep_unsettled, compare=False)[0]


def differences(dataset: Dataset, scores: dict, *, folds: int = 5, seed: int = 0,
                keep_unsettled: bool = False) -> list[dict]:
    """The paired grasp-level bootstrap of every predictor against each of `REFERENCES` (q_r and the paper's
    q_w), on each arm's pooled trials and on its leave-one-object-out predictions (`paired_difference`: the
    same resamples of planned grasps for both, 95 % percentile intervals, ``seed``). A row holds ``group``,
    ``arm``, ``predictor``, ``reference``, ``accuracy`` (difference of balanced accuracies of the
    cross-validated predictions, predictor − reference), ``accuracy_ci``, ``auc`` and ``auc_ci``."""
    return evaluation(dataset, scores, folds=folds, seed=seed, keep_unsettled=keep_unsettled)[1]


def _columns(scores) -> list[str]:
    """The `PREDICTORS` present in ``scores`` (a dict of columns, or a `table` record), in their order."""
    return [metric for metric in PREDICTORS if metric in scores]


def format_table(records: list[dict], measure: str = "accuracy") -> str:
    """A markdown table like the paper's Table I: a row per group with its trials and successes, a column per
    predictor with the balanced accuracy and its 95 % interval (``measure="auc"``: the ROC AUC); the best of each
    row in bold (all tied ones). An undefined value prints as `UNDEFINED` (—), and a note under the table says
    why (the record's ``undefined``); n/a for a value the record lacks."""
    if measure not in ("accuracy", "auc"):
        raise JaxworkError(f"measure must be 'accuracy' or 'auc', got {measure!r}.")
    columns = _columns(records[0]) if records else list(METRICS)
    key = (lambda metric: metric) if measure == "accuracy" else (lambda metric: f"{metric}_auc")  # noqa: E731
    lines = ["| group | trials | successes | " + " | ".join(columns) + " |",
             "|---|---:|---:|" + "---:|" * len(columns)]
    notes = []
    for record in records:
        values = [record.get(key(metric), float("nan")) for metric in columns]
        finite = [v for v in values if v is not None and math.isfinite(v)]
        best = max(finite) if finite else None
        cells = []
        for metric, v in zip(columns, values, strict=True):
            if v is None:
                cells.append(UNDEFINED)
                continue
            if not math.isfinite(v):
                cells.append("n/a")
                continue
            text = f"{v:.3f}"
            # Bold only a best that stands out: a row of equal accuracies has no winner.
            text = f"**{text}**" if best is not None and len(set(finite)) > 1 and v == best else text
            low, high = (record.get(f"{metric}_ci") or (None, None)) if measure == "accuracy" else (None, None)
            if low is not None and high is not None and math.isfinite(low) and math.isfinite(high):
                text += f" ({low:.2f}–{high:.2f})"
            cells.append(text)
        lines.append(f"| {record['group']} | {record['trials']} | {record['successes']} | " + " | ".join(cells)
                     + " |")
        if record.get("undefined"):
            notes.append(f"{UNDEFINED} {record['group']}: {record['undefined']}.")
    return "\n".join(lines + ([""] + notes if notes else []))


def format_differences(rows: list[dict]) -> str:
    """A markdown table of `differences`: per group, predictor and reference, the differences of balanced
    accuracy and of AUC (predictor − reference) with their 95 % paired bootstrap intervals."""
    lines = ["| group | predictor | reference | Δ balanced accuracy | Δ AUC |", "|---|---|---|---:|---:|"]

    def cell(value, ci):
        if value is None:
            return UNDEFINED
        return f"{value:+.3f}" + (f" ({ci[0]:+.2f} to {ci[1]:+.2f})" if ci else "")

    for row in rows:
        lines.append(f"| {row['group']} | {row['predictor']} | {row['reference']} | "
                     f"{cell(row['accuracy'], row['accuracy_ci'])} | {cell(row['auc'], row['auc_ci'])} |")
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
    """ROC curves of q_r, q_f and q_w over all trials (and of the `VARIANTS`, ``stiffness`` and ``neg_squeeze``
    where ``scores`` hold them), and a panel per task when there are several tasks; the AUC of each curve is in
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
              "q_w_squeeze": "tab:brown", "q_w_squeeze_ratio": "tab:pink", "applied_work": "tab:green",
              "stiffness": "tab:purple", "neg_squeeze": "tab:olive"}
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
