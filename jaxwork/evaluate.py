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

A dataset is a folder:

- ``trials.jsonl``: one JSON object per line with (at least) ``object`` (a name in ``objects/``), ``task``
  (``"lift"`` or ``"lift-rotate"``), ``T_object_gripper`` (7 floats, jaxlie's ``wxyz_xyz``: the gripper pose
  in the object frame), ``width`` (opening before closing, m) and ``success`` (the label); usually also
  ``id``, ``squeeze_force`` (N per pad; the scoring gripper's maximum force, see `score_dataset`) and
  measured extras, which are kept but not used. Rows with ``"error"`` set (a
  failed simulation) are skipped and counted.
- ``objects/NAME.json``: ``{"mesh": "NAME.obj", "stiffness": "NAME.stiffness.json", "mass": kg,
  "center_of_mass": [x, y, z] or null, "friction": mu}``, paths relative to ``objects/``.

The default dataset is ``jaxwork/data/sim_trials/`` inside the package. The command line::

    python -m jaxwork.evaluate [DATASET] [--json] [--folds 5] [--seed 0] [--perturbations 20] [--roc FILE.png]
                               [--no-progress]

scores every trial, prints the table (markdown) and, with ``--json``, one JSON object as its last line.
Host side only (numpy, matplotlib) apart from the scoring itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import jax.numpy as jnp
import numpy as np

from .arguments import OneLineParser, checked_int, int_at_least, non_negative_int, output_path
from .errors import JaxworkError

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    import matplotlib.figure

DEFAULT_DATASET = Path(__file__).parent / "data" / "sim_trials"
"""The dataset `load_dataset` reads when given no path: 270 trials on three procedural cups at 20 N, before the
oracle released its cups (``held`` and ``intact`` only)."""

ORACLE_DATASET = Path(__file__).parent / "data" / "oracle_trials"
"""The second stored dataset (`python -m jaxwork.sim build`): four cups with fills resting on the bottom, both
tasks, both arms (``floor`` at 20 N and ``planned``), 15 planned grasps per object and 5 noisy executions per
grasp, task and arm, with the release (``recovered``) and the spill proxy (``spilled``)."""

METRICS = ("q_r", "q_f", "q_w")
"""The paper's quality metrics, in its column order."""

VARIANTS = ("q_w_applied", "q_w_squeeze", "applied_work")
"""Predictors beside the paper's: ``q_w_applied``, q_w over the applied-force work ``W_a``
(``score(..., work_forces="applied")``, `metrics.applied_forces`); ``q_w_squeeze``, q_w over ``W_a`` with the
squeeze normalisation (``work_normalization="squeeze"``: ``mean_k r_k exp(−δ_k / δ_0)``, `metrics`);
``applied_work``, ``1 / E[W_a]`` (1/J) over the resisted perturbations alone (less work predicts success)."""

BASELINES = ("stiffness", "intact")
"""``stiffness``: the harmonic mean of the map's stiffness at the two nominal contacts (N/m), no mechanics;
``intact``: the oracle's own ``intact`` flag of the trial (1 or 0, present when every row has it), a ceiling
rather than a predictor: it knows whether the trial crushed, and only the drops are left to guess."""

FAILURES = {"dropped": ("held", False), "crushed": ("intact", False), "not_recovered": ("recovered", False),
            "spilled": ("spilled", True)}
"""The failure mix `table` counts: a failure mode -> the trial field and the value that marks it (a trial may
fail in several ways; rows without the field count in none)."""

PREDICTORS = (*METRICS, *VARIANTS, *BASELINES)
"""Every column `table` scores, when the scores hold it (the paper's three are required)."""

DIAGNOSTICS = ("expected_work", "contact_stiffness")
DEFAULT_SQUEEZE_FORCE = 20.0  # N per pad, the 2F-85's least and the paper's grasping force

TASKS = ("lift", "lift-rotate")
"""Task names a trial may carry (`jaxwork.tasks.Task.named`)."""

_REQUIRED = ("object", "task", "T_object_gripper", "width", "success")
_TIE = 1e-12  # balanced accuracies within this are equal: they are ratios of counts, computed differently


# ---------------------------------------------------------------------------------------------- dataset


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Grasp trials and the objects they were run on.

    Attributes:
        rows: the usable trials (dicts as read, in file order; rows with ``"error"`` set are left out).
        objects: object name -> `jaxwork.objects.ObjectModel`, for every object the rows name.
        friction: object name -> friction coefficient.
        path: the dataset folder.
        skipped: how many rows were left out for an ``"error"``.
    """

    rows: list[dict]
    objects: dict
    friction: dict[str, float]
    path: Path
    skipped: int = 0

    def __len__(self) -> int:
        return len(self.rows)

    def labels(self) -> np.ndarray:
        """``success`` of every row, ``(n,)`` bool."""
        return np.array([bool(row["success"]) for row in self.rows], dtype=bool)

    def planned_grasps(self) -> np.ndarray:
        """The planned grasp of every row as an integer code ``(n,)``: rows of one object with the same planned
        pose and opening (the repeated executions of one grasp, whatever the task) share it."""
        keys = [(row["object"], tuple(row["T_object_gripper"]), row["width"]) for row in self.rows]
        codes = {key: k for k, key in enumerate(dict.fromkeys(keys))}
        return np.array([codes[key] for key in keys], dtype=np.int64)

    def arms(self) -> list[str]:
        """The arm of every row: its ``arm`` field, else its squeeze force (``"20 N"``; 20 N when absent)."""
        def arm(row):
            if row.get("arm"):
                return str(row["arm"])
            return f"{float(row.get('squeeze_force', DEFAULT_SQUEEZE_FORCE)):g} N"

        return [arm(row) for row in self.rows]


def load_dataset(path=None) -> Dataset:
    """Read the dataset folder ``path`` (default `DEFAULT_DATASET`) and load the objects its trials name.

    Every usable row is checked: the required keys (``object``, ``task``, ``T_object_gripper``, ``width``,
    ``success``), a known task, 7 finite pose numbers with a unit quaternion (it is renormalised), a positive
    width, a boolean label. Unknown keys are kept and ignored.

    Raises:
        JaxworkError: for a missing folder or ``trials.jsonl``, a malformed line (named by its number), a row
            naming an object without ``objects/NAME.json``, a bad object file, or no usable rows at all.
    """
    default = path is None
    folder = Path(DEFAULT_DATASET if default else path)
    if not folder.is_dir():
        if default:
            raise JaxworkError(f"The default dataset {folder} does not exist yet; give the folder of a dataset "
                               "of grasp trials.")
        raise JaxworkError(f"Dataset folder {folder} does not exist.")
    trials = folder / "trials.jsonl"
    if not trials.is_file():
        raise JaxworkError(f"Dataset folder {folder} has no trials.jsonl.")

    rows, skipped, first_line = [], 0, {}
    with open(trials, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            where = f"{trials}, line {number}"
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise JaxworkError(f"{where} is not valid JSON ({e.msg}).") from None
            if not isinstance(row, dict):
                raise JaxworkError(f"{where} is not a JSON object.")
            if row.get("error"):  # a failed simulation: no outcome to predict
                skipped += 1
                continue
            rows.append(_checked_row(row, where))
            first_line.setdefault(row["object"], number)
    if not rows:
        raise JaxworkError(f"{trials} has no usable trials ({skipped} skipped for errors).")

    objects, friction = {}, {}
    for name, number in first_line.items():
        objects[name], friction[name] = _load_object(folder / "objects", name, f"{trials}, line {number}")
    return Dataset(rows=rows, objects=objects, friction=friction, path=folder, skipped=skipped)


def _checked_row(row: dict, where: str) -> dict:
    missing = [key for key in _REQUIRED if key not in row]
    if missing:
        raise JaxworkError(f"{where} lacks {', '.join(missing)}.")
    if not isinstance(row["object"], str) or not row["object"]:
        raise JaxworkError(f"{where}: object must be a name, got {row['object']!r}.")
    if row["task"] not in TASKS:
        raise JaxworkError(f"{where}: unknown task {row['task']!r}; expected one of {', '.join(TASKS)}.")
    if not isinstance(row["success"], bool):
        raise JaxworkError(f"{where}: success must be true or false, got {row['success']!r}.")
    try:
        pose = np.asarray(row["T_object_gripper"], dtype=np.float64)
        width = float(row["width"])
    except (TypeError, ValueError):
        raise JaxworkError(f"{where}: T_object_gripper must be 7 numbers and width a number.") from None
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise JaxworkError(f"{where}: T_object_gripper must be 7 finite numbers (qw qx qy qz x y z).")
    norm = float(np.linalg.norm(pose[:4]))
    if abs(norm - 1) > 1e-3:  # more than rounding: not a rotation at all
        raise JaxworkError(f"{where}: the quaternion of T_object_gripper has norm {norm:.4g}, not 1.")
    if not (math.isfinite(width) and width > 0):
        raise JaxworkError(f"{where}: width must be a positive number of metres, got {row['width']!r}.")
    pose[:4] /= norm
    return {**row, "T_object_gripper": pose.tolist(), "width": width}


def _load_object(objects_dir: Path, name: str, where: str):
    from .objects import load_object

    spec_path = objects_dir / f"{name}.json"
    if not spec_path.is_file():
        raise JaxworkError(f"{where} names object {name!r}, but {spec_path} does not exist.")
    try:
        spec = json.loads(spec_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise JaxworkError(f"Object file {spec_path} is not valid JSON ({type(e).__name__}).") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("mesh"), str) or "mass" not in spec:
        raise JaxworkError(f"Object file {spec_path} must be a JSON object with a mesh file name and a mass.")
    friction = spec.get("friction", 0.5)
    if isinstance(friction, bool) or not isinstance(friction, int | float) or not friction > 0:
        raise JaxworkError(f"Object file {spec_path}: friction must be a positive number, got {friction!r}.")
    stiffness = spec.get("stiffness")
    if stiffness is not None and not isinstance(stiffness, str):
        raise JaxworkError(f"Object file {spec_path}: stiffness must be a file name or null, got {stiffness!r}.")
    obj = load_object(objects_dir / spec["mesh"], mass=spec["mass"], center_of_mass=spec.get("center_of_mass"),
                      stiffness=None if stiffness is None else objects_dir / stiffness, name=name)
    return obj, float(friction)


# ---------------------------------------------------------------------------------------------- scoring


def score_dataset(dataset: Dataset, *, num_perturbations: int = 20, seed: int = 0, dtype=jnp.float32,
                  max_force: float | None = None, progress: bool = True) -> dict[str, np.ndarray]:
    """q_r, q_f and q_w of every trial, ``{"q_r": (n,), "q_f": (n,), "q_w": (n,)}`` float64 aligned with
    ``dataset.rows``, the `VARIANTS` and `BASELINES`, and two diagnostics: ``expected_work`` (J, the mean work
    over resisted perturbations) and ``contact_stiffness`` (N/m, the same as ``stiffness``).

    Each object's distinct planned grasps (pose ``T_object_gripper``, opening, squeeze force) are scored
    once, for all the tasks its rows ask for, in one `jaxwork.score_tasks` call (contacts computed once;
    the object's friction, ``num_perturbations`` pose perturbations drawn from ``seed``, in ``dtype``);
    repeated executions of one planned grasp share its score. The gripper's ``max_force`` is, as in the
    paper (§V: "F_max is the maximal grasp force used in the experiments"), the force the trial squeezed
    with (its ``squeeze_force``, 20 N when absent): a grasp needing more cannot hold, and ``F_max`` and
    ``W_max`` normalise q_f and q_w. Give ``max_force`` (N per jaw) to score every trial with one gripper
    instead (235 N: the 2F-85's rated maximum). The gripper's least force (for ``W_a``) is 20 N, or the squeeze
    force where that is lower. A row with ``force_range`` ``[least, most]`` (N per jaw; the planned-force arm's
    gripper, `jaxwork.sim.runner.PLANNED_RANGE`) is scored with that gripper instead. The variants come from a
    second scoring with ``work_forces="applied"`` (the same perturbations, so the same contacts and verdicts),
    ``q_w_squeeze`` from its outcomes with the squeeze normalisation (`scoring.chunk_qualities`).
    """
    import jaxlie

    from .gripper import Grasp, ParallelJawGripper
    from .metrics import QUALITY_VARIANTS
    from .scoring import score_tasks
    from .tasks import Task

    if max_force is not None and not (np.isfinite(max_force) and max_force > 0):
        raise JaxworkError(f"max_force must be a positive force (N), got {max_force}.")
    out = {metric: np.full(len(dataset.rows), np.nan) for metric in (*PREDICTORS, *DIAGNOSTICS)}
    groups: dict[tuple[str, float, float], list[int]] = {}
    for i, row in enumerate(dataset.rows):
        if max_force is not None:
            low, high = min(20.0, max_force), max_force
        elif row.get("force_range"):
            low, high = map(float, row["force_range"])
        else:
            high = float(row.get("squeeze_force", DEFAULT_SQUEEZE_FORCE))
            low = min(20.0, high)
        groups.setdefault((row["object"], low, high), []).append(i)
    for (name, low, high), index in groups.items():
        keys = {i: (tuple(dataset.rows[i]["T_object_gripper"]), dataset.rows[i]["width"]) for i in index}
        unique = list(dict.fromkeys(keys.values()))
        where = {key: k for k, key in enumerate(unique)}
        tasks = [t for t in TASKS if any(dataset.rows[i]["task"] == t for i in index)]
        gripper = ParallelJawGripper(min_force=low, max_force=high)
        params = np.array([key[0] for key in unique], dtype=np.float64)
        width = np.array([key[1] for key in unique], dtype=np.float64)
        grasps = Grasp(jaxlie.SE3(jnp.asarray(params, dtype)), jnp.asarray(width, dtype))
        scored, applied = (score_tasks(dataset.objects[name], grasps, [Task.named(t) for t in tasks],
                                       friction=dataset.friction[name], gripper=gripper,
                                       num_perturbations=num_perturbations, seed=seed, dtype=dtype,
                                       progress=progress, quality=QUALITY_VARIANTS[spec])
                           for spec in ("q_w", "q_w_applied"))
        for task, scores in scored.items():
            rows = [i for i in index if dataset.rows[i]["task"] == task]
            at = np.array([where[keys[i]] for i in rows])
            for metric in METRICS:
                out[metric][rows] = np.asarray(getattr(scores, metric), np.float64)[at]
            out["q_w_applied"][rows] = np.asarray(applied[task].q_w, np.float64)[at]
            squeezed = applied[task].with_quality(QUALITY_VARIANTS["q_w_squeeze"])
            out["q_w_squeeze"][rows] = np.asarray(squeezed.q_w, np.float64)[at]
            out["applied_work"][rows] = 1.0 / np.asarray(applied[task].expected_work, np.float64)[at]
            out["expected_work"][rows] = np.asarray(scores.expected_work, np.float64)[at]
            stiffness = np.asarray(scores.contact_stiffness, np.float64)[at]
            out["contact_stiffness"][rows] = out["stiffness"][rows] = 2.0 / np.sum(1.0 / stiffness, axis=-1)
    if all("intact" in row for row in dataset.rows):
        out["intact"] = np.array([float(bool(row["intact"])) for row in dataset.rows])
    else:
        del out["intact"]
    return out


def _cells(dataset: Dataset) -> dict[tuple[str, str], np.ndarray]:
    """(object, task) -> row indices, objects in order of appearance and tasks in `TASKS` order."""
    cells: dict[tuple[str, str], list[int]] = {}
    for i, row in enumerate(dataset.rows):
        cells.setdefault((row["object"], row["task"]), []).append(i)
    names = list(dict.fromkeys(row["object"] for row in dataset.rows))
    keys = sorted(cells, key=lambda k: (names.index(k[0]), TASKS.index(k[1])))
    return {k: np.array(cells[k], dtype=np.int64) for k in keys}


# ---------------------------------------------------------------------------------------------- statistics


def _as_labels(values, what: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 1:
        raise JaxworkError(f"The {what} must be one-dimensional, got shape {array.shape}.")
    if array.dtype != bool:
        if array.size and not np.all(np.isin(array, (0, 1))):
            raise JaxworkError(f"The {what} must be booleans (or 0/1).")
        array = array.astype(bool)
    return array


def _as_scores(values, n: int) -> np.ndarray:
    try:
        array = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxworkError("The scores must be numbers.") from None
    if array.shape != (n,):
        raise JaxworkError(f"The scores must be ({n},) like the labels, got shape {array.shape}.")
    if not np.all(np.isfinite(array)):
        raise JaxworkError("The scores hold NaN or inf.")
    return array


def balanced_accuracy(labels, predictions) -> float:
    """Mean of the true positive rate (successes predicted as such) and the true negative rate.

    When one class is absent from ``labels`` its rate is undefined and the mean is over the class present:
    all successes gives the true positive rate alone. A constant prediction scores 0.5 whenever both classes
    are present, whatever their balance.

    Raises:
        JaxworkError: for empty or mismatched inputs.
    """
    labels = _as_labels(labels, "labels")
    predictions = _as_labels(predictions, "predictions")
    if labels.shape != predictions.shape:
        raise JaxworkError(f"The labels {labels.shape} and predictions {predictions.shape} differ in shape.")
    if labels.size == 0:
        raise JaxworkError("The balanced accuracy of no trials is undefined.")
    rates = [float(np.mean(predictions[labels]))] if labels.any() else []
    if not labels.all():
        rates.append(float(np.mean(~predictions[~labels])))
    return float(np.mean(rates))


def _threshold_counts(scores: np.ndarray, labels: np.ndarray):
    """Every candidate threshold ``(m + 1,)``, ascending, with the true positives and true negatives of
    predicting ``score >= t`` at each, and the numbers of positives and negatives."""
    order = np.argsort(scores, kind="stable")
    s, y = scores[order], labels[order]
    unique, first = np.unique(s, return_index=True)
    n, positives = len(s), int(y.sum())
    # Candidate c predicts success from the c-th smallest distinct score up (c = m: nothing), so the counts
    # come from prefix sums instead of one pass over the data per candidate.
    start = np.append(first, n)
    below_pos = np.concatenate([[0], np.cumsum(y)])[start]
    true_pos, true_neg = positives - below_pos, start - below_pos
    low, high = unique[:-1], unique[1:]
    middle = low / 2 + high / 2  # halves first: no overflow
    middle = np.where(middle > low, middle, high)  # adjacent floats: the midpoint may round down onto `low`
    thresholds = np.concatenate([[-np.inf], middle, [np.inf]])
    return thresholds, true_pos, true_neg, positives, n - positives


def _threshold_curve(scores: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every candidate threshold, ascending, and the balanced accuracy of predicting ``score >= t``."""
    thresholds, true_pos, true_neg, positives, negatives = _threshold_counts(scores, labels)
    # The mean over the classes present, as `balanced_accuracy`.
    rates = ([true_pos / positives] if positives else []) + ([true_neg / negatives] if negatives else [])
    return thresholds, np.mean(rates, axis=0)


def best_threshold(scores, labels) -> float:
    """The threshold ``t`` maximising the balanced accuracy of predicting success iff ``score >= t``.

    Candidates are the midpoints between consecutive distinct scores plus ``-inf`` (predict success for all)
    and ``+inf`` (for none). When several candidates tie for the best balanced accuracy, the median of the
    tied candidates (in threshold order; the lower one of the middle two for an even count) is taken: it sits
    in the middle of the best range rather than hugging the data on either side, which generalises better to
    held-out grasps. Constant scores thus give ``-inf`` (the tie is between ``-inf`` and ``+inf``).

    Raises:
        JaxworkError: for empty or mismatched inputs, or scores with NaN or inf.
    """
    labels = _as_labels(labels, "labels")
    scores = _as_scores(scores, len(labels))
    if labels.size == 0:
        raise JaxworkError("Cannot choose a threshold without trials.")
    thresholds, accuracy = _threshold_curve(scores, labels)
    tied = np.flatnonzero(accuracy >= accuracy.max() - _TIE)
    return float(thresholds[tied[(len(tied) - 1) // 2]])


def stratified_folds(labels, folds: int = 5, seed: int = 0, groups=None) -> np.ndarray:
    """Fold index ``(n,)`` of each row: successes and failures each shuffled (``seed``) and dealt in turn, so
    every fold holds about the same share of each class and the folds differ in size by at most one. With
    fewer rows than ``folds``, every row is its own fold (leave-one-out).

    With ``groups`` (an integer code per row, e.g. `Dataset.planned_grasps`) whole groups are dealt instead, so
    that the repeated executions of one planned grasp never straddle training and test: groups shuffled, then
    ordered by their success rate and dealt in turn (each fold gets groups of every rate); with fewer groups
    than ``folds``, every group is its own fold."""
    labels = _as_labels(labels, "labels")
    if isinstance(folds, bool) or not isinstance(folds, int | np.integer) or folds < 2:
        raise JaxworkError(f"folds must be an integer >= 2, got {folds!r}.")
    n = len(labels)
    rng = np.random.default_rng(seed)
    if groups is not None:
        groups = np.asarray(groups)
        if groups.shape != labels.shape:
            raise JaxworkError(f"The groups {groups.shape} and labels {labels.shape} differ in shape.")
        names, code = np.unique(groups, return_inverse=True)
        rate = np.bincount(code, weights=labels, minlength=len(names)) / np.bincount(code, minlength=len(names))
        shuffled = rng.permutation(len(names))
        order = shuffled[np.argsort(rate[shuffled], kind="stable")]
        group_fold = np.empty(len(names), dtype=np.int64)
        group_fold[order] = np.arange(len(names)) % min(int(folds), len(names))
        return group_fold[code]
    k = min(int(folds), n)
    # Successes then failures, dealt round-robin: the failures carry on where the successes stopped.
    order = np.concatenate([rng.permutation(np.flatnonzero(labels)), rng.permutation(np.flatnonzero(~labels))])
    fold = np.empty(n, dtype=np.int64)
    fold[order] = np.arange(n) % max(k, 1)
    return fold


def cross_validated_predictions(scores, labels, *, folds: int = 5, seed: int = 0, groups=None) -> np.ndarray:
    """Held-out predictions ``(n,)`` bool: for each fold of `stratified_folds` (whole ``groups`` per fold when
    given), the `best_threshold` of the other folds' scores and labels applied to this fold's scores. No
    threshold ever sees the labels it predicts (leave-one-out when there are fewer rows than folds).

    Raises:
        JaxworkError: for fewer than two rows or groups (nothing to train on), or bad inputs.
    """
    labels = _as_labels(labels, "labels")
    scores = _as_scores(scores, len(labels))
    if len(labels) < 2 or (groups is not None and len(np.unique(groups)) < 2):
        raise JaxworkError(f"Cross-validation needs at least 2 trials (and 2 planned grasps), got {len(labels)}.")
    fold = stratified_folds(labels, folds, seed, groups)
    predictions = np.zeros(len(labels), dtype=bool)
    for f in range(int(fold.max()) + 1):
        test = fold == f
        threshold = best_threshold(scores[~test], labels[~test])
        predictions[test] = scores[test] >= threshold
    return predictions


BOOTSTRAP_RESAMPLES = 2000
"""Resamples of `bootstrap_interval`."""


def bootstrap_interval(labels, predictions, groups=None, *, level: float = 0.95,
                       resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the `balanced_accuracy` of fixed ``predictions``: whole ``groups`` (one
    code per row; default every row its own) drawn with replacement, as many as there are, ``resamples`` times
    (``seed``). The repeats of a planned grasp are not independent trials, so they are resampled together.
    A resample without one class scores its rate of the other, as `balanced_accuracy` does."""
    labels = _as_labels(labels, "labels")
    predictions = _as_labels(predictions, "predictions")
    if labels.shape != predictions.shape or labels.size == 0:
        raise JaxworkError("The bootstrap needs labels and predictions of one non-empty shape.")
    code = np.unique(np.arange(len(labels)) if groups is None else np.asarray(groups), return_inverse=True)[1]
    count = lambda mask: np.bincount(code, weights=mask, minlength=code.max() + 1)  # noqa: E731
    per_group = np.stack([count(labels & predictions), count(labels), count(~labels & ~predictions), count(~labels)])
    draws = np.random.default_rng(seed).multinomial(per_group.shape[1], np.full(per_group.shape[1],
                                                                               1.0 / per_group.shape[1]), resamples)
    true_pos, pos, true_neg, neg = (draws @ per_group.T).T  # (R,) each
    rates = np.stack([np.where(pos > 0, true_pos / np.maximum(pos, 1), np.nan),
                      np.where(neg > 0, true_neg / np.maximum(neg, 1), np.nan)])
    accuracy = np.nanmean(rates, axis=0)
    tail = 50 * (1 - level)
    low, high = np.percentile(accuracy, [tail, 100 - tail])
    return float(low), float(high)


def roc_curve(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """False and true positive rates ``(m + 1,)`` of predicting ``score >= t`` as ``t`` falls through the ``m``
    distinct scores, from (0, 0) to (1, 1); tied scores move both rates at once (a diagonal step).

    Raises:
        JaxworkError: when the labels lack a class (the curve is undefined), or for bad inputs.
    """
    labels = _as_labels(labels, "labels")
    scores = _as_scores(scores, len(labels))
    if labels.all() or not labels.any():
        raise JaxworkError("An ROC curve needs both successes and failures.")
    # The curve runs from the strictest threshold down; each point is one candidate of `best_threshold`.
    _, true_pos, true_neg, positives, negatives = _threshold_counts(scores, labels)
    return (1 - true_neg[::-1] / negatives), true_pos[::-1] / positives


def roc_auc(scores, labels) -> float:
    """Area under `roc_curve` (trapezoids): the chance that a random success outscores a random failure,
    ties counting one half."""
    fpr, tpr = roc_curve(scores, labels)
    return float(np.sum(np.diff(fpr) * (tpr[1:] + tpr[:-1]) / 2))


# ---------------------------------------------------------------------------------------------- Table I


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
        checked[metric] = _as_scores(scores[metric], len(dataset.rows))
    labels = dataset.labels()
    planned = dataset.planned_grasps()
    objects = list(dict.fromkeys(row["object"] for row in dataset.rows))
    tasks = [t for t in TASKS if any(row["task"] == t for row in dataset.rows)]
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
            record[mode] = sum(1 for i in index if field in dataset.rows[i] and bool(dataset.rows[i][field]) == value)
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
    from .viz import METRIC_LABELS, new_figure, save_png

    dpi = checked_int(dpi, "dpi", minimum=1)
    path = None if path is None else output_path(path, what="figure")
    if any(metric not in scores for metric in METRICS):
        raise JaxworkError(f"The scores must hold {', '.join(METRICS)}.")
    drawn = [metric for metric in _columns(scores) if metric != "intact"]  # the oracle's flag is no score
    checked = {metric: _as_scores(scores[metric], len(dataset.rows)) for metric in drawn}
    labels = dataset.labels()
    of_task = np.array([row["task"] for row in dataset.rows])
    tasks = [t for t in TASKS if np.any(of_task == t)]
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


# ---------------------------------------------------------------------------------------------- command line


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
        labels = dataset.labels()
        print(f"{dataset.path}: {len(dataset)} trials ({int(labels.sum())} successes) on "
              f"{len(dataset.objects)} objects, {dataset.skipped} skipped for simulation errors; "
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


if __name__ == "__main__":
    sys.exit(main())
