"""Minimal grasp force (DESIGN §6): a smoothed cone program solved by a batched barrier method.

For contacts ``i`` with fitted limit surfaces ``A_i``, unit-pressure wrenches ``ŵ⊥_i`` about their pressure
centres ``c_i``, and a disturbance ``t`` about the centre of mass::

    min Σ_i F_i   s.t.   Σ_i G_i (f_i + F_i ŵ⊥_i) + t = 0,   f_i ∈ F_i·K_i,   0 ≤ F_i ≤ F_max,

with ``K_i`` the exact ellipsoid ``fᵀ A_i f ≤ 1`` (``"ellipsoid"``, a second-order cone) or the paper's
polytope of ``M`` tangent hyperplanes around it (``"linearized"``). With the Cholesky factor ``A = R Rᵀ`` and
``g = Rᵀ f`` both become unit sets in ``g``: ``|g| ≤ F`` and ``u_m · g ≤ F`` for the fixed directions ``u_m``
of `limit_surface.linearize` (``n_m · p_m = 1`` there). Every contact is then a block ``x_i = (g_i, F_i)``
with a ``6 × 7`` wrench map ``B_i``.

**Elastic slack.** The equilibrium gets a free slack ``s`` with the exact penalty ``ρ |s|`` (a second-order
cone ``|s| ≤ σ``): every problem is strictly feasible, so a whole batch solves, and a wrench the grasp cannot
hold shows as ``|s| > 0`` (`SolverResult.resisted` false) with finite numbers. ``ρ`` exceeds the largest
force the gripper can apply, so a holdable wrench is held rather than paid for as slack.

**Smoothing.** The answer is the point of the central path at one fixed barrier weight ``τ``, reached by
path following with damped Newton steps (self-concordance keeps every step inside; Boyd & Vandenberghe
§9.6, §11.3). Its objective exceeds the exact optimum by at most ``ϑ/τ`` (``ϑ`` the barrier parameter:
3 per ellipsoid contact, ``M + 1`` per linearised one, 2 for the slack), in units of the disturbance
scale; `SolverOptions.smoothing` sets that bound and `SolverResult.bias_bound` reports it in newtons.

**Conditioning.** Forces are divided by the disturbance scale ``d = |(force, torque / L)|`` and torques by
a grasp length ``L``, so the numbers are O(1) in float32 too.

**Gradients** come from implicit differentiation of the smoothed optimality conditions (`jax.custom_vjp`):
the backward pass solves one KKT system at the solution, never unrolls Newton. Forward-mode (``jvp``) is not
defined for the core solve.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp

from ._numerics import eps, safe_norm
from .errors import JaxworkError
from .limit_surface import ellipsoid_directions

FRICTION_MODELS = ("ellipsoid", "linearized")

# Result codes (`SolverResult.result`).
CONVERGED = 0
MAX_ITERATIONS = 1

_F = 6  # index of the normal force within a block x = (g, F)


# ---------------------------------------------------------------------------------------------------------
# Problem and options


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GraspProblem:
    """Minimal-force problem of one grasp with ``N`` contacts (SI units, object frame).

    Attributes:
        A_scaled: limit surfaces in scaled coordinates ``(force, torque / L_i)``, ``(N, 6, 6)``.
        length_scale: ``L_i`` (m), ``(N,)``.
        centers: pressure centres ``c_i`` (m), ``(N, 3)``.
        normal_wrenches: wrench of unit normal pressure about ``c_i``, ``(N, 6)``.
        valid: contact ``i`` exists (a jaw that misses carries nothing), ``(N,)``.
        center_of_mass: ``(3,)``.
        disturbance: wrench ``t`` (N, N·m) about the centre of mass that the grasp must balance, ``(6,)``.
        max_force: ``F_max`` (N) per contact, ``()``.
    """

    A_scaled: jax.Array
    length_scale: jax.Array
    centers: jax.Array
    normal_wrenches: jax.Array
    valid: jax.Array
    center_of_mass: jax.Array
    disturbance: jax.Array
    max_force: jax.Array

    @property
    def num_contacts(self) -> int:
        return self.A_scaled.shape[-3]


def grasp_problem(patches, surfaces, center_of_mass, disturbance, max_force) -> GraspProblem:
    """The problem for one grasp from its patches and fitted surfaces (each with a leading contact axis,
    as `limit_surface.grasp_limit_surfaces` returns them)."""
    dtype = surfaces.A_scaled.dtype
    return GraspProblem(
        A_scaled=surfaces.A_scaled,
        length_scale=surfaces.length_scale,
        centers=surfaces.center,
        normal_wrenches=patches.normal_wrench(),
        valid=jnp.asarray(surfaces.valid) & jnp.asarray(patches.touches),
        center_of_mass=jnp.asarray(center_of_mass, dtype),
        disturbance=jnp.asarray(disturbance, dtype),
        max_force=jnp.asarray(max_force, dtype),
    )


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Static solver settings (hashable; pass to `solve_min_force`).

    Attributes:
        model: ``"ellipsoid"`` (exact cone, default) or ``"linearized"`` (the paper's hyperplanes).
        num_directions: ``M`` hyperplanes per contact for ``"linearized"`` (default 256).
        barrier_weight: the fixed barrier weight ``τ`` of the smoothed solution (non-dimensional); the
            smoothing raises ``Σ F`` by at most ``ϑ d / τ``. Default ``1e7`` in float64, ``1e5`` in float32:
            near those values the Newton systems reach the limits of the dtype.
        penalty: slack price ``ρ`` in units of the largest total force ``N F_max / d`` (default 10).
        resisted_tolerance: the wrench counts as resisted when the slack is at most this fraction of ``d``
            (default ``1e-5`` in float64, ``1e-3`` in float32).
        max_iterations: Newton steps before giving up (`MAX_ITERATIONS`); default 200.
        growth: factor by which the barrier weight grows after each centring (default 20).
    """

    model: str = "ellipsoid"
    num_directions: int = 256
    barrier_weight: float | None = None
    penalty: float = 10.0
    resisted_tolerance: float | None = None
    max_iterations: int = 200
    growth: float = 20.0

    def __post_init__(self):
        if self.model not in FRICTION_MODELS:
            raise JaxworkError(f"Unknown friction model {self.model!r}; use one of {FRICTION_MODELS}.")
        if self.num_directions < 12:
            raise JaxworkError(f"The linearised model needs at least 12 directions, got {self.num_directions}.")
        if self.barrier_weight is not None and not self.barrier_weight > 0:
            raise JaxworkError(f"barrier_weight must be positive, got {self.barrier_weight}.")

    def barrier_weight_for(self, dtype) -> float:
        if self.barrier_weight is not None:
            return self.barrier_weight
        return 1e7 if jnp.dtype(dtype) == jnp.float64 else 1e5

    def resisted_tolerance_for(self, dtype) -> float:
        if self.resisted_tolerance is not None:
            return self.resisted_tolerance
        return 1e-5 if jnp.dtype(dtype) == jnp.float64 else 1e-3

    def barrier_parameter(self, num_contacts: int) -> int:
        """``ϑ``: the sum of the barrier parameters of all constraints."""
        per_contact = 3 if self.model == "ellipsoid" else self.num_directions + 1
        return num_contacts * per_contact + 2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SolverResult:
    """Solution of one `GraspProblem` (batch axes ``*`` in front when vmapped).

    Attributes:
        forces: normal forces ``F_i`` (N), zero for missing contacts, ``(*, N)``.
        total_force: ``Σ F_i`` (N), ``(*,)``.
        friction_wrenches: friction wrench ``f_i`` of each contact about its pressure centre (SI), ``(*, N, 6)``.
        contact_wrenches: ``G_i (f_i + F_i ŵ⊥_i)`` about the centre of mass (SI), ``(*, N, 6)``.
        slack: the part of the disturbance left unbalanced, ``Σ_i contact_wrenches + t`` (SI), ``(*, 6)``.
        slack_fraction: ``|slack|`` in units of the disturbance scale (torque over ``L``), ``(*,)``.
        resisted: the slack is within `SolverOptions.resisted_tolerance`, ``(*,)``.
        sensitivity: ``∂ Σ F / ∂ t`` (dual of the equilibrium; N per N and N per N·m), ``(*, 6)``.
        bias_bound: bound on how much smoothing and unfinished centring raise ``Σ F`` (N), ``(*,)``.
        disturbance_scale: ``d`` (N), ``(*,)``.
        newton_decrement: at the returned point, ``(*,)``.
        iterations: Newton steps taken, ``(*,)``.
        result: `CONVERGED` or `MAX_ITERATIONS`, ``(*,)``.
    """

    forces: jax.Array
    total_force: jax.Array
    friction_wrenches: jax.Array
    contact_wrenches: jax.Array
    slack: jax.Array
    slack_fraction: jax.Array
    resisted: jax.Array
    sensitivity: jax.Array
    bias_bound: jax.Array
    disturbance_scale: jax.Array
    newton_decrement: jax.Array
    iterations: jax.Array
    result: jax.Array


# ---------------------------------------------------------------------------------------------------------
# Non-dimensional conic form


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Conic:
    """``min Σ F_i + ρ σ`` s.t. ``Σ_i B_i x_i − s = b``, ``x_i ∈ cone``, ``F_i ≤ f_max``, ``|s| ≤ σ``.

    ``B``: ``(N, 6, 7)``; ``b``: ``(6,)``; ``f_max``, ``rho``: ``()``.
    """

    B: jax.Array
    b: jax.Array
    f_max: jax.Array
    rho: jax.Array


def _skew(v: jax.Array) -> jax.Array:
    zero = jnp.zeros_like(v[0])
    return jnp.array([[zero, -v[2], v[1]], [v[2], zero, -v[0]], [-v[1], v[0], zero]])


def _scales(problem: GraspProblem) -> tuple[jax.Array, jax.Array]:
    """Grasp length ``L`` (m) and disturbance scale ``d`` (N), both smooth and positive."""
    valid = problem.valid.astype(problem.centers.dtype)
    arms = jnp.sum((problem.centers - problem.center_of_mass) ** 2, axis=-1)
    n = jnp.maximum(jnp.sum(valid), 1.0)
    length = jnp.sqrt(jnp.sum(valid * (arms + problem.length_scale**2)) / n + 1e-6)  # ≥ 1 mm
    force, torque = problem.disturbance[:3], problem.disturbance[3:] / length
    floor = 1e-3 * problem.max_force + jnp.finfo(problem.centers.dtype).tiny ** 0.25
    scale = jnp.sqrt(jnp.sum(force**2) + jnp.sum(torque**2) + floor**2)
    return length, scale


def _conic_form(problem: GraspProblem, options: SolverOptions) -> tuple[_Conic, jax.Array, jax.Array]:
    """Non-dimensional blocks: ``B_i = D G_i [S_i R_i⁻ᵀ, ŵ⊥_i]`` with ``D = diag(1, 1, 1, 1/L, 1/L, 1/L)``,
    ``S_i = diag(1, 1, 1, L_i, L_i, L_i)`` and forces in units of ``d``."""
    length, scale = _scales(problem)
    chol = jnp.linalg.cholesky(problem.A_scaled)  # (N, 6, 6), A = R Rᵀ
    eye = jnp.eye(6, dtype=chol.dtype)
    R_inv_T = jax.vmap(lambda r: jax.scipy.linalg.solve_triangular(r.T, eye, lower=False))(chol)
    ones = jnp.ones_like(problem.length_scale)[:, None]
    to_si = jnp.concatenate([ones, ones, ones, jnp.broadcast_to(problem.length_scale[:, None], (ones.shape[0], 3))],
                            axis=1)  # (N, 6)
    friction_map = to_si[:, :, None] * R_inv_T  # (N, 6, 6): g ↦ SI friction wrench about c_i
    local = jnp.concatenate([friction_map, problem.normal_wrenches[:, :, None]], axis=2)  # (N, 6, 7)
    # G_i: force unchanged, torque about the centre of mass gains (c_i − com) × force.
    arm = jax.vmap(_skew)(problem.centers - problem.center_of_mass)  # (N, 3, 3)
    about_com = jnp.concatenate([local[:, :3], local[:, 3:] + arm @ local[:, :3]], axis=1)
    row_scale = jnp.concatenate([jnp.ones(3, chol.dtype), jnp.full(3, 1.0, chol.dtype) / length])
    B = row_scale[:, None] * about_com
    B = jnp.where(problem.valid[:, None, None], B, 0.0)
    b = -row_scale * problem.disturbance / scale
    f_max = problem.max_force / scale
    rho = options.penalty * (1.0 + problem.num_contacts * f_max)
    return _Conic(B, b, f_max, rho), length, scale


# ---------------------------------------------------------------------------------------------------------
# Barriers: value, gradient and Hessian per block


def _lorentz(x: jax.Array):
    """``−log(x_F² − |x_g|²)`` for a block ``(7,)``: value, gradient, Hessian and its inverse.

    With ``J = diag(−I, 1)`` and ``q = xᵀJx``: ``∇²φ = −2J/q + 4 Jx xᵀJ / q²`` and ``(∇²φ)⁻¹ = x xᵀ − (q/2) J``
    (check by multiplying out). The closed-form inverse stays accurate near the boundary, where ``∇²φ`` has
    condition number ``~(x_F² / q)²`` and a Cholesky factorisation would break down.
    """
    g, top = x[:_F], x[_F]
    norm_g = safe_norm(g)
    q = (top - norm_g) * (top + norm_g)  # factored: accurate when |g| ≈ F
    signs = jnp.concatenate([-jnp.ones(6, x.dtype), jnp.ones(1, x.dtype)])  # diag(J)
    Jx = signs * x
    grad = -2 * Jx / q
    hess = jnp.diag(-2 * signs / q) + 4 * jnp.outer(Jx, Jx) / q**2
    hess_inv = jnp.outer(x, x) - 0.5 * q * jnp.diag(signs)
    return -jnp.log(q), grad, hess, hess_inv


def _with_upper_bound(value, grad, hess, hess_inv, x, f_max):
    """Add ``−log(f_max − x_F)`` to a block; the inverse by Sherman–Morrison (a rank-one term on ``F``)."""
    room = f_max - x[_F]
    beta = 1.0 / room**2
    column = hess_inv[:, _F]
    hess_inv = hess_inv - beta * jnp.outer(column, column) / (1.0 + beta * column[_F])
    return (value - jnp.log(room), grad.at[_F].add(1.0 / room), hess.at[_F, _F].add(beta), hess_inv)


def _polytope(x: jax.Array, directions: jax.Array, f_max: jax.Array):
    """``−Σ_m log(x_F − u_m · x_g) − log(f_max − x_F)`` for a block ``(7,)``: value, gradient, Hessian and
    its inverse (Cholesky with a relative ``eps`` shift: near the boundary the Hessian is a sum of a few huge
    and many small outer products)."""
    r = x[_F] - directions @ x[:_F]  # (M,)
    a = jnp.concatenate([-directions, jnp.ones((directions.shape[0], 1), x.dtype)], axis=1)  # ∂r/∂x, (M, 7)
    inv = 1.0 / r
    room = f_max - x[_F]
    grad = (-a.T @ inv).at[_F].add(1.0 / room)
    hess = ((a * (inv**2)[:, None]).T @ a).at[_F, _F].add(1.0 / room**2)
    shift = eps(x.dtype) * jnp.trace(hess)
    chol = jnp.linalg.cholesky(hess + shift * jnp.eye(7, dtype=x.dtype))
    hess_inv = jax.scipy.linalg.cho_solve((chol, True), jnp.eye(7, dtype=x.dtype))
    return -jnp.sum(jnp.log(r)) - jnp.log(room), grad, hess, hess_inv


def _barrier(x: jax.Array, f_max: jax.Array, directions: jax.Array | None):
    """Barrier over blocks ``(N + 1, 7)`` (contacts, then slack): value, and per block gradient ``(K, 7)``,
    Hessian and inverse Hessian ``(K, 7, 7)``."""
    contacts, slack = x[:-1], x[-1]
    if directions is None:
        parts = jax.vmap(lambda b: _with_upper_bound(*_lorentz(b), b, f_max))(contacts)
    else:
        parts = jax.vmap(lambda b: _polytope(b, directions, f_max))(contacts)
    slack_parts = _lorentz(slack)
    value = jnp.sum(parts[0]) + slack_parts[0]
    grad, hess, hess_inv = (jnp.concatenate([p, s[None]]) for p, s in zip(parts[1:], slack_parts[1:]))
    return value, grad, hess, hess_inv


def _log_barrier_terms(x: jax.Array, f_max: jax.Array, directions: jax.Array | None):
    """The positive arguments of every log term, per block: ``(K, M + 2)`` (Lorentz blocks use 2 columns:
    ``F − |g|`` and ``F + |g|``; the slack block pads with ones)."""
    contacts, slack = x[:-1], x[-1]
    if directions is None:
        norm = safe_norm(contacts[:, :_F])
        cone = jnp.stack([contacts[:, _F] - norm, contacts[:, _F] + norm], axis=1)
    else:
        cone = contacts[:, _F][:, None] - contacts[:, :_F] @ directions.T
    terms = jnp.concatenate([cone, (f_max - contacts[:, _F])[:, None]], axis=1)
    norm_s = safe_norm(slack[:_F])
    slack_terms = jnp.ones(terms.shape[1], x.dtype).at[0].set(slack[_F] - norm_s).at[1].set(slack[_F] + norm_s)
    return jnp.concatenate([terms, slack_terms[None]])


def _barrier_change(x: jax.Array, step: jax.Array, f_max, directions) -> tuple[jax.Array, jax.Array]:
    """``φ(x + step) − φ(x)`` as ``−Σ log(new / old)`` term by term (the totals are ``~τ`` and would lose
    every digit of the change in float32), and whether ``x + step`` is strictly inside."""
    old = _log_barrier_terms(x, f_max, directions)
    new = _log_barrier_terms(x + step, f_max, directions)
    inside = jnp.all(new > 0)
    ratio = jnp.where(inside, new / old, 1.0)
    return -jnp.sum(jnp.log(ratio)), inside


def _block_maps(conic: _Conic) -> jax.Array:
    """All blocks' maps into the equilibrium, ``(N + 1, 6, 7)``: contacts ``B_i``, slack ``[−I, 0]``."""
    dtype = conic.B.dtype
    slack_map = jnp.concatenate([-jnp.eye(6, dtype=dtype), jnp.zeros((6, 1), dtype)], axis=1)
    return jnp.concatenate([conic.B, slack_map[None]])


def _costs(conic: _Conic) -> jax.Array:
    n = conic.B.shape[0]
    c = jnp.zeros((n + 1, 7), conic.B.dtype)
    return c.at[:-1, _F].set(1.0).at[-1, _F].set(conic.rho)


def _kkt_solve(hess_inv: jax.Array, maps: jax.Array, top: jax.Array, bottom: jax.Array):
    """Solve ``[H Eᵀ; E 0] [u; w] = [top; bottom]`` for block-diagonal ``H`` (given as its inverse blocks
    ``(K, 7, 7)``) and ``E`` the row of block maps ``(K, 6, 7)``, by the Schur complement
    ``S = Σ_k E_k H_k⁻¹ E_kᵀ`` (Cholesky, with a relative ``eps`` shift against the ill-conditioning that
    every interior point method meets near the solution)."""
    h_inv_top = jnp.einsum("kij,kj->ki", hess_inv, top)  # (K, 7)
    h_inv_mapsT = jnp.einsum("kij,klj->kil", hess_inv, maps)  # (K, 7, 6)
    schur = jnp.einsum("kij,kjl->il", maps, h_inv_mapsT)
    schur = 0.5 * (schur + schur.T) + 10 * eps(schur.dtype) * jnp.max(jnp.diag(schur)) * jnp.eye(6, dtype=schur.dtype)
    factor = (jnp.linalg.cholesky(schur), True)
    rhs = jnp.einsum("kij,kj->i", maps, h_inv_top) - bottom
    w = jax.scipy.linalg.cho_solve(factor, rhs)
    u = h_inv_top - jnp.einsum("kij,j->ki", h_inv_mapsT, w)
    # S has condition number ~τ near the solution, so E u misses `bottom` by ~eps·τ; two rounds of refinement
    # on the equilibrium rows (δw = S⁻¹ e, δu = −H⁻¹Eᵀ δw keeps the first rows) stop the iterates drifting off
    # equilibrium, which the line search could otherwise mistake for progress.
    for _ in range(_REFINEMENTS):
        miss = jnp.einsum("kij,kj->i", maps, u) - bottom
        dw = jax.scipy.linalg.cho_solve(factor, miss)
        w = w + dw
        u = u - jnp.einsum("kij,j->ki", h_inv_mapsT, dw)
    return u, w


def _newton_step(x, weight, conic: _Conic, directions):
    """Newton step for ``weight · cᵀx + φ(x)`` on the equilibrium: ``(Δx, ν, λ, value)``, ``ν`` the
    multiplier, ``λ`` the Newton decrement, ``value`` the barrier objective at ``x``."""
    maps = _block_maps(conic)
    value, grad, hess, hess_inv = _barrier(x, conic.f_max, directions)
    residual = jnp.einsum("kij,kj->i", maps, x) - conic.b
    step, nu = _kkt_solve(hess_inv, maps, -(weight * _costs(conic) + grad), -residual)
    decrement = jnp.sqrt(jnp.maximum(jnp.einsum("ki,kij,kj->", step, hess, step), 0.0))
    return step, nu, decrement, weight * jnp.sum(_costs(conic) * x) + value


def _start(conic: _Conic) -> jax.Array:
    """A strictly interior point with the equilibrium met exactly (the slack takes the rest)."""
    n = conic.B.shape[0]
    dtype = conic.B.dtype
    contacts = jnp.zeros((n, 7), dtype).at[:, _F].set(jnp.minimum(1.0, 0.5 * conic.f_max))
    s = jnp.einsum("kij,kj->i", conic.B, contacts) - conic.b
    slack = jnp.concatenate([s, (safe_norm(s) + 1.0)[None]])
    return jnp.concatenate([contacts, slack[None]])


_REFINEMENTS = 2
_STEP_CANDIDATES = 16  # backtracking halvings tried at once (vectorised line search)


def _path_step(state, conic: _Conic, options: SolverOptions, directions):
    """One Newton step of path following; ``state = (x, weight, λ, iterations)``."""
    x, weight, _, it = state
    final_weight = options.barrier_weight_for(conic.B.dtype)
    alphas = 0.5 ** jnp.arange(_STEP_CANDIDATES, dtype=conic.B.dtype)
    step, _, lam, _ = _newton_step(x, weight, conic, directions)
    # Line search over all candidate steps at once. Near the centre (λ < 1/4) the full Newton step is
    # inside and converges quadratically; farther out, Armijo backtracking on the barrier objective,
    # falling back to the damped step 1/(1 + λ) that self-concordance guarantees (B&V §9.6.4).
    change, inside = jax.vmap(lambda a: _barrier_change(x, a * step, conic.f_max, directions))(alphas)
    change = change + weight * alphas * jnp.sum(_costs(conic) * step)
    armijo = inside & (change <= -0.01 * alphas * lam**2)
    first_inside = alphas[jnp.argmax(inside)]
    damped = 1.0 / (1.0 + lam)
    alpha = jnp.where(lam < 0.25, first_inside, jnp.where(jnp.any(armijo), alphas[jnp.argmax(armijo)], damped))
    alpha = jnp.where(jnp.any(inside), alpha, 0.0)
    x = x + alpha * step
    raise_weight = (lam <= 0.5) & (weight < final_weight)
    weight = jnp.where(raise_weight, jnp.minimum(weight * options.growth, final_weight), weight)
    lam = jnp.where(raise_weight, jnp.inf, lam)  # a new weight needs new centring
    return x, weight, lam, it + 1


def _path_start(conic: _Conic, options: SolverOptions):
    dtype = conic.B.dtype
    x0 = _start(conic)
    theta = options.barrier_parameter(conic.B.shape[0])
    weight0 = jnp.clip(theta / jnp.sum(_costs(conic) * x0), 1e-3, options.barrier_weight_for(dtype))
    return x0, weight0.astype(dtype), jnp.asarray(jnp.inf, dtype), jnp.asarray(0, jnp.int32)


def _solve_conic(conic: _Conic, options: SolverOptions, directions):
    """Path following to the central point at the final barrier weight. Returns ``(x, ν, stats)``."""
    dtype = conic.B.dtype
    final_weight = options.barrier_weight_for(dtype)
    tol = eps(dtype)  # λ² at which the final centring stops

    def cond(state):
        _, weight, lam, it = state
        done = (weight >= final_weight) & (lam**2 <= tol)
        return (~done) & (it < options.max_iterations)

    state = jax.lax.while_loop(cond, lambda s: _path_step(s, conic, options, directions), _path_start(conic, options))
    x, _, _, it = state
    # The multiplier and decrement at the returned point.
    _, nu, lam, _ = _newton_step(x, final_weight, conic, directions)
    return x, nu, (lam, it, final_weight)


def _optimality(x, nu, conic: _Conic, weight, directions):
    """Smoothed KKT residual: ``(τ c + ∇φ(x) + Eᵀν, E x − b)``."""
    maps = _block_maps(conic)
    _, grad, _, _ = _barrier(x, conic.f_max, directions)
    stationarity = weight * _costs(conic) + grad + jnp.einsum("kij,i->kj", maps, nu)
    feasibility = jnp.einsum("kij,kj->i", maps, x) - conic.b
    return stationarity, feasibility


@partial(jax.custom_vjp, nondiff_argnums=(1,))
def _central_point(conic: _Conic, options: SolverOptions):
    directions = None if options.model == "ellipsoid" else ellipsoid_directions(options.num_directions,
                                                                                dtype=conic.B.dtype)
    return _solve_conic(conic, options, directions)


def _central_point_fwd(conic, options):
    out = _central_point(conic, options)
    x, nu, _ = out
    return out, (conic, x, nu)


def _central_point_bwd(options, saved, cotangents):
    conic, x, nu = saved
    x_bar, nu_bar, _ = cotangents
    directions = None if options.model == "ellipsoid" else ellipsoid_directions(options.num_directions,
                                                                                dtype=conic.B.dtype)
    weight = options.barrier_weight_for(conic.B.dtype)
    _, _, _, hess_inv = _barrier(x, conic.f_max, directions)
    # z* solves r(z, θ) = 0 with ∂r/∂z the symmetric KKT matrix, so θ̄ = −(∂r/∂θ)ᵀ K⁻¹ z̄.
    u, w = _kkt_solve(hess_inv, _block_maps(conic), x_bar, nu_bar)
    _, vjp = jax.vjp(lambda c: _optimality(x, nu, c, weight, directions), conic)
    (conic_bar,) = vjp((-u, -w))
    return (conic_bar,)


_central_point.defvjp(_central_point_fwd, _central_point_bwd)


# ---------------------------------------------------------------------------------------------------------
# Public entry point


def solve_min_force(problem: GraspProblem, options: SolverOptions = SolverOptions()) -> SolverResult:
    """Minimal total grasp force of one `GraspProblem` (``vmap`` over problems; ``jit`` with ``options``
    static). Differentiable in every field of ``problem`` by implicit differentiation."""
    if problem.A_scaled.ndim != 3 or problem.disturbance.shape != (6,):
        raise ValueError(f"solve_min_force takes one problem; got A_scaled {problem.A_scaled.shape} and "
                         f"disturbance {problem.disturbance.shape} (vmap over a batch).")
    conic, length, scale = _conic_form(problem, options)
    x, nu, (lam, iterations, weight) = _central_point(conic, options)
    dtype = conic.B.dtype
    valid = problem.valid
    forces = jnp.where(valid, scale * x[:-1, _F], 0.0)
    maps = conic.B
    unscale = jnp.concatenate([jnp.full(3, 1.0, dtype), jnp.full(3, 1.0, dtype) * length]) * scale
    contact = unscale * jnp.einsum("kij,kj->ki", maps, x[:-1])
    chol = jnp.linalg.cholesky(problem.A_scaled)
    g = x[:-1, :_F]
    f_scaled = jax.vmap(lambda r, v: jax.scipy.linalg.solve_triangular(r.T, v, lower=False))(chol, g)
    lengths = jnp.broadcast_to(problem.length_scale[:, None], (g.shape[0], 3))
    to_si = jnp.concatenate([jnp.ones_like(lengths), lengths], axis=1)
    friction = jnp.where(valid[:, None], scale * to_si * f_scaled, 0.0)
    slack = unscale * x[-1, :_F]
    slack_fraction = safe_norm(x[-1, :_F])
    theta = options.barrier_parameter(problem.num_contacts)
    # ∂ΣF̂/∂t̂ = ν/τ (b = −t̂); back to SI through t̂ = D t / d and ΣF = d ΣF̂.
    row_scale = jnp.concatenate([jnp.full(3, 1.0, dtype), jnp.full(3, 1.0, dtype) / length])
    sensitivity = row_scale * nu / weight
    return SolverResult(
        forces=forces,
        total_force=jnp.sum(forces),
        friction_wrenches=friction,
        contact_wrenches=contact,
        slack=slack,
        slack_fraction=slack_fraction,
        resisted=slack_fraction <= options.resisted_tolerance_for(dtype),
        sensitivity=sensitivity,
        bias_bound=scale * (theta + lam**2) / weight,
        disturbance_scale=scale,
        newton_decrement=lam,
        iterations=iterations,
        result=jnp.where(iterations >= options.max_iterations, MAX_ITERATIONS, CONVERGED).astype(jnp.int32),
    )
