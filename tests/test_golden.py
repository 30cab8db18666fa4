"""Behaviour held fixed across refactors: 48 plastic_cup grasps (the paper's map), lift and lift-rotate,
float64, against the values the code gave before the pipeline was assembled once
(`scripts/golden_scores.py` wrote `tests/data/golden_plastic_cup.npz` on commit 290de93)."""

from pathlib import Path

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from helpers import object_named

import jaxwork as jw

GOLDEN = Path(__file__).parent / "data" / "golden_plastic_cup.npz"
SPECS = {"paper": jw.QualitySpec(), "squeeze": jw.QualitySpec(forces="applied", normalization="squeeze")}


@pytest.mark.parametrize("label", sorted(SPECS))
def test_qualities_equal_the_stored_ones(label):
    golden = np.load(GOLDEN)
    obj = object_named("plastic_cup")
    grasps = jw.Grasp(jaxlie.SE3(jnp.asarray(golden["pose"])), jnp.asarray(golden["width"]))
    for task in ("lift", "lift-rotate"):  # one call per task, as the values were made
        s = jw.score(obj, grasps, task, quality=SPECS[label], progress=False)
        for name in ("q_r", "q_f", "q_w", "squeeze", "work"):
            np.testing.assert_allclose(np.asarray(getattr(s, name)), golden[f"{task}/{label}/{name}"], rtol=0,
                                       atol=1e-9, err_msg=f"{task} {label} {name}")
