"""Each gripper preset (`jaxwork.gripper.PRESETS`) scores 100 sampled grasps on the paper's plastic cup for lifting.

    python scripts/gripper_presets.py [--data-dir ../shared/data/paper-objects] [--grasps 100]

Prints one JSON object: per preset its fields, the grasps sampled (none where the stroke is narrower than the
cup), the mean resisted fraction and the mean q_w, both the paper's (minimal forces over W_max)
and over the applied forces with the squeeze normalisation.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
import warnings

import jax
import numpy as np

import jaxwork as jw
from jaxwork.gripper import PRESETS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-dir", default="../shared/data/paper-objects")
    parser.add_argument("--grasps", type=int, default=100)
    args = parser.parse_args()
    obj = jw.paper_object("plastic_cup", data_dir=args.data_dir)
    rows = {}
    for name, gripper in PRESETS.items():
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a short sample is reported in the row
            grasps = jw.sample_grasps(obj, args.grasps, seed=0, gripper=gripper)
        if grasps.width.shape[0] == 0:
            rows[name] = {"gripper": gripper.describe(), "pad_area_mm2": gripper.pad_area * 1e6, "grasps": 0,
                          "resisted_fraction": None, "q_r": None, "q_w_paper": None, "q_w_applied_squeeze": None,
                          "mean_expected_force_n": None, "seconds": time.perf_counter() - start,
                          "note": "no antipodal grasp fits the stroke"}
            print(f"{name}: no grasp fits", file=sys.stderr)
            continue
        paper = jw.score(obj, grasps, "lift", gripper=gripper, progress=False)
        squeeze = jw.score(obj, grasps, "lift", gripper=gripper, progress=False,
                           quality=jw.QualitySpec(forces="applied", normalization="squeeze"))
        rows[name] = {
            "gripper": gripper.describe(),
            "pad_area_mm2": gripper.pad_area * 1e6,
            "grasps": int(grasps.width.shape[0]),
            "resisted_fraction": float(np.mean(np.asarray(paper.resisted_fraction, np.float64))),
            "q_r": float(np.mean(np.asarray(paper.q_r, np.float64))),
            "q_w_paper": float(np.mean(np.asarray(paper.q_w, np.float64))),
            "q_w_applied_squeeze": float(np.mean(np.asarray(squeeze.q_w, np.float64))),
            "mean_expected_force_n": float(np.nanmean(np.asarray(paper.expected_force, np.float64))),
            "seconds": time.perf_counter() - start,
        }
        print(f"{name}: {rows[name]}", file=sys.stderr)
    extents = np.asarray(obj.mesh.extents, np.float64)
    print(json.dumps({"object": obj.name, "object_extents_m": extents.tolist(), "task": "lift", "perturbations": 20,
                      "seed": 0, "presets": rows,
                      "device": str(jax.devices()[0]), "dtype": "float32", "jax": jax.__version__,
                      "jaxwork": jw.__version__, "python": platform.python_version()}, indent=1))


if __name__ == "__main__":
    main()
