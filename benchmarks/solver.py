"""Minimal-force solver: JAX (batched, both friction models, float32 and float64) against HiGHS one grasp at a time.

    python benchmarks/solver.py [--json] [--quick] [--instances 10000] [--highs-instances 1000] [--objects plastic_cup]

Instances: for each object (default the paper's plastic_cup; ``cup`` is the built-in `objects.cup`),
`pipeline.sample_grasp_problems` draws antipodal grasps, ``--perturbations`` pose perturbations each, and two
tasks per pose: a lift (gravity ``-z``) and gravity rotated 45° (``(0, -0.7071, -0.7071)``); a few more are
generated than needed and the first ``--instances`` are kept. They are built once in float64 by the float64
pipeline; the float32 runs solve problems built by the float32 pipeline (``dtype=float32``, same seed, so the
same grasps), so float32 is float32 end to end. Every configuration solves the same instances.

JAX: for each model (``ellipsoid``; ``linearized`` with ``--directions`` hyperplanes) and dtype,
`solver.solve_with_second_tries` (``jit(vmap(solve_min_force))`` and, for the dual method, second tries for
the lanes left uncertified) over the batch in host-loop chunks of ``--chunk`` (one compiled shape; the last
chunk padded; each chunk's rows spread over every device, one per CPU core), compile time apart, median of
``--repeats`` -> ``jax_per_s``.

HiGHS: `reference.reference_min_force_lp` (the paper's linearised LP, scipy ``linprog``) in a plain Python
loop, one problem at a time, on the first ``--highs-instances`` of the same float64 instances (a loop over all
10,000 takes minutes; its per-second rate is what matters) -> ``highs_per_s``; ``speedup = jax_per_s /
highs_per_s``. The ellipsoid model has no HiGHS counterpart; its records are timed against the same loop, the
per-grasp solver a user would otherwise write (``reference_model``).

Agreement (``compared_with`` names the reference of each record):
  - linearized: against HiGHS on the HiGHS subset. ``max_rel_err``, ``p99_rel_err``, ``median_rel_err`` of
    the total force over the instances both call feasible; ``feasibility_agreement``: the fraction where
    `SolverResult.resisted` equals HiGHS's feasible. The float32 records solve float32-built problems, so their
    errors include the float32 contact pipeline; ``cast_*`` fields give the same measures for the float64
    problems cast to float32 (the solver's part alone). ``*_well_posed`` fields restrict to the problems whose
    valid limit surfaces have condition number at most 1e8 (as tests/test_solver_reference.py does).
  - ellipsoid, each ``method`` (``dual``: the default, `solver.Dual`; ``primal-dual``):
    float64 against the JAX linearized float64 result on all instances (a model gap, not an error: the polytope
    of M planes contains the ellipsoid, so the ellipsoid needs at least as much force); the float64 dual also
    ``vs_primal_dual_*``. float32 against the float64 dual on all instances (exact and certified) over the
    lanes both hold, ``every_lane_rel_err_*`` over every lane, ``cast_*`` for the float64 problems cast to
    float32, and ``clarabel_same_problems_*`` against Clarabel on the float32-built problems themselves (the
    solver's error without the float32 pipeline's). Dual records give ``fraction_uncertified`` (`UNCERTIFIED`).
  - ellipsoid, both dtypes: ``clarabel_*`` fields against Clarabel (`reference.reference_min_force_cone`, the
    exact cone, one problem at a time) on the HiGHS subset's float64 problems, over those it decided.
  - qpax (optional, ``pip install qpax``): the same linearised LP in SI units through ``qpax.solve_qp``, batched
    like the JAX solver, against HiGHS.

Iterations: median, p99 and max over the batch, the fractions CONVERGED / STALLED / MAX_ITERATIONS (also
split by verdict), and ``lane_utilisation``: iterations taken over iterations run, since under ``vmap`` each
chunk runs as long as its slowest lane. ``instances`` (top level) records both builds, the fraction of
well-posed problems, and how far the float32 pipeline's friction sets (``A_scaled⁻¹``) lie from float64's.

The last line with --json is one JSON object.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, code_version, emit, environment, time_compiled, use_device  # noqa: E402

from jaxwork import objects, runtime  # noqa: E402
from jaxwork.chunking import shard_rows  # noqa: E402
from jaxwork.limit_surface import ellipsoid_directions  # noqa: E402
from jaxwork.pipeline import sample_grasp_problems  # noqa: E402
from jaxwork.reference import reference_min_force_cone, reference_min_force_lp  # noqa: E402
from jaxwork.runtime import synchronous_cpu_dispatch  # noqa: E402
from jaxwork.solver import (  # noqa: E402
    CONVERGED,
    MAX_ITERATIONS,
    STALLED,
    UNCERTIFIED,
    SolverOptions,
    solve_with_second_tries,
)

GRAVITY = ((0.0, 0.0, -1.0), (0.0, -0.7071, -0.7071))  # lift, and gravity with the object tilted 45°
SEED = 0
MAX_CONDITION = 1e8  # a valid contact's A_scaled above this is ill posed (tests/test_solver_reference.py)
TARGETS = {"ellipsoid_float64_per_s": 10000, "ellipsoid_float32_per_s": 20000}
CONFIGS = (("ellipsoid", "dual"), ("ellipsoid", "primal-dual"), ("linearized", "primal-dual"))
"""(model, method) pairs timed; the dual first, so its float64 result is the reference of the others."""
QPAX_MAX_ITER = 50  # as SolverOptions.max_iterations
QPAX_CHUNK = 1000  # qpax builds a (p, p) diagonal per problem (p = N (M + 2) rows): 2 MB each at M = 256
QPAX_TOL = {"float64": 1e-5, "float32": 1e-3}  # qpax's absolute KKT tolerance (its default is 1e-5)


_START = time.perf_counter()


def log(message: str) -> None:
    """Progress on stderr (the JSON line stays last on stdout)."""
    load = os.getloadavg()[0]
    print(f"[{time.perf_counter() - _START:7.1f} s, load {load:.1f}] {message}", file=sys.stderr, flush=True)


def timed(fn, *args, repeats: int):
    """`time_compiled`, plus this process's CPU seconds and the 1-minute load average around it (the timings
    are wall clock: other work on the machine slows them down)."""
    cpu, load = time.process_time(), os.getloadavg()[0]
    compile_s, run_s, out = time_compiled(fn, *args, repeats=repeats)
    return compile_s, run_s, out, {"cpu_s": time.process_time() - cpu, "load_average": [load, os.getloadavg()[0]]}


def build_instances(obj, count: int, perturbations: int, dtype) -> tuple[object, float]:
    """The first ``count`` problems of ``obj`` (grasp-major rows), and the seconds it took."""
    per_grasp = perturbations * len(GRAVITY)
    grasps = math.ceil(1.1 * count / per_grasp) + 1
    start = time.perf_counter()
    for _ in range(3):  # the sampler may find fewer grasps than asked for
        problems = sample_grasp_problems(obj, grasps, perturbations, GRAVITY, seed=SEED, dtype=dtype,
                                         chunk=min(1000, grasps * perturbations))
        if problems.disturbance.shape[0] >= count:
            return jax.tree.map(lambda x: x[:count], problems), time.perf_counter() - start
        grasps *= 2
    raise RuntimeError(f"{obj.name}: only {problems.disturbance.shape[0]} of {count} problems could be sampled")


def cast(problems, dtype):
    return jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, problems)


def chunked(solve_one, chunk: int, *, batch=None):
    """``problems -> results`` by ``jit(vmap(solve_one))`` (compiled with the options `solver.solve_batch`
    has, `runtime.CPU_COMPILER_OPTIONS`), or by ``batch`` (a host function of a whole batch), over host-loop
    chunks, the last one padded."""
    batched = batch or jax.jit(jax.vmap(solve_one), compiler_options=runtime.CPU_COMPILER_OPTIONS)

    def run(problems):
        n = problems.disturbance.shape[0]
        outs = []
        for start in range(0, n, chunk):
            part = jax.tree.map(lambda x, s=start: x[s:s + chunk], problems)
            short = chunk - part.disturbance.shape[0]
            if short:
                part = jax.tree.map(lambda x, k=short: jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)]), part)
            # Rows spread over every device (one per CPU core: `_common.use_device`), as `jaxwork.score` does.
            outs.append(jax.tree.map(lambda x, k=chunk - short: x[:k], batched(shard_rows(part))))
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)

    return run


def well_posed(problems) -> np.ndarray:
    evals = np.linalg.eigvalsh(np.asarray(problems.A_scaled, np.float64))  # (B, N, 6)
    ok = evals[..., 0] * MAX_CONDITION >= evals[..., -1]
    return np.all(ok | ~np.asarray(problems.valid), axis=-1)


def compare(total, verdict, ref_total, ref_verdict, prefix: str = "") -> dict:
    """Relative error of the total over the instances both call feasible, and verdict agreement."""
    total, ref_total = np.asarray(total, np.float64), np.asarray(ref_total, np.float64)
    verdict, ref_verdict = np.asarray(verdict, bool), np.asarray(ref_verdict, bool)
    both = verdict & ref_verdict
    rel = np.abs(total[both] - ref_total[both]) / np.abs(ref_total[both])
    stat = (lambda f: float(f(rel)) if rel.size else None)  # noqa: E731  (None, not NaN: strict JSON)
    return {f"{prefix}max_rel_err": stat(np.max), f"{prefix}p99_rel_err": stat(lambda r: np.percentile(r, 99)),
            f"{prefix}median_rel_err": stat(np.median),
            f"{prefix}feasibility_agreement": float(np.mean(verdict == ref_verdict)) if verdict.size else None,
            f"{prefix}both_feasible": int(both.sum())}


def iteration_stats(iterations, codes, chunk: int, resisted=None) -> dict:
    iterations = np.asarray(iterations)
    # Under vmap a chunk runs as long as its slowest lane: the work done is chunk × its max iterations.
    done = sum(len(part) * part.max() for part in np.array_split(iterations, range(chunk, len(iterations), chunk)))
    stats = {"median_iterations": float(np.median(iterations)), "mean_iterations": float(np.mean(iterations)),
             "p99_iterations": float(np.percentile(iterations, 99)), "max_iterations": int(iterations.max()),
             "lane_utilisation": float(iterations.sum() / done)}
    if codes is not None:
        codes = np.asarray(codes)
        stats.update(fraction_converged=float(np.mean(codes == CONVERGED)),
                     fraction_stalled=float(np.mean(codes == STALLED)),
                     fraction_max_iterations=float(np.mean(codes == MAX_ITERATIONS)))
    if codes is not None and resisted is not None:
        resisted = np.asarray(resisted, bool)
        of = lambda f, a: float(f(a)) if a.size else None  # noqa: E731
        stats.update(fraction_stalled_resisted=of(np.mean, codes[resisted] == STALLED),
                     fraction_stalled_not_resisted=of(np.mean, codes[~resisted] == STALLED),
                     median_iterations_resisted=of(np.median, iterations[resisted]),
                     median_iterations_not_resisted=of(np.median, iterations[~resisted]))
    return stats


def highs_loop(problems64, count: int, directions) -> dict:
    host = jax.tree.map(np.asarray, problems64)
    items = [jax.tree.map(lambda x, i=i: x[i], host) for i in range(count)]
    total, feasible, error = np.full(count, np.inf), np.zeros(count, bool), np.zeros(count, bool)
    load, cpu, start = os.getloadavg()[0], time.process_time(), time.perf_counter()
    for i, problem in enumerate(items):
        try:
            ref = reference_min_force_lp(problem, directions)
            total[i], feasible[i] = ref.total_force, ref.feasible
        except np.linalg.LinAlgError:  # numpy's Cholesky fails on some nearly singular fits
            error[i] = True
    seconds = time.perf_counter() - start
    return {"total": total, "feasible": feasible, "error": error, "seconds": seconds, "per_s": count / seconds,
            "cpu_s": time.process_time() - cpu, "load_average": [load, os.getloadavg()[0]]}


def clarabel_loop(problems64, count: int) -> dict:
    """`reference.reference_min_force_cone` (Clarabel, the exact ellipsoid) one problem at a time; ``decided``
    marks the problems it solved or proved infeasible."""
    host = jax.tree.map(np.asarray, problems64)
    items = [jax.tree.map(lambda x, i=i: x[i], host) for i in range(count)]
    start = time.perf_counter()
    refs = [reference_min_force_cone(problem) for problem in items]
    seconds = time.perf_counter() - start
    return {"total": np.array([r.total_force for r in refs]), "feasible": np.array([r.feasible for r in refs]),
            "decided": np.array([r.status in (0, 2) for r in refs]), "seconds": seconds, "per_s": count / seconds}


def vs_clarabel(clarabel: dict, total, verdict, prefix: str = "clarabel_") -> dict:
    """`compare` against Clarabel over the problems it decided."""
    n = len(clarabel["total"])
    mask = clarabel["decided"]
    return {**compare(np.asarray(total)[:n][mask], np.asarray(verdict)[:n][mask], clarabel["total"][mask],
                      clarabel["feasible"][mask], prefix), f"{prefix}instances": int(mask.sum())}


def vs_highs(highs: dict, total, verdict, prefix: str = "") -> dict:
    """`compare` against the HiGHS loop over its instances (those where HiGHS ran), and over the well-posed ones."""
    n = len(highs["total"])
    total, verdict = np.asarray(total)[:n], np.asarray(verdict)[:n]
    out = {}
    for mask, suffix in ((~highs["error"], ""), (~highs["error"] & highs["well_posed"], "_well_posed")):
        stats = compare(total[mask], verdict[mask], highs["total"][mask], highs["feasible"][mask], prefix)
        if suffix:
            stats = {k: v for k, v in stats.items() if k in (f"{prefix}max_rel_err", f"{prefix}feasibility_agreement")}
        out.update({k + suffix: v for k, v in stats.items()})
    return out


# -----------------------------------------------------------------------------------------------------------
# qpax: the same linearised LP in SI units (variables per contact: scaled friction wrench f (6), normal force F)


def _skew(v):
    zero = jnp.zeros_like(v[0])
    return jnp.array([[zero, -v[2], v[1]], [v[2], zero, -v[0]], [-v[1], v[0], zero]])


def _lp_matrices(problem, directions):
    """``min cᵀx  s.t.  A x = b, G x ≤ h`` as `reference.reference_min_force_lp` writes it; an invalid contact
    keeps its rows with ``F ≤ 0`` (so ``F = f = 0``) and no equilibrium columns, so every system stays regular."""
    n, m = problem.A_scaled.shape[0], directions.shape[0]
    dtype = problem.A_scaled.dtype
    A_ls = problem.A_scaled
    chol = jnp.linalg.cholesky(A_ls)
    shift = 1e-3 * jnp.trace(A_ls, axis1=1, axis2=2)[:, None, None] * jnp.eye(6, dtype=dtype)
    fallback = jnp.linalg.cholesky(A_ls + shift)
    chol = jnp.where(jnp.all(jnp.isfinite(chol), axis=(1, 2), keepdims=True), chol, fallback)
    G = jnp.zeros((n * (m + 2), 7 * n), dtype)
    h = jnp.zeros(n * (m + 2), dtype)
    A = jnp.zeros((6, 7 * n), dtype)
    for j in range(n):
        r0, c0 = j * (m + 2), 7 * j
        G = G.at[r0:r0 + m, c0:c0 + 6].set(directions @ chol[j].T).at[r0:r0 + m, c0 + 6].set(-1.0)  # nₘ·pₘ = 1
        G = G.at[r0 + m, c0 + 6].set(-1.0).at[r0 + m + 1, c0 + 6].set(1.0)
        h = h.at[r0 + m + 1].set(jnp.where(problem.valid[j], problem.max_force, 0.0))
        to_si = jnp.concatenate([jnp.ones(3, dtype), jnp.full(3, 1.0, dtype) * problem.length_scale[j]])
        about_com = jnp.eye(6, dtype=dtype).at[3:, :3].set(_skew(problem.centers[j] - problem.center_of_mass))
        cols = jnp.concatenate([about_com * to_si[None, :], (about_com @ problem.normal_wrenches[j])[:, None]], 1)
        A = A.at[:, c0:c0 + 7].set(jnp.where(problem.valid[j], cols, 0.0))
    c = jnp.zeros(7 * n, dtype).at[6::7].set(1.0)
    return c, A, -problem.disturbance, G, h


def qpax_solver(qpax, directions, dtype):
    tol = QPAX_TOL[jnp.dtype(dtype).name]

    def solve(problem):
        c, A, b, G, h = _lp_matrices(problem, directions)
        x, _, _, _, converged, iterations = qpax.solve_qp(jnp.zeros((c.shape[0],) * 2, dtype), c, A, b, G, h,
                                                          solver_tol=tol, max_iter=QPAX_MAX_ITER)
        # qpax's flag alone also marks some infeasible LPs (NaN iterates): require a finite, feasible point.
        check = 10 * tol
        feasible = (jnp.all(jnp.isfinite(x)) & (jnp.max(jnp.abs(A @ x - b)) <= check * (1 + jnp.max(jnp.abs(b))))
                    & (jnp.max(G @ x - h) <= check))
        return {"total_force": jnp.sum(x[6::7]), "resisted": (converged == 1) & feasible,
                "converged": converged == 1, "iterations": iterations}

    return solve


# -----------------------------------------------------------------------------------------------------------


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--quick", action="store_true", help="smoke run: 1,000 instances, 200 HiGHS solves")
    parser.add_argument("--instances", type=int, default=None, help="problems per object (default 10000)")
    parser.add_argument("--highs-instances", type=int, default=None, help="HiGHS loop length (default 1000)")
    parser.add_argument("--objects", nargs="+", default=["plastic_cup"], help="paper object names, or cup")
    parser.add_argument("--directions", type=int, default=256, help="hyperplanes M of the linearized model")
    parser.add_argument("--perturbations", type=int, default=10, help="pose perturbations per grasp")
    parser.add_argument("--chunk", type=int, default=10000, help="problems per vmapped call")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-qpax", action="store_true", help="skip qpax even if installed")
    add_device_argument(parser)
    args = parser.parse_args(argv)
    use_device(args.device)
    jax.config.update("jax_enable_x64", True)
    synchronous_cpu_dispatch()  # jaxlib 0.10 CPU: see jaxwork.runtime
    count = args.instances or (1000 if args.quick else 10000)
    n_highs = min(args.highs_instances or (200 if args.quick else 1000), count)
    chunk = min(args.chunk, count)

    qpax, qpax_status = None, "skipped (--no-qpax)"
    if not args.no_qpax:
        try:
            import qpax

            qpax_status = f"installed {getattr(qpax, '__version__', '')}".strip()
        except Exception as exc:  # noqa: BLE001 (any import failure means: skip)
            qpax_status = f"not installed: {type(exc).__name__}: {exc}"

    env = {**environment(), **code_version()}
    directions64 = np.asarray(ellipsoid_directions(args.directions, dtype=jnp.float64))
    records, instance_info = [], {}
    for name in args.objects:
        obj = objects.cup() if name == "cup" else objects.paper_object(name)
        problems64, build64_s = build_instances(obj, count, args.perturbations, jnp.float64)
        log(f"{name}: {count} float64 problems in {build64_s:.1f} s")
        problems32, build32_s = build_instances(obj, count, args.perturbations, jnp.float32)
        log(f"{name}: {count} float32 problems in {build32_s:.1f} s")
        posed = well_posed(problems64)
        valid64, valid32 = np.asarray(problems64.valid), np.asarray(problems32.valid)
        # The friction sets' shape: A⁻¹ (A's stiff eigenvalues, which friction cannot reach, differ most).
        both_valid = valid64 & valid32
        inv64 = np.linalg.inv(np.asarray(problems64.A_scaled)[both_valid])
        inv32 = np.linalg.inv(np.asarray(problems32.A_scaled, np.float64)[both_valid])
        inv_rel = np.linalg.norm(inv32 - inv64, axis=(-2, -1)) / np.linalg.norm(inv64, axis=(-2, -1))
        instance_info[name] = {
            "instances": count, "perturbations": args.perturbations, "gravity_directions": GRAVITY, "seed": SEED,
            "build_s_float64": build64_s, "build_s_float32": build32_s,
            "well_posed_fraction": float(posed.mean()), "valid_contacts_mean": float(valid64.sum(-1).mean()),
            "float32_valid_mismatch_fraction": float(np.mean(valid64 != valid32)),
            "float32_inv_A_scaled_rel_diff_median": float(np.median(inv_rel)),
            "float32_inv_A_scaled_rel_diff_p99": float(np.percentile(inv_rel, 99)),
        }

        highs = highs_loop(problems64, n_highs, directions64)
        highs["well_posed"] = posed[:n_highs]
        log(f"{name}: HiGHS {n_highs} problems in {highs['seconds']:.1f} s")
        instance_info[name].update(highs_errors=int(highs["error"].sum()), highs_s=highs["seconds"],
                                   highs_cpu_s=highs["cpu_s"], highs_load_average=highs["load_average"],
                                   highs_feasible_fraction=float(highs["feasible"][~highs["error"]].mean()))

        clarabel = clarabel_loop(problems64, n_highs)
        log(f"{name}: Clarabel {n_highs} problems in {clarabel['seconds']:.1f} s")
        instance_info[name].update(clarabel_s=clarabel["seconds"], clarabel_per_s=clarabel["per_s"],
                                   clarabel_undecided=int((~clarabel["decided"]).sum()))

        # The float32-built problems, solved exactly: the float32 records' solver error apart from the pipeline's.
        clarabel32 = clarabel_loop(cast(problems32, jnp.float64), n_highs)
        instance_info[name].update(clarabel_float32_problems_undecided=int((~clarabel32["decided"]).sum()))

        base = {"object": name, "task": "lift+rotated", "batch_size": chunk, "instances": count}
        results, fns = {}, {}
        for model, method in CONFIGS:
            options = SolverOptions(model=model, num_directions=args.directions, method=method)
            for dtype in (jnp.float64, jnp.float32):
                dname = jnp.dtype(dtype).name
                # The library's batch solve (the dual method's second tries included), as scoring runs it.
                fn = fns[model, method, dname] = chunked(None, chunk, batch=lambda ps, o=options:
                                                         solve_with_second_tries(ps, o))
                compile_s, run_s, res, usage = timed(fn, problems64 if dtype == jnp.float64 else problems32,
                                                     repeats=args.repeats)
                res = jax.tree.map(np.asarray, res)
                results[model, method, dname] = res
                log(f"{name}: jaxwork {model} {method} {dname}: compile {compile_s:.1f} s, run {run_s:.2f} s")
                jax_per_s = count / run_s
                record = {**base, "solver": "jaxwork", "model": model, "method": method,
                          "num_directions": args.directions if model == "linearized" else None, "dtype": dname,
                          "jax_per_s": jax_per_s, "highs_per_s": highs["per_s"],
                          "speedup": jax_per_s / highs["per_s"], "compile_s": compile_s, "run_s": run_s,
                          "highs_instances": n_highs, "highs_s": highs["seconds"], **usage,
                          "reference_model": "linearized LP (HiGHS)",
                          "resisted_fraction": float(res.resisted.mean()),
                          **iteration_stats(res.iterations, res.result, chunk, res.resisted), "device": env["device"]}
                if method == "dual":
                    record.update(dual_steps=options.dual_steps_for(dtype),
                                  fraction_uncertified=float(np.mean(res.result == UNCERTIFIED)),
                                  fraction_uncertified_resisted=float(np.mean(res.result[res.resisted] == UNCERTIFIED)))
                if model == "linearized":
                    record["compared_with"] = f"HiGHS linearized LP, float64 problems, first {n_highs}"
                    record.update(vs_highs(highs, res.total_force, res.resisted))
                    if dtype == jnp.float32:  # the solver's share of the error: float64 problems cast to float32
                        cast_res = jax.tree.map(np.asarray, fn(cast(problems64, jnp.float32)))
                        record.update(vs_highs(highs, cast_res.total_force, cast_res.resisted, "cast_"))
                records.append(record)

        # Ellipsoid agreement, once every JAX result is in. The float64 dual (polished, certified) is the JAX
        # reference; Clarabel the independent one.
        exact = results["ellipsoid", "dual", "float64"]
        for record in records:
            if record["object"] != name or record["model"] != "ellipsoid":
                continue
            method, dname = record["method"], record["dtype"]
            res = results["ellipsoid", method, dname]
            if dname == "float64":
                ref = results["linearized", "primal-dual", "float64"]
                record["compared_with"] = ("jaxwork linearized float64, all instances (model gap, not an error: "
                                           "the polytope contains the ellipsoid)")
                both = res.resisted & ref.resisted
                record["ellipsoid_ge_linearized_fraction"] = float(
                    np.mean(res.total_force[both] >= ref.total_force[both] * (1 - 1e-6)))
                record.update(compare(res.total_force, res.resisted, ref.total_force, ref.resisted))
            else:
                record["compared_with"] = "jaxwork ellipsoid dual float64 (exact, certified), all instances"
                record.update(compare(res.total_force, res.resisted, exact.total_force, exact.resisted))
                # Every lane, held by both or not: how far float32's total force is from float64's.
                lane = np.abs(res.total_force - exact.total_force) / np.maximum(exact.total_force, 1e-12)
                record.update(every_lane_rel_err_median=float(np.median(lane)),
                              every_lane_rel_err_p99=float(np.percentile(lane, 99)),
                              every_lane_rel_err_max=float(np.max(lane)))
                # The solver's share: float64 problems cast to float32 against the float64 solution, and the
                # float32-built problems against Clarabel on the same problems.
                cast_res = jax.tree.map(np.asarray, fns["ellipsoid", method, "float32"](cast(problems64, jnp.float32)))
                record.update(compare(cast_res.total_force, cast_res.resisted, exact.total_force, exact.resisted,
                                      prefix="cast_"))
                record.update(vs_clarabel(clarabel32, res.total_force, res.resisted, "clarabel_same_problems_"))
            record["agreement_instances"] = count
            # The independent reference for the exact cone: Clarabel on the float64 problems of the HiGHS subset.
            record.update(vs_clarabel(clarabel, res.total_force, res.resisted))
            if method == "dual" and dname == "float64":
                pd = results["ellipsoid", "primal-dual", "float64"]
                record.update(compare(res.total_force, res.resisted, pd.total_force, pd.resisted,
                                      prefix="vs_primal_dual_"))

        if qpax is not None:
            for dtype, problems in ((jnp.float64, problems64), (jnp.float32, problems32)):
                dname = jnp.dtype(dtype).name
                qchunk = min(QPAX_CHUNK, chunk)
                fn = chunked(qpax_solver(qpax, jnp.asarray(directions64, dtype), dtype), qchunk)
                compile_s, run_s, res, usage = timed(fn, problems, repeats=1)
                res = jax.tree.map(np.asarray, res)
                log(f"{name}: qpax {dname}: compile {compile_s:.1f} s, run {run_s:.2f} s")
                per_s = count / run_s
                records.append({
                    **base, "batch_size": qchunk, "solver": "qpax", "model": "linearized",
                    "num_directions": args.directions, "dtype": dname, "jax_per_s": per_s,
                    "highs_per_s": highs["per_s"], "speedup": per_s / highs["per_s"], "compile_s": compile_s,
                    "run_s": run_s, "repeats": 1, **usage,
                    "highs_instances": n_highs, "highs_s": highs["seconds"],
                    "reference_model": "linearized LP (HiGHS)",
                    "qpax_settings": f"solve_qp, SI units, solver_tol {QPAX_TOL[dname]}, max_iter {QPAX_MAX_ITER}",
                    "resisted_fraction": float(res["resisted"].mean()),
                    "nan_fraction": float(np.mean(~np.isfinite(res["total_force"]))),
                    "compared_with": f"HiGHS linearized LP, float64 problems, first {n_highs}",
                    **vs_highs(highs, res["total_force"], res["resisted"]),
                    **iteration_stats(res["iterations"], None, qchunk),
                    "fraction_converged": float(res["converged"].mean()),
                    "fraction_max_iterations": float(np.mean(res["iterations"] >= QPAX_MAX_ITER)),
                    "device": env["device"],
                })

    def ellipsoid(key, dname):  # the default method's records (SolverOptions(method="auto"))
        values = [r[key] for r in records if r["solver"] == "jaxwork" and r["model"] == "ellipsoid"
                  and r["method"] == SolverOptions().solver.name and r["dtype"] == dname]
        return min(values)

    values = {"ellipsoid_float64_per_s": ellipsoid("jax_per_s", "float64"),
              "ellipsoid_float32_per_s": ellipsoid("jax_per_s", "float32")}
    result = {"benchmark": "solver", "environment": env, "instances": instance_info, "qpax": qpax_status,
              "records": records, "targets": TARGETS, "target_values": values,
              "targets_met": {k: bool(values[k] >= TARGETS[k]) for k in TARGETS}}
    emit(result, args.json)
    return result


if __name__ == "__main__":
    main()
