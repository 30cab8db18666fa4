"""Table I (`jaxwork.evaluate`): balanced accuracy, thresholds, cross-validation, datasets, the table and the CLI."""

import json
import subprocess
import sys

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from helpers import trial, write_dataset

import jaxwork
from jaxwork import evaluate
from jaxwork.errors import JaxworkError

# ---------------------------------------------------------------------------------------------- statistics


@pytest.mark.parametrize("labels, predictions, expected", [
    ([1, 1, 1, 0], [1, 0, 1, 0], (2 / 3 + 1) / 2),
    ([1] * 9 + [0], [1] * 10, 0.5),  # the majority guess: 90 % raw accuracy, but no skill
    ([1] * 90 + [0] * 10, [1] * 81 + [0] * 9 + [0] * 5 + [1] * 5, (0.9 + 0.5) / 2),
    ([0, 0, 1, 1], [1, 1, 0, 0], 0.0),
    ([1, 1, 1, 1], [1, 1, 0, 0], 0.5),  # no failures: the true positive rate alone
    ([0, 0, 0, 0], [0, 1, 1, 1], 0.25),  # no successes: the true negative rate alone
])
def test_balanced_accuracy_matches_hand_computed_cases(labels, predictions, expected):
    assert evaluate.balanced_accuracy(np.array(labels, bool), np.array(predictions, bool)) == pytest.approx(expected)


def test_balanced_accuracy_rejects_empty_and_mismatched_input():
    with pytest.raises(JaxworkError, match="no trials"):
        evaluate.balanced_accuracy([], [])
    with pytest.raises(JaxworkError, match="differ in shape"):
        evaluate.balanced_accuracy([True, False], [True])
    with pytest.raises(JaxworkError, match="booleans"):
        evaluate.balanced_accuracy([2, 0], [1, 0])


def _separable(n, seed=0):
    """Failures score in [0, 1], successes in [3, 4]: any training half separates the held-out half too."""
    rng = np.random.default_rng(seed)
    labels = rng.random(n) < 0.3
    scores = np.where(labels, 3 + rng.random(n), rng.random(n))
    return scores, labels


def test_best_threshold_separates_separable_data_at_the_midpoint_of_the_gap():
    scores, labels = _separable(200)
    t = evaluate.best_threshold(scores, labels)
    assert t == pytest.approx((scores[~labels].max() + scores[labels].min()) / 2)
    assert evaluate.balanced_accuracy(labels, scores >= t) == 1.0


def _brute_force_threshold(scores, labels):
    """The documented rule, written out: every candidate, the best balanced accuracy, the lower median tie."""
    unique = np.unique(scores)
    candidates = np.concatenate([[-np.inf], (unique[:-1] + unique[1:]) / 2, [np.inf]])
    accuracy = np.array([evaluate.balanced_accuracy(labels, scores >= t) for t in candidates])
    tied = candidates[np.isclose(accuracy, accuracy.max(), rtol=0, atol=1e-12)]
    return tied[(len(tied) - 1) // 2]


@pytest.mark.parametrize("seed", range(6))
def test_best_threshold_agrees_with_brute_force_including_tied_scores(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 40))
    scores = np.round(rng.random(n), 1)  # many tied scores
    labels = rng.random(n) < rng.random()
    assert evaluate.best_threshold(scores, labels) == _brute_force_threshold(scores, labels)


def test_best_threshold_breaks_ties_toward_the_median_candidate():
    # Candidates -inf, 0.5, 1.5, 2.5, inf have balanced accuracies 1/2, 2/3, 2/3, 2/3, 1/2: the middle one wins.
    scores, labels = [0.0, 1.0, 1.0, 2.0, 2.0, 3.0], [False, True, False, True, False, True]
    assert evaluate.best_threshold(scores, labels) == 1.5
    # Two tied (0.75 at 0.5 and 2.5): the lower of the middle two.
    assert evaluate.best_threshold([0.0, 1.0, 2.0, 3.0], [False, True, False, True]) == 0.5
    # Constant scores: "all succeed" (-inf) and "none succeed" (+inf) tie at 0.5; the lower one is taken.
    assert evaluate.best_threshold([0.3, 0.3, 0.3], [True, False, True]) == -np.inf
    # One class only: predicting it for every trial is the unique best.
    assert evaluate.best_threshold([0.1, 0.9], [False, False]) == np.inf


def test_best_threshold_rejects_nan_scores():
    with pytest.raises(JaxworkError, match="NaN"):
        evaluate.best_threshold([0.1, np.nan], [True, False])


def test_stratified_folds_balance_classes_and_sizes_and_follow_the_seed():
    labels = np.random.default_rng(1).random(103) < 0.2
    fold = evaluate.stratified_folds(labels, 5, seed=3)
    sizes = np.bincount(fold, minlength=5)
    successes = np.bincount(fold[labels], minlength=5)
    assert sizes.max() - sizes.min() <= 1 and successes.max() - successes.min() <= 1
    assert np.array_equal(fold, evaluate.stratified_folds(labels, 5, seed=3))
    assert not np.array_equal(fold, evaluate.stratified_folds(labels, 5, seed=4))
    # Fewer rows than folds: leave-one-out.
    assert sorted(evaluate.stratified_folds(np.array([True, False, True]), 5)) == [0, 1, 2]


def test_grouped_folds_keep_each_planned_grasp_whole_and_balance_the_rates():
    rng = np.random.default_rng(2)
    groups = np.repeat(np.arange(60), 5)  # 60 planned grasps, 5 executions each
    labels = rng.random(300) < np.repeat(rng.random(60), 5)
    fold = evaluate.stratified_folds(labels, 5, seed=1, groups=groups)
    assert all(len(set(fold[groups == g])) == 1 for g in range(60))
    assert np.bincount(fold).tolist() == [60] * 5  # 12 whole groups in each fold
    rates = [labels[fold == f].mean() for f in range(5)]
    assert max(rates) - min(rates) < 0.1 and np.array_equal(fold, evaluate.stratified_folds(labels, 5, 1, groups))
    predicted = evaluate.cross_validated_predictions(rng.random(300), labels, folds=5, groups=groups)
    assert predicted.shape == (300,)
    with pytest.raises(JaxworkError, match="2 planned grasps"):
        evaluate.cross_validated_predictions(rng.random(5), labels[:5], groups=np.zeros(5))


def test_bootstrap_interval_covers_the_estimate_and_widens_for_repeated_trials():
    rng = np.random.default_rng(3)
    labels = rng.random(200) < 0.5
    predictions = np.where(rng.random(200) < 0.8, labels, ~labels)  # 80 % right
    estimate = evaluate.balanced_accuracy(labels, predictions)
    low, high = evaluate.bootstrap_interval(labels, predictions, seed=0)
    assert low < estimate < high and 0.05 < high - low < 0.2
    assert evaluate.bootstrap_interval(labels, labels) == (1.0, 1.0)
    # The same outcomes as 40 planned grasps repeated 5 times: fewer independent draws, a wider interval.
    repeated = np.repeat(labels[:40], 5), np.repeat(predictions[:40], 5)
    lo_rows, hi_rows = evaluate.bootstrap_interval(*repeated, seed=0)
    lo_groups, hi_groups = evaluate.bootstrap_interval(*repeated, np.repeat(np.arange(40), 5), seed=0)
    assert hi_groups - lo_groups > 1.5 * (hi_rows - lo_rows)


def test_arms_are_groups_of_their_own(tmp_path, cup, grasps):
    params, widths = grasps
    rows = [trial(i, params[i], widths[i], success=i % 2, squeeze_force=(20.0, 5.0)[i // 4]) for i in range(8)]
    dataset = evaluate.load_dataset(write_dataset(tmp_path / "d", cup, rows))
    assert dataset.arms() == ["20 N"] * 4 + ["5 N"] * 4
    scores = {m: np.linspace(0, 1, 8) for m in evaluate.METRICS}
    by = {r["group"]: r for r in evaluate.table(dataset, scores)}
    assert by["arm:20 N"]["trials"] == by["arm:5 N"]["trials"] == 4 and by["arm:5 N"]["arm"] == "5 N"


def test_the_failure_mix_counts_each_mode_and_rows_without_a_field_in_none(tmp_path, cup, grasps):
    params, widths = grasps
    outcomes = [dict(held=True, intact=True, settled=False), dict(held=False, intact=True),
                dict(held=False, intact=False),
                dict(held=True, intact=False, recovered=False, spilled=True), dict()]
    rows = [trial(i, params[i], widths[i], success=i == 0, **o) for i, o in enumerate(outcomes)]
    dataset = evaluate.load_dataset(write_dataset(tmp_path / "d", cup, rows))
    scores = {m: np.linspace(0, 1, 5) for m in evaluate.METRICS}
    everything = next(r for r in evaluate.table(dataset, scores) if r["group"] == "all")
    assert {mode: everything[mode] for mode in evaluate.FAILURES} == {"dropped": 2, "crushed": 2,
                                                                      "not_recovered": 1, "spilled": 1}
    assert everything["unsettled"] == 1
    lines = evaluate.format_failures(evaluate.table(dataset, scores)).splitlines()
    assert lines[0] == "| group | trials | successes | dropped | crushed | not recovered | spilled | unsettled |"
    # The unsettled trial (the one success) is left out of the judged trials, and counted apart.
    assert lines[-1] == "| all | 4 | 0 | 2 | 2 | 1 | 1 | 1 |"
    kept = evaluate.format_failures(evaluate.table(dataset, scores, keep_unsettled=True)).splitlines()
    assert kept[-1] == "| all | 5 | 1 | 2 | 2 | 1 | 1 | 1 |"


def test_unsettled_trials_have_no_outcome_and_only_settled_leaves_them_out(tmp_path, cup, grasps):
    """A row whose squeeze did not settle (``settled: false``, its outcomes None, as `jaxwork.sim.trials` writes
    it) loads, counts in no failure mode, and `Dataset.only_settled` leaves it out; old rows without the field
    count as settled."""
    params, widths = grasps
    outcomes = [dict(held=None, intact=True, recovered=None, spilled=None, settled=False),
                dict(held=False, intact=True, settled=True), dict(held=True, intact=True)]
    rows = [trial(i, params[i], widths[i], success=i == 2, **o) for i, o in enumerate(outcomes)]
    dataset = evaluate.load_dataset(write_dataset(tmp_path / "d", cup, rows))
    assert dataset.settled().tolist() == [False, True, True]
    scores = {m: np.linspace(0, 1, 3) for m in evaluate.METRICS}
    everything = next(r for r in evaluate.table(dataset, scores) if r["group"] == "all")
    assert everything["dropped"] == 1 and everything["not_recovered"] == 0 and everything["unsettled"] == 1
    settled = dataset.only_settled()
    assert len(settled) == 2 and settled.skipped == dataset.skipped + 1 and settled.labels().tolist() == [False, True]


def test_cross_validated_predictions_are_perfect_on_separable_data():
    scores, labels = _separable(200, seed=2)
    predicted = evaluate.cross_validated_predictions(scores, labels, folds=5, seed=0)
    assert predicted.dtype == bool and np.array_equal(predicted, labels)


def test_cross_validated_predictions_are_chance_on_random_labels():
    rng = np.random.default_rng(5)
    scores, labels = rng.normal(size=4000), rng.random(4000) < 0.4
    predicted = evaluate.cross_validated_predictions(scores, labels, folds=5, seed=0)
    assert evaluate.balanced_accuracy(labels, predicted) == pytest.approx(0.5, abs=0.04)


def test_threshold_is_never_fitted_on_the_labels_it_predicts():
    # Two trials, perfectly separable: a threshold fitted on both predicts both right (balanced accuracy 1),
    # but each held-out trial sees only the other class in training and is predicted wrong.
    scores, labels = np.array([0.0, 1.0]), np.array([False, True])
    assert evaluate.balanced_accuracy(labels, scores >= evaluate.best_threshold(scores, labels)) == 1.0
    predicted = evaluate.cross_validated_predictions(scores, labels, folds=5)
    assert evaluate.balanced_accuracy(labels, predicted) == 0.0


def test_every_fold_is_predicted_by_a_threshold_fitted_on_the_other_folds(monkeypatch):
    rng = np.random.default_rng(7)
    n = 37
    scores = rng.permutation(n) / n  # distinct: each training set names its rows by their scores
    labels = rng.random(n) < 0.5
    calls = []
    fit = evaluate.best_threshold

    def spy(s, y):
        calls.append((np.asarray(s).copy(), fit(s, y)))
        return calls[-1][1]

    monkeypatch.setattr(evaluate.statistics, "best_threshold", spy)
    predicted = evaluate.cross_validated_predictions(scores, labels, folds=5, seed=11)
    fold = evaluate.stratified_folds(labels, 5, seed=11)
    assert len(calls) == 5
    held_out = []
    for trained, threshold in calls:
        test = ~np.isin(scores, trained)
        assert len(set(fold[test])) == 1 and np.array_equal(test, fold == fold[test][0])  # exactly one fold
        assert np.array_equal(predicted[test], scores[test] >= threshold)
        held_out.append(fold[test][0])
    assert sorted(held_out) == list(range(5))


def test_roc_auc_is_the_pairwise_win_rate_with_ties_counting_half():
    rng = np.random.default_rng(3)
    scores, labels = np.round(rng.random(60), 1), rng.random(60) < 0.5
    fpr, tpr = evaluate.roc_curve(scores, labels)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0, 0, 1, 1)
    assert np.all(np.diff(fpr) >= 0) and np.all(np.diff(tpr) >= 0)
    pos, neg = scores[labels], scores[~labels]
    wins = (pos[:, None] > neg[None, :]).mean() + 0.5 * (pos[:, None] == neg[None, :]).mean()
    assert evaluate.roc_auc(scores, labels) == pytest.approx(wins)
    with pytest.raises(JaxworkError, match="both successes and failures"):
        evaluate.roc_curve([0.1, 0.2], [True, True])


# ---------------------------------------------------------------------------------------------- datasets


@pytest.fixture(scope="module")
def grasps(cup_grasps):
    """The suite's 8 antipodal cup grasps (tests/conftest.py): parameters (8, 7) and widths (8,), float64 numpy."""
    return np.asarray(cup_grasps.T_object_gripper.wxyz_xyz, np.float64), np.asarray(cup_grasps.width, np.float64)


def test_load_dataset_reads_rows_objects_and_skips_errors(tmp_path, cup, grasps):
    params, widths = grasps
    rows = [trial(i, params[i], widths[i], success=i % 2, tactile=[1, 2]) for i in range(3)]
    rows[2]["T_object_gripper"][:4] = [1.0004 * q for q in rows[2]["T_object_gripper"][:4]]  # rounded in a file
    rows.insert(1, {"id": "crashed", "object": "cup", "task": "lift", "error": "solver diverged"})
    dataset = evaluate.load_dataset(write_dataset(tmp_path / "d", cup, rows))
    assert len(dataset) == 3 and dataset.skipped == 1
    assert [row["id"] for row in dataset.rows] == ["t0", "t1", "t2"] and dataset.rows[0]["tactile"] == [1, 2]
    assert list(dataset.objects) == ["cup"] and dataset.friction == {"cup": 0.5}
    assert dataset.objects["cup"].mass == 0.1 and np.array_equal(dataset.labels(), [False, True, False])
    assert np.linalg.norm(dataset.rows[2]["T_object_gripper"][:4]) == pytest.approx(1, abs=1e-12)
    np.testing.assert_allclose(dataset.rows[2]["T_object_gripper"], params[2], atol=1e-6)


@pytest.mark.parametrize("bad_line, needle", [
    ("{not json", "line 2 is not valid JSON"),
    (json.dumps({"object": "cup", "task": "lift", "width": 0.05, "success": True}), "line 2 lacks T_object_gripper"),
    (json.dumps(trial(9, [1, 0, 0, 0, 0, 0, 0], 0.05, task="pour")), "line 2: unknown task 'pour'"),
    (json.dumps(trial(9, [2, 0, 0, 0, 0, 0, 0], 0.05)), "line 2: the quaternion"),
    (json.dumps(trial(9, [1, 0, 0, 0, 0, 0, 0], 0.05, obj="mug")), "line 2 names object 'mug'"),
])
def test_load_dataset_names_the_bad_line(tmp_path, cup, grasps, bad_line, needle):
    params, widths = grasps
    folder = write_dataset(tmp_path / "d", cup, [trial(0, params[0], widths[0])], extra_lines=[bad_line])
    with pytest.raises(JaxworkError, match=needle):
        evaluate.load_dataset(folder)


def test_load_dataset_says_when_the_folder_or_the_default_is_missing(tmp_path, monkeypatch):
    with pytest.raises(JaxworkError, match="does not exist"):
        evaluate.load_dataset(tmp_path / "nowhere")
    monkeypatch.setattr(evaluate.dataset, "DEFAULT_DATASET", tmp_path / "sim_trials")
    with pytest.raises(JaxworkError, match="default dataset .* does not exist yet"):
        evaluate.load_dataset()


# ---------------------------------------------------------------------------------------------- the table


@pytest.fixture(scope="module")
def two_objects_two_tasks(tmp_path_factory, cup, grasps):
    """40 trials, 10 in each cell of objects "a", "b" (the cup's mesh) × lift, lift-rotate, half successes,
    with synthetic scores: q_r constant; q_w separates every group; q_f separates each object at its own
    threshold (a: successes 0.85-0.95, failures 0.6-0.7; b: successes 0.35-0.45, failures 0.1-0.2) but not the
    pooled rows. Each gap is wider than the ranges beside it, so a threshold fitted on any training folds
    separates the held-out fold too."""
    params, widths = grasps
    rng = np.random.default_rng(0)
    rows, q_f, q_w = [], [], []
    for i in range(40):
        obj, task, success = "ab"[i % 2], ("lift", "lift-rotate")[(i // 2) % 2], (i // 4) % 2 == 0
        planned = np.array(params[i % 8], dtype=np.float64)
        planned[4] += 1e-4 * i  # every trial its own planned grasp (folds hold whole planned grasps)
        rows.append(trial(i, planned, widths[i % 8], obj=obj, task=task, success=success))
        if obj == "a":
            q_f.append(rng.uniform(0.85, 0.95) if success else rng.uniform(0.6, 0.7))
        else:
            q_f.append(rng.uniform(0.35, 0.45) if success else rng.uniform(0.1, 0.2))
        q_w.append(rng.uniform(0.8, 1.0) if success else rng.uniform(0.0, 0.2))
    folder = write_dataset(tmp_path_factory.mktemp("table") / "d", cup, rows,
                           objects=(("a", 0.1, 0.5), ("b", 0.2, 0.4)))
    scores = {"q_r": np.full(40, 0.7), "q_f": np.array(q_f), "q_w": np.array(q_w)}
    return evaluate.load_dataset(folder), scores


def test_table_has_every_group_with_its_counts_and_cross_validates_within_each(two_objects_two_tasks):
    dataset, scores = two_objects_two_tasks
    labels = dataset.labels()
    records = evaluate.table(dataset, scores, folds=5, seed=0)
    groups = [r["group"] for r in records]
    assert groups == ["a/lift", "a/lift-rotate", "b/lift", "b/lift-rotate", "a", "b", "lift", "lift-rotate", "all",
                      "loo:a", "loo:b", "loo:all"]
    by = {r["group"]: r for r in records}
    assert by["all"]["trials"] == 40 and by["all"]["successes"] == int(labels.sum()) == 20
    assert by["a"]["trials"] == 20 and by["a/lift"]["trials"] == 10 and by["lift-rotate"]["trials"] == 20
    assert [by[g]["successes"] for g in groups[:4]] == [5, 5, 5, 5]
    assert (by["a/lift"]["object"], by["a/lift"]["task"], by["lift"]["object"]) == ("a", "lift", None)
    for record in records:
        assert record["q_r"] == 0.5  # a constant metric has no skill
        assert record["q_w"] == 1.0
    # q_f separates each object's trials, at thresholds of its own: perfect within a group, but one pooled
    # threshold (a's failures outscore b's successes) cannot be right for both objects.
    for group in ("a/lift", "a/lift-rotate", "a", "b/lift", "b/lift-rotate", "b"):
        assert by[group]["q_f"] == 1.0
    assert 0.5 < by["all"]["q_f"] < 1.0 and 0.5 < by["lift"]["q_f"] < 1.0
    # Leave one object out: q_f's threshold fitted on the other object calls all of a's trials successes and
    # none of b's (balanced accuracy 0.5 each); q_w's one threshold fits both.
    assert by["loo:a"]["q_f"] == by["loo:b"]["q_f"] == 0.5 and by["loo:all"]["q_w"] == 1.0
    assert by["loo:a"]["kind"] == "loo" and by["loo:a"]["trials"] == 20 and by["loo:all"]["trials"] == 40
    for record in records:  # every accuracy has its interval around it
        for metric in evaluate.METRICS:
            low, high = record[f"{metric}_ci"]
            assert low <= record[metric] + 1e-12 and record[metric] <= high + 1e-12
    assert by["all"]["q_w_ci"] == [1.0, 1.0] and by["all"]["q_f_ci"][0] < by["all"]["q_f"] < by["all"]["q_f_ci"][1]


def test_format_table_is_markdown_with_counts_bold_best_and_undefined(two_objects_two_tasks):
    dataset, scores = two_objects_two_tasks
    records = evaluate.table(dataset, scores)
    records.append({"group": "single", "trials": 1, "successes": 1, "q_r": None, "q_f": None, "q_w": None,
                    "object_identity": None, "undefined": "only successes: balanced accuracy needs both outcomes"})
    lines = evaluate.format_table(records).splitlines()
    assert lines[0] == "| group | trials | successes | q_r | q_f | q_w | object_identity |"
    assert len(lines) == 2 + len(records) + 2  # a blank line and the note on the undefined row
    assert lines[-4].startswith("| loo:all | 40 | 20 | 0.500 (0.50–0.50) |")
    assert "| **1.000** (1.00–1.00) |" in lines[-4]
    assert lines[-3] == "| single | 1 | 1 | — | — | — | — |"
    assert lines[-1] == "— single: only successes: balanced accuracy needs both outcomes."
    auc = evaluate.format_table(records[:-1], measure="auc").splitlines()
    assert auc[0] == lines[0] and auc[-1].startswith("| loo:all | 40 | 20 | 0.500 |") and "(" not in auc[-1]
    with pytest.raises(JaxworkError, match="measure"):
        evaluate.format_table(records, measure="f1")


def test_a_group_of_one_trial_or_one_outcome_is_undefined_and_says_why(tmp_path, cup, grasps):
    params, widths = grasps
    rows = [trial(i, params[i], widths[i], task=t, success=i % 2) for i, t in enumerate(["lift"] * 4 + ["lift-rotate"])]
    dataset = evaluate.load_dataset(write_dataset(tmp_path / "d", cup, rows))
    scores = {m: np.linspace(0, 1, 5) for m in evaluate.METRICS}
    by = {r["group"]: r for r in evaluate.table(dataset, scores)}
    one = by["cup/lift-rotate"]  # one trial, a failure: one outcome class
    assert one["trials"] == 1 and one["undefined"].startswith("only failures")
    assert all(one[m] is None and one[f"{m}_ci"] is None and one[f"{m}_auc"] is None
               for m in (*evaluate.METRICS, "object_identity"))
    assert by["all"]["trials"] == 5 and by["all"]["undefined"] is None and 0 <= by["all"]["q_w"] <= 1


def test_plot_roc_draws_a_panel_per_task_with_the_auc_and_writes_a_png(tmp_path, two_objects_two_tasks):
    from matplotlib.image import imread

    dataset, scores = two_objects_two_tasks
    path = tmp_path / "roc.png"
    fig = evaluate.plot_roc(dataset, scores, path, dpi=40)
    assert [ax.get_label() for ax in fig.axes] == ["roc:all", "roc:lift", "roc:lift-rotate"]
    auc = evaluate.roc_auc(scores["q_r"], dataset.labels())
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert auc == 0.5 and any("$q_r$" in t and "AUC 0.500" in t for t in legend)
    assert any("$q_w$" in t and "AUC 1.000" in t for t in legend)
    assert imread(path).shape[:2] == (160, 480)
    # Other predictors the scores hold are drawn too (dashed); the oracle's intact flag is not a score.
    extra = {**scores, "stiffness": np.asarray(scores["q_w"]), "intact": np.zeros(len(dataset.rows))}
    legend = [t.get_text() for t in evaluate.plot_roc(dataset, extra).axes[0].get_legend().get_texts()]
    assert any(t.startswith("stiffness, AUC 1.000") for t in legend) and not any("intact" in t for t in legend)
    with pytest.raises(JaxworkError, match="does not exist"):
        evaluate.plot_roc(dataset, scores, tmp_path / "no" / "roc.png")


# ---------------------------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def scored(tmp_path_factory, cup, grasps):
    """16 lifting trials on two objects (the cup at two masses and frictions), interleaved, two of them unsettled,
    plus an error row, scored with 2 perturbations (one task, one compiled program: this is the slow part)."""
    params, widths = grasps
    rows = []
    for i in range(16):
        obj = ("cup", "heavy_cup")[i % 2]
        rows.append(trial(i, params[i // 2], widths[i // 2], obj=obj, success=(i // 3) % 2 == 0,
                          **({"settled": False} if i in (5, 10) else {})))
    error = json.dumps({"id": "crashed", "object": "cup", "task": "lift", "error": "MuJoCo: simulation unstable"})
    folder = write_dataset(tmp_path_factory.mktemp("e2e") / "d", cup, rows,
                           objects=(("cup", 0.1, 0.5), ("heavy_cup", 0.4, 0.3)), extra_lines=[error])
    dataset = evaluate.load_dataset(folder)
    return dataset, evaluate.score_dataset(dataset, num_perturbations=2, progress=False)


@pytest.mark.slow  # the `scored` fixture scores a dataset (about 20 s)
def test_score_dataset_scatters_each_object_groups_scores_back_to_its_rows(scored):
    dataset, scores = scored
    # The rows carry no ``intact`` flag, so the oracle's ceiling is absent; object_identity is no stored score.
    assert set(scores) == {*evaluate.PREDICTORS, "expected_work", "contact_stiffness"} - {"intact", "object_identity"}
    assert all(v.shape == (16,) for v in scores.values())
    for k, (name, friction) in enumerate((("cup", 0.5), ("heavy_cup", 0.3))):
        rows = dataset.rows[k::2]
        assert all(row["object"] == name for row in rows)
        g = jaxwork.Grasp(jaxlie.SE3(jnp.asarray([row["T_object_gripper"] for row in rows], jnp.float32)),
                          jnp.asarray([row["width"] for row in rows], jnp.float32))
        # The trials squeezed with 40 N: that is the scoring gripper's force limit (the paper's F_max).
        gripper = jaxwork.ParallelJawGripper(min_force=20.0, max_force=40.0)
        direct = jaxwork.score(dataset.objects[name], g, "lift", friction=friction, num_perturbations=2, seed=0,
                               gripper=gripper, progress=False)
        for metric in evaluate.METRICS:
            assert getattr(direct, metric).dtype == jnp.float32  # float32 grasps in, float32 scores out
            np.testing.assert_allclose(scores[metric][k::2], np.asarray(getattr(direct, metric)), atol=1e-6)
        assert direct.forces.dtype == direct.total_force.dtype == jnp.float32
        # The variants: q_w over the applied-force work (a jaw presses with at least 20 N), and 1 / E[W_a].
        applied = jaxwork.score(dataset.objects[name], g, "lift", friction=friction, num_perturbations=2, seed=0,
                                gripper=gripper, progress=False, quality=jaxwork.QualitySpec(forces="applied"))
        np.testing.assert_allclose(scores["q_w_applied"][k::2], np.asarray(applied.q_w), atol=1e-6)
        np.testing.assert_allclose(scores["applied_work"][k::2], 1 / np.asarray(applied.expected_work, np.float64),
                                   rtol=1e-5)
        assert np.all(np.asarray(applied.work) >= np.asarray(direct.work))
        squeezed = jaxwork.score(dataset.objects[name], g, "lift", friction=friction, num_perturbations=2, seed=0,
                                 gripper=gripper, progress=False,
                                 quality=jaxwork.QualitySpec(forces="applied", normalization="squeeze"))
        np.testing.assert_allclose(scores["q_w_squeeze"][k::2], np.asarray(squeezed.q_w), atol=1e-6)
        ratio = jaxwork.score(dataset.objects[name], g, "lift", friction=friction, num_perturbations=2, seed=0,
                              gripper=gripper, progress=False,
                              quality=jaxwork.QualitySpec(forces="applied", normalization="squeeze_ratio"))
        np.testing.assert_allclose(scores["q_w_squeeze_ratio"][k::2], np.asarray(ratio.q_w), atol=1e-6)
        # −δ: the squeeze fraction of the applied forces at the unperturbed pose alone.
        nominal = jaxwork.score(dataset.objects[name], g, "lift", friction=friction, num_perturbations=0, seed=0,
                                gripper=gripper, progress=False, quality=jaxwork.QualitySpec(forces="applied"))
        np.testing.assert_allclose(scores["neg_squeeze"][k::2], -np.asarray(nominal.squeeze)[:, 0, 0], rtol=1e-5)
        assert np.all(scores["neg_squeeze"] < 0)
        harmonic = 2 / np.sum(1 / np.asarray(direct.contact_stiffness, np.float64), axis=1)
        np.testing.assert_allclose(scores["stiffness"][k::2], harmonic, rtol=1e-6)
    # The heavier, more slippery object needs more force: never a higher q_f.
    assert np.all(scores["q_f"][1::2] <= scores["q_f"][0::2] + 1e-6) and np.any(scores["q_f"][1::2] < 1)


@pytest.mark.slow  # the `scored` fixture scores a dataset (about 20 s)
def test_evaluate_command_prints_the_table_and_json_last_and_writes_the_roc(scored, tmp_path, capsys):
    dataset, scores = scored
    roc = tmp_path / "roc.png"
    code = evaluate.main([str(dataset.path), "--json", "--perturbations", "2", "--no-progress", "--roc", str(roc)])
    out = capsys.readouterr().out
    assert code == 0 and "| all | 14 |" in out
    result = json.loads(out.strip().splitlines()[-1])
    assert result["skipped"] == 1 and result["dataset"] == str(dataset.path) and result["unsettled"] == 2
    records, differences = evaluate.evaluation(dataset, scores)
    (arm,) = result["arms"]
    assert arm["arm"] == "40 N" and arm["squeeze_force"] == 40.0 and result["floor_arm"] is None  # no 20 N arm
    assert arm["pooled"] == next(r for r in records if r["group"] == "all")
    assert [r["group"] for r in arm["cells"]] == ["cup/lift", "heavy_cup/lift"]
    assert [r["group"] for r in arm["loo"]] == ["loo:cup", "loo:heavy_cup"] and arm["loo_all"]["group"] == "loo:all"
    assert arm["differences"] == differences and {d["group"] for d in differences} == {"all", "loo:all"}
    settled = dataset.settled()
    assert arm["pooled"]["trials"] == 14 == settled.sum() and arm["pooled"]["unsettled"] == 2
    assert arm["pooled"]["successes"] == int(dataset.labels()[settled].sum()) and "2 unsettled (left out" in out
    assert result["scores"]["version"] == jaxwork.__version__
    assert result["scores"]["settings"] == {"perturbations": 2, "seed": 0, "max_force": None}
    assert roc.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


_NO_JAX = """import json, sys
class NoJax:  # jax unimportable: any import of it fails
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("jax", "jaxlib", "jaxlie"):
            raise ImportError(f"{name} is blocked")
sys.meta_path.insert(0, NoJax())
from jaxwork.evaluate import main
code = main([sys.argv[1], "--from-scores", "--json"])
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "jaxlie"))))
sys.exit(code)
"""


@pytest.mark.slow  # the `scored` fixture scores a dataset (about 20 s)
def test_stored_scores_recompute_every_table_without_jax(scored, capsys):
    """``--write-scores`` stores each trial's scores beside the trials; ``--from-scores``, in a process where JAX
    cannot be imported, prints the same JSON as the run that scored."""
    dataset, scores = scored
    assert evaluate.main([str(dataset.path), "--write-scores", "--json", "--perturbations", "2",
                          "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {dataset.path / evaluate.SCORES_FILE}" in out
    direct = json.loads(out.strip().splitlines()[-1])
    stored, meta = evaluate.read_scores(evaluate.load_dataset(dataset.path, objects=False))
    assert stored.keys() == scores.keys() and all(np.array_equal(stored[k], scores[k]) for k in scores)
    assert meta["settings"] == direct["scores"]["settings"] == {"perturbations": 2, "seed": 0, "max_force": None}
    result = subprocess.run([sys.executable, "-c", _NO_JAX, str(dataset.path)], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
    *lines, recomputed, imported = result.stdout.strip().splitlines()
    assert json.loads(imported) == [] and json.loads(recomputed) == direct
    # In process too, and the scoring options are refused: the stored scores say how they were made.
    assert evaluate.main([str(dataset.path), "--from-scores", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == direct
    assert evaluate.main([str(dataset.path), "--from-scores", "--perturbations", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--from-scores reads the stored scores" in err[0]


def test_evaluate_command_missing_dataset_is_one_sentence_and_exit_2_in_process(tmp_path, capsys):
    assert evaluate.main([str(tmp_path / "missing"), "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "does not exist" in lines[0] and "Traceback" not in captured.err


@pytest.mark.slow  # a subprocess: the entry point
def test_evaluate_command_missing_dataset_is_one_sentence_and_exit_2(tmp_path):
    result = subprocess.run([sys.executable, "-m", "jaxwork.evaluate", str(tmp_path / "missing"), "--json"],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 2 and result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "does not exist" in lines[0] and "Traceback" not in result.stderr


def test_evaluate_command_rejects_bad_options_in_one_line(capsys, monkeypatch, tmp_path):
    with pytest.raises(SystemExit) as exit_:
        evaluate.main(["--folds", "1"])
    assert exit_.value.code == 2 and "at least 2" in capsys.readouterr().err
    assert evaluate.main([str(tmp_path), "--roc", str(tmp_path / "roc.svg")]) == 2
    assert "must end in .png" in capsys.readouterr().err
    monkeypatch.setattr(evaluate.dataset, "DEFAULT_DATASET", tmp_path / "sim_trials")
    assert evaluate.main([]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "default dataset" in err[0]


def test_the_stored_dataset_covers_three_objects_and_both_tasks():
    """The labelled dataset shipped in the package (made by `python -m jaxwork.sim`; not rerun here)."""
    dataset = evaluate.load_dataset()
    rows = dataset.rows
    assert len(rows) >= 240 and dataset.skipped == 0
    assert len(dataset.objects) >= 3
    for name in dataset.objects:
        tasks = {row["task"] for row in rows if row["object"] == name}
        assert tasks == {"lift", "lift-rotate"}, name
    labels = dataset.labels()
    assert 0.2 < labels.mean() < 0.9  # both outcomes, not only good grasps
    for row in rows:  # the measurements behind each label are there
        assert {"held", "intact", "slip", "max_volume_loss", "squeeze_force", "executed_T_object_gripper"} <= set(row)
        assert row["success"] == (row["held"] and row["intact"])
