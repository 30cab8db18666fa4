"""The oracle's shell against the thin-ring result (issue 38): a ring as long as the pad is wide, pinched across a
diameter by the two pads (`jaxwork.sim.ring`), its deflection against δ = (π/4 − 2/π) F R³ / (E′ I).

For each radius/wall pair, at the oracle's mesh size (20 sections around, as `shell.CupShell`'s; edges about
1 cm on a 3 cm radius) and at half of it, three loads in the linear range (δ about 0.5, 1 and 2 % of R).
The ratio is measured over analytic at the pads' mean force as read back. Writes
``benchmarks/results/ring-check-cpu-2core.json``.

Run:  nice python scripts/ring_check.py        (about a minute on 2 cores)
"""

import json
import platform
import time
from pathlib import Path

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "ring-check-cpu-2core.json"
PAIRS = ((0.030, 0.0005), (0.025, 0.0010), (0.035, 0.0003), (0.022, 0.0007))  # (R, t) m, within shell.FAMILIES
SECTIONS = (20, 40)  # the oracle's cups' 20 around, and twice as fine
STRAINS = (0.005, 0.01, 0.02)  # δ / R of the loads
TOLERANCE = 0.20


def main():
    import mujoco

    from jaxwork.gripper import ParallelJawGripper
    from jaxwork.sim.ring import RingShell, measure_ring, ring_deflection
    from jaxwork.sim.scene import IMPRATIO

    b = ParallelJawGripper().pad_width
    started, rows = time.perf_counter(), []
    for R, t in PAIRS:
        for sections in SECTIONS:
            edge = 2 * 3.141592653589793 * R / sections
            ring = RingShell(radius=R, wall=t, length=b, sections=sections, rings=max(2, round(b / edge) + 1))
            unit = ring_deflection(1.0, R, t, b, ring.young, ring.poisson)
            for r in measure_ring(ring, [s * R / unit for s in STRAINS]):
                mean = sum(r["pad_forces"]) / 2
                ratio = r["delta"] / ring_deflection(mean, R, t, b, ring.young, ring.poisson)
                rows.append({"radius": R, "wall": t, "length": b, "sections": sections, "rings": ring.rings,
                             "edge": edge, "force": r["force"], "pad_force": mean, "delta": r["delta"],
                             "expected": r["expected"], "ratio": ratio, "settled": r["settled"], "time": r["time"],
                             "penetration": r["penetration"]})
                print(f"R {1e3 * R:.0f} mm t {1e3 * t:.1f} mm, {sections} sections ({1e3 * edge:.1f} mm): "
                      f"F {mean:.4f} N, δ {1e3 * r['delta']:.3f} mm vs {1e3 * r['expected']:.3f} mm, "
                      f"ratio {ratio:.3f}{'' if r['settled'] else ' (not settled)'}", flush=True)
    worst = {s: max(abs(r["ratio"] - 1) for r in rows if r["sections"] == s) for s in SECTIONS}
    result = {"what": "thin-ring check of the oracle's shell (issue 38)",
              "formula": "delta = (pi/4 - 2/pi) F R^3 / (E' I), I = b t^3 / 12, E' = E / (1 - nu^2)",
              "tolerance": TOLERANCE, "worst_relative_error_by_sections": {str(k): v for k, v in worst.items()},
              "within_tolerance_by_sections": {str(k): v <= TOLERANCE for k, v in worst.items()},
              "impratio": IMPRATIO, "rows": rows, "wall_s": time.perf_counter() - started, "mujoco": mujoco.__version__,
              "python": platform.python_version(), "device": "cpu, 2 cores shared"}
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}))


if __name__ == "__main__":
    main()
