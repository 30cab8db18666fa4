"""The exact-ellipsoid minimal-force program solved through its Lagrange dual: six variables in wrench space
and one per contact, a fixed number of damped Newton steps, one 6×6 Cholesky each.

In the solver's non-dimensional units (`SolverOptions`, ``B_i = [n_i, M_i]`` the map of contact ``i``'s
``x_i = (F_i, g_i)``, ``|g_i| ≤ F_i ≤ f_max``, an elastic slack priced ``ρ``) the primal is
``min Σ F_i + ρ |s|`` s.t. ``Σ_i B_i x_i − s = b``. Minimising its Lagrangian over ``x`` and ``s`` gives the
dual (strong duality: both sides are strictly feasible)::

    max_u  bᵀu − f_max Σ_i λ_i   s.t.   (1 + λ_i − n_iᵀu, M_iᵀu) ∈ SOC,   λ_i ≥ 0,   |u| ≤ ρ,

``λ_i = [n_iᵀu + |M_iᵀu| − 1]₊`` the price of contact ``i`` reaching ``f_max``. Its log barrier (weight ``t``)
is minimised by Newton's method: ``λ``'s block of the Hessian is diagonal, so it is eliminated and each step
solves one 6×6 system; the step length is the exact minimiser along the Newton ray (the barrier terms are
logs of scalar quadratics in the step). The barrier weight starts far out and grows ``STAGE_FACTOR``-fold
whenever the Newton decrement falls below 1, up to ``ϑ / smoothing`` (``ϑ = 3N + 2``): the central point of
the same smoothing as the primal–dual method (`_primal_dual`), or, where a lane's cone gaps stop being
resolvable (float32, `resolvable_gap`), the central point of its last weight. `_polish` takes the exact
optimum from there.

The primal comes back from the barrier's multipliers: ``x_i = (2/t) (a_i, v_i) / (a_i² − |v_i|²)`` with
``a_i = 1 + λ_i − n_iᵀu``, ``v_i = M_iᵀu``, and the slack ``s = −(2/t) u / (ρ² − |u|²)``. Gradients are
implicit: at the central point ``∇_y φ(y; θ) = 0``, so ``θ̄ = −(∂_θ ∇_y φ)ᵀ H⁻¹ ȳ`` with the same Hessian.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import small_cho_solve, small_cholesky

STAGE_FACTOR = 5.0
"""How much the barrier weight grows when a stage's Newton decrement falls below 1."""

LINE_SEARCH_ITERATIONS = 8
"""Safeguarded Newton iterations on the step length along each Newton ray."""

MAX_STEP = 1.5
"""Cap on the step length along the Newton ray (damped Newton takes ≤ 1; an exact line search on a nearly
flat ray in float32 can return a huge step out of rounding noise)."""


def converged_decrement(dtype) -> float:
    """Newton decrement below which a lane counts as centred at its last barrier weight: 1e-3 in float64 (the
    barrier's minimiser within ~decrement² of the central point); 0.1 in float32, whose rounding leaves
    decrements of a few hundredths at the central point."""
    return 1e-3 if jnp.dtype(dtype) == jnp.float64 else 0.1


def resolvable_gap(dtype) -> float:
    """Smallest relative cone gap ``q_i / (a_i² + |v_i|²)`` at which the barrier weight may still grow: the
    gap of ``a² − |v|²`` is computed by cancellation, so below ~100 eps its rounding is of its own size (and
    a float32 step can leave the cone). Where a lane reaches it, its barrier weight stops there;
    `_polish` then finds the exact optimum from that point."""
    return 1e-5 if jnp.dtype(dtype) == jnp.float32 else 1e-12


class DualProblem(NamedTuple):
    """The non-dimensional exact-ellipsoid program of one grasp with ``N`` contacts (see the module docstring)."""

    B: jax.Array  # (N, 6, 7) contact maps [n_i, M_i]
    b: jax.Array  # (6,) the scaled disturbance's negative
    f_max: jax.Array  # () force bound per contact
    rho: jax.Array  # () slack price


class DualPoint(NamedTuple):
    """A point ``y = (u, λ)`` of the dual and its barrier weight."""

    y: jax.Array  # (6 + N,)
    t: jax.Array  # ()
    decrement: jax.Array  # () Newton decrement of the last step
    last: jax.Array  # () bool: ``t`` is the lane's last barrier weight (the target, or its gaps' floor)
    relative_gap: jax.Array  # () smallest relative cone gap at ``y`` (`resolvable_gap`)


def barrier_parameter(num_contacts: int) -> int:
    """``ϑ``: 1 per ``λ_i ≥ 0``, 2 per contact cone, 2 for the slack ball."""
    return 3 * num_contacts + 2


def _terms(y, problem: DualProblem):
    """``u, λ, a_i, v_i, q_i = a_i² − |v_i|², p = ρ² − |u|²``."""
    n, M = problem.B[:, :, 0], problem.B[:, :, 1:]
    u, lam = y[:6], y[6:]
    a = 1.0 + lam - n @ u
    v = jnp.einsum("kij,i->kj", M, u)
    return u, lam, a, v, a**2 - jnp.sum(v**2, axis=-1), problem.rho**2 - u @ u


def _linear_cost(problem: DualProblem):
    N = problem.B.shape[0]
    return jnp.concatenate([-problem.b, jnp.full((N,), 1.0, problem.b.dtype) * problem.f_max])


def gradient(y, t, problem: DualProblem):
    """``∇_y φ`` of ``φ = t cᵀy − Σ log λ_i − Σ log q_i − log p`` (minimised), ``(6 + N,)``."""
    n, M = problem.B[:, :, 0], problem.B[:, :, 1:]
    u, lam, a, v, q, p = _terms(y, problem)
    # ∂q_i/∂u = −2 a_i n_i − 2 M_i v_i, ∂q_i/∂λ_i = 2 a_i; ∂p/∂u = −2u.
    grad_u = t * (-problem.b) + jnp.sum((2 * a[:, None] * n + 2 * jnp.einsum("kij,kj->ki", M, v)) / q[:, None], 0)
    grad_u = grad_u + 2 * u / p
    grad_l = t * problem.f_max - 1.0 / lam - 2 * a / q
    return jnp.concatenate([grad_u, grad_l])


def _hessian_blocks(y, problem: DualProblem):
    """``(H_uu (6, 6), H_uλ (6, N), diag H_λλ (N,))`` of ``φ`` (``t`` enters only its gradient)."""
    n, M = problem.B[:, :, 0], problem.B[:, :, 1:]
    u, lam, a, v, q, p = _terms(y, problem)
    dq_u = -2 * a[:, None] * n - 2 * jnp.einsum("kij,kj->ki", M, v)  # (N, 6)
    dq_l = 2 * a  # (N,)
    # −log q: ∇² = −∇²q / q + ∇q ∇qᵀ / q², with ∇²q = 2 J Jᵀ − 2 Kᵀ K (J = ∂a/∂y, K = ∂v/∂y).
    d2q_uu = 2 * jnp.einsum("ki,kj->kij", n, n) - 2 * jnp.einsum("kia,kja->kij", M, M)
    H_uu = jnp.sum(-d2q_uu / q[:, None, None] + jnp.einsum("ki,kj->kij", dq_u, dq_u) / (q**2)[:, None, None], 0)
    H_uu = H_uu + 2 * jnp.eye(6, dtype=u.dtype) / p + 4 * jnp.outer(u, u) / p**2
    H_ul = (-(-2 * n) / q[:, None] + dq_u * (dq_l / q**2)[:, None]).T  # (6, N): ∂²q/∂u∂λ_i = −2 n_i
    H_ll = 1.0 / lam**2 - 2 / q + dq_l**2 / q**2
    return H_uu, H_ul, H_ll


def equilibrated_solve(S: jax.Array, r: jax.Array) -> jax.Array:
    """``S⁻¹ r`` for a small SPD ``S`` ``(n, n)`` by Cholesky of ``D S D`` (``D = diag(S)^-½``): the Schur
    complement's diagonal spans many decades (weak friction directions), and the unit diagonal keeps the
    float32 factorisation from losing its pivots; a relative 10 eps ridge keeps it definite."""
    d = 1.0 / jnp.sqrt(jnp.maximum(jnp.diagonal(S), jnp.finfo(S.dtype).tiny))
    n = S.shape[-1]
    scaled = d[:, None] * S * d[None, :] + 10 * jnp.finfo(S.dtype).eps * jnp.eye(n, dtype=S.dtype)
    return d * small_cho_solve(small_cholesky(scaled), d * r)


def _schur_solve(y, problem: DualProblem, r: jax.Array) -> jax.Array:
    """``∇²φ(y)⁻¹ r`` with ``λ``'s diagonal block eliminated."""
    H_uu, H_ul, H_ll = _hessian_blocks(y, problem)
    schur = H_uu - (H_ul / H_ll) @ H_ul.T
    du = equilibrated_solve(schur, r[:6] - H_ul @ (r[6:] / H_ll))
    return jnp.concatenate([du, (r[6:] - H_ul.T @ du) / H_ll])


def newton_direction(y, t, problem: DualProblem):
    """The Newton step of ``φ`` at ``y`` (a 6×6 Schur complement), and its decrement."""
    g = gradient(y, t, problem)
    d = _schur_solve(y, problem, -g)
    return d, jnp.sqrt(jnp.maximum(-g @ d, 0.0))


def _inside_and_relative_gap(y, problem: DualProblem) -> tuple[jax.Array, jax.Array]:
    """Whether ``y`` is finite and strictly inside every constraint (rounding can put a step just outside),
    and its smallest relative cone gap ``q_i / (a_i² + |v_i|²)``."""
    _, lam, a, v, q, p = _terms(y, problem)
    inside = jnp.all(jnp.isfinite(y)) & jnp.all(lam > 0) & jnp.all(q > 0) & (p > 0)
    return inside, jnp.min(q / (a**2 + jnp.sum(v**2, axis=-1)))


def _first_root(c0, c1, c2, far):
    """The least ``α > 0`` with ``c0 + 2 c1 α + c2 α² = 0`` (``c0 > 0``), or ``far``; the stable form
    ``α = c0 / (−c1 ∓ √(c1² − c0 c2))``."""
    disc = c1**2 - c0 * c2
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    dens = jnp.stack([-c1 + root, -c1 - root])
    alphas = jnp.where(dens > 0, c0 / jnp.where(dens > 0, dens, 1.0), far)
    return jnp.where(disc >= 0, jnp.min(alphas, axis=0), far)


def line_search(y, d, t, problem: DualProblem):
    """The minimiser of ``φ(y + α d)`` over the feasible ``α > 0``: safeguarded Newton on ``φ'`` (convex in
    ``α``), inside the bracket up to the nearest boundary of any constraint."""
    n, M = problem.B[:, :, 0], problem.B[:, :, 1:]
    u, lam, a, v, q, p = _terms(y, problem)
    du, dl = d[:6], d[6:]
    da, dv = dl - n @ du, jnp.einsum("kij,i->kj", M, du)
    q1, q2 = a * da - jnp.sum(v * dv, -1), da**2 - jnp.sum(dv**2, -1)  # q(α) = q + 2 q1 α + q2 α²
    p1, p2 = -(u @ du), -(du @ du)
    far = jnp.asarray(jnp.finfo(y.dtype).max ** 0.25, y.dtype)
    to_zero = jnp.where(dl < 0, -lam / jnp.where(dl < 0, dl, -1.0), far)
    reach = jnp.minimum(jnp.min(jnp.concatenate([to_zero, _first_root(q, q1, q2, far)])),
                        _first_root(p, p1, p2, far))
    slope = t * (_linear_cost(problem) @ d)

    def derivatives(alpha):
        lam_a = lam + alpha * dl
        q_a, dq_a = q + alpha * (2 * q1 + alpha * q2), 2 * (q1 + alpha * q2)
        p_a, dp_a = p + alpha * (2 * p1 + alpha * p2), 2 * (p1 + alpha * p2)
        first = slope - jnp.sum(dl / lam_a) - jnp.sum(dq_a / q_a) - dp_a / p_a
        second = (jnp.sum((dl / lam_a) ** 2) + jnp.sum((dq_a / q_a) ** 2 - 2 * q2 / q_a)
                  + (dp_a / p_a) ** 2 - 2 * p2 / p_a)
        return first, second

    def iterate(carry, _):
        alpha, lo, hi = carry
        first, second = derivatives(alpha)
        lo, hi = jnp.where(first < 0, alpha, lo), jnp.where(first < 0, hi, alpha)
        newton = alpha - first / jnp.maximum(second, jnp.finfo(y.dtype).tiny)
        alpha = jnp.where((newton > lo) & (newton < hi), newton, 0.5 * (lo + hi))
        return (alpha, lo, hi), None

    hi = jnp.minimum(0.999 * reach, 1e6)
    start = (jnp.minimum(1.0, 0.5 * hi), jnp.zeros_like(hi), hi)
    (alpha, _, _), _ = jax.lax.scan(iterate, start, None, length=LINE_SEARCH_ITERATIONS)
    return alpha


def _newton_steps(problem: DualProblem, t_final, steps: int, start_weight) -> DualPoint:
    N = problem.B.shape[0]
    dtype = problem.b.dtype
    # Far out: the barrier dominates the cost, so the start u = 0, λ = 1 is near its centre.
    t0 = start_weight / (1.0 + problem.f_max)
    centred, floor = converged_decrement(dtype), resolvable_gap(dtype)

    def step(point: DualPoint, _):
        d, decrement = newton_direction(point.y, point.t, problem)
        alpha = jnp.minimum(line_search(point.y, d, point.t, problem), MAX_STEP)
        y = point.y + alpha * d
        # A lane stays put once centred at its last weight, and refuses a step that rounding put outside.
        done = point.last & (decrement <= centred)
        inside, gap_then = _inside_and_relative_gap(y, problem)
        keep = done | ~inside | ~jnp.isfinite(decrement)
        y = jnp.where(keep, point.y, y)
        gap = jnp.where(keep, point.relative_gap, gap_then)
        last = (point.t >= t_final) | (gap <= STAGE_FACTOR * floor)
        t = jnp.where((decrement < 1.0) & ~last, jnp.minimum(STAGE_FACTOR * point.t, t_final), point.t)
        decrement = jnp.where(jnp.isfinite(decrement), decrement, point.decrement)
        return DualPoint(y, t.astype(dtype), decrement, point.last | last, gap), None

    y0 = jnp.concatenate([jnp.zeros(6, dtype), jnp.ones(N, dtype)])
    start = DualPoint(y0, jnp.asarray(t0, dtype), jnp.asarray(jnp.inf, dtype), jnp.asarray(False),
                      _inside_and_relative_gap(y0, problem)[1])
    point, _ = jax.lax.scan(step, start, None, length=steps)
    return point


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def central_point(problem: DualProblem, t_final, start_weight, steps: int) -> DualPoint:
    """The dual barrier's minimiser after ``steps`` Newton steps (fixed: every lane of a batch runs the same
    steps), at weight ``t_final`` or where the lane's cone gaps stop being resolvable (`resolvable_gap`),
    from the weight ``start_weight / (1 + f_max)`` (1: far out, near the analytic centre; an array, so that
    several starts can be vmapped). Differentiable in ``problem`` by implicit differentiation (the minimiser
    does not depend on where the path started)."""
    return _newton_steps(problem, t_final, steps, start_weight)


def _central_point_fwd(problem, t_final, start_weight, steps):
    point = _newton_steps(problem, t_final, steps, start_weight)
    return point, (problem, point, start_weight)


def _central_point_bwd(steps, saved, cotangent):
    problem, point, start_weight = saved
    w = _schur_solve(point.y, problem, cotangent.y)  # H⁻¹ ȳ through the same elimination as the Newton step
    _, pullback = jax.vjp(lambda prob: gradient(point.y, point.t, prob), problem)
    (problem_bar,) = pullback(-w)
    return problem_bar, jnp.zeros_like(point.t), jnp.zeros_like(start_weight)


central_point.defvjp(_central_point_fwd, _central_point_bwd)


class DualSolution(NamedTuple):
    """The primal recovered from a dual central point (non-dimensional)."""

    x: jax.Array  # (N, 7) contact blocks (F_i, g_i)
    slack: jax.Array  # (6,) s with Σ B_i x_i − s = b
    u: jax.Array  # (6,) the equilibrium's multiplier, prices b
    gap: jax.Array  # () ϑ / t, the bound on the smoothing's rise of the objective
    centred: jax.Array  # () the lane is centred at its last barrier weight


def solve(problem: DualProblem, smoothing, steps: int, start_weight=1.0) -> DualSolution:
    """Central point of the exact-ellipsoid program at ``ϑ / t = smoothing`` (or where its cone gaps stop
    being resolvable) after ``steps`` Newton steps from ``start_weight`` (`central_point`), and the primal it
    gives (module docstring)."""
    N = problem.B.shape[0]
    theta = barrier_parameter(N)
    t_final = jnp.asarray(theta / smoothing, problem.b.dtype)
    point = central_point(problem, t_final, jnp.asarray(start_weight, problem.b.dtype), steps)
    u, lam, a, v, q, p = _terms(point.y, problem)
    mu = 1.0 / point.t
    x = 2 * mu * jnp.concatenate([a[:, None], v], axis=1) / q[:, None]
    centred = point.last & (point.decrement <= converged_decrement(u.dtype))
    return DualSolution(x=x, slack=-2 * mu * u / p, u=u, gap=theta * mu, centred=centred)
