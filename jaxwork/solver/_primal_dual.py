"""The primal–dual interior point method on the conic form (`_conic`) of a grasp's minimal-force or
minimal-work program: the method `PrimalDual` runs, and the one `solve_min_work` always uses.

**Elastic slack.** The equilibrium gets a free slack ``s`` with the exact penalty ``ρ |s|`` (a second-order
cone ``|s| ≤ σ``): every problem is strictly feasible, so a whole batch solves, and a wrench the grasp cannot
hold shows as ``|s| > 0`` (`SolverResult.resisted` false) with finite numbers. ``ρ`` exceeds the largest
total force the gripper can apply, so a holdable wrench is held rather than paid for as slack.

**Smoothing.** The answer is the point of the central path ``s ∘ z = μ e`` at one fixed ``μ = 1/τ``: the
minimiser of ``cᵀx + μ φ(x)`` with the log barrier ``φ`` (``−log`` of each linear slack, ``−½ log(F² − |g|²)``
of each cone). It is reached by a primal–dual interior point method (Mehrotra predictor–corrector,
Nesterov–Todd scaling; Vandenberghe 2010) whose centring target never drops below ``μ``, in a
``while_loop`` that freezes converged lanes under ``vmap``. Its objective exceeds the exact optimum by at
most the duality gap ``ϑ μ`` (``ϑ``: 2 per ellipsoid contact, ``M + 1`` per linearised one, 1 for the
slack), in units of the disturbance scale; `SolverOptions.smoothing` sets that bound and
`SolverResult.bias_bound` reports it in newtons.

**Conditioning.** Forces are divided by the disturbance scale ``d = |(force, torque / L)|`` and torques by
a grasp length ``L``, so the numbers are O(1) in float32 too. Near the solution every interior point method
meets condition numbers ~1/μ²; the Lorentz scalings are kept in spectral form and the KKT solves refined,
which is what makes float32 usable. ``tests/test_solver_reference.py`` checks both dtypes against HiGHS on
the linearised LP over real problems (several objects, lift and tilted gravity); float32 is least accurate on
grasps that need a grip many times the disturbance. The float32 exact-ellipsoid model is noisier than the
linearised one: the Lorentz cones' centring is at the limit of the dtype.

**Gradients** come from implicit differentiation of the smoothed optimality conditions (`jax.custom_vjp`):
the backward pass solves one KKT system at the solution, never unrolls Newton. Forward-mode (``jvp``) is not
defined for the core solve.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .._numerics import eps, safe_norm, safe_normalize, small_cho_solve, small_cholesky, small_lower_inverse
from ..limit_surface import ellipsoid_directions
from ._conic import Answer, Conic, ConicForm, Objective, report
from ._problem import CONVERGED, MAX_ITERATIONS, RUNNING, STALLED, GraspProblem, SolverResult

# ---------------------------------------------------------------------------------------------------------
# Cones. Every block x_k = (F, g) ∈ R⁷ (contacts, then the slack (σ, s)); its cone variables are
#   ellipsoid:  a Lorentz cone (F, g) per contact and for the slack, and F_max − F ≥ 0 per contact;
#   linearized: F − u_m · g ≥ 0 (M per contact) and F_max − F ≥ 0, and the slack's Lorentz cone.
# Cone variables are s = L x + h; the dual variables z live in the same (self-dual) cones.


class _Cones(NamedTuple):
    soc: jax.Array  # (S, 7) Lorentz cone entries, first coordinate the "top"
    lin: jax.Array  # (N, Q) nonnegative entries: the M planes (linearized only), then F_max − F


def _cone_map(x: jax.Array, directions: jax.Array | None) -> _Cones:
    """The linear part ``L x`` of the cone variables ``s = L x + h``."""
    contacts = x[:-1]
    upper = -contacts[:, :1]
    if directions is None:
        return _Cones(x, upper)
    planes = contacts[:, :1] - contacts[:, 1:] @ directions.T
    return _Cones(x[-1:], jnp.concatenate([planes, upper], axis=1))


def _cone_map_T(cones: _Cones, directions: jax.Array | None) -> jax.Array:
    """``Lᵀ z`` as blocks ``(N + 1, 7)``."""
    if directions is None:
        return cones.soc.at[:-1, 0].add(-cones.lin[:, 0])
    planes, upper = cones.lin[:, :-1], cones.lin[:, -1]
    contacts = jnp.concatenate([(jnp.sum(planes, axis=1) - upper)[:, None], -planes @ directions], axis=1)
    return jnp.concatenate([contacts, cones.soc])


def _cone_offset(conic: Conic, directions: jax.Array | None) -> _Cones:
    n = conic.B.shape[0]
    dtype = conic.B.dtype
    q = 1 if directions is None else directions.shape[0] + 1
    soc = jnp.zeros((n + 1 if directions is None else 1, 7), dtype)
    return _Cones(soc, jnp.zeros((n, q), dtype).at[:, -1].set(conic.f_max))


def _identity(like: _Cones) -> _Cones:
    return _Cones(jnp.zeros_like(like.soc).at[:, 0].set(1.0), jnp.ones_like(like.lin))


def _jordan(u: _Cones, v: _Cones) -> _Cones:
    """Jordan product: Lorentz ``(uᵀv, u₀ v₁ + v₀ u₁)``, elementwise on the nonnegative part."""
    top = jnp.sum(u.soc * v.soc, axis=1, keepdims=True)
    rest = u.soc[:, :1] * v.soc[:, 1:] + v.soc[:, :1] * u.soc[:, 1:]
    return _Cones(jnp.concatenate([top, rest], axis=1), u.lin * v.lin)


def _jordan_solve(lam: _Cones, v: _Cones) -> _Cones:
    """``u`` with ``lam ∘ u = v`` (``lam`` inside the cone)."""
    l0, l1 = lam.soc[:, :1], lam.soc[:, 1:]
    det = (l0 - safe_norm(l1, keepdims=True)) * (l0 + safe_norm(l1, keepdims=True))
    u0 = (l0 * v.soc[:, :1] - jnp.sum(l1 * v.soc[:, 1:], axis=1, keepdims=True)) / det
    u1 = (v.soc[:, 1:] - u0 * l1) / l0
    return _Cones(jnp.concatenate([u0, u1], axis=1), v.lin / lam.lin)


def _inner(u: _Cones, v: _Cones) -> jax.Array:
    return jnp.sum(u.soc * v.soc) + jnp.sum(u.lin * v.lin)


def _lorentz_norm(v: jax.Array) -> jax.Array:
    """``sqrt(v₀² − |v₁|²)`` per row, factored for accuracy near the boundary."""
    n1 = safe_norm(v[:, 1:])
    return jnp.sqrt(jnp.maximum((v[:, 0] - n1) * (v[:, 0] + n1), 0.0))


class _Scaling(NamedTuple):
    """Nesterov–Todd scaling ``W`` with ``W z = W⁻¹ s = λ`` (Vandenberghe, "The CVXOPT linear and quadratic
    cone program solvers", 2010, §4), Lorentz blocks kept in spectral form: ``W = η Q_v`` has eigenvalues
    ``η ℓ`` on ``p₊ = (1, û)/√2``, ``η / ℓ`` on ``p₋ = (1, −û)/√2`` and ``η`` on the rest. Near the solution
    ``ℓ²`` approaches ``1/μ``; a dense ``W²`` would lose its small eigenvalues to rounding (fatal in float32),
    the spectral form keeps every one to relative ``eps·ℓ²``."""

    eta: jax.Array  # (S,)
    ell: jax.Array  # (S,) ≥ 1
    axis: jax.Array  # (S, 6) û
    w: jax.Array  # (N, Q) nonnegative part, sqrt(s / z)
    lam: _Cones


def _nt_scaling(s: _Cones, z: _Cones) -> _Scaling:
    s_n, z_n = _lorentz_norm(s.soc), _lorentz_norm(z.soc)
    s_bar, z_bar = s.soc / s_n[:, None], z.soc / z_n[:, None]
    gamma = jnp.sqrt(0.5 * (1.0 + jnp.sum(s_bar * z_bar, axis=1)))
    # w̄ = (s̄ + J z̄) / 2γ has w̄ᵀJw̄ = 1 and Q_w̄ z̄ = s̄, so W² = η² Q_w̄, whose eigenvalues are
    # (w̄₀ ± |w̄₁|)² = ℓ^{±2}.
    w0 = (s_bar[:, 0] + z_bar[:, 0]) / (2 * gamma)
    w1 = (s_bar[:, 1:] - z_bar[:, 1:]) / (2 * gamma[:, None])
    axis, w1_norm = safe_normalize(w1)
    ell = w0 + w1_norm
    eta = jnp.sqrt(s_n / z_n)
    w = jnp.sqrt(s.lin / z.lin)
    partial = _Scaling(eta, ell, axis, w, None)
    return partial._replace(lam=_Cones(_lorentz_apply(partial, z.soc, 1), jnp.sqrt(s.lin * z.lin)))


def _lorentz_apply(sc: _Scaling, v: jax.Array, power: int) -> jax.Array:
    """``W^power v`` on Lorentz blocks; ``v`` is ``(S, 7)`` or ``(S, 7, m)``."""
    def expand(a):
        return a.reshape(a.shape + (1,) * (v.ndim - 2))

    ones = jnp.ones_like(sc.ell)[:, None]
    p_plus = jnp.concatenate([ones, sc.axis], axis=1) / jnp.sqrt(2.0)
    p_minus = jnp.concatenate([ones, -sc.axis], axis=1) / jnp.sqrt(2.0)
    c0 = sc.eta**power
    c_plus, c_minus = c0 * sc.ell**power, c0 * sc.ell ** (-power)
    proj_plus = jnp.sum(expand(p_plus) * v, axis=1, keepdims=True)
    proj_minus = jnp.sum(expand(p_minus) * v, axis=1, keepdims=True)
    c0, c_plus, c_minus = (expand(c[:, None]) for c in (c0, c_plus, c_minus))
    return c0 * v + (c_plus - c0) * expand(p_plus) * proj_plus + (c_minus - c0) * expand(p_minus) * proj_minus


def _scale(sc: _Scaling, v: _Cones, inverse: bool = False) -> _Cones:
    """``W v`` (or ``W⁻¹ v``)."""
    power = -1 if inverse else 1
    return _Cones(_lorentz_apply(sc, v.soc, power), v.lin / sc.w if inverse else v.lin * sc.w)


def _max_step(lam: _Cones, d: _Cones) -> jax.Array:
    """Largest ``α ≥ 0`` (capped at a big number) with ``lam + α d`` in the cone, ``lam`` strictly inside."""
    big = jnp.asarray(1e30, lam.soc.dtype)
    # Lorentz: the smallest positive root of (l₀ + αd₀)² − |l₁ + αd₁|² = a α² + 2 b α + c, c > 0.
    l, v = lam.soc, d.soc
    a = v[:, 0] ** 2 - jnp.sum(v[:, 1:] ** 2, axis=1)
    b = l[:, 0] * v[:, 0] - jnp.sum(l[:, 1:] * v[:, 1:], axis=1)
    c = _lorentz_norm(l) ** 2
    disc = b**2 - a * c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    q = -(b + jnp.where(b >= 0, root, -root))  # stable roots q / a and c / q
    r1 = jnp.where(a != 0, q / jnp.where(a != 0, a, 1.0), big)
    r2 = jnp.where(q != 0, c / jnp.where(q != 0, q, 1.0), big)
    roots = jnp.stack([r1, r2])
    positive = (roots > 0) & (disc >= 0)
    soc_step = jnp.min(jnp.where(positive, roots, big), axis=0)
    lin_step = jnp.where(d.lin < 0, -lam.lin / jnp.where(d.lin < 0, d.lin, -1.0), big)
    return jnp.minimum(jnp.min(soc_step), jnp.min(lin_step))


class _Hessian(NamedTuple):
    """``H = Lᵀ W⁻² L (+ Q)`` per block ``(N + 1)``, as operators: Lorentz blocks through the scaling, plus
    ``β e₀e₀ᵀ`` for each contact's upper bound (and ``q e₀e₀ᵀ``, the objective's curvature, which has the
    same shape: the quadratic objective costs no new structure); linearised contacts as dense matrices and
    inverses."""

    sc: _Scaling
    upper: jax.Array  # (N,) β = z_up / s_up, plus q with a quadratic objective
    dense: jax.Array | None  # (N, 7, 7) linearised contacts
    dense_inv: jax.Array | None
    bound_axis: jax.Array | None  # (N, 7) û of `_upper_bound_shrink` (ellipsoid contacts)
    bound_shrink: jax.Array | None  # (N,) κ


def _hessian(sc: _Scaling, directions: jax.Array | None, curvature: jax.Array | None = None) -> _Hessian:
    """``curvature``: the objective's ``q`` ``(N,)`` on the ``F`` entries (``None``: a linear objective)."""
    upper = 1.0 / sc.w[:, -1] ** 2
    if curvature is not None:
        upper = upper + curvature
    if directions is None:
        return _Hessian(sc, upper, None, None, *_upper_bound_shrink(sc, upper))
    dtype = sc.w.dtype
    a = jnp.concatenate([jnp.ones((directions.shape[0], 1), dtype), -directions], axis=1)  # (M, 7)
    contact = jnp.einsum("mi,km,mj->kij", a, 1.0 / sc.w[:, :-1] ** 2, a).at[:, 0, 0].add(upper)
    shift = eps(dtype) * jnp.trace(contact, axis1=1, axis2=2)[:, None, None] * jnp.eye(7, dtype=dtype)
    chol_inverse = jax.vmap(lambda c: small_lower_inverse(small_cholesky(c)))(contact + shift)  # L⁻¹
    inverse = jnp.swapaxes(chol_inverse, -1, -2) @ chol_inverse  # (L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹
    return _Hessian(sc, upper, contact, inverse, None, None)


def _hessian_apply(h: _Hessian, v: jax.Array, inverse: bool = False) -> jax.Array:
    """``H v`` or ``H⁻¹ v`` for blocks ``v`` ``(N + 1, 7)`` or ``(N + 1, 7, m)``."""
    n = h.upper.shape[0]

    def expand(a):
        return a.reshape(a.shape + (1,) * (v.ndim - 2))

    if h.dense is not None:
        contacts = jnp.einsum("kij,kj...->ki...", h.dense_inv if inverse else h.dense, v[:n])
        slack = _lorentz_apply(h.sc, v[n:], 2 if inverse else -2)
        return jnp.concatenate([contacts, slack])
    if not inverse:
        return _lorentz_apply(h.sc, v, -2).at[:n, 0].add(expand(h.upper) * v[:n, 0])
    # (W⁻² + β e₀e₀ᵀ)⁻¹ = W V W, see `_upper_bound_shrink`.
    q = _lorentz_apply(h.sc, v, 1)
    u_hat, shrink = h.bound_axis, h.bound_shrink
    along = jnp.sum(expand(u_hat) * q[:n], axis=1, keepdims=True)
    q = q.at[:n].set(q[:n] - expand(u_hat) * along + expand(u_hat) * along * expand(shrink[:, None]))
    return _lorentz_apply(h.sc, q, 1)


def _block_maps(conic: Conic) -> jax.Array:
    """All blocks' maps into the equilibrium, ``(N + 1, 6, 7)``: contacts ``B_i``, slack ``[0, −I/ρ]``.

    The slack block holds ``ρ (σ, s)``: with unit cost like the contacts, its primal and dual variables have
    the same magnitudes as theirs instead of ``1/ρ`` and ``ρ``, which would cost ~ρ² in conditioning.
    """
    dtype = conic.B.dtype
    slack_map = jnp.concatenate([jnp.zeros((6, 1), dtype), -jnp.eye(6, dtype=dtype) / conic.rho], axis=1)
    return jnp.concatenate([conic.B, slack_map[None]])


def _costs(conic: Conic) -> jax.Array:
    n = conic.B.shape[0]
    return jnp.zeros((n + 1, 7), conic.B.dtype).at[:, 0].set(1.0)


def _objective_gradient(conic: Conic, x: jax.Array) -> jax.Array:
    """``c + Q x`` as blocks ``(N + 1, 7)`` (the slack keeps its unit price)."""
    if conic.objective is None:
        return _costs(conic)
    n = conic.B.shape[0]
    marginal = conic.objective.linear + conic.objective.quadratic * x[:n, 0]
    return _costs(conic).at[:n, 0].set(marginal)


def _curvature(conic: Conic) -> jax.Array | None:
    return None if conic.objective is None else conic.objective.quadratic


class _Factor(NamedTuple):
    hessian: _Hessian
    h_inv_mapsT: jax.Array  # (K, 7, 6)
    schur_chol: jax.Array  # (6, 6)


def _upper_bound_shrink(sc: _Scaling, upper: jax.Array):
    """For ellipsoid contacts ``H⁻¹ = W V W`` with ``V = I − (1 − κ) ûûᵀ``, ``û = W e₀ / |W e₀|`` and
    ``κ = 1 / (1 + β |W e₀|²)``: the upper bound ``β e₀e₀ᵀ`` written without cancellation (Sherman–Morrison
    on ``W²`` loses it when the bound binds, ``β|W e₀|² ≫ 1``). Returns ``(û (N, 7), κ (N,))``."""
    n = upper.shape[0]
    contacts = sc._replace(eta=sc.eta[:n], ell=sc.ell[:n], axis=sc.axis[:n])
    u = _lorentz_apply(contacts, jnp.zeros((n, 7), upper.dtype).at[:, 0].set(1.0), 1)
    u_hat, u_norm = safe_normalize(u)
    return u_hat, 1.0 / (1.0 + upper * u_norm**2)


def _kkt_factor(hessian: _Hessian, maps: jax.Array) -> _Factor:
    """Factor ``[H Eᵀ; E 0]`` for block-diagonal ``H`` through the Schur complement ``S = Σ_k E_k H_k⁻¹ E_kᵀ``
    (Cholesky, with a relative ``eps`` shift: S grows ill-conditioned near the solution, as in every interior
    point method). ``S`` is formed from the very ``H⁻¹Eᵀ`` the solves use: a mathematically equal but
    differently rounded ``S`` (e.g. ``(WEᵀ)ᵀ(WEᵀ)``) breaks equilibrium by ``eps·κ`` every step, which float32
    cannot afford."""
    h_inv_mapsT = _hessian_apply(hessian, jnp.swapaxes(maps, 1, 2), inverse=True)
    schur = jnp.einsum("kij,kjl->il", maps, h_inv_mapsT)
    schur = 0.5 * (schur + schur.T)
    schur = schur + 10 * eps(schur.dtype) * jnp.max(jnp.diag(schur)) * jnp.eye(6, dtype=schur.dtype)
    return _Factor(hessian, h_inv_mapsT, small_cholesky(schur))


def _schur_solve(factor: _Factor, maps: jax.Array, top: jax.Array, bottom: jax.Array):
    h_inv_top = _hessian_apply(factor.hessian, top, inverse=True)
    w = small_cho_solve(factor.schur_chol, jnp.einsum("kij,kj->i", maps, h_inv_top) - bottom)
    return h_inv_top - jnp.einsum("kij,j->ki", factor.h_inv_mapsT, w), w


def _kkt_solve(factor: _Factor, maps: jax.Array, top: jax.Array, bottom: jax.Array):
    """Solve ``[H Eᵀ; E 0] [u; w] = [top; bottom]`` with iterative refinement: near the solution ``H`` has
    condition number ~1/μ², and the shifted Schur solve alone leaves residuals that the outer iteration would
    read as infeasibility."""
    u, w = _schur_solve(factor, maps, top, bottom)
    for _ in range(_REFINEMENTS):
        r_top = top - _hessian_apply(factor.hessian, u) - jnp.einsum("kij,i->kj", maps, w)
        r_bottom = bottom - jnp.einsum("kij,kj->i", maps, u)
        du, dw = _schur_solve(factor, maps, r_top, r_bottom)
        u, w = u + du, w + dw
    return u, w


_REFINEMENTS = 2
_STEP_FRACTION = 0.99  # of the way to the cone boundary
_BACKTRACKS = 8
_QUIET_STEPS = 3  # consecutive steps without progress that count as stalled


def _resolvably_inside(v: _Cones) -> jax.Array:
    """Strictly inside, by more than rounding can blur."""
    margin = 16 * eps(v.soc.dtype)
    top = v.soc[:, 0]
    soc_ok = jnp.all((top > 0) & (top - safe_norm(v.soc[:, 1:]) > margin * top))
    return soc_ok & jnp.all(v.lin > jnp.finfo(v.lin.dtype).tiny)


class _State(NamedTuple):
    x: jax.Array  # (N + 1, 7) blocks (F, g) and the slack (σ, s)
    y: jax.Array  # (6,) equilibrium multiplier
    s: _Cones  # cone variables
    z: _Cones  # their duals
    iterations: jax.Array  # ()
    result: jax.Array  # () RUNNING, CONVERGED or STALLED
    quiet: jax.Array  # () consecutive steps without progress
    passed: jax.Array | None = None  # () the tests passed at the last step (quadratic objectives only)


def _start(conic: Conic, directions) -> _State:
    """A primal and dual feasible interior start: contacts at ``F = min(1, f_max / 2)``, ``g = 0``, the
    slack meeting the equilibrium exactly; ``y = 0`` and ``z`` with ``Lᵀz = c + Qx``."""
    n = conic.B.shape[0]
    dtype = conic.B.dtype
    contacts = jnp.zeros((n, 7), dtype).at[:, 0].set(jnp.minimum(1.0, 0.5 * conic.f_max))
    s_eq = jnp.einsum("kij,kj->i", conic.B, contacts) - conic.b
    slack = conic.rho * jnp.concatenate([(safe_norm(s_eq) + 1.0)[None], s_eq])
    x = jnp.concatenate([contacts, slack[None]])
    s = jax.tree.map(jnp.add, _cone_map(x, directions), _cone_offset(conic, directions))
    upper = jnp.ones((n, 1), dtype)
    slack_dual = jnp.zeros((1, 7), dtype).at[0, 0].set(1.0)
    # The friction cones' duals carry 1 + the marginal cost (2 for Σ F), the upper bounds' 1: Lᵀz = c + Qx.
    top = 2.0 if conic.objective is None else 1.0 + _objective_gradient(conic, x)[:n, 0]
    if directions is None:
        z = _Cones(jnp.concatenate([jnp.zeros((n, 7), dtype).at[:, 0].set(top), slack_dual]), upper)
    elif conic.objective is None:
        planes = jnp.full((n, directions.shape[0]), 2.0 / directions.shape[0], dtype)
        z = _Cones(slack_dual, jnp.concatenate([planes, upper], axis=1))
    else:
        planes = jnp.broadcast_to((top / directions.shape[0])[:, None], (n, directions.shape[0]))
        z = _Cones(slack_dual, jnp.concatenate([planes, upper], axis=1))
    return _State(x, jnp.zeros(6, dtype), s, z, jnp.asarray(0, jnp.int32), jnp.asarray(RUNNING, jnp.int32),
                  jnp.asarray(0, jnp.int32), None if conic.objective is None else jnp.asarray(False))


def _residuals(state: _State, conic: Conic, directions):
    """Dual ``c + Q x + Eᵀy − Lᵀz`` ``(K, 7)``, primal ``E x − b`` ``(6,)`` and cone ``s − L x − h``."""
    maps = _block_maps(conic)
    dual = (_objective_gradient(conic, state.x) + jnp.einsum("kij,i->kj", maps, state.y)
            - _cone_map_T(state.z, directions))
    primal = jnp.einsum("kij,kj->i", maps, state.x) - conic.b
    cone = jax.tree.map(lambda s, l, h: s - l - h, state.s, _cone_map(state.x, directions),
                        _cone_offset(conic, directions))
    return dual, primal, cone


def _pd_step(state: _State, conic: Conic, options, directions) -> _State:
    """One Mehrotra predictor–corrector step towards the central point ``s ∘ z = μ e``."""
    maps = _block_maps(conic)
    mu_final = 1.0 / options.barrier_weight_for(conic.B.dtype, conic.B.shape[0])
    degree = options.barrier_parameter(conic.B.shape[0])
    sc = _nt_scaling(state.s, state.z)
    factor = _kkt_factor(_hessian(sc, directions, _curvature(conic)), maps)  # H + Q: coneqp's KKT system
    dual, primal, cone = _residuals(state, conic, directions)
    d_x, d_y, d_z = -dual, -primal, jax.tree.map(jnp.negative, cone)

    def direction(t: _Cones):
        """Newton direction for ``W⁻¹Δs + WΔz = t`` (scaled complementarity) and the linear residuals."""
        inner = _scale(sc, jax.tree.map(lambda a, b: a - b, _scale(sc, t), d_z), inverse=True)
        top = d_x + _cone_map_T(_scale(sc, inner, inverse=True), directions)
        dx, dy = _kkt_solve(factor, maps, top, d_y)
        ds = jax.tree.map(jnp.add, d_z, _cone_map(dx, directions))
        ds_scaled = _scale(sc, ds, inverse=True)
        dz_scaled = jax.tree.map(jnp.subtract, t, ds_scaled)
        return dx, dy, ds, _scale(sc, dz_scaled, inverse=True), ds_scaled, dz_scaled

    lam = sc.lam
    mu = _inner(state.s, state.z) / degree
    # Predictor (affine scaling): t = −λ.
    _, _, _, _, ds_a, dz_a = direction(jax.tree.map(jnp.negative, lam))
    alpha_a = jnp.minimum(1.0, jnp.minimum(_max_step(lam, ds_a), _max_step(lam, dz_a)))
    lam_a_s = jax.tree.map(lambda l, d: l + alpha_a * d, lam, ds_a)
    lam_a_z = jax.tree.map(lambda l, d: l + alpha_a * d, lam, dz_a)
    mu_a = _inner(lam_a_s, lam_a_z) / degree
    sigma = jnp.clip(mu_a / mu, 0.0, 1.0) ** 3
    target = jnp.maximum(sigma * mu, mu_final)
    # Corrector: λ ∘ (ΔS + ΔZ) = −λ∘λ − Δs_a∘Δz_a + target·e. Once the target is the final μ, plain Newton
    # centring: the second-order term of a step towards μ = 0 does not vanish there and would make the final
    # convergence linear.
    second_order = jnp.where(sigma * mu > mu_final, 1.0, 0.0)
    rhs = jax.tree.map(lambda a, b, e: -a - second_order * b + target * e, _jordan(lam, lam), _jordan(ds_a, dz_a),
                       _identity(lam))
    dx, dy, ds, dz, ds_scaled, dz_scaled = direction(_jordan_solve(lam, rhs))
    finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves((dx, dy, ds, dz))]))
    dx, dy, ds, dz, ds_scaled, dz_scaled = jax.tree.map(  # a broken direction is no step, never NaN
        lambda a: jnp.where(finite, a, 0.0), (dx, dy, ds, dz, ds_scaled, dz_scaled))
    alpha = jnp.minimum(1.0, _STEP_FRACTION * jnp.minimum(_max_step(lam, ds_scaled), _max_step(lam, dz_scaled)))
    # The step length comes from the scaled variables; the unscaled update can still round onto the boundary
    # when a variable shrinks by orders of magnitude in one step (float32), so back off until it resolves.
    trials = alpha * 0.5 ** jnp.arange(_BACKTRACKS, dtype=alpha.dtype)
    inside = jax.vmap(lambda a: _resolvably_inside(jax.tree.map(lambda u, v: u + a * v, state.s, ds))
                      & _resolvably_inside(jax.tree.map(lambda u, v: u + a * v, state.z, dz)))(trials)
    alpha = jnp.where(jnp.any(inside), trials[jnp.argmax(inside)], 0.0)
    new = _State(state.x + alpha * dx, state.y + alpha * dy,
                 jax.tree.map(lambda a, b: a + alpha * b, state.s, ds),
                 jax.tree.map(lambda a, b: a + alpha * b, state.z, dz),
                 state.iterations + 1, state.result, state.quiet, state.passed)
    # Stalled: the steps have shrunk to rounding before the tolerances were met (float32 cannot centre the
    # large slack of a wrench the grasp cannot hold); the point is as good as the dtype gets, and the
    # reported bias bound (the duality gap) says how good that is.
    progress = jnp.max(jnp.abs(alpha * dx) / (1.0 + jnp.max(jnp.abs(state.x), axis=1, keepdims=True)))  # per block
    quiet = (progress <= jnp.sqrt(eps(conic.B.dtype))) & (_inner(new.s, new.z) >= 0.95 * _inner(state.s, state.z))
    quiet = jnp.where(quiet, state.quiet + 1, 0)
    stalled = quiet >= _QUIET_STEPS  # the last centring steps are small too; quadratic convergence ends them
    passed = _converged(new, conic, options, directions)
    if conic.objective is None:
        result = jnp.where(passed, CONVERGED, jnp.where(stalled, STALLED, RUNNING))
        return new._replace(result=result.astype(jnp.int32), quiet=quiet.astype(jnp.int32))
    # A quadratic objective takes one more Newton step once the tests pass: an LP's solution is pinned by its
    # active constraints, a QP's also by the curvature q, so the (loose) dual tolerance would move it by
    # ~tolerance / q; the extra step squares the residuals.
    result = jnp.where(passed & state.passed, CONVERGED, jnp.where(stalled, STALLED, RUNNING))
    return new._replace(result=result.astype(jnp.int32), quiet=quiet.astype(jnp.int32), passed=passed)


def _converged(state: _State, conic: Conic, options, directions) -> jax.Array:
    """The equilibrium residual at ``eps^⅔``, the cone residual at ``sqrt(eps)``, the dual residual at ``eps^⅓``
    of the dual variables' size, and
    ``s ∘ z`` within 1 % (float32: 10 %) of ``μ e``, the central point of the fixed barrier weight. The dual test is the
    loose one because its rounding grows like ``z² eps / μ``: wrenches a grasp cannot hold drive the duals up
    to the slack price ρ."""
    dtype = conic.B.dtype
    tol = jnp.sqrt(eps(dtype))
    mu_final = 1.0 / options.barrier_weight_for(dtype, conic.B.shape[0])
    dual, primal, cone = _residuals(state, conic, directions)
    dual_size = 1.0 + jnp.maximum(jnp.max(jnp.abs(state.z.soc)), jnp.max(jnp.abs(state.z.lin)))
    dual_size = dual_size + jnp.max(jnp.abs(state.y)) * jnp.max(jnp.abs(conic.B))
    linear_ok = (jnp.max(jnp.abs(dual)) <= eps(dtype) ** (1 / 3) * dual_size) & (
        jnp.max(jnp.abs(primal)) <= eps(dtype) ** (2 / 3) * (1.0 + jnp.max(jnp.abs(conic.b))))
    # Centrality in the scaled variables, λ∘λ = μe (equivalent to s∘z = μe for the NT scaling): unscaled
    # s∘z cancels terms of size |s||z| ≫ μ near the boundary and cannot be evaluated to 1 % of μ.
    lam = _nt_scaling(state.s, state.z).lam
    sz = _jordan(lam, lam)
    centre = jax.tree.map(lambda a, e: a - mu_final * e, sz, _identity(sz))
    rounding = 64 * eps(dtype) * safe_norm(lam.soc) ** 2
    spread = (0.01 if dtype == jnp.float64 else 0.1) * mu_final  # float32 Newton steps stall short of 1 %
    central = jnp.all(jnp.abs(centre.soc) <= spread + rounding[:, None]) & jnp.all(jnp.abs(centre.lin) <= spread)
    cone_ok = jnp.maximum(jnp.max(jnp.abs(cone.soc)), jnp.max(jnp.abs(cone.lin))) <= tol * (1.0 + conic.f_max)
    return linear_ok & central & cone_ok


def _solve_conic(conic: Conic, options, directions) -> _State:
    def cond(state):
        return (state.result == RUNNING) & (state.iterations < options.max_iterations)

    return jax.lax.while_loop(cond, lambda st: _pd_step(st, conic, options, directions), _start(conic, directions))


@partial(jax.custom_vjp, nondiff_argnums=(1,))
def _central_point(conic: Conic, options):
    """``(x, y, stats)`` at the central point; ``stats = (iterations, result, gap sᵀz)`` carry no gradient."""
    state = _solve_conic(conic, options, _directions(options, conic.B.dtype))
    return state.x, state.y, (state.iterations, state.result, _inner(state.s, state.z))


def _directions(options, dtype):
    return None if options.model == "ellipsoid" else ellipsoid_directions(options.num_directions, dtype=dtype)


def _central_point_fwd(conic, options):
    directions = _directions(options, conic.B.dtype)
    state = _solve_conic(conic, options, directions)
    return (state.x, state.y, (state.iterations, state.result, _inner(state.s, state.z))), (conic, state)


def _central_point_bwd(options, saved, cotangents):
    """Implicit differentiation of ``r = (c + Q x + μ Lᵀ∇φ(Lx + h) + Eᵀy, E x − b) = 0``: with ``K =
    ∂r/∂(x, y)`` (symmetric; its Hessian block ``Q + μ Lᵀ∇²φ L = Q + Lᵀ W⁻² L`` at a central point)
    ``θ̄ = −(∂r/∂θ)ᵀ K⁻¹ z̄``."""
    conic, state = saved
    x_bar, y_bar, _ = cotangents
    directions = _directions(options, conic.B.dtype)
    sc = _nt_scaling(state.s, state.z)
    maps = _block_maps(conic)
    u, w = _kkt_solve(_kkt_factor(_hessian(sc, directions, _curvature(conic)), maps), maps, x_bar, y_bar)
    n = conic.B.shape[0]
    # r₁ holds B_kᵀy (contacts), −y/ρ (slack) and μ / (f_max − F_k) (contacts' F entries, whose
    # f_max-derivative is −z_up / s_up); r₂ = Σ_k B_k x_k − ρ⁻¹ x_slack − b.
    B_bar = -(state.y[None, :, None] * u[:n, None, :] + w[None, :, None] * state.x[:n, None, :])
    b_bar = w
    rho_bar = -(jnp.dot(u[n, 1:], state.y) + jnp.dot(w, state.x[n, 1:])) / conic.rho**2
    upper_ratio = state.z.lin[:, -1] / state.s.lin[:, -1]
    f_max_bar = jnp.sum(u[:n, 0] * upper_ratio)
    objective_bar = None
    if conic.objective is not None:  # r₁'s F entries hold a_k + q_k F_k
        objective_bar = Objective(linear=-u[:n, 0], quadratic=-u[:n, 0] * state.x[:n, 0])
    return (Conic(B_bar, b_bar, f_max_bar, rho_bar, objective_bar),)


_central_point.defvjp(_central_point_fwd, _central_point_bwd)


def solve_conic(problem: GraspProblem, options, form: ConicForm, objective_scale=None) -> SolverResult:
    """Solve ``form`` (`conic_form` of ``problem``; a work objective on it from `_work`) by the primal–dual
    method under the `SolverOptions` ``options`` and report it in SI units. ``objective_scale``: the objective's
    unit (J for the work); ``None`` for Σ F, whose unit is the disturbance scale ``d``."""
    conic = form.conic
    x, y, (iterations, code, gap) = _central_point(conic, options)
    answer = Answer(x[:-1], x[-1, 1:], conic.rho, y, gap, iterations, jnp.where(code == RUNNING, MAX_ITERATIONS, code))
    return report(problem, options, form, answer, objective_scale)
