"""Time a refinement step (`jaxwork.refine`): grasps × perturbations per step, compile apart.

Per configuration (object, task, batch size, dtype, friction model) it samples the grasps, runs `refine` for
``--steps`` steps and reports the median step (the first step, which compiles, is ``compile_s``) and the
re-scored mean q_w before and after those steps (fresh perturbations). For the first configuration it also
splits one step into its parts, each compiled apart and timed as a median of three: the contacts alone
(perturbed REACH patches, friction wrenches and limit-surface fits), the whole objective forward (contacts,
stiffness, minimal-force solves, work), and its gradient (the step's main cost), as the step takes it (the
default squeeze-normalised applied-force work: no reverse pass through the solver) and through the solver
(``solver_gradient=True``, as the objectives over the minimal forces take it).

Run:  python benchmarks/refine.py [--json] [--steps 3] [--large-steps 2] [--skip-large]
The last line with --json is one JSON object with a record per configuration.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxwork as jw
from jaxwork import pipeline, refinement

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

PERTURBATIONS = 20


def load(name):
    return jw.cup() if name == "cup" else jw.paper_object(name)


def run(name, task_name, grasps_n, model, steps, dtype=jnp.float32, objective="squeeze_work") -> dict:
    obj = load(name)
    grasps = jw.sample_grasps(obj, grasps_n, seed=0, dtype=dtype)
    options = jw.SolverOptions(model=model)
    start = time.perf_counter()
    # candidates=1: no validation scoring after the steps, which this benchmark does not time.
    result = jw.refine(obj, grasps, task_name, steps=steps, num_perturbations=PERTURBATIONS, seed=0,
                       solver_options=options, candidates=1, progress=False, objective=objective)
    total = time.perf_counter() - start
    return {
        "object": name, "task": task_name, "grasps": int(grasps.width.shape[0]), "perturbations": PERTURBATIONS,
        "dtype": jnp.dtype(dtype).name, "model": model, "objective": objective, "steps": steps,
        "step_s": result.step_s, "compile_s": result.compile_s,
        "evaluations_per_s": grasps.width.shape[0] * PERTURBATIONS / result.step_s,
        "mean_q_w_before": float(np.mean(result.before.q_w)), "mean_q_w_after": float(np.mean(result.after.q_w)),
        "accepted_step_fraction": float(np.mean(result.accepted)), "total_s": total,
        "device": jax.devices()[0].device_kind,
    }


def breakdown(name, task_name, grasps_n, dtype=jnp.float32) -> dict:
    """Where a step's time goes: contacts forward, objective forward, objective gradient (median of 3 each)."""
    obj = load(name)
    grasps = jw.sample_grasps(obj, grasps_n, seed=0, dtype=dtype)
    problem = jw.refinement_problem(obj, task_name, dtype=dtype, num_perturbations=PERTURBATIONS, seed=0,
                                    max_approach_change=np.pi / 2)
    setup, config = problem.setup, problem.config
    through = dataclasses.replace(config, solver_gradient=True)
    deltas = jnp.zeros((grasps.width.shape[0], 6), dtype)

    def contacts(d):
        moved = jax.vmap(lambda delta, g: g.perturbed(delta * setup.twist_unit))(d, grasps)
        return pipeline.contacts(setup.model, pipeline.perturbed(moved, setup.model.tangents))

    def forward(d):
        return refinement.batch_shortfall(d, grasps, setup, config)[0]

    def forward_through_solver(d):
        return refinement.batch_shortfall(d, grasps, setup, through)[0]

    record = {"object": name, "task": task_name, "grasps": int(grasps.width.shape[0]),
              "perturbations": PERTURBATIONS, "dtype": jnp.dtype(dtype).name, "model": "ellipsoid",
              "objective": config.objective, "stage": "breakdown", "device": jax.devices()[0].device_kind}
    for label, fn in (("contacts_forward", contacts), ("objective_forward", forward),
                      ("objective_gradient", jax.grad(forward)),
                      ("objective_gradient_through_solver", jax.grad(forward_through_solver))):
        compiled = jax.jit(fn, compiler_options=jw.runtime.CPU_COMPILER_OPTIONS)  # as the refinement step compiles
        compile_s, run_s, _ = _common.time_compiled(compiled, deltas)
        record[f"{label}_s"] = run_s
        record[f"{label}_compile_s"] = compile_s
    return record


def main(argv=None):
    jw.runtime.synchronous_cpu_dispatch()  # jaxlib 0.10 CPU: see jaxwork.runtime
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--steps", type=int, default=3, help="steps per 64-grasp configuration (median of the "
                                                             "steps after the first)")
    parser.add_argument("--large-steps", type=int, default=2, help="steps for the 1,024-grasp configuration")
    parser.add_argument("--skip-large", action="store_true", help="leave out the 1,024-grasp configuration")
    parser.add_argument("--skip-linearized", action="store_true", help="leave out the linearised-model run")
    parser.add_argument("--large-only", action="store_true", help="only the 1,024-grasp configuration")
    parser.add_argument("--note", default="", help="a remark stored with the results (e.g. other load)")
    _common.add_device_argument(parser)
    args = parser.parse_args(argv)
    _common.use_device(args.device)
    records = [] if args.large_only else [breakdown("cup", "lift", 64)]
    if records:
        print(records[-1], flush=True)
    # The 64 × 20 step on the paper's objects and for lifting-and-rotating is also measured, 50 steps each, by
    # refine_study.py (its step_s).
    configs = [] if args.large_only else [("cup", "lift", 64, "ellipsoid", args.steps),
                                          ("cup", "lift", 64, "ellipsoid", args.steps, jnp.float32, "applied_work"),
                                          ("cup", "lift", 64, "ellipsoid", args.steps, jnp.float32, "work")]
    if not (args.skip_linearized or args.large_only):
        configs.append(("cup", "lift", 64, "linearized", args.steps))
    if not args.skip_large:
        configs.append(("cup", "lift", 1024, "ellipsoid", args.large_steps))
    for config in configs:
        records.append(run(*config))
        print(records[-1], flush=True)
    _common.emit({"benchmark": "refine", "environment": _common.environment(), "code": _common.code_version(),
                  "target": "64 x 20 step at most 1 s in float32 on 2 CPU cores (0.1 s on a GPU)", "note": args.note,
                  "records": records}, args.json)


if __name__ == "__main__":
    main()
