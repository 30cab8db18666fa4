"""Minimal grasp force and work (Xu et al. 2020, Eq. 1–2): smoothed cone programs, batched barrier method.

For contacts ``i`` with fitted limit surfaces ``A_i``, unit-pressure wrenches ``ŵ⊥_i`` about their pressure
centres ``c_i``, and a disturbance ``t`` about the centre of mass::

    min Σ_i F_i   s.t.   Σ_i G_i (f_i + F_i ŵ⊥_i) + t = 0,   f_i ∈ F_i·K_i,   0 ≤ F_i ≤ F_max,

with ``K_i`` the exact ellipsoid ``fᵀ A_i f ≤ 1`` (``"ellipsoid"``, a second-order cone) or the paper's
polytope of ``M`` tangent hyperplanes around it (``"linearized"``). With the Cholesky factor ``A = R Rᵀ`` and
``g = Rᵀ f`` both become unit sets in ``g``: ``|g| ≤ F`` and ``u_m · g ≤ F`` for the fixed directions ``u_m``
of `limit_surface.linearize` (``n_m · p_m = 1`` there). Every contact is then a block ``x_i = (F_i, g_i)``
with a ``6 × 7`` wrench map ``B_i``.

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

**Minimal work** (`solve_min_work`): the same constraints and slack with the objective ``W = Σ_i F_i (c_i F_i
+ ε)`` (J; Xu et al. 2020, Eq. 2, ``c_i`` the compliance ``1/s_i``) minimised directly, where the paper takes
the work of the min-force solution. It is a convex diagonal quadratic in the ``F_i``, so the same method
solves it as a cone QP (``cᵀx + ½ xᵀQx``, Vandenberghe 2010, ``coneqp``): the dual residual gains ``Qx`` and
each contact's Hessian block gains ``q_i e₀e₀ᵀ``, the shape its upper bound already has, so the Schur
complement and every solve are unchanged. Non-dimensional as ``W = W₀ Σ (a F̂_i + ½ q_i F̂_i²)`` with ``W₀ =
d (ε + c̄ d)`` (``c̄``: root mean square compliance), so that ``a ≤ 1`` and ``q_i ≤ 2√N`` whichever part
dominates; with ``c = 0`` it is the min-force program (``a = 1``, ``q = 0``). Its slack price is the largest
``Σ_i m_i F_i`` at ``F_max`` with the marginal costs ``m_i = a + q_i F̂_i``, ~``F_max / d`` times that of min
force for soft contacts; for wrenches the grasp cannot hold the duals reach that price, and float64 then
stops some solves as `STALLED` (a valid gap, the same verdict; gradients there less accurate). A QP's solution is
set by the dual residual through ``q`` as well (an LP's only by its active constraints), so it takes one
more Newton step once the tests pass. ``tests/test_solver_work.py`` checks ``W`` against scipy SLSQP on real
cup grasps, for both friction models and both dtypes.

**Gradients** come from implicit differentiation of the smoothed optimality conditions (`jax.custom_vjp`):
the backward pass solves one KKT system at the solution, never unrolls Newton. Forward-mode (``jvp``) is not
defined for the core solve.
"""

from __future__ import annotations

import dataclasses
import enum
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import dual, polish
from ._numerics import eps, safe_div, safe_norm, safe_normalize, small_cho_solve, small_cholesky, small_lower_inverse
from .errors import JaxworkError
from .limit_surface import ellipsoid_directions

FRICTION_MODELS = ("ellipsoid", "linearized")
METHODS = ("auto", "primal-dual", "dual")

SLACK_USED_FRACTION = 0.75
"""The dual method polishes with the elastic slack in use where the barrier's price ``|u|`` exceeds this
fraction of the ball's radius ``ρ`` (or its slack exceeds the resisted tolerance)."""

SECOND_TRY_START_WEIGHTS = (1000.0, 10000.0, 300.0)
"""A second try's dual barrier starts at these many times the first try's weight (`dual.central_point`), all
tried at once, the first that ends converged kept: nearer the optimum, past the far-out part of the path where
float32's first try can stop. On the 7 lanes of 10,000 float32 `plastic_cup` problems that a first try left
uncertified, 100× certified 6, 300× 5, 1,000× to 10,000× all 7, 100,000× none (a start too near the cone's
boundary); on the 20,000 lanes of `benchmarks/score.py`'s lifting, 1,000× left 3 uncertified, 10,000× 5 and
300× 3, but 1 of the three together."""

SECOND_TRY_EXTRA_STEPS = 12
"""A second try's dual barrier steps beyond `SolverOptions.dual_steps` (its start is not central)."""



class Result(enum.IntEnum):
    """Result codes (`SolverResult.result`); ``Result(code).message`` says what a code means."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    STALLED = 2
    UNCERTIFIED = 3

    @property
    def message(self) -> str:
        return _RESULT_MESSAGES[self]


_RESULT_MESSAGES = {
    Result.CONVERGED: "converged: at the central point of the barrier weight (primal-dual), or the exact optimum "
                      "certified by its duality gap (dual), or a wrench shown unholdable",
    Result.MAX_ITERATIONS: "stopped by the iteration limit before the tolerances were met",
    Result.STALLED: "the steps shrank to rounding before the tolerances were met (the gap still bounds the bias)",
    Result.UNCERTIFIED: "the dual method's polish could not certify the verdict (nor could a second try, where "
                        "`batching.solve_with_second_tries` gave one); counted as not resisted, with the "
                        "barrier's forces, coarse in float32",
}

CONVERGED, MAX_ITERATIONS, STALLED, UNCERTIFIED = Result
RUNNING = -1  # internal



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
        smoothing: bound on how much the smoothing raises ``Σ F``, as a fraction of the disturbance scale
            ``d``; the barrier weight is ``τ = ϑ / smoothing`` (``μ = 1/τ``). Default ``1e-6`` in float64 and
            ``5e-4`` in float32 (near there the float32 Newton systems reach the limits of the dtype).
        penalty: slack price ``ρ`` in units of the largest total force ``N F_max / d`` (default 10); for
            `solve_min_work` in units of the largest ``Σ_i m_i F_i``, every contact at ``F_max`` with its marginal
            cost ``m_i = ∂W/∂F_i`` (in the units of `solve_min_work`'s objective).
        resisted_tolerance: the wrench counts as resisted when the slack is at most this fraction of ``d``
            (default ``1e-5`` in float64, ``1e-3`` in float32).
        max_iterations: Newton steps before giving up (`MAX_ITERATIONS`); default 50 (float64 needs fewer,
            float32 can use them all where rounding stalls it). Under ``vmap`` the batch runs as long as its
            slowest lane.
        method: ``"auto"`` (default: ``"dual"`` for the ellipsoid model, ``"primal-dual"`` for the
            linearised one), ``"primal-dual"`` (the primal–dual interior point method below) or ``"dual"``
            (exact ellipsoid only, both dtypes: a fixed ``dual_steps`` damped Newton steps on the Lagrange
            dual's barrier, `jaxwork.dual`, one 6×6 solve each, to the central point of ``smoothing`` or as
            near as float32 resolves; then `jaxwork.polish` solves the exact optimality conditions from there
            and certifies the answer by its duality gap, so a held wrench gets the exact optimum, not the
            smoothed one, and an unholdable one its exact least penalised slack; a verdict it cannot certify
            is `UNCERTIFIED` and not resisted). `solve_min_work` always uses the primal–dual method.
        dual_steps: Newton steps of the ``"dual"`` method; default 50 in float64 and 28 in float32 (whose
            barrier stops earlier, where its cone gaps stop being resolvable: on 4,000 `plastic_cup` problems
            28 steps gave the same answers as 36).
    """

    model: str = "ellipsoid"
    num_directions: int = 256
    smoothing: float | None = None
    penalty: float = 10.0
    resisted_tolerance: float | None = None
    max_iterations: int = 50
    method: str = "auto"
    dual_steps: int | None = None

    def __post_init__(self):
        if self.model not in FRICTION_MODELS:
            raise JaxworkError(f"Unknown friction model {self.model!r}; use one of {FRICTION_MODELS}.")
        if self.num_directions < 12:
            raise JaxworkError(f"The linearised model needs at least 12 directions, got {self.num_directions}.")
        if self.method not in METHODS:
            raise JaxworkError(f"Unknown solver method {self.method!r}; use one of {METHODS}.")
        if self.method == "dual" and self.model != "ellipsoid":
            raise JaxworkError("The dual method solves the exact ellipsoid model only (model='ellipsoid').")
        if self.smoothing is not None and not 0 < self.smoothing < 1:
            raise JaxworkError(f"smoothing must lie in (0, 1), got {self.smoothing}.")
        if self.dual_steps is not None and self.dual_steps < 1:
            raise JaxworkError(f"dual_steps must be at least 1, got {self.dual_steps}.")

    @property
    def resolved_method(self) -> str:
        """The method `solve_min_force` runs: ``method``, with ``"auto"`` resolved by the model."""
        if self.method != "auto":
            return self.method
        return "dual" if self.model == "ellipsoid" else "primal-dual"

    def dual_steps_for(self, dtype) -> int:
        if self.dual_steps is not None:
            return self.dual_steps
        return 50 if jnp.dtype(dtype) == jnp.float64 else 28

    def smoothing_for(self, dtype) -> float:
        if self.smoothing is not None:
            return self.smoothing
        return 1e-6 if jnp.dtype(dtype) == jnp.float64 else 5e-4

    def barrier_weight_for(self, dtype, num_contacts: int = 2) -> float:
        """``τ = ϑ / smoothing``."""
        return self.barrier_parameter(num_contacts) / self.smoothing_for(dtype)

    def resisted_tolerance_for(self, dtype) -> float:
        if self.resisted_tolerance is not None:
            return self.resisted_tolerance
        return 1e-5 if jnp.dtype(dtype) == jnp.float64 else 1e-3

    def barrier_parameter(self, num_contacts: int) -> int:
        """``ϑ``: the sum of the barrier parameters of all constraints."""
        per_contact = 2 if self.model == "ellipsoid" else self.num_directions + 1
        return num_contacts * per_contact + 1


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
        resisted: the slack is within `SolverOptions.resisted_tolerance`, ``(*,)``; with the dual method only
            where the polish certified it (never for an `UNCERTIFIED` lane).
        sensitivity: ``∂ Σ F / ∂ t`` (dual of the equilibrium; N per N and N per N·m), ``(*, 6)``; from
            `solve_min_work` ``∂W/∂t`` (J per N and J per N·m).
        bias_bound: the duality gap ``sᵀz`` in newtons, a bound on how much the smoothing raises ``Σ F`` above
            the exact optimum (``≈ smoothing · d`` at the central point), ``(*,)``; from `solve_min_work` in
            joules, the bound on how much it raises ``W`` (``≈ smoothing · d (ε + c̄ d)``). For the dual
            method's certified answers, the gap between the polished forces and the dual bound they come with.
        disturbance_scale: ``d`` (N), ``(*,)``.
        iterations: Newton steps taken, ``(*,)``.
        result: a `Result` code, ``(*,)``: `CONVERGED`, `MAX_ITERATIONS`, `STALLED` or (dual method: a
            verdict the polish could not certify, and which is then not ``resisted``) `UNCERTIFIED`.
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
    iterations: jax.Array
    result: jax.Array


# ---------------------------------------------------------------------------------------------------------
# Non-dimensional conic form


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Objective:
    """A separable convex cost ``Σ_i a_i F_i + ½ q_i F_i²`` of the contacts' ``F`` entries (non-dimensional).

    ``linear`` ``a``, ``quadratic`` ``q ≥ 0``: ``(N,)`` each.
    """

    linear: jax.Array
    quadratic: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Conic:
    """``min Σ F_i + ρ σ`` s.t. ``Σ_i B_i x_i − s = b``, ``x_i ∈ cone``, ``F_i ≤ f_max``, ``|s| ≤ σ``.

    ``B``: ``(N, 6, 7)``; ``b``: ``(6,)``; ``f_max``, ``rho``: ``()``. With an ``objective`` the contacts'
    cost ``Σ F_i`` becomes ``Σ a_i F_i + ½ q_i F_i²`` (a QP in the sense of CVXOPT's ``coneqp``); ``None``
    keeps the linear program of `solve_min_force` on exactly its original code path.
    """

    B: jax.Array
    b: jax.Array
    f_max: jax.Array
    rho: jax.Array
    objective: _Objective | None = None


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


def _conic_form(problem: GraspProblem, options: SolverOptions):
    """Non-dimensional blocks: ``B_i = D G_i [S_i R_i⁻ᵀ, ŵ⊥_i]`` with ``D = diag(1, 1, 1, 1/L, 1/L, 1/L)``,
    ``S_i = diag(1, 1, 1, L_i, L_i, L_i)`` and forces in units of ``d``. Returns ``(conic, L, d, S R⁻ᵀ)``,
    the last ``(N, 6, 6)`` mapping ``g`` to the SI friction wrench about ``c_i``."""
    length, scale = _scales(problem)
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
    return _Conic(B, b, f_max, rho), length, scale, friction_map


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


def _cone_offset(conic: _Conic, directions: jax.Array | None) -> _Cones:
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


def _block_maps(conic: _Conic) -> jax.Array:
    """All blocks' maps into the equilibrium, ``(N + 1, 6, 7)``: contacts ``B_i``, slack ``[0, −I/ρ]``.

    The slack block holds ``ρ (σ, s)``: with unit cost like the contacts, its primal and dual variables have
    the same magnitudes as theirs instead of ``1/ρ`` and ``ρ``, which would cost ~ρ² in conditioning.
    """
    dtype = conic.B.dtype
    slack_map = jnp.concatenate([jnp.zeros((6, 1), dtype), -jnp.eye(6, dtype=dtype) / conic.rho], axis=1)
    return jnp.concatenate([conic.B, slack_map[None]])


def _costs(conic: _Conic) -> jax.Array:
    n = conic.B.shape[0]
    return jnp.zeros((n + 1, 7), conic.B.dtype).at[:, 0].set(1.0)


def _objective_gradient(conic: _Conic, x: jax.Array) -> jax.Array:
    """``c + Q x`` as blocks ``(N + 1, 7)`` (the slack keeps its unit price)."""
    if conic.objective is None:
        return _costs(conic)
    n = conic.B.shape[0]
    marginal = conic.objective.linear + conic.objective.quadratic * x[:n, 0]
    return _costs(conic).at[:n, 0].set(marginal)


def _curvature(conic: _Conic) -> jax.Array | None:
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


def _start(conic: _Conic, directions) -> _State:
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


def _residuals(state: _State, conic: _Conic, directions):
    """Dual ``c + Q x + Eᵀy − Lᵀz`` ``(K, 7)``, primal ``E x − b`` ``(6,)`` and cone ``s − L x − h``."""
    maps = _block_maps(conic)
    dual = (_objective_gradient(conic, state.x) + jnp.einsum("kij,i->kj", maps, state.y)
            - _cone_map_T(state.z, directions))
    primal = jnp.einsum("kij,kj->i", maps, state.x) - conic.b
    cone = jax.tree.map(lambda s, l, h: s - l - h, state.s, _cone_map(state.x, directions),
                        _cone_offset(conic, directions))
    return dual, primal, cone


def _pd_step(state: _State, conic: _Conic, options: SolverOptions, directions) -> _State:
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


def _converged(state: _State, conic: _Conic, options: SolverOptions, directions) -> jax.Array:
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


def _solve_conic(conic: _Conic, options: SolverOptions, directions) -> _State:
    def cond(state):
        return (state.result == RUNNING) & (state.iterations < options.max_iterations)

    return jax.lax.while_loop(cond, lambda st: _pd_step(st, conic, options, directions), _start(conic, directions))


@partial(jax.custom_vjp, nondiff_argnums=(1,))
def _central_point(conic: _Conic, options: SolverOptions):
    """``(x, y, stats)`` at the central point; ``stats = (iterations, result, gap sᵀz)`` carry no gradient."""
    state = _solve_conic(conic, options, _directions(options, conic.B.dtype))
    return state.x, state.y, (state.iterations, state.result, _inner(state.s, state.z))


def _directions(options: SolverOptions, dtype):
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
        objective_bar = _Objective(linear=-u[:n, 0], quadratic=-u[:n, 0] * state.x[:n, 0])
    return (_Conic(B_bar, b_bar, f_max_bar, rho_bar, objective_bar),)


_central_point.defvjp(_central_point_fwd, _central_point_bwd)


# ---------------------------------------------------------------------------------------------------------
# Public entry point


def _check_single(problem: GraspProblem, name: str) -> None:
    if problem.A_scaled.ndim != 3 or problem.disturbance.shape != (6,):
        raise ValueError(f"{name} takes one problem; got A_scaled {problem.A_scaled.shape} and "
                         f"disturbance {problem.disturbance.shape} (vmap over a batch).")


def _solve(problem: GraspProblem, options: SolverOptions, conic: _Conic, length: jax.Array, scale: jax.Array,
           friction_map: jax.Array, objective_scale: jax.Array | None = None) -> SolverResult:
    """Solve ``conic`` (from `_conic_form`) and report it in SI units. ``objective_scale``: the objective's
    unit (J for the work); ``None`` for Σ F, whose unit is the disturbance scale ``d``."""
    x, y, (iterations, code, gap) = _central_point(conic, options)
    return _report(problem, options, conic, length, scale, friction_map, x[:-1], x[-1, 1:], conic.rho, y,
                   gap, iterations, jnp.where(code == RUNNING, MAX_ITERATIONS, code), objective_scale)


def _report(problem: GraspProblem, options: SolverOptions, conic: _Conic, length, scale, friction_map, x, slack,
            slack_unit, y, gap, iterations, code, objective_scale=None, resisted=None) -> SolverResult:
    """A non-dimensional solution in SI units: contact blocks ``x = (F_i, g_i)`` ``(N, 7)``, the slack ``s =
    slack / slack_unit`` of ``Σ_i B_i x_i − s = b`` ``(6,)``, the equilibrium's multiplier ``y = ∂ΣF̂/∂t̂``
    ``(6,)`` and the gap."""
    dtype = conic.B.dtype
    valid = problem.valid
    forces = jnp.where(valid, scale * x[:, 0], 0.0)
    row_scale = jnp.concatenate([jnp.ones(3, dtype), jnp.full(3, 1.0, dtype) / length])
    contact = scale * jnp.einsum("kij,kj->ki", conic.B, x) / row_scale
    friction = jnp.where(valid[:, None], scale * jnp.einsum("kij,kj->ki", friction_map, x[:, 1:]), 0.0)
    slack_fraction = safe_norm(slack) / slack_unit
    # ∂ΣF̂/∂t̂ = y (b = −t̂); in SI through t̂ = D t / d and ΣF = d ΣF̂.
    sensitivity = row_scale * y
    bias_bound = scale * gap
    if objective_scale is not None:  # the objective Ŵ = W / objective_scale, same t̂
        sensitivity = sensitivity * (objective_scale / scale)
        bias_bound = objective_scale * gap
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
        iterations=iterations,
        result=jnp.asarray(code).astype(jnp.int32),
    )


def solve_min_force(problem: GraspProblem, options: SolverOptions = SolverOptions(), *,
                    second_try: bool = False) -> SolverResult:
    """Minimal total grasp force of one `GraspProblem` (``vmap`` over problems; ``jit`` with ``options``
    static). Differentiable in every field of ``problem`` by implicit differentiation.

    ``second_try`` (dual method only): for a lane the first try left `UNCERTIFIED` (float32's barrier can
    stop far from the optimum, or where a held wrench and one just beyond the grasp look alike), the barrier
    from nearer the optimum (`SECOND_TRY_START_WEIGHTS`) and the polish in both of the slack's states.
    `batching.solve_flat` gives such lanes a second try within a fixed budget per batch."""
    _check_single(problem, "solve_min_force")
    conic, length, scale, friction_map = _conic_form(problem, options)
    if options.resolved_method == "dual":
        return _solve_dual(problem, options, conic, length, scale, friction_map, second_try)
    return _solve(problem, options, conic, length, scale, friction_map)


class _DualTry(NamedTuple):
    """One dual-method answer before `_report` (non-dimensional)."""

    x: jax.Array  # (N, 7) contact blocks
    slack: jax.Array  # (6,)
    u: jax.Array  # (6,) the equilibrium's multiplier, prices b = −t̂
    gap: jax.Array  # ()
    code: jax.Array  # () CONVERGED or UNCERTIFIED
    resisted: jax.Array  # ()


def _solve_dual(problem: GraspProblem, options: SolverOptions, conic: _Conic, length, scale,
                friction_map, second_try: bool = False) -> SolverResult:
    """`solve_min_force` by the dual method: the dual barrier (`jaxwork.dual`) to near the optimum, then the
    exact optimum by `jaxwork.polish` where the wrench is held; reported as `_solve` reports its answer. A
    second try runs from each of `SECOND_TRY_START_WEIGHTS` (vmapped) and keeps the first that converged."""
    dtype = conic.B.dtype
    program = dual.DualProblem(conic.B, conic.b, conic.f_max, conic.rho)
    steps = options.dual_steps_for(dtype)
    if second_try:
        steps = steps + SECOND_TRY_EXTRA_STEPS
        tries = jax.vmap(lambda weight: _dual_try(problem, program, options, steps, weight, True))(
            jnp.asarray(SECOND_TRY_START_WEIGHTS, dtype))
        answer = jax.tree.map(lambda x: x[jnp.argmax(tries.code == CONVERGED)], tries)
    else:
        answer = _dual_try(problem, program, options, steps, 1.0, False)
    # The dual's u prices b = −t̂, so ∂ΣF̂/∂t̂ = −u.
    return _report(problem, options, conic, length, scale, friction_map, answer.x, answer.slack, 1.0, -answer.u,
                   answer.gap, jnp.asarray(steps, jnp.int32), answer.code, resisted=answer.resisted)


def _dual_try(problem: GraspProblem, program: dual.DualProblem, options: SolverOptions, steps: int, start_weight,
              both_states: bool) -> _DualTry:
    """The barrier's path from ``start_weight`` (`dual.solve`), then the polish: in both of the slack's states
    where ``both_states`` (a second try: one traced polish, vmapped over the states), else in the one the
    barrier suggests."""
    dtype = program.b.dtype
    tolerance = options.resisted_tolerance_for(dtype)
    sol = dual.solve(program, options.smoothing_for(dtype), steps, start_weight)
    barrier_slack = safe_norm(sol.slack)
    held = barrier_slack <= tolerance
    used_slack = jnp.maximum(barrier_slack, tolerance)
    if both_states:
        sigmas = jnp.stack([jnp.zeros_like(used_slack), used_slack])
    else:  # used where the barrier leaves slack, or where its price sits near the ball (float32's barrier
        # can stop with a marginal wrench's slack still small)
        slack_used = ~held | (safe_norm(sol.u) > SLACK_USED_FRACTION * program.rho)
        sigmas = jnp.where(slack_used, used_slack, 0.0)[None]
    tries = jax.vmap(lambda sigma: polish.polish(program, sol.u, sol.x[:, 0], problem.valid, sol.gap,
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


def _concrete(value):
    """``value`` as a numpy array, or ``None`` under a transformation (no value to check)."""
    try:
        return np.asarray(value)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _work_form(problem: GraspProblem, compliance: jax.Array, epsilon: jax.Array, conic: _Conic,
               scale: jax.Array, options: SolverOptions) -> tuple[_Conic, jax.Array]:
    """The min-work objective on ``conic``: returns ``(conic with objective and slack price, W unit (J))``.

    With ``F = d F̂`` the work is ``Σ c_i d² F̂_i² + ε d F̂_i = W₀ Σ (a_i F̂_i + ½ q_i F̂_i²)`` in units of
    ``W₀ = d (ε + c̄ d)``, the work of pressing with the disturbance scale on a contact of the grasp's
    (root mean square) compliance ``c̄``: ``a = ε / (ε + c̄ d) ≤ 1``, ``q_i = 2 c_i d / (ε + c̄ d) ≤ 2 √N``, so
    both parts stay O(1) whichever dominates (the paper's cups: ``c d ≈ 10 ε``), and a rigid grasp (``c = 0``)
    is exactly the min-force program (``a = 1``, ``q = 0``).
    """
    dtype = conic.B.dtype
    valid = problem.valid
    c = jnp.where(valid, jnp.maximum(compliance, 0.0), 0.0)
    n_valid = jnp.maximum(jnp.sum(valid.astype(dtype)), 1.0)
    c_ref = safe_norm(c) / jnp.sqrt(n_valid)
    unit = epsilon + c_ref * scale  # m
    # ε = 0 on a rigid grasp leaves no work to minimise: fall back to Σ F (the limit ε → 0).
    linear = jnp.where(valid, safe_div(epsilon * jnp.ones_like(c), unit, 1.0), 1.0)
    quadratic = jnp.where(valid, safe_div(2.0 * c * scale, unit, 0.0), 0.0)
    # The exact penalty must exceed the equilibrium's multiplier ∂Ŵ/∂t̂, whose component along t̂ is Σ m_i F̂_i
    # with the marginal costs m_i = a + q_i F̂_i (Euler: Ŵ is a sum of parts of degree 1 and 2 in t̂). As
    # `solve_min_force` prices the slack at its largest total force Σ_i 1 · f_max, price it at the largest
    # Σ m_i F̂_i ≤ N f_max + f_max² Σ q_i, every contact at F_max (the min-force price for q = 0).
    largest = problem.num_contacts * conic.f_max + conic.f_max**2 * jnp.sum(quadratic)
    rho = options.penalty * (1.0 + largest)
    conic = dataclasses.replace(conic, rho=rho, objective=_Objective(linear, quadratic))
    return conic, scale * unit


def solve_min_work(problem: GraspProblem, compliance: jax.Array, epsilon=1e-4,
                   options: SolverOptions = SolverOptions()) -> SolverResult:
    """Minimal grasp work of one `GraspProblem` (``vmap`` over problems; ``jit`` with ``options`` static).

    Minimises the work ``W = Σ_i F_i (c_i F_i + ε)`` (J; Xu et al. 2020, Eq. 2, with ``c_i = 1/s_i``) itself,
    under exactly the constraints, elastic slack and friction model of `solve_min_force`. (The paper instead
    takes the work of the min-force solution, which is never less: see `metrics.work`.) The objective is a
    convex diagonal quadratic in the ``F_i``; the interior point method of `solve_min_force` solves it as a
    cone QP, whose Hessian ``q e₀e₀ᵀ`` per contact joins the upper bound's ``β e₀e₀ᵀ``, same structure, same
    Schur complement. Differentiable in every field of ``problem``, in ``compliance`` and ``epsilon``
    (implicit gradients).

    Args:
        problem: one problem (``N`` contacts).
        compliance: ``c_i = 1 / s_i`` (m/N) at each contact, ``(N,)``, ``≥ 0`` (0: rigid; negative entries
            count as 0). With every ``c_i = 0`` the answer is `solve_min_force`'s and ``W = ε Σ F``.
        epsilon: ``ε`` (m), ``≥ 0``, ``()``.
        options: as for `solve_min_force`; ``smoothing`` and ``penalty`` are relative to the work's scale,
            see below.

    Returns:
        A `SolverResult` with the same meaning of every field except two, which refer to the work:
        ``sensitivity`` is ``∂W/∂t`` (J per N and J per N·m), and ``bias_bound`` is the duality gap in J, a
        bound on how much the smoothing raises ``W`` above the exact minimal work (``≈ smoothing · W₀``
        with ``W₀ = d (ε + c̄ d)``, ``c̄`` the root mean square compliance of the valid contacts). It does
        not bound the change of ``Σ F``. ``W`` itself is ``metrics.work(result.forces, compliance,
        epsilon)``.

    The slack price is ``ρ = penalty · (1 + max Σ_i m_i F̂_i)``, the largest total of force times marginal
    cost ``m_i = a + q_i F̂_i`` (every contact at ``F_max``), so that a holdable wrench is held;
    `solve_min_force`'s is the same with ``m = 1``. On soft contacts it is ``1 + (F_max / d) Σ q / N`` times
    larger, and for a wrench the grasp cannot hold the duals reach it: float64 then ends many of those solves
    as `STALLED` or `MAX_ITERATIONS` (a valid gap, the same verdict; only wrenches the grasp cannot hold), and
    their gradients are less accurate. (Holdable wrenches need a small fraction of the default price, a smaller
    one than min force needs of its own, so a much smaller ``penalty`` still holds them.)
    """
    _check_single(problem, "solve_min_work")
    n = problem.num_contacts
    dtype = problem.A_scaled.dtype
    compliance = jnp.asarray(compliance, dtype)
    if compliance.shape != (n,):
        raise ValueError(f"compliance must have shape ({n},), one value per contact; got {compliance.shape}.")
    eps_value = _concrete(epsilon)
    if eps_value is not None and not (eps_value.shape == () and np.isfinite(eps_value) and eps_value >= 0):
        raise JaxworkError(f"epsilon must be a non-negative finite length (m), got {epsilon!r}.")
    c_value = _concrete(compliance)
    if c_value is not None and not np.all(np.isfinite(c_value)):
        raise JaxworkError("compliance must be finite (0 for a rigid contact).")
    conic, length, scale, friction_map = _conic_form(problem, options)
    conic, work_scale = _work_form(problem, compliance, jnp.asarray(epsilon, dtype), conic, scale, options)
    return _solve(problem, options, conic, length, scale, friction_map, objective_scale=work_scale)
