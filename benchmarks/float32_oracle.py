"""float32 against float64 on the stored oracle dataset's grasps: unconverged lanes and total-force error.

    python benchmarks/float32_oracle.py [--json] [--perturbations 20] [--methods dual primal-dual]

Every planned grasp of `jaxwork/data/sim_trials` is scored as `evaluate.score_dataset` scores it (its object,
friction, squeeze force as ``F_max``, the tasks its trials ran), in float32 and in float64, with each
ellipsoid solver method. Per method: the fraction of float32 lanes (grasp × perturbation × task pose) that end
other than `CONVERGED`, split by result code, and the float32 total force's relative error against float64's
over the lanes both hold (median, p99, max), and how often the verdicts differ. The last line with --json is
one JSON object.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # a benchmark, not the library: float64 is one of the two runs

import jax.numpy as jnp  # noqa: E402
import jaxlie  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, code_version, emit, environment, use_device  # noqa: E402

from jaxwork.evaluate import DEFAULT_SQUEEZE_FORCE, load_dataset  # noqa: E402
from jaxwork.gripper import Grasp, ParallelJawGripper  # noqa: E402
from jaxwork.runtime import synchronous_cpu_dispatch  # noqa: E402
from jaxwork.scoring import score_tasks  # noqa: E402
from jaxwork.solver import Result, SolverOptions  # noqa: E402
from jaxwork.tasks import Task  # noqa: E402


def lanes(dataset, dtype, options, perturbations):
    """Total force, verdict and result code of every lane, concatenated over objects and tasks."""
    total, held, code = [], [], []
    groups = {}
    for row in dataset.rows:
        key = (row["object"], float(row.get("squeeze_force", DEFAULT_SQUEEZE_FORCE)))
        groups.setdefault(key, []).append(row)
    for (name, force), rows in groups.items():
        unique = list(dict.fromkeys((tuple(r["T_object_gripper"]), r["width"]) for r in rows))
        tasks = sorted({r["task"] for r in rows})
        grasps = Grasp(jaxlie.SE3(jnp.asarray(np.array([u[0] for u in unique]), dtype)),
                       jnp.asarray(np.array([u[1] for u in unique]), dtype))
        scored = score_tasks(dataset.objects[name], grasps, [Task.named(t) for t in tasks],
                             friction=dataset.friction[name], num_perturbations=perturbations, dtype=dtype,
                             gripper=ParallelJawGripper(min_force=min(20.0, force), max_force=force),
                             solver_options=options, progress=False)
        for task in tasks:
            s = scored[task]
            total.append(np.asarray(s.total_force, np.float64).ravel())
            held.append(np.asarray(s.resisted).ravel())
            code.append(np.asarray(s.solver_result).ravel())
    return np.concatenate(total), np.concatenate(held), np.concatenate(code)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--perturbations", type=int, default=20)
    parser.add_argument("--methods", nargs="+", default=["dual", "primal-dual"])
    add_device_argument(parser)
    args = parser.parse_args(argv)
    use_device(args.device)
    synchronous_cpu_dispatch()
    dataset = load_dataset()
    records = []
    for method in args.methods:
        options = SolverOptions(method=method)
        t64, h64, _ = lanes(dataset, jnp.float64, options, args.perturbations)
        t32, h32, c32 = lanes(dataset, jnp.float32, options, args.perturbations)
        both = h32 & h64
        rel = np.abs(t32[both] - t64[both]) / np.maximum(t64[both], 1e-12)
        record = {"method": method, "dtype": "float32 vs float64", "lanes": int(t32.size),
                  "held_fraction_float64": float(h64.mean()), "verdict_agreement": float(np.mean(h32 == h64)),
                  "total_force_rel_err_median": float(np.median(rel)),
                  "total_force_rel_err_p99": float(np.percentile(rel, 99)),
                  "total_force_rel_err_max": float(rel.max()),
                  "fraction_not_converged": float(np.mean(c32 != Result.CONVERGED)),
                  "fraction_not_converged_held": float(np.mean(c32[h32] != Result.CONVERGED)),
                  **{f"fraction_{code.name.lower()}": float(np.mean(c32 == code)) for code in Result},
                  "device": environment()["device"]}
        records.append(record)
    emit({"benchmark": "float32_oracle", "environment": {**environment(), **code_version()},
          "perturbations": args.perturbations, "records": records}, args.json)


if __name__ == "__main__":
    main()
