"""End to end: `score` (JAX, batched) against `reference.reference_score` (Embree patches, numpy friction and
fit, HiGHS LP, numpy metrics; one grasp at a time).

Both use the paper's linearised friction (M = 256 hyperplanes) and the same perturbation twists. The slow tier
(``reference``) runs 200 grasps of each of four objects in float32, as users run it, and must show (issue 4):
Spearman ρ of q_w and of q_f ≥ 0.95 and the same q_r for ≥ 98 % of grasps, on the built-in cup, plastic_cup,
shampoo and box. The fast tier compares the suite's 8 float64 cup grasps grasp by grasp.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import needs_paper_data, object_named
from scipy.stats import spearmanr

import jaxwork as jw
from jaxwork import reference
from jaxwork.gripper import sample_perturbations
from jaxwork.scoring import ROTATION_STD, TRANSLATION_STD

NUM_GRASPS = 200
PERTURBATIONS = 2
LINEARIZED = jw.SolverOptions(model="linearized")


def _both(obj, grasps):
    """`score` and `reference_score` of ``grasps`` lifted, with the same perturbations (`score` draws them in
    float32 whatever the dtype)."""
    scores = jw.score(obj, grasps, "lift", num_perturbations=PERTURBATIONS, solver_options=LINEARIZED, seed=3,
                      chunk_size=256 if grasps.width.shape[0] > 8 else 8, progress=False)
    tangents = np.asarray(sample_perturbations(jax.random.key(3), PERTURBATIONS, TRANSLATION_STD, ROTATION_STD,
                                               jnp.float32), np.float64)
    ref = reference.reference_score(obj, np.asarray(grasps.T_object_gripper.as_matrix(), np.float64),
                                    np.asarray(grasps.width, np.float64), tangents,
                                    jw.Task.lift().disturbances(obj.mass), jw.ParallelJawGripper(), friction=0.5)
    return scores, ref


def test_a_few_cup_grasps_score_as_the_reference_pipeline(cup, cup_grasps):
    """Fast: the suite's 8 float64 cup grasps × 2 perturbations, grasp by grasp: the same verdict on nearly every
    (grasp, perturbation), the same q_r on 7 of 8 grasps, q_f and q_w close, Σ F close where both hold."""
    scores, ref = _both(cup, cup_grasps)
    assert scores.q_w.dtype == jnp.float64
    resisted = np.asarray(scores.resisted)
    assert 0 < ref.resisted.sum(), "nothing held: the comparison would be vacuous"
    assert np.mean(resisted == ref.resisted) >= 0.9, (resisted, ref.resisted)
    assert np.mean(np.abs(np.asarray(scores.q_r) - ref.q_r) < 1e-9) >= 7 / 8
    both = resisted & ref.resisted
    force_err = np.abs(np.asarray(scores.total_force)[both] / ref.total_force[both] - 1)
    print(f"\ncup, 8 grasps x {PERTURBATIONS}: same verdict {np.mean(resisted == ref.resisted):.3f}; total force "
          f"rel. error median {np.median(force_err):.2e} max {force_err.max():.2e}; q_w JAX "
          f"{np.round(np.asarray(scores.q_w), 4)} reference {np.round(ref.q_w, 4)}")
    assert np.median(force_err) <= 0.05
    for metric in ("q_f", "q_w"):
        err = np.abs(np.asarray(getattr(scores, metric)) - getattr(ref, metric))
        assert np.sort(err)[-2] <= 0.05, (metric, err)  # all but one grasp


@pytest.mark.reference
@pytest.mark.parametrize("name", ["cup", pytest.param("plastic_cup", marks=needs_paper_data),
                                  pytest.param("shampoo", marks=needs_paper_data),
                                  pytest.param("box", marks=needs_paper_data)])
def test_scores_agree_with_the_reference_pipeline(name):
    obj = object_named(name)
    grasps = jw.sample_grasps(obj, NUM_GRASPS, seed=11, dtype=jnp.float32)
    n = grasps.width.shape[0]
    assert n == NUM_GRASPS
    scores, ref = _both(obj, grasps)
    q = {m: np.asarray(getattr(scores, m), np.float64) for m in ("q_r", "q_f", "q_w")}
    rho_w = spearmanr(q["q_w"], ref.q_w).statistic
    rho_f = spearmanr(q["q_f"], ref.q_f).statistic
    same_r = np.mean(np.abs(q["q_r"] - ref.q_r) < 1e-9)
    both = np.asarray(scores.resisted) & ref.resisted
    force_err = np.abs(np.asarray(scores.total_force, np.float64)[both] / ref.total_force[both] - 1)
    print(f"\n{name}: {n} grasps x {PERTURBATIONS}: spearman q_w {rho_w:.4f}, q_f {rho_f:.4f}, same q_r "
          f"{same_r:.3f}; resisted JAX {np.mean(np.asarray(scores.resisted)):.3f} reference "
          f"{ref.resisted.mean():.3f}; total force rel. error median {np.median(force_err):.2e} p95 "
          f"{np.quantile(force_err, 0.95):.2e}")
    assert rho_w >= 0.95 and rho_f >= 0.95
    assert same_r >= 0.98
