"""Do the oracle's squeezes settle? (issue 38)

On a fixed sample of trial plans across the procedural families (`jaxwork.sim.shell.draw_spec`, seeded: cups,
bottles and the stored dataset's mesh solids), each planned grasp executed with the trials' pose error and
squeezed (`jaxwork.sim.acquisition.squeeze`, the trials' and the acquisition's closing) at 20 N (the floor arm)
or at a force drawn log-uniformly in the planned arm's range (`runner.PLANNED_RANGE`, so that crushes are in the
sample); and a few of each object's stiffness-acquisition closings. Reports the fraction that settled within
`acquisition.SQUEEZE_TIME` and the settle times (median, 95th percentile), and writes
``benchmarks/results/settle-check-cpu-2core.json``.

Run:  nice python scripts/settle_check.py [--specs 8] [--grasps 6] [--probes 3]   (about 10 minutes on 2 cores)
"""

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "settle-check-cpu-2core.json"
MESHES = ("vase.obj", "shampoo.obj", "heavy_jar.obj")


def specs(count: int, seed: int) -> list[str]:
    from jaxwork.evaluate import ORACLE_DATASET
    from jaxwork.sim.shell import draw_spec

    rng = np.random.default_rng(seed)
    objects = Path(ORACLE_DATASET) / "objects"
    kinds = ["cup", "bottle", "mesh"]
    out = []
    for i in range(count):
        kind = kinds[i % 3]
        out.append(draw_spec(kind, rng, str(objects / MESHES[(i // 3) % len(MESHES)]) if kind == "mesh" else None))
    return out


def stats(rows) -> dict:
    times = np.array([r["time"] for r in rows if r["settled"]])
    return {"count": len(rows), "settled": int(sum(r["settled"] for r in rows)),
            "fraction": float(np.mean([r["settled"] for r in rows])) if rows else None,
            "time_median": float(np.median(times)) if len(times) else None,
            "time_p95": float(np.percentile(times, 95)) if len(times) else None,
            "time_max": float(times.max()) if len(times) else None}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--specs", type=int, default=8)
    parser.add_argument("--grasps", type=int, default=6)
    parser.add_argument("--probes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=38)
    parser.add_argument("--out", default=str(OUT))
    parser.add_argument("--specs-from", help="take the object specs from an earlier result's rows (the same sample)")
    args = parser.parse_args(argv)

    import mujoco

    from jaxwork.gripper import ROTATION_STD, TRANSLATION_STD
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.acquisition import (
        SETTLE_FORCE,
        SETTLE_TOLERANCE,
        SETTLE_WINDOW,
        SQUEEZE_TIME,
        default_probes,
        measure,
        plan_probes,
        squeeze,
    )
    from jaxwork.sim.runner import PLANNED_RANGE, draw_execution, plan_grasps
    from jaxwork.sim.scene import Scene

    rng = np.random.default_rng(args.seed)
    squeezes, closings = [], []
    started = time.perf_counter()
    chosen = specs(args.specs, args.seed)
    if args.specs_from:
        earlier = json.loads(Path(args.specs_from).read_text())["rows"]["squeezes"]
        chosen = list(dict.fromkeys(r["spec"] for r in earlier))
    for spec in chosen:
        shell = parse_object_spec(spec)
        scene = Scene(shell)
        grasps = plan_grasps(shell, args.grasps, seed=args.seed)
        for k, (T, width, region) in enumerate(grasps):
            _, (executed,), _ = draw_execution(rng, [(T, width)], (TRANSLATION_STD, ROTATION_STD), scene)
            force = 20.0 if k % 2 == 0 else float(np.exp(rng.uniform(*np.log(PLANNED_RANGE))))
            scene.reset(executed, width)
            times: list = []
            L_s, L_e, settled = squeeze(scene, force, times=times)
            loss = 1 - scene.enclosed_volume() / scene.rest_volume
            squeezes.append({"spec": spec, "region": region, "force": force, "settled": bool(settled),
                             "time": times[0], "contact": bool(np.isfinite(L_s)),
                             "squeeze": float(L_s - L_e) if np.isfinite(L_s) else None, "volume_loss": float(loss)})
            print(f"{shell.name} {region:8s} {force:6.1f} N settled={settled!s:5} {times[0]:.3f} s "
                  f"loss {100 * loss:.1f} %", flush=True)
        probes = [p for p in plan_probes(shell, *default_probes(shell)) if p.status != "skipped"]
        for p in [probes[i] for i in np.linspace(0, len(probes) - 1, args.probes).round().astype(int)]:
            m = measure(scene, p.height, p.angle, 20.0, opening=p.opening)
            closings.append({"spec": spec, "height": p.height, "settled": bool(m.settled), "time": m.settle_time,
                             "stiffness": m.stiffness})
            print(f"{shell.name} probe {p.height:.3f} m settled={m.settled!s:5} {m.settle_time:.3f} s "
                  f"s={m.stiffness:.0f} N/m", flush=True)
    crush = [r for r in squeezes if r["volume_loss"] > 0.10]
    from jaxwork.sim.scene import IMPRATIO

    result = {
        "what": "settle check of the oracle's squeezes (issue 38)", "impratio": IMPRATIO,
        "rule": {"settle_tolerance_m": SETTLE_TOLERANCE, "settle_window_s": SETTLE_WINDOW,
                 "settle_force_fraction_of_mean": SETTLE_FORCE, "squeeze_time_s": SQUEEZE_TIME},
        "squeezes": stats(squeezes), "squeezes_floor_20N": stats([r for r in squeezes if r["force"] == 20.0]),
        "squeezes_crushing": stats(crush), "acquisition_closings": stats(closings),
        "wall_s": time.perf_counter() - started, "mujoco": mujoco.__version__, "python": platform.python_version(),
        "device": "cpu, 2 cores shared", "rows": {"squeezes": squeezes, "closings": closings},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}))


if __name__ == "__main__":
    main()
