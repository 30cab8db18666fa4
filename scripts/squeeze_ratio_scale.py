"""How the q_w variants read on the paper's three objects: quantiles (0, 25, 50, 75, 100 %) of q_w, q_w_squeeze and
q_w_squeeze_ratio over 48 sampled grasps each (seed 0, lift, 10 perturbations, the measured maps, 0.2 kg).

    python scripts/squeeze_ratio_scale.py

Needs ``../shared/data/paper-objects``. The paper's objects are not trial data: this designs a scale, it judges
no prediction.
"""

import os
from pathlib import Path

import numpy as np

import jaxwork as jw
from jaxwork.metrics import QUALITY_VARIANTS

D = os.environ.get("JAXWORK_PAPER_OBJECTS") or str(Path(__file__).resolve().parents[2] / "shared/data/paper-objects")
out = {}
for name in ("plastic_cup", "shampoo", "box"):
    obj = jw.load_object(f"{D}/meshes/{name}.obj", stiffness=f"{D}/stiffness_maps/{name}.json", mass=0.2, name=name)
    g = jw.sample_grasps(obj, 48, seed=0)
    s = jw.score(obj, g, "lift", num_perturbations=10, progress=False, quality=QUALITY_VARIANTS["q_w_squeeze"])
    row = {}
    paper = jw.score(obj, g, "lift", num_perturbations=10, progress=False)
    for v in ("q_w", "q_w_squeeze", "q_w_squeeze_ratio"):
        q = np.asarray((paper if v == "q_w" else s.with_quality(QUALITY_VARIANTS[v])).q_w, float)
        row[v] = [round(float(x), 4) for x in np.percentile(q, [0, 25, 50, 75, 100])]
    row["q_r"] = [round(float(x), 3) for x in np.percentile(np.asarray(s.q_r), [0, 25, 50, 75, 100])]
    print(name, row, flush=True)
