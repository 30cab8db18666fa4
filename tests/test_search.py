"""Sample then refine (`jaxwork.search`): the pool's best are refined, the best found is returned with its
timings, a time budget stops the steps, and the command line runs the flow.

The runs share test_refine's batch shape and step count (8 grasps, 8 perturbations, 3 steps), so the step
compiles once per worker; all but the argument checks are the slow tier."""

import numpy as np
import pytest

import jaxwork as jw
from jaxwork.cli import main
from jaxwork.io import read_grasps
from jaxwork.stiffness import write_stiffness_json

N, K, STEPS = 8, 8, 3


@pytest.fixture(scope="module")
def cup():
    return jw.cup()


def _check_search(result, pool: int, top: int):
    quality = np.asarray(result.pool.q_w, np.float64)
    assert len(result.pool) == pool and result.top.shape == (top,)
    # The refined grasps are the pool's best, best first, and they start from the pool's own scores (the same draws).
    np.testing.assert_array_equal(np.sort(quality)[::-1][:top], quality[result.top])
    np.testing.assert_array_equal(np.asarray(result.refinement.before.q_w, np.float64), quality[result.top])
    # The best is picked on the final draws among the pool's best and the refined grasps.
    final = result.final_quality
    assert final.shape == (min(8, pool) + top,) and result.final_refined.sum() == top
    assert result.best_quality == final.max() and result.pool_best_quality == final[~result.final_refined].max()
    assert result.best_from == ("refined" if result.final_refined[np.argmax(final)] else "pool")
    np.testing.assert_array_equal(np.asarray(result.best.width), np.asarray(result.finalists.width)[[np.argmax(final)]])
    assert result.best.width.shape == (1,) and np.isfinite(result.best_quality)
    assert min(result.sample_s, result.score_s, result.refine_s, result.final_s) > 0
    assert result.total_s == pytest.approx(result.sample_s + result.score_s + result.refine_s + result.final_s)


@pytest.mark.slow  # compiles a refinement step (the slow tier's test_refine shares it)
def test_search_refines_the_pools_best_and_keeps_the_best_found(cup):
    result = jw.search(cup, "lift", pool=N, top=N, steps=STEPS, num_perturbations=K, progress=False)
    _check_search(result, N, N)
    assert result.steps_taken == STEPS
    assert result.refinement.after.normalization is not None  # scored over the applied work by default


def test_bad_search_arguments_are_one_sentence(cup):
    for kwargs, words in ((dict(pool=0), "pool"), (dict(top=-1), "top"), (dict(time_budget=0.0), "time_budget"),
                          (dict(finalists=0), "finalists")):
        with pytest.raises(jw.JaxworkError, match=words) as error:
            jw.search(cup, "lift", **kwargs)
        assert "\n" not in str(error.value)


@pytest.mark.slow  # a pool shape and a step shape of their own
def test_a_time_budget_stops_the_steps_and_a_spent_one_returns_the_pools_best(cup):
    result = jw.search(cup, "lift", pool=2 * N, top=4, steps=100_000, num_perturbations=K, time_budget=30.0,
                       progress=False)
    _check_search(result, 2 * N, 4)
    assert 0 < result.steps_taken < 100_000
    spent = jw.search(cup, "lift", pool=2 * N, top=4, steps=200, num_perturbations=K, time_budget=1e-3,
                      progress=False)
    assert spent.steps_taken == 0 and spent.best_from == "pool"
    assert spent.best_quality == spent.pool_best_quality


@pytest.mark.slow
def test_command_line_samples_scores_and_refines_a_pool(cup, tmp_path, capsys):
    mesh, stiffness = tmp_path / "cup.obj", tmp_path / "cup.json"
    cup.mesh.export(mesh)
    write_stiffness_json(cup.stiffness, stiffness)
    out = tmp_path / "best.csv"
    code = main(["refine", str(mesh), "--stiffness", str(stiffness), "--pool", str(N), "--top", str(N), "--steps",
                 str(STEPS), "--perturbations", str(K), "--mass", "0.1", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "pool: sampled" in printed and "the best grasp (" in printed
    assert read_grasps(str(out)).width.shape == (N,)
    with pytest.raises(SystemExit) as exit_info:
        main(["refine", str(mesh), "--pool", "8", "--grasps-file", str(out)])
    assert exit_info.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
