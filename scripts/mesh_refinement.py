"""Does the oracle's answer depend on its mesh? (issue 38)

One procedural cup (`shell.procedural_cups()["sim_cup"]`, the paper's plastic cup's size, 0.5 mm PET) at the
oracle's mesh (20 sections around, 12 rings up: edges about 9 mm) and with every edge halved (40 x 23):

- the stiffness at a handful of probe points (one closing each at 20 N, `acquisition.measure`; the simulator is
  deterministic);
- the labels of a fixed small plan of trials (planned grasps from each region, executed as planned, the lift task
  at 20 N and at 80 N), with the outcome measures under them: ``peak_strain`` (the old ``recovered``'s strain
  proxy), ``residual`` (the released wall's distance from its rest shape, the new ``recovered``) and the volume
  loss (``intact`` and ``spilled``).

Writes ``benchmarks/results/mesh-refinement-cpu-2core.json``.

Run:  nice python scripts/mesh_refinement.py [--grasps 3] [--processes 2]   (about 30 minutes on 2 cores: a
halved mesh has 961 vertices, and steps about 10 times slower)
"""

import argparse
import dataclasses
import json
import multiprocessing
import platform
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "mesh-refinement-cpu-2core.json"
MESHES = {"oracle": (20, 12), "halved": (40, 23)}  # (sections, rings)
PROBE_HEIGHTS = (0.03, 0.05, 0.07, 0.09, 0.105)  # m, at angle 0
FORCES = (20.0, 80.0)  # N per pad
_SCENES: dict = {}


def _shell(mesh: str):
    from jaxwork.sim.shell import procedural_cups

    sections, rings = MESHES[mesh]
    return dataclasses.replace(procedural_cups()["sim_cup"], sections=sections, rings=rings)


def _scene(mesh: str):
    from jaxwork.sim.scene import Scene

    if mesh not in _SCENES:
        _SCENES[mesh] = Scene(_shell(mesh))
    return _SCENES[mesh]


def _job(job):
    mesh, kind, spec = job
    started = time.perf_counter()
    scene = _scene(mesh)
    if kind == "probe":
        from jaxwork.sim.acquisition import measure

        m = measure(scene, spec["height"], 0.0, 20.0, opening=spec["opening"])
        out = {"stiffness": m.stiffness, "settled": m.settled, "settle_time": m.settle_time}
    else:
        from jaxwork.sim.runner import params_to_pose
        from jaxwork.sim.trials import MAX_RESIDUAL, run_trial

        row = run_trial(scene, params_to_pose(spec["pose"]), spec["width"], "lift", squeeze_force=spec["force"])
        out = {k: row.get(k) for k in ("success", "held", "intact", "recovered", "spilled", "settled", "settle_time",
                                       "peak_strain", "residual", "max_volume_loss", "squeeze", "slip")}
        if row.get("settled"):  # the label as the stored data defined it: held, intact, the strain proxy, no spill
            out["recovered_strain_proxy"] = bool(row["recovered"] and row["peak_strain"] <= scene.shell.yield_strain
                                                 and row["residual"] is not None and row["residual"] <= MAX_RESIDUAL)
            out["success_old"] = bool(row["held"] and row["intact"] and out["recovered_strain_proxy"]
                                      and not row["spilled"])
    return mesh, kind, spec, {**out, "wall_s": time.perf_counter() - started}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grasps", type=int, default=3)
    parser.add_argument("--processes", type=int, default=2)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args(argv)

    import mujoco

    from jaxwork.sim.acquisition import plan_probes
    from jaxwork.sim.runner import plan_grasps, pose_to_params
    from jaxwork.sim.scene import IMPRATIO

    coarse = _shell("oracle")
    probes = plan_probes(coarse, np.array(PROBE_HEIGHTS), np.zeros(len(PROBE_HEIGHTS)))
    probe_specs = [{"height": p.height, "opening": p.opening} for p in probes if p.status != "skipped"]
    grasps = plan_grasps(coarse, args.grasps, seed=0)
    trial_specs = [{"pose": pose_to_params(T), "width": float(w), "region": region, "force": force}
                   for T, w, region in grasps for force in FORCES]
    jobs = [(mesh, "probe", s) for s in probe_specs for mesh in MESHES]
    jobs += [(mesh, "trial", s) for s in trial_specs for mesh in MESHES]
    jobs.sort(key=lambda j: j[0] != "halved")  # the slow ones first
    started = time.perf_counter()
    results: dict = {}
    with multiprocessing.get_context("spawn").Pool(args.processes) as pool:
        for mesh, kind, spec, out in pool.imap_unordered(_job, jobs):
            key = (kind, json.dumps(spec, sort_keys=True))
            results.setdefault(key, {"kind": kind, "spec": spec})[mesh] = out
            print(mesh, kind, {k: spec[k] for k in spec if k != "pose"}, out, flush=True)
    rows = list(results.values())
    probes_out = [r for r in rows if r["kind"] == "probe"]
    trials_out = [r for r in rows if r["kind"] == "trial"]
    change = [abs(r["halved"]["stiffness"] / r["oracle"]["stiffness"] - 1) for r in probes_out]

    def flips(field):
        pairs = [(r["oracle"].get(field), r["halved"].get(field)) for r in trials_out]
        pairs = [(a, b) for a, b in pairs if a is not None and b is not None]
        return {"changed": int(sum(a != b for a, b in pairs)), "of": len(pairs),
                "fraction": float(np.mean([a != b for a, b in pairs])) if pairs else None}

    def measure(field):
        return {mesh: [r[mesh].get(field) for r in trials_out] for mesh in MESHES}

    result = {
        "what": "mesh refinement of the oracle (issue 38): sim_cup at the oracle's mesh and with edges halved",
        "meshes": {k: {"sections": s, "rings": n, "edge_around_m": 2 * np.pi * float(_shell(k).mid_radius(
            _shell(k).height / 2)) / s, "edge_up_m": (_shell(k).height - _shell(k).wall) / (n - 1)}
            for k, (s, n) in MESHES.items()},
        "stiffness_relative_change": {"per_probe": change, "max": max(change), "median": float(np.median(change))},
        "label_changes": {f: flips(f) for f in ("success", "held", "intact", "recovered", "spilled", "success_old",
                                                "recovered_strain_proxy")},
        "outcome_measures": {f: measure(f) for f in ("peak_strain", "residual", "max_volume_loss", "squeeze")},
        "impratio": IMPRATIO, "probes": probes_out, "trials": trials_out, "wall_s": time.perf_counter() - started,
        "mujoco": mujoco.__version__, "python": platform.python_version(), "device": "cpu, 2 cores shared",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps({k: result[k] for k in ("stiffness_relative_change", "label_changes", "outcome_measures")}))


if __name__ == "__main__":
    main()
