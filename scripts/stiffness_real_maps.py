"""`jaxwork stiffness` on the paper's meshes at their measured probe points, against the measured maps.

    python scripts/stiffness_real_maps.py [--objects plastic_cup shampoo box] [--repeats 1] [--json FILE]

One PET-like wall for every object (0.4 mm, E = 2.7 GPa: a thin clear cup's; not tuned per object), the measured
map's points as probes (``--at``: one closing through each point horizontally towards the mesh's axis). Per
object: the command's wall time, the Spearman rank correlation and the median ratio (simulated over measured) at
the points probed where measured (moved or skipped probes are left out and counted), and the one
wall-times-modulus scale that fits it (1 / median ratio; Spearman does not depend on it). Needs
``../shared/data/paper-objects`` and MuJoCo.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "paper-objects"
WALL, YOUNG = 0.0004, 2.7e9


def one(name: str, repeats: int, folder: Path) -> dict:
    from scipy.stats import spearmanr

    from jaxwork.stiffness import read_stiffness_json

    measured_path = DATA / "stiffness_maps" / f"{name}.json"
    out = folder / f"{name}.json"
    command = [sys.executable, "-m", "jaxwork.cli", "stiffness", str(DATA / "meshes" / f"{name}.obj"),
               "--wall", str(WALL), "--young", str(YOUNG), "--at", str(measured_path), "--repeats", str(repeats),
               "--out", str(out), "--no-progress"]
    started = time.perf_counter()
    run = subprocess.run(command, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - started
    if run.returncode != 0:
        return {"object": name, "error": run.stderr.strip(), "seconds": seconds}
    measured = read_stiffness_json(measured_path)
    simulated = read_stiffness_json(out)
    asked, got = np.asarray(measured.locations, float), np.asarray(simulated.locations, float)
    distance = np.linalg.norm(asked[:, None] - got[None], axis=2)
    match = distance.argmin(axis=1)
    kept = distance[np.arange(len(asked)), match] < 1e-6
    m = np.asarray(measured.stiffness, float)[kept]
    s = np.asarray(simulated.stiffness, float)[match[kept]]
    ratio = float(np.median(s / m))
    return {"object": name, "seconds": round(seconds, 1), "measured_points": int(len(asked)),
            "compared_points": int(kept.sum()), "spearman": float(spearmanr(s, m).statistic),
            "median_ratio_simulated_over_measured": ratio, "fitted_wall_young_scale": 1 / ratio,
            "measured_range": [float(m.min()), float(m.max())], "simulated_range": [float(s.min()), float(s.max())],
            "report": run.stdout.strip().splitlines()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--objects", nargs="+", default=["plastic_cup", "shampoo", "box"])
    parser.add_argument("--repeats", type=int, default=1, help="closings per point (the simulator is deterministic "
                                                               "but for a ±0.5 mm, ±1° placement jitter)")
    parser.add_argument("--json", help="also write the result to this file")
    args = parser.parse_args()
    import mujoco

    results = []
    with tempfile.TemporaryDirectory() as folder:
        for name in args.objects:
            results.append(one(name, args.repeats, Path(folder)))
            print(json.dumps(results[-1]), flush=True)
    record = {"benchmark": "stiffness_real_maps", "wall": WALL, "young": YOUNG, "repeats": args.repeats,
              "machine": f"{platform.machine()}, 2 shared CPU cores", "python": platform.python_version(),
              "mujoco": mujoco.__version__, "objects": results}
    if args.json:
        Path(args.json).write_text(json.dumps(record, indent=1) + "\n")
    print(json.dumps(record))


if __name__ == "__main__":
    main()
