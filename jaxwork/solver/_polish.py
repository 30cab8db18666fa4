"""The exact optimum of the ellipsoid minimal-force program from a near-central point, and its certificate.

The dual barrier (`_dual`) gets close to the optimum; in float32 it cannot get closer than the
rounding of its cone gaps allows, and its forces, read from the barrier's multipliers, are coarse there. At
the exact optimum of ``min Σ F_i`` s.t. ``Σ_i B_i (F_i, g_i) = b``, ``|g_i| ≤ F_i ≤ f_max`` with price ``u``
(the module docstring of `_dual` has the units), every contact is in one of three states:

* `PRESSING` (``0 < F_i < f_max``): its friction lies on the cone, ``g_i = F_i ĝ_i`` with ``ĝ_i = M_iᵀu /
  |M_iᵀu|``, and its dual cone is tight, ``n_iᵀu + |M_iᵀu| = 1``;
* `IDLE`: ``F_i = 0`` (and a contact that does not touch);
* `AT_LIMIT`: ``F_i = f_max`` (its price ``λ_i = n_iᵀu + |M_iᵀu| − 1 ≥ 0``).

The elastic slack has two states of its own: unused (``σ = |s| = 0``), or used, when the wrench cannot be
held (``|u| = ρ`` and ``s = −σ u / ρ``, ``σ ≥ 0``). With the states read off the barrier's point these are
``7 + N`` smooth equations in ``(u, F, σ)``: equilibrium ``Σ_i F_i (n_i + M_i ĝ_i) + σ u / ρ = b``, one per
contact and one for the slack. Newton's method solves them from the barrier's point in a few steps, in either
dtype, without the barrier's cancellation. The answer is then certified, not assumed: the forces must lie in
their bounds and balance the wrench, and the duality gap ``Σ F_i + ρ σ − (bᵀu − f_max Σ λ_i)`` (zero at the
optimum; ``u`` is dual feasible by construction of ``λ`` and ``|u| ≤ ρ``) must be small. So both verdicts
are exact: a held wrench with ``σ = 0``, an unholdable one with the least penalised slack ``σ``. A lane that
fails keeps the barrier's answer (`_dual_method` says how it is reported).

Gradients are implicit, through the same Jacobian: ``θ̄ = −(∂_θ R)ᵀ J⁻ᵀ z̄`` at the solution.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import safe_norm, safe_normalize, small_lu_solve

PRESSING, IDLE, AT_LIMIT = 0, 1, 2
"""Contact states at the optimum (see the module docstring)."""

def newton_steps(dtype) -> int:
    """Newton steps on the optimality conditions: 4 in float64 (quadratic convergence from the barrier's
    accurate point); 10 in float32, whose barrier can stop with ``u`` ten to fifty times farther out than the
    optimum's, from where the first steps are damped to a few thousandths (`STEP_LENGTHS`); fewer steps leave
    more float32 lanes uncertified, more gain none (`benchmarks/solver.py` reports ``fraction_uncertified``)."""
    return 4 if jnp.dtype(dtype) == jnp.float64 else 10


STEP_LENGTHS = (1.0, 1 / 4, 1 / 16, 1 / 64, 1 / 256, 1 / 1024, 1 / 4096)
"""Fractions of a Newton step tried, longest first (a tuple: a module-level array would start JAX's backend
when jaxwork is imported)."""

IDLE_FRACTION = 1e-3
"""A contact carrying less than this fraction of the largest contact force at the barrier's point is idle."""

LIMIT_FRACTION = 1e-3
"""A contact within this fraction of ``f_max`` at the barrier's point is at the limit."""


def tolerance(dtype) -> float:
    """Relative equilibrium residual and duality gap a certified answer may have: 1e-3 in float32, whose
    rounding of a grasp's opposing squeeze forces leaves residuals of a few 1e-4; 1e-8 in float64."""
    return 1e-8 if jnp.dtype(dtype) == jnp.float64 else 1e-3


class Polished(NamedTuple):
    """The polished optimum of one problem (non-dimensional, `_dual` units)."""

    x: jax.Array  # (N, 7) contact blocks (F_i, F_i ĝ_i)
    slack: jax.Array  # (6,) s with Σ B_i x_i − s = b (zero unless the slack was used)
    u: jax.Array  # (6,) the equilibrium's price
    gap: jax.Array  # () duality gap Σ F + ρ σ − (bᵀu − f_max Σ λ)
    certified: jax.Array  # () bool: within bounds, balanced and a small gap (`tolerance`)


def contact_states(forces: jax.Array, valid: jax.Array, f_max: jax.Array, floor=0.0) -> jax.Array:
    """States ``(N,)`` int32 of the contacts from approximate forces ``(N,)``; forces up to ``floor`` (the
    barrier's own bias) count as idle."""
    idle = ~valid | (forces <= jnp.maximum(IDLE_FRACTION * jnp.max(forces), floor))
    at_limit = forces >= (1.0 - LIMIT_FRACTION) * f_max
    return jnp.where(idle, IDLE, jnp.where(at_limit, AT_LIMIT, PRESSING)).astype(jnp.int32)


def _contact_wrenches(u, problem):
    """At price ``u``: ``|v_i|`` with ``v_i = M_iᵀu`` ``(N,)``, and the wrench ``n_i + M_i ĝ_i`` of each contact's
    unit normal force with its friction on the cone, ``ĝ_i = v_i / |v_i|`` (0 where ``v_i = 0``), ``(N, 6)``."""
    M = problem.B[:, :, 1:]
    # Broadcast sums, not einsums: under vmap (and the step lengths' vmap) XLA CPU makes an einsum a batched
    # matmul of 6×6 blocks, which was the costliest kernel of the whole solve (the solve ran 35 % faster).
    unit, norm = safe_normalize(jnp.sum(M * u[None, :, None], axis=1), min_norm=0.0)
    return norm, unit, problem.B[:, :, 0] + jnp.sum(M * unit[:, None, :], axis=-1)


def residual(z: jax.Array, problem, states: jax.Array, slack_used: jax.Array) -> jax.Array:
    """The optimality conditions ``(7 + N,)`` at ``z = (u, F, σ)`` for contact ``states`` and the slack's state
    (module docstring)."""
    u, forces, sigma = z[:6], z[6:-1], z[-1]
    norm, _, wrenches = _contact_wrenches(u, problem)
    equilibrium = jnp.sum(forces[:, None] * wrenches, axis=0) + sigma * u / problem.rho - problem.b
    per_contact = jnp.where(states == PRESSING, 1.0 - jnp.sum(problem.B[:, :, 0] * u, axis=-1) - norm,
                            jnp.where(states == IDLE, forces, forces - problem.f_max))
    ball = jnp.where(slack_used, 0.5 * (1.0 - jnp.sum(u * u) / problem.rho**2), sigma)
    return jnp.concatenate([equilibrium, per_contact, ball[None]])


def _newton(problem, z, states, slack_used):
    def merit(r, row):
        return safe_norm(r / row)

    def step(carry, _):
        z, r = carry
        J = jax.jacfwd(residual)(z, problem, states, slack_used)
        # Row then column equilibration for the LU: u's entries (which can reach the hundreds along weak
        # friction directions) and the forces differ in scale by decades.
        row = jnp.max(jnp.abs(J), axis=1)
        row = jnp.where(row > 0, row, 1.0)
        col = jnp.max(jnp.abs(J / row[:, None]), axis=0)
        col = jnp.where(col > 0, col, 1.0)
        dz = small_lu_solve(J / row[:, None] / col[None, :], -r / row) / col
        # Backtracking on the equilibrated residual (the barrier's point can be coarse: float32 stops it where
        # its cone gaps stop being resolvable); the longest of the step lengths that lowers it is kept, none if
        # none does (a singular J gives nonsense, finite or not).
        trials = z + jnp.asarray(STEP_LENGTHS, z.dtype)[:, None] * dz
        r_trials = jax.vmap(lambda t: residual(t, problem, states, slack_used))(trials)
        ok = (jnp.all(jnp.isfinite(trials), axis=1) & jnp.all(jnp.isfinite(r_trials), axis=1)
              & (jax.vmap(merit, in_axes=(0, None))(r_trials, row) < merit(r, row)))
        pick = jnp.argmax(ok)
        better = jnp.any(ok)
        return (jnp.where(better, trials[pick], z), jnp.where(better, r_trials[pick], r)), None

    (z, _), _ = jax.lax.scan(step, (z, residual(z, problem, states, slack_used)), None,
                             length=newton_steps(z.dtype))
    return z


@jax.custom_vjp
def _solve(problem, z0, states, slack_used):
    return _newton(problem, z0, states, slack_used)


def _solve_fwd(problem, z0, states, slack_used):
    z = _newton(problem, z0, states, slack_used)
    return z, (problem, z, states, slack_used)


def _solve_bwd(saved, z_bar):
    problem, z, states, slack_used = saved
    J = jax.jacfwd(residual)(z, problem, states, slack_used)
    w = small_lu_solve(J.T, z_bar)
    w = jnp.where(jnp.all(jnp.isfinite(w)), w, 0.0)  # a singular J (an uncertified lane): no gradient
    _, pullback = jax.vjp(lambda prob: residual(z, prob, states, slack_used), problem)
    (problem_bar,) = pullback(-w)
    return problem_bar, jnp.zeros_like(z), None, None  # the start and the states carry no gradient


_solve.defvjp(_solve_fwd, _solve_bwd)


def polish(problem, u: jax.Array, forces: jax.Array, valid: jax.Array, bias: jax.Array,
           slack: jax.Array | None = None) -> Polished:
    """The exact optimum from a near-central ``u`` ``(6,)`` and approximate ``forces`` ``(N,)`` whose total is
    within ``bias`` of the optimum (`_dual` units; ``problem`` a `_dual.DualProblem`), certified
    (module docstring). ``slack`` ``()``: the barrier's ``|s|`` where the wrench looks unholdable (the slack's
    state is then used, and this starts ``σ``); ``None`` or 0 for a held wrench. Differentiable in
    ``problem``; ``u``, ``forces``, ``bias`` and ``slack`` only start it."""
    dtype = problem.b.dtype
    sigma = jnp.zeros((), dtype) if slack is None else jax.lax.stop_gradient(jnp.asarray(slack, dtype))
    slack_used = sigma > 0
    start = jax.lax.stop_gradient(jnp.concatenate([u, jnp.clip(forces, 0.0, problem.f_max), sigma[None]]))
    f_max = jax.lax.stop_gradient(problem.f_max)
    states = contact_states(start[6:-1], valid, f_max, jax.lax.stop_gradient(bias))
    # Idle and limited forces are known exactly; starting there, Newton only moves u and the pressing forces
    # (and leaves a start that already solves everything, such as no disturbance at all, where it is).
    fixed = jnp.where(states == IDLE, 0.0, jnp.where(states == AT_LIMIT, f_max, start[6:-1]))
    z = _solve(problem, start.at[6:-1].set(fixed), states, slack_used)
    u, forces, sigma = z[:6], z[6:-1], z[-1]
    n = problem.B[:, :, 0]
    norm, unit, wrenches = _contact_wrenches(u, problem)
    r = residual(z, problem, states, slack_used)
    tol = tolerance(dtype)
    # Residuals relative to the size of the terms that cancel in them.
    balance_scale = (safe_norm(problem.b) + jnp.sum(jnp.abs(forces) * safe_norm(wrenches, axis=-1))
                     + jnp.abs(sigma))
    contact_scale = jnp.where(states == PRESSING, 1.0 + jnp.abs(n @ u) + norm, 1.0 + problem.f_max)
    balanced = ((safe_norm(r[:6]) <= tol * balance_scale) & jnp.all(jnp.abs(r[6:-1]) <= tol * contact_scale)
                & (jnp.abs(r[-1]) <= tol))
    in_bounds = (jnp.all((forces >= -tol * problem.f_max) & (forces <= (1.0 + tol) * problem.f_max))
                 & (sigma >= -tol))
    lam = jnp.maximum(n @ u + norm - 1.0, 0.0)
    dual_objective = problem.b @ u - problem.f_max * jnp.sum(lam)
    total = jnp.sum(forces)
    primal_objective = total + problem.rho * jnp.maximum(sigma, 0.0)
    gap = primal_objective - dual_objective
    # Dual feasibility: |u| ≤ ρ (on the ball, to rounding, where the slack is used).
    inside = jnp.where(slack_used, safe_norm(u) <= (1.0 + tol) * problem.rho, safe_norm(u) < problem.rho)
    certified = (balanced & in_bounds & (jnp.abs(gap) <= tol * (1.0 + primal_objective)) & inside
                 & jnp.all(jnp.isfinite(z)))
    forces = jnp.clip(forces, 0.0, problem.f_max)
    x = jnp.concatenate([forces[:, None], forces[:, None] * unit], axis=1)
    return Polished(x=x, slack=-jnp.maximum(sigma, 0.0) * u / problem.rho, u=u, gap=gap, certified=certified)
