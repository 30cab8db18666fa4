"""The dual method's driver: the dual barrier (`_dual`) to near the optimum, the exact optimum and its
certificate from there (`_polish`), and the second try of a lane the first left `UNCERTIFIED`."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import safe_norm
from ._conic import Answer, ConicForm, report
from ._dual import DualProblem
from ._dual import solve as dual_barrier
from ._polish import polish
from ._problem import CONVERGED, UNCERTIFIED, GraspProblem, SolverResult

SLACK_USED_FRACTION = 0.75
"""The dual method polishes with the elastic slack in use where the barrier's price ``|u|`` exceeds this
fraction of the ball's radius ``ρ`` (or its slack exceeds the resisted tolerance)."""

SECOND_TRY_START_WEIGHTS = (1000.0, 10000.0, 300.0)
"""A second try's dual barrier starts at these many times the first try's weight (``start_weight`` of
`_dual.solve`), all tried at once, the first that ends converged kept: nearer the optimum, past the far-out
part of the path where float32's first try can stop. Several starts, because no one factor certifies every
lane a first try left uncertified: too small a factor starts where the first try stalled, too large a one
too near the cone's boundary. The factors were chosen on float32 `plastic_cup` problems; `benchmarks/solver.py`
reports the fraction of lanes still uncertified after second tries (``fraction_uncertified``, recorded in
`benchmarks/results/solver-cpu-2core.json`)."""

SECOND_TRY_EXTRA_STEPS = 12
"""A second try's dual barrier steps beyond `SolverOptions.dual_steps` (its start is not central)."""


class _DualTry(NamedTuple):
    """One dual-method answer before `_conic.report` (non-dimensional)."""

    x: jax.Array  # (N, 7) contact blocks
    slack: jax.Array  # (6,)
    u: jax.Array  # (6,) the equilibrium's multiplier, prices b = −t̂
    gap: jax.Array  # ()
    code: jax.Array  # () CONVERGED or UNCERTIFIED
    resisted: jax.Array  # ()


def solve_dual(problem: GraspProblem, options, form: ConicForm, second_try: bool = False) -> SolverResult:
    """`solve_min_force` by the dual method (the `SolverOptions` ``options``, ``form`` the `conic_form` of
    ``problem``): the dual barrier (`_dual`) to near the optimum, then the exact optimum by `_polish` where the
    wrench is held; reported as the primal–dual method reports its answer (`_conic.report`). A second try runs
    from each of `SECOND_TRY_START_WEIGHTS` (vmapped) and keeps the first that converged."""
    conic = form.conic
    dtype = conic.B.dtype
    program = DualProblem(conic.B, conic.b, conic.f_max, conic.rho)
    steps = options.dual_steps_for(dtype)
    if second_try:
        steps = steps + SECOND_TRY_EXTRA_STEPS
        tries = jax.vmap(lambda weight: _dual_try(problem, program, options, steps, weight, True))(
            jnp.asarray(SECOND_TRY_START_WEIGHTS, dtype))
        answer = jax.tree.map(lambda x: x[jnp.argmax(tries.code == CONVERGED)], tries)
    else:
        answer = _dual_try(problem, program, options, steps, 1.0, False)
    # The dual's u prices b = −t̂, so ∂ΣF̂/∂t̂ = −u.
    return report(problem, options, form, Answer(answer.x, answer.slack, 1.0, -answer.u, answer.gap,
                                                 jnp.asarray(steps, jnp.int32), answer.code, answer.resisted))


def _dual_try(problem: GraspProblem, program: DualProblem, options, steps: int, start_weight,
              both_states: bool) -> _DualTry:
    """The barrier's path from ``start_weight`` (`_dual.solve`), then the polish: in both of the slack's states
    where ``both_states`` (a second try: one traced polish, vmapped over the states), else in the one the
    barrier suggests."""
    dtype = program.b.dtype
    tolerance = options.resisted_tolerance_for(dtype)
    sol = dual_barrier(program, options.smoothing_for(dtype), steps, start_weight)
    barrier_slack = safe_norm(sol.slack)
    held = barrier_slack <= tolerance
    used_slack = jnp.maximum(barrier_slack, tolerance)
    if both_states:
        sigmas = jnp.stack([jnp.zeros_like(used_slack), used_slack])
    else:  # used where the barrier leaves slack, or where its price sits near the ball (float32's barrier
        # can stop with a marginal wrench's slack still small)
        slack_used = ~held | (safe_norm(sol.u) > SLACK_USED_FRACTION * program.rho)
        sigmas = jnp.where(slack_used, used_slack, 0.0)[None]
    tries = jax.vmap(lambda sigma: polish(program, sol.u, sol.x[:, 0], problem.valid, sol.gap,
                                                 slack=sigma))(sigmas)
    exact = jax.tree.map(lambda x: x[jnp.argmax(tries.certified)], tries)  # the first certified, else the first
    # A verdict stands on the polished optimum (certified either way), or, for an unholdable wrench, on the
    # barrier's slack at its central point; a lane with neither counts as not resisted.
    unholdable = ~held & sol.centred
    use = exact.certified
    return _DualTry(x=jnp.where(use, exact.x, sol.x), slack=jnp.where(use, exact.slack, sol.slack),
                    u=jnp.where(use, exact.u, sol.u), gap=jnp.where(use, jnp.abs(exact.gap), sol.gap),
                    code=jnp.where(use | unholdable, CONVERGED, UNCERTIFIED),
                    resisted=use & (safe_norm(exact.slack) <= tolerance))
