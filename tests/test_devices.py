"""`score` over several devices: each chunk's grasps split over every local device (`chunking.shard_rows`, the
contacts per device under ``shard_map``) give the same per-grasp results as one device.

JAX fixes its CPU device count when it starts its backends, so the two-device runs are a fresh interpreter with
`runtime.use_cpu_cores` (2), which scores the same grasps on one device and on both, in float64 and float32.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

SCRIPT = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import jaxwork as jw
assert jw.runtime.use_cpu_cores(2) == 2
jw.runtime.synchronous_cpu_dispatch()
import jax.numpy as jnp
import numpy as np
from jaxwork import chunking

cup = jw.cup()
out = {}
for dtype in (jnp.float64, jnp.float32):
    grasps = jw.sample_grasps(cup, 24, seed=3, dtype=dtype)
    runs = {}
    for label, devices in (("one", jax.devices()[:1]), ("two", None)):
        scores = jw.score(cup, grasps, "lift-rotate", num_perturbations=4, seed=1, devices=devices, progress=False)
        runs[label] = {k: np.asarray(getattr(scores, k), np.float64).tolist()
                       for k in ("q_r", "q_f", "q_w", "total_force", "resisted", "contact_stiffness")}
    out[jnp.dtype(dtype).name] = runs
out["devices"] = len(chunking.row_devices())
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def runs():
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_two_cpu_devices_score_as_one_in_float64(runs):
    assert runs["devices"] == 2
    one, two = ({k: np.asarray(v) for k, v in runs["float64"][label].items()} for label in ("one", "two"))
    np.testing.assert_array_equal(one["resisted"], two["resisted"])
    np.testing.assert_array_equal(one["q_r"], two["q_r"])
    # Rounding differs in a program compiled for half the rows; the solver's float64 polish then stops within
    # its tolerance (about 1e-8 of the force) at a slightly different point.
    np.testing.assert_allclose(two["contact_stiffness"], one["contact_stiffness"], rtol=1e-12)
    for key in ("q_f", "q_w", "total_force"):
        np.testing.assert_allclose(two[key], one[key], rtol=1e-6, atol=1e-9, err_msg=key)


@pytest.mark.slow
def test_two_cpu_devices_score_as_one_in_float32(runs):
    """float32 rounds differently in a program compiled for half the rows; verdicts and qualities still agree
    up to that rounding (a verdict at the margin may flip: at most 1 in 100 perturbation-poses)."""
    one, two = ({k: np.asarray(v) for k, v in runs["float32"][label].items()} for label in ("one", "two"))
    assert np.mean(one["resisted"] != two["resisted"]) <= 0.01
    np.testing.assert_allclose(two["contact_stiffness"], one["contact_stiffness"], rtol=1e-4)
    same = np.all(one["resisted"] == two["resisted"], axis=(1, 2))
    np.testing.assert_allclose(two["q_w"][same], one["q_w"][same], rtol=1e-4, atol=1e-5)
