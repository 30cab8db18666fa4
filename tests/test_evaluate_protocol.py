"""The protocol machinery of `jaxwork.evaluate` (issue 38): baselines, undefined groups, unsettled trials, ROC AUC
per group, paired bootstrap differences, the per-arm report and the scores stored with the trials. Synthetic
scores throughout (no scoring: tests/test_evaluate.py scores a dataset end to end)."""

import json

import numpy as np
import pytest
from helpers import trial, write_dataset

from jaxwork import evaluate
from jaxwork.errors import JaxworkError


@pytest.fixture(scope="module")
def params(cup_grasps):
    return np.asarray(cup_grasps.T_object_gripper.wxyz_xyz, np.float64), np.asarray(cup_grasps.width, np.float64)


def _planned(params, i):
    """Grasp ``i``'s planned pose: one of the suite's 8 grasps, moved a little so that every ``i`` is its own."""
    pose = np.array(params[0][i % 8])
    pose[4] += 1e-4 * i
    return pose


def _rows(params, n, rate_of, *, arm=None, squeeze_force=20.0, settled=lambda i: True, start=0, **extra):
    """``n`` trials alternating objects "a", "b", success with the object's ``rate_of`` (deterministically)."""
    rows = []
    for k in range(n):
        i, obj = start + k, "ab"[k % 2]
        success = (k // 2) % 10 < round(10 * rate_of[obj])
        row = trial(i, _planned(params, i), params[1][i % 8], obj=obj, success=success, squeeze_force=squeeze_force,
                    **extra)
        if arm is not None:
            row["arm"] = arm
        if not settled(i):
            row["settled"] = False
        rows.append(row)
    return rows


def _dataset(tmp_path, cup, rows, name="d"):
    folder = write_dataset(tmp_path / name, cup, rows, objects=(("a", 0.1, 0.5), ("b", 0.2, 0.4)))
    return evaluate.load_dataset(folder, objects=False)


def _scores(labels, seed=0):
    """q_w separates the outcomes (noisily), q_r and q_f are noise, stiffness and neg_squeeze weak signals."""
    rng = np.random.default_rng(seed)
    n = len(labels)
    return {"q_r": rng.random(n), "q_f": rng.random(n), "q_w": labels + 0.8 * rng.random(n),
            "stiffness": rng.random(n) + 0.2 * labels, "neg_squeeze": -rng.random(n) - 0.2 * ~labels}


# ---------------------------------------------------------------------------------------------- statistics


def test_training_rates_give_an_unseen_category_the_pooled_rate():
    categories = np.array(["a", "a", "a", "b", "b", "c"])
    labels = np.array([1, 1, 0, 0, 0, 1], bool)
    train = np.array([1, 1, 1, 1, 1, 0], bool)  # "c" never trains
    np.testing.assert_allclose(evaluate.training_rates(categories, labels, train),
                               [2 / 3, 2 / 3, 2 / 3, 0, 0, 2 / 5])
    with pytest.raises(JaxworkError, match="non-empty training mask"):
        evaluate.training_rates(categories, labels, np.zeros(6, bool))


def test_resampled_auc_weights_rows_as_repeated_draws_of_their_group():
    rng = np.random.default_rng(4)
    labels, groups = rng.random(60) < 0.5, np.repeat(np.arange(12), 5)
    scores = np.round(rng.random(60), 1) + 0.3 * labels  # ties
    code, draws = evaluate.statistics._draws(groups, 60, 6, seed=2)
    fast = evaluate.statistics._resampled_auc(scores, labels, code, draws, block=4)
    for r in range(6):
        rows = np.repeat(np.arange(60), draws[r][code])
        assert fast[r] == pytest.approx(evaluate.roc_auc(scores[rows], labels[rows]), abs=1e-12)


def test_paired_difference_of_a_perfect_and_a_constant_predictor_and_of_one_with_itself():
    labels = np.tile([True, False], 20)
    groups = np.repeat(np.arange(20), 2)  # each planned grasp one success and one failure
    perfect, constant = labels.astype(float), np.zeros(40)
    d = evaluate.paired_difference(labels, labels, perfect, np.ones(40, bool), constant, groups)
    assert d == {"accuracy": 0.5, "accuracy_ci": [0.5, 0.5], "auc": 0.5, "auc_ci": [0.5, 0.5]}
    same = evaluate.paired_difference(labels, labels, perfect, labels, perfect, groups)
    assert same == {"accuracy": 0.0, "accuracy_ci": [0.0, 0.0], "auc": 0.0, "auc_ci": [0.0, 0.0]}
    none = evaluate.paired_difference(np.ones(4, bool), np.ones(4, bool), np.ones(4), np.ones(4, bool), np.ones(4))
    assert none == {"accuracy": None, "accuracy_ci": None, "auc": None, "auc_ci": None}


def test_the_paired_interval_is_narrower_than_either_predictors_own():
    """Two predictors that agree but for a few trials: each accuracy is uncertain, their difference is not."""
    rng = np.random.default_rng(8)
    groups = np.repeat(np.arange(50), 4)
    labels = rng.random(200) < 0.5
    first = np.where(rng.random(200) < 0.75, labels, ~labels)
    second = first.copy()
    second[:10] = ~second[:10]
    d = evaluate.paired_difference(labels, first, first.astype(float), second, second.astype(float), groups)
    own = [evaluate.bootstrap_interval(labels, p, groups) for p in (first, second)]
    assert d["accuracy"] == pytest.approx(evaluate.balanced_accuracy(labels, first)
                                          - evaluate.balanced_accuracy(labels, second))
    assert d["accuracy_ci"][0] <= d["accuracy"] <= d["accuracy_ci"][1]
    width = d["accuracy_ci"][1] - d["accuracy_ci"][0]
    assert all(width < 0.6 * (high - low) for low, high in own)


# ---------------------------------------------------------------------------------------------- the table


def test_object_identity_knows_the_object_and_nothing_about_a_held_out_one(tmp_path, cup, params):
    dataset = _dataset(tmp_path, cup, _rows(params, 40, {"a": 0.8, "b": 0.2}))
    labels = dataset.labels()
    by = {r["group"]: r for r in evaluate.table(dataset, _scores(labels))}
    # Within one object it is a constant: no skill, balanced accuracy and AUC one half.
    for group in ("a/lift", "b/lift", "a", "b"):
        assert by[group]["object_identity"] == 0.5 and by[group]["object_identity_auc"] == 0.5
    # Pooled, the object tells a lot: 80 % against 20 % successes.
    assert by["all"]["object_identity"] == pytest.approx(0.8) and by["all"]["object_identity_auc"] > 0.75
    # A held-out object was never seen: the pooled rate of the others, a constant again.
    assert by["loo:a"]["object_identity"] == by["loo:b"]["object_identity"] == 0.5
    assert by["loo:a"]["object_identity_auc"] == 0.5 and by["loo:all"]["object_identity"] == pytest.approx(0.5)


def test_unsettled_trials_are_left_out_as_if_absent_and_counted_apart(tmp_path, cup, params):
    unsettled = {3, 8, 17, 30}
    rows = _rows(params, 40, {"a": 0.6, "b": 0.4}, settled=lambda i: i not in unsettled)
    dataset = _dataset(tmp_path, cup, rows)
    scores = _scores(dataset.labels(), seed=1)
    keep = np.array([i not in unsettled for i in range(40)])
    without = _dataset(tmp_path, cup, [r for r, k in zip(rows, keep, strict=True) if k], name="without")
    left_out = evaluate.table(dataset, scores)
    absent = evaluate.table(without, {k: v[keep] for k, v in scores.items()})
    assert [r["group"] for r in left_out] == [r["group"] for r in absent]
    by = {r["group"]: r for r in left_out}
    assert by["all"]["unsettled"] == by["loo:all"]["unsettled"] == 4 and by["all"]["trials"] == 36
    assert by["a"]["unsettled"] == 2 and by["loo:a"]["unsettled"] == 2
    for mine, theirs in zip(left_out, absent, strict=True):
        assert {**mine, "unsettled": 0} == theirs
    kept = {r["group"]: r for r in evaluate.table(dataset, scores, keep_unsettled=True)}
    assert kept["all"]["trials"] == 40 and kept["all"]["unsettled"] == 4


def test_a_group_of_one_outcome_is_undefined_and_pooled_figures_come_from_the_trials(tmp_path, cup, params):
    """Object "a" always succeeds: its groups have no balanced accuracy (not 1.0), and the pooled group is judged
    on its trials, never as a mean over groups."""
    dataset = _dataset(tmp_path, cup, _rows(params, 40, {"a": 1.0, "b": 0.5}))
    scores = _scores(dataset.labels(), seed=2)
    by = {r["group"]: r for r in evaluate.table(dataset, scores)}
    for group in ("a/lift", "a", "loo:a"):
        assert by[group]["undefined"] == "only successes: balanced accuracy needs both outcomes"
        assert by[group]["q_w"] is None and by[group]["q_w_auc"] is None and by[group]["q_w_ci"] is None
    assert by["b"]["undefined"] is None and by["all"]["undefined"] is None
    assert by["all"]["q_w_auc"] == pytest.approx(evaluate.roc_auc(scores["q_w"], dataset.labels()))
    text = evaluate.format_table(list(by.values()))
    assert "| a | 20 | 20 | — |" in text and "— loo:a: only successes" in text


def test_differences_compare_each_predictor_with_q_r_and_q_w_on_pooled_and_held_out_trials(tmp_path, cup, params):
    dataset = _dataset(tmp_path, cup, _rows(params, 40, {"a": 0.7, "b": 0.3}))
    scores = _scores(dataset.labels(), seed=3)
    records, rows = evaluate.evaluation(dataset, scores)
    assert rows == evaluate.differences(dataset, scores)
    predictors = ["q_r", "q_f", "q_w", "stiffness", "neg_squeeze", "object_identity"]
    assert [(r["group"], r["reference"], r["predictor"]) for r in rows] == [
        (g, ref, p) for g in ("all", "loo:all") for ref in ("q_r", "q_w") for p in predictors if p != ref]
    by = {r["group"]: r for r in records}
    for row in rows:
        group = by[row["group"]]
        assert row["accuracy"] == pytest.approx(group[row["predictor"]] - group[row["reference"]])
        assert row["auc"] == pytest.approx(group[f"{row['predictor']}_auc"] - group[f"{row['reference']}_auc"])
        assert row["accuracy_ci"][0] <= row["accuracy"] + 1e-12 and row["accuracy"] <= row["accuracy_ci"][1] + 1e-12
    q_w = next(r for r in rows if r["group"] == "all" and r["predictor"] == "q_w" and r["reference"] == "q_r")
    assert q_w["accuracy_ci"][0] > 0 and q_w["auc_ci"][0] > 0  # the signal beats the noise, on every resample
    lines = evaluate.format_differences(rows).splitlines()
    assert lines[0] == "| group | predictor | reference | Δ balanced accuracy | Δ AUC |" and len(lines) == 2 + len(rows)


def test_report_has_the_20_n_arm_cells_pooled_and_held_out_and_the_planned_arm_apart(tmp_path, cup, params):
    rows = (_rows(params, 40, {"a": 0.7, "b": 0.3}, arm="floor")
            + _rows(params, 40, {"a": 0.5, "b": 0.5}, arm="planned", force_range=[5.0, 60.0], start=40))
    for k, row in enumerate(rows[40:]):
        row["squeeze_force"] = 5.0 + k  # the planned arm squeezes with each grasp's own force
    dataset = _dataset(tmp_path, cup, rows)
    scores = _scores(dataset.labels(), seed=4)
    records, differences = evaluate.evaluation(dataset, scores)
    result = evaluate.report(dataset, scores, records, differences, folds=5, seed=0, keep_unsettled=False,
                             scored_by={"version": "x", "commit": None, "settings": {}})
    assert json.loads(json.dumps(result)) == result  # plain JSON
    assert result["floor_arm"] == "floor" and [a["arm"] for a in result["arms"]] == ["floor", "planned"]
    floor, planned = result["arms"]
    assert floor["squeeze_force"] == 20.0 and planned["squeeze_force"] is None
    assert [r["group"] for r in floor["cells"]] == ["floor:a/lift", "floor:b/lift"]
    assert all(r["arm"] == "floor" and r["squeeze_force"] == 20.0 for r in floor["cells"])
    assert floor["pooled"]["group"] == "arm:floor" and floor["pooled"]["trials"] == 40
    assert [r["group"] for r in floor["loo"]] == ["floor:loo:a", "floor:loo:b"]
    assert floor["loo_all"]["group"] == "floor:loo:all" and floor["loo_all"]["trials"] == 40
    assert {d["group"] for d in floor["differences"]} == {"arm:floor", "floor:loo:all"}
    assert planned["pooled"]["group"] == "arm:planned" and planned["pooled"]["trials"] == 40
    for record in (*floor["cells"], floor["pooled"], *floor["loo"]):
        for predictor in result["predictors"]:
            assert f"{predictor}_auc" in record and f"{predictor}_ci" in record
    assert result["predictors"] == ["q_r", "q_f", "q_w", "stiffness", "neg_squeeze", "object_identity"]
    assert result["references"] == ["q_r", "q_w"] and result["unsettled_rule"] == "left out"


# ---------------------------------------------------------------------------------------------- stored scores


def test_write_and_read_scores_round_trip_and_refuse_scores_of_other_trials(tmp_path, cup, params):
    dataset = _dataset(tmp_path, cup, _rows(params, 12, {"a": 0.5, "b": 0.5}))
    scores = {**_scores(dataset.labels()), "expected_work": np.linspace(0.1, 1, 12)}
    path = evaluate.write_scores(dataset, scores, {"perturbations": 3})
    assert path == dataset.path / evaluate.SCORES_FILE
    assert not list(dataset.path.glob(".scores.parquet.*"))  # written whole, no temporary left
    back, meta = evaluate.read_scores(dataset)
    assert back.keys() == scores.keys() and all(np.array_equal(back[k], scores[k]) for k in scores)
    assert meta["settings"] == {"perturbations": 3} and meta["version"] == evaluate.provenance()["version"]
    assert meta["trials_sha256"] == evaluate.trials_digest(dataset)
    import pyarrow.parquet as pq

    stored = pq.read_table(path)
    assert stored.column("id").to_pylist() == [f"t{i}" for i in range(12)]
    assert stored.column("object").to_pylist() == ["a", "b"] * 6
    with pytest.raises(JaxworkError, match="one value per trial"):
        evaluate.write_scores(dataset, {**scores, "q_w": scores["q_w"][:5]})
    trials = dataset.path / "trials.jsonl"
    trials.write_text(trials.read_text() + "\n")
    with pytest.raises(JaxworkError, match="written for another trials.jsonl"):
        evaluate.read_scores(evaluate.load_dataset(dataset.path, objects=False))
    path.unlink()
    with pytest.raises(JaxworkError, match="--write-scores"):
        evaluate.read_scores(dataset)


def test_trial_ids_default_to_line_numbers_and_must_be_unique(tmp_path, cup, params):
    rows = _rows(params, 4, {"a": 0.5, "b": 0.5})
    del rows[1]["id"]
    dataset = _dataset(tmp_path, cup, rows)
    assert dataset.ids() == ["t0", "line 2", "t2", "t3"]
    rows[2]["id"] = "t3"
    with pytest.raises(JaxworkError, match="'t3' names more than one trial"):
        _dataset(tmp_path, cup, rows, name="twice").ids()
