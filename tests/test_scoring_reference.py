"""End to end: `score` (JAX, float32, batched) against `reference.reference_score` (Embree patches, numpy
friction and fit, HiGHS LP, numpy metrics; one grasp at a time) on 200 grasps of each of four objects.

Both use the paper's linearised friction (M = 256 hyperplanes) and the same perturbation twists; the JAX side
runs in float32, as users run it. Must show (issue 4): Spearman ρ of q_w and of q_f ≥ 0.95 and the same q_r
for ≥ 98 % of grasps, on the built-in cup, plastic_cup, shampoo and box.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.stats import spearmanr

import jaxwork as jw
from jaxwork import reference
from jaxwork.gripper import sample_perturbations
from jaxwork.objects import paper_object
from jaxwork.scoring import ROTATION_STD, TRANSLATION_STD

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "paper-objects"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared paper data not found at {DATA} (absent in a "
                                                           "fresh clone)")
NUM_GRASPS = 200
PERTURBATIONS = 2


def load(name):
    return jw.cup() if name == "cup" else paper_object(name)


@pytest.mark.parametrize("name", ["cup", pytest.param("plastic_cup", marks=needs_data),
                                  pytest.param("shampoo", marks=needs_data), pytest.param("box", marks=needs_data)])
def test_scores_agree_with_the_reference_pipeline(name):
    obj = load(name)
    grasps = jw.sample_grasps(obj, NUM_GRASPS, seed=11, dtype=jnp.float32)
    n = grasps.width.shape[0]
    assert n == NUM_GRASPS
    options = jw.SolverOptions(model="linearized")
    scores = jw.score(obj, grasps, "lift", num_perturbations=PERTURBATIONS, solver_options=options, seed=3,
                      chunk_size=256, progress=False)
    tangents = np.asarray(sample_perturbations(jax.random.key(3), PERTURBATIONS, TRANSLATION_STD, ROTATION_STD,
                                               jnp.float32), np.float64)
    ref = reference.reference_score(obj, np.asarray(grasps.T_object_gripper.as_matrix(), np.float64),
                                    np.asarray(grasps.width, np.float64), tangents,
                                    jw.Task.lift().disturbances(obj.mass), jw.ParallelJawGripper(), friction=0.5)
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
