"""Implicit gradients of the minimal total force: the dual method (with its polish) against the primal–dual method.

    python benchmarks/solver_gradients.py [--json] [--instances 2000] [--objects plastic_cup]

On the float64 problems of `benchmarks/solver.py` (same sampling and seed), the gradient of ``Σ F`` with
respect to the disturbance, the centre of mass and every contact's ``A_scaled`` is taken through each method
(``jax.grad`` under ``vmap``); over the problems the dual method holds, the relative difference of the two
gradients (2-norm over all entries) is reported as median, p99 and max, with whether every entry is finite.
The last line with --json is one JSON object.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)  # a benchmark, not the library

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, code_version, emit, environment, use_device  # noqa: E402
from solver import build_instances  # noqa: E402

from jaxwork import objects  # noqa: E402
from jaxwork.runtime import synchronous_cpu_dispatch  # noqa: E402
from jaxwork.solver import GraspProblem, SolverOptions, solve_min_force  # noqa: E402

FIELDS = ("disturbance", "center_of_mass", "A_scaled")


def gradients(problems, method: str) -> np.ndarray:
    """``∂ΣF/∂(disturbance, centre of mass, A_scaled)`` per problem, flattened, ``(B, 6 + 3 + 72)``."""
    options = SolverOptions(method=method)

    def one(problem):
        def total(*values):
            return solve_min_force(GraspProblem(**{**vars(problem), **dict(zip(FIELDS, values, strict=True))}),
                                   options).total_force
        return jax.grad(total, argnums=tuple(range(len(FIELDS))))(*(getattr(problem, f) for f in FIELDS))

    parts = jax.jit(jax.vmap(one))(problems)
    return np.concatenate([np.asarray(x).reshape(x.shape[0], -1) for x in parts], axis=1)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--instances", type=int, default=2000)
    parser.add_argument("--perturbations", type=int, default=10)
    parser.add_argument("--objects", nargs="+", default=["plastic_cup"])
    add_device_argument(parser)
    args = parser.parse_args(argv)
    use_device(args.device)
    synchronous_cpu_dispatch()
    records = []
    for name in args.objects:
        obj = objects.cup() if name == "cup" else objects.paper_object(name)
        problems, _ = build_instances(obj, args.instances, args.perturbations, jnp.float64)
        held = np.asarray(jax.jit(jax.vmap(lambda p: solve_min_force(p, SolverOptions(method="dual")).resisted))(
            problems))
        dual, primal_dual = gradients(problems, "dual"), gradients(problems, "primal-dual")
        scale = np.maximum(np.linalg.norm(primal_dual, axis=1), 1e-300)
        rel = (np.linalg.norm(dual - primal_dual, axis=1) / scale)[held]
        records.append({"object": name, "instances": args.instances, "held": int(held.sum()), "dtype": "float64",
                        "with_respect_to": list(FIELDS), "rel_diff_median": float(np.median(rel)),
                        "rel_diff_p99": float(np.percentile(rel, 99)), "rel_diff_max": float(rel.max()),
                        "dual_all_finite": bool(np.isfinite(dual).all()),
                        "compared_with": "primal-dual method, smoothing 1e-6 (the dual's polish is exact)",
                        "device": environment()["device"]})
    emit({"benchmark": "solver_gradients", "environment": {**environment(), **code_version()},
          "records": records}, args.json)


if __name__ == "__main__":
    main()
