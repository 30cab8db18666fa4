"""The statistics of predictive validity: balanced accuracy, thresholds, folds, bootstrap intervals, ROC.

A quality metric predicts success when it is at least a threshold, and the prediction is scored by **balanced
accuracy** against the observed outcomes (Xu et al., ICRA 2020, Table I): the mean of the true positive and true
negative rates, so that a metric cannot look good by predicting the majority outcome. A threshold is never fitted
on the grasps it is judged on: `cross_validated_predictions` picks it (`best_threshold`) on the training folds
of a stratified k-fold split (`stratified_folds`) and applies it to the held-out fold. `bootstrap_interval`
gives an accuracy's interval over planned grasps; `roc_curve` and `roc_auc` the threshold-free view;
`paired_difference` the paired bootstrap of one predictor against another (balanced accuracy and AUC, one set
of resamples for both). `training_rates` and `cross_validated_rates` are the category-rate predictor (the
``object_identity`` baseline).

Pure numpy (no JAX): labels and scores are host arrays, and every bad input is a one-sentence `JaxworkError`.
"""

from __future__ import annotations

import numpy as np

from ..errors import JaxworkError

_TIE = 1e-12  # balanced accuracies within this are equal: they are ratios of counts, computed differently


def checked_labels(values, what: str = "labels") -> np.ndarray:
    """``values`` as a one-dimensional bool array (booleans, or 0/1); ``what`` names them in the error."""
    array = np.asarray(values)
    if array.ndim != 1:
        raise JaxworkError(f"The {what} must be one-dimensional, got shape {array.shape}.")
    if array.dtype != bool:
        if array.size and not np.all(np.isin(array, (0, 1))):
            raise JaxworkError(f"The {what} must be booleans (or 0/1).")
        array = array.astype(bool)
    return array


def checked_scores(values, n: int) -> np.ndarray:
    """``values`` as finite float64 scores ``(n,)``, one per label."""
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
    labels = checked_labels(labels, "labels")
    predictions = checked_labels(predictions, "predictions")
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
    labels = checked_labels(labels, "labels")
    scores = checked_scores(scores, len(labels))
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
    labels = checked_labels(labels, "labels")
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
    labels = checked_labels(labels, "labels")
    scores = checked_scores(scores, len(labels))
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
    labels = checked_labels(labels, "labels")
    predictions = checked_labels(predictions, "predictions")
    if labels.shape != predictions.shape or labels.size == 0:
        raise JaxworkError("The bootstrap needs labels and predictions of one non-empty shape.")
    code, draws = _draws(groups, len(labels), resamples, seed)
    accuracy = _resampled_accuracy(labels, predictions, code, draws)
    tail = 50 * (1 - level)
    low, high = np.percentile(accuracy, [tail, 100 - tail])
    return float(low), float(high)


def roc_curve(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """False and true positive rates ``(m + 1,)`` of predicting ``score >= t`` as ``t`` falls through the ``m``
    distinct scores, from (0, 0) to (1, 1); tied scores move both rates at once (a diagonal step).

    Raises:
        JaxworkError: when the labels lack a class (the curve is undefined), or for bad inputs.
    """
    labels = checked_labels(labels, "labels")
    scores = checked_scores(scores, len(labels))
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


def training_rates(categories, labels, train) -> np.ndarray:
    """The success rate, over the rows ``train`` (a bool mask ``(n,)``), of each row's category ``(n,)``: a
    predictor that knows only the category (e.g. which object a trial is on). A category without training rows
    gets the pooled training rate, so a held-out object is scored by what the training objects did on average."""
    labels = checked_labels(labels, "labels")
    categories, train = np.asarray(categories), np.asarray(train, dtype=bool)
    if categories.shape != labels.shape or train.shape != labels.shape or not train.any():
        raise JaxworkError("Training rates need categories and a non-empty training mask shaped like the labels.")
    names, code = np.unique(categories, return_inverse=True)
    count = np.bincount(code[train], minlength=len(names))
    wins = np.bincount(code[train], weights=labels[train], minlength=len(names))
    pooled = float(labels[train].mean())
    rate = np.where(count > 0, wins / np.maximum(count, 1), pooled)
    return rate[code]


def cross_validated_rates(categories, labels, *, folds: int = 5, seed: int = 0, groups=None):
    """`cross_validated_predictions` for the category-rate predictor (`training_rates`): in each fold of
    `stratified_folds` the rates come from the other folds alone, the threshold (`best_threshold`) is fitted on
    the other folds scored by those rates and applied to this fold's rates. Returns the held-out scores
    ``(n,)`` float64 (each row's training rate, for an ROC) and the held-out predictions ``(n,)`` bool."""
    labels = checked_labels(labels, "labels")
    if len(labels) < 2 or (groups is not None and len(np.unique(groups)) < 2):
        raise JaxworkError(f"Cross-validation needs at least 2 trials (and 2 planned grasps), got {len(labels)}.")
    fold = stratified_folds(labels, folds, seed, groups)
    scores, predictions = np.zeros(len(labels)), np.zeros(len(labels), dtype=bool)
    for f in range(int(fold.max()) + 1):
        test = fold == f
        rate = training_rates(categories, labels, ~test)
        threshold = best_threshold(rate[~test], labels[~test])
        scores[test], predictions[test] = rate[test], rate[test] >= threshold
    return scores, predictions


def _draws(groups, n: int, resamples: int, seed: int):
    """Each row's group code ``(n,)`` and how often each group is drawn in each resample ``(R, G)``: as many
    groups as there are, with replacement (the draws of `bootstrap_interval`)."""
    code = np.unique(np.arange(n) if groups is None else np.asarray(groups), return_inverse=True)[1]
    count = int(code.max()) + 1
    draws = np.random.default_rng(seed).multinomial(count, np.full(count, 1.0 / count), resamples)
    return code, draws


def _resampled_accuracy(labels, predictions, code, draws) -> np.ndarray:
    """`balanced_accuracy` of fixed predictions in each resample ``(R,)`` (a class a resample lacks: the rate
    of the other, as `balanced_accuracy`)."""
    count = lambda mask: np.bincount(code, weights=mask, minlength=draws.shape[1])  # noqa: E731
    per_group = np.stack([count(labels & predictions), count(labels), count(~labels & ~predictions), count(~labels)])
    true_pos, pos, true_neg, neg = (draws @ per_group.T).T
    rates = np.stack([np.where(pos > 0, true_pos / np.maximum(pos, 1), np.nan),
                      np.where(neg > 0, true_neg / np.maximum(neg, 1), np.nan)])
    return np.nanmean(rates, axis=0)


def _resampled_auc(scores, labels, code, draws, block: int = 256) -> np.ndarray:
    """`roc_auc` in each resample ``(R,)``, each row weighted by how often its group was drawn; NaN for a
    resample without both classes. Resamples in blocks of ``block`` (memory ``block × n``)."""
    order = np.argsort(scores, kind="stable")
    s, y, c = scores[order], labels[order], code[order]
    starts = np.flatnonzero(np.concatenate([[True], s[1:] != s[:-1]]))  # the first row of each tied block
    out = []
    for first in range(0, len(draws), block):
        weight = draws[first:first + block][:, c].astype(np.float64)  # (B, n)
        pos = np.add.reduceat(weight * y, starts, axis=1)
        neg = np.add.reduceat(weight * ~y, starts, axis=1)
        below = np.cumsum(neg, axis=1) - neg
        total = pos.sum(axis=1) * neg.sum(axis=1)
        wins = np.sum(pos * (below + neg / 2), axis=1)
        out.append(np.where(total > 0, wins / np.where(total > 0, total, 1), np.nan))
    return np.concatenate(out)


def paired_difference(labels, predictions, scores, reference_predictions, reference_scores, groups=None, *,
                      level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> dict:
    """The paired bootstrap of a predictor against a reference on the same trials: the difference of their
    `balanced_accuracy` (of fixed, e.g. cross-validated, ``predictions``) and of their `roc_auc` (of
    ``scores``), each with its percentile interval at ``level``. Whole ``groups`` (planned grasps; default
    each row its own) are drawn with replacement, ``resamples`` times from ``seed``, and **both predictors are
    judged on each same resample**, so what the two share cancels. AUC resamples lacking a class are dropped.

    Returns:
        ``{"accuracy": d, "accuracy_ci": [low, high], "auc": d, "auc_ci": [low, high]}``, differences
        predictor − reference; all None when the labels lack a class (neither measure is defined).
    """
    labels = checked_labels(labels, "labels")
    n = len(labels)
    predictions, reference_predictions = (checked_labels(p, "predictions") for p in (predictions,
                                                                                     reference_predictions))
    scores, reference_scores = checked_scores(scores, n), checked_scores(reference_scores, n)
    if predictions.shape != (n,) or reference_predictions.shape != (n,):
        raise JaxworkError("The paired bootstrap needs predictions shaped like the labels.")
    if labels.all() or not labels.any():
        return {"accuracy": None, "accuracy_ci": None, "auc": None, "auc_ci": None}
    code, draws = _draws(groups, n, resamples, seed)
    tail = 50 * (1 - level)
    accuracy = (_resampled_accuracy(labels, predictions, code, draws)
                - _resampled_accuracy(labels, reference_predictions, code, draws))
    auc = _resampled_auc(scores, labels, code, draws) - _resampled_auc(reference_scores, labels, code, draws)
    auc = auc[np.isfinite(auc)]
    return {"accuracy": balanced_accuracy(labels, predictions) - balanced_accuracy(labels, reference_predictions),
            "accuracy_ci": [float(v) for v in np.percentile(accuracy, [tail, 100 - tail])],
            "auc": roc_auc(scores, labels) - roc_auc(reference_scores, labels),
            "auc_ci": [float(v) for v in np.percentile(auc, [tail, 100 - tail])] if auc.size else None}
