"""Write tests/data/golden_plastic_cup.npz: 48 fixed plastic_cup grasps (the paper's map) and their qualities.

    python scripts/golden_scores.py

The grasps are stored with the values, so the test (`tests/test_golden.py`) does not depend on the sampler.
Lift and lift-rotate, float64, 20 perturbations (seed 0): the paper's q_r, q_f, q_w (minimal forces, W_max) and
the squeeze variant (applied forces, exp(−δ/δ0)). Run once on the code before a refactor; the test then holds
every later version to the same numbers (≤ 1e-9).
"""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAXWORK_CACHE", "off")
# The test suite's XLA:CPU flags (tests/conftest.py): float64 solves at the edge of a verdict differ by rounding
# between compiler settings, so the values are made under the ones the test runs with.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    from conftest import BACKEND_LEVEL_0, FUSION_EMITTERS_OFF  # noqa: E402

    os.environ["XLA_FLAGS"] = " ".join([os.environ.get("XLA_FLAGS", ""), FUSION_EMITTERS_OFF, BACKEND_LEVEL_0])
import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxwork as jw  # noqa: E402

data = Path(os.environ.get("JAXWORK_DATA") or Path(__file__).resolve().parents[2] / "shared/data/paper-objects")
obj = jw.paper_object("plastic_cup", data_dir=data)
grasps = jw.sample_grasps(obj, 48, seed=3, dtype=jnp.float64)
out = {"pose": np.asarray(grasps.T_object_gripper.wxyz_xyz), "width": np.asarray(grasps.width)}
for task in ("lift", "lift-rotate"):
    if hasattr(jw, "QualitySpec"):  # after the pipeline refactor
        variants = (("paper", {}), ("squeeze", dict(quality=jw.QualitySpec(forces="applied", normalization="squeeze"))))
    else:  # the code the values were made with (290de93)
        variants = (("paper", {}), ("squeeze", dict(work_forces="applied", work_normalization="squeeze")))
    for label, options in variants:
        s = jw.score(obj, grasps, task, progress=False, **options)
        for q in ("q_r", "q_f", "q_w"):
            out[f"{task}/{label}/{q}"] = np.asarray(s[q] if isinstance(s, dict) else getattr(s, q))
        out[f"{task}/{label}/squeeze"] = np.asarray(s.squeeze)
        out[f"{task}/{label}/work"] = np.asarray(s.work)
default = Path(__file__).resolve().parents[1] / "tests/data/golden_plastic_cup.npz"
target = Path(sys.argv[1]) if len(sys.argv) > 1 else default
np.savez(target, **out)
print({k: float(np.mean(v)) for k, v in out.items() if "/q_" in k})
