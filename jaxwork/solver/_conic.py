"""The non-dimensional conic form of a `GraspProblem` that both methods solve, and the report of a
non-dimensional answer in SI units (`SolverResult`).

With the Cholesky factor ``A = R Rᵀ`` of each limit surface and ``g = Rᵀ f``, every contact is a block ``x_i =
(F_i, g_i)`` with a ``6 × 7`` wrench map ``B_i``; forces are divided by the disturbance scale ``d = |(force,
torque / L)|`` and torques by a grasp length ``L``, so the numbers are O(1) in float32 too.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import safe_norm, small_cholesky, small_lower_inverse
from ._problem import GraspProblem, SolverResult


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Objective:
    """A separable convex cost ``Σ_i a_i F_i + ½ q_i F_i²`` of the contacts' ``F`` entries (non-dimensional).

    ``linear`` ``a``, ``quadratic`` ``q ≥ 0``: ``(N,)`` each.
    """

    linear: jax.Array
    quadratic: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Conic:
    """``min Σ F_i + ρ σ`` s.t. ``Σ_i B_i x_i − s = b``, ``x_i ∈ cone``, ``F_i ≤ f_max``, ``|s| ≤ σ``.

    ``B``: ``(N, 6, 7)``; ``b``: ``(6,)``; ``f_max``, ``rho``: ``()``. With an ``objective`` the contacts'
    cost ``Σ F_i`` becomes ``Σ a_i F_i + ½ q_i F_i²`` (a QP in the sense of CVXOPT's ``coneqp``); ``None``
    keeps the linear program of `solve_min_force` on exactly its original code path.
    """

    B: jax.Array
    b: jax.Array
    f_max: jax.Array
    rho: jax.Array
    objective: Objective | None = None


class ConicForm(NamedTuple):
    """`conic_form`'s answer: the program and what maps its solution back to SI units."""

    conic: Conic
    length: jax.Array  # () L (m)
    scale: jax.Array  # () d (N)
    friction_map: jax.Array  # (N, 6, 6) g ↦ SI friction wrench about c_i


def _skew(v: jax.Array) -> jax.Array:
    zero = jnp.zeros_like(v[0])
    return jnp.array([[zero, -v[2], v[1]], [v[2], zero, -v[0]], [-v[1], v[0], zero]])


def _cholesky(A: jax.Array) -> jax.Array:
    """Cholesky factors of limit surfaces ``(N, 6, 6)``. A fitted surface is positive definite; a matrix that
    is not (user input, an absent contact) is factored as ``A + 10⁻³ tr(A) I`` instead of yielding NaN. The
    test runs on the values only, so the factor that is differentiated is always of a definite matrix. (A
    jitter on every matrix would shrink the float32 friction sets: the trace is dominated by the stiff
    directions friction cannot reach.)"""
    factor = jax.vmap(small_cholesky)  # unrolled: no LAPACK call (see `_numerics.small_lower_inverse`)
    definite = jnp.all(jnp.isfinite(factor(jax.lax.stop_gradient(A))), axis=(-2, -1))
    shift = 1e-3 * jnp.trace(A, axis1=-2, axis2=-1) + jnp.finfo(A.dtype).tiny ** 0.5
    shift = jnp.where(definite, 0.0, shift)[..., None, None]
    return factor(A + shift * jnp.eye(6, dtype=A.dtype))


def scales(problem: GraspProblem) -> tuple[jax.Array, jax.Array]:
    """Grasp length ``L`` (m) and disturbance scale ``d`` (N), both smooth and positive."""
    valid = problem.valid.astype(problem.centers.dtype)
    arms = jnp.sum((problem.centers - problem.center_of_mass) ** 2, axis=-1)
    n = jnp.maximum(jnp.sum(valid), 1.0)
    length = jnp.sqrt(jnp.sum(valid * (arms + problem.length_scale**2)) / n + 1e-6)  # ≥ 1 mm
    force, torque = problem.disturbance[:3], problem.disturbance[3:] / length
    floor = 1e-3 * problem.max_force + jnp.finfo(problem.centers.dtype).tiny ** 0.25
    scale = jnp.sqrt(jnp.sum(force**2) + jnp.sum(torque**2) + floor**2)
    return length, scale


def conic_form(problem: GraspProblem, options) -> ConicForm:
    """Non-dimensional blocks: ``B_i = D G_i [S_i R_i⁻ᵀ, ŵ⊥_i]`` with ``D = diag(1, 1, 1, 1/L, 1/L, 1/L)``,
    ``S_i = diag(1, 1, 1, L_i, L_i, L_i)`` and forces in units of ``d``. Returns ``(conic, L, d, S R⁻ᵀ)``,
    the last ``(N, 6, 6)`` mapping ``g`` to the SI friction wrench about ``c_i``. ``options``: a
    `SolverOptions` (its ``penalty``)."""
    length, scale = scales(problem)
    chol = _cholesky(problem.A_scaled)  # (N, 6, 6), A = R Rᵀ
    R_inv_T = jnp.swapaxes(jax.vmap(small_lower_inverse)(chol), -1, -2)
    ones = jnp.ones_like(problem.length_scale)[:, None]
    to_si = jnp.concatenate([ones, ones, ones, jnp.broadcast_to(problem.length_scale[:, None], (ones.shape[0], 3))],
                            axis=1)  # (N, 6)
    friction_map = to_si[:, :, None] * R_inv_T  # (N, 6, 6): g ↦ SI friction wrench about c_i
    local = jnp.concatenate([problem.normal_wrenches[:, :, None], friction_map], axis=2)  # (N, 6, 7), x = (F, g)
    # G_i: force unchanged, torque about the centre of mass gains (c_i − com) × force.
    arm = jax.vmap(_skew)(problem.centers - problem.center_of_mass)  # (N, 3, 3)
    about_com = jnp.concatenate([local[:, :3], local[:, 3:] + arm @ local[:, :3]], axis=1)
    row_scale = jnp.concatenate([jnp.ones(3, chol.dtype), jnp.full(3, 1.0, chol.dtype) / length])
    B = row_scale[:, None] * about_com
    B = jnp.where(problem.valid[:, None, None], B, 0.0)
    b = -row_scale * problem.disturbance / scale
    f_max = problem.max_force / scale
    rho = options.penalty * (1.0 + problem.num_contacts * f_max)
    return ConicForm(Conic(B, b, f_max, rho), length, scale, friction_map)


def check_single(problem: GraspProblem, name: str) -> None:
    if problem.A_scaled.ndim != 3 or problem.disturbance.shape != (6,):
        raise ValueError(f"{name} takes one problem; got A_scaled {problem.A_scaled.shape} and "
                         f"disturbance {problem.disturbance.shape} (vmap over a batch).")


class Answer(NamedTuple):
    """A non-dimensional solution before `report`: contact blocks ``x = (F_i, g_i)`` ``(N, 7)``, the slack ``s =
    slack / slack_unit`` of ``Σ_i B_i x_i − s = b`` ``(6,)``, the equilibrium's multiplier ``y = ∂ΣF̂/∂t̂``
    ``(6,)``, the gap, the Newton steps and the `Result` code; ``resisted`` where the method decided it (else
    from the slack)."""

    x: jax.Array
    slack: jax.Array
    slack_unit: jax.Array
    y: jax.Array
    gap: jax.Array
    iterations: jax.Array
    code: jax.Array
    resisted: jax.Array | None = None


def report(problem: GraspProblem, options, form: ConicForm, answer: Answer, objective_scale=None) -> SolverResult:
    """``answer`` to ``form`` (`conic_form` of ``problem`` under the `SolverOptions` ``options``) in SI units.
    ``objective_scale``: the objective's unit (J for the work); ``None`` for Σ F, whose unit is the disturbance
    scale ``d``."""
    conic, length, scale, friction_map = form
    x, slack, slack_unit, y = answer.x, answer.slack, answer.slack_unit, answer.y
    dtype = conic.B.dtype
    valid = problem.valid
    forces = jnp.where(valid, scale * x[:, 0], 0.0)
    row_scale = jnp.concatenate([jnp.ones(3, dtype), jnp.full(3, 1.0, dtype) / length])
    contact = scale * jnp.einsum("kij,kj->ki", conic.B, x) / row_scale
    friction = jnp.where(valid[:, None], scale * jnp.einsum("kij,kj->ki", friction_map, x[:, 1:]), 0.0)
    slack_fraction = safe_norm(slack) / slack_unit
    # ∂ΣF̂/∂t̂ = y (b = −t̂); in SI through t̂ = D t / d and ΣF = d ΣF̂.
    sensitivity = row_scale * y
    bias_bound = scale * answer.gap
    if objective_scale is not None:  # the objective Ŵ = W / objective_scale, same t̂
        sensitivity = sensitivity * (objective_scale / scale)
        bias_bound = objective_scale * answer.gap
    resisted = answer.resisted
    return SolverResult(
        forces=forces,
        total_force=jnp.sum(forces),
        friction_wrenches=friction,
        contact_wrenches=contact,
        slack=scale * slack / (slack_unit * row_scale),
        slack_fraction=slack_fraction,
        resisted=slack_fraction <= options.resisted_tolerance_for(dtype) if resisted is None else resisted,
        sensitivity=sensitivity,
        bias_bound=bias_bound,
        disturbance_scale=scale,
        iterations=answer.iterations,
        result=jnp.asarray(answer.code).astype(jnp.int32),
    )
