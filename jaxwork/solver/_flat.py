"""One problem's minimal-force solve by its method (`SolverOptions.solver`), and the compiled programs that
solve a flat batch of problems: first tries (`solve_batch`) and the dual method's second tries
(`second_try_batch`)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from ..runtime import CPU_COMPILER_OPTIONS
from ._conic import check_single, conic_form
from ._problem import CONVERGED, GraspProblem, SolverResult
from ._work import min_work


def min_force(problem: GraspProblem, options, second_try: bool = False) -> SolverResult:
    """`solve_min_force` (which documents it) under the `SolverOptions` ``options``, given explicitly: the
    conic form of ``problem``, solved by the method ``options.solver``."""
    check_single(problem, "solve_min_force")
    return options.solver.solve(problem, options, conic_form(problem, options), second_try=second_try)


def solve_flat(problems, compliance, epsilon, options) -> SolverResult:
    """`solve_min_force` per problem of a flat batch under the `SolverOptions` ``options``, or `solve_min_work`
    where a compliance ``(B, N)`` (one row per problem) is given. First tries only (no second pass, no second
    tries: those are host work, `solve_problems`). For use inside a ``jit``; compiled on its own,
    `solve_batch`."""
    if compliance is None:
        return jax.vmap(lambda p: min_force(p, options))(problems)
    return jax.vmap(lambda p, c: min_work(p, c, epsilon, options))(problems, compliance)


solve_batch = jax.jit(solve_flat, static_argnames=("options",), compiler_options=CPU_COMPILER_OPTIONS)
"""`solve_flat`, compiled with `runtime.CPU_COMPILER_OPTIONS`."""


SECOND_TRY_BATCH = 64
"""Lanes per compiled second-try batch (`Dual.second_tries`): one shape, however many need it."""


@partial(jax.jit, static_argnames=("options",), compiler_options=CPU_COMPILER_OPTIONS, donate_argnames=("result",))
def second_try_batch(problems, result, lanes, options) -> SolverResult:
    """``result`` (of the flat batch ``problems``) with the lanes ``lanes`` ``(SECOND_TRY_BATCH,)`` solved
    again by `solve_min_force` with ``second_try`` (dual method), each kept where it certified. One program per
    batch shape: gathering and merging inside it, rather than eagerly, compiles nothing new however many lanes
    certify (eager merges compile a gather and a scatter per count)."""
    again = jax.vmap(lambda p: min_force(p, options, second_try=True))(jax.tree.map(lambda x: x[lanes], problems))
    better = again.result == CONVERGED

    def merge(old, new):
        keep = better.reshape(better.shape + (1,) * (new.ndim - 1))
        return old.at[lanes].set(jnp.where(keep, new, old[lanes]))  # repeated lanes write the same value

    return jax.tree.map(merge, result, again)
