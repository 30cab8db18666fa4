"""Minimal work (`solve_min_work`): the constraints and slack of the minimal-force program with the objective ``W =
Σ_i F_i (c_i F_i + ε)`` (J; Xu et al. 2020, Eq. 2, ``c_i`` the compliance ``1/s_i``) minimised directly, where the
paper takes the work of the min-force solution. It is a convex diagonal quadratic in the ``F_i``, so the same
method solves it as a cone QP (``cᵀx + ½ xᵀQx``, Vandenberghe 2010, ``coneqp``): the dual residual gains ``Qx``
and each contact's Hessian block gains ``q_i e₀e₀ᵀ``, the shape its upper bound already has, so the Schur
complement and every solve are unchanged. Non-dimensional as ``W = W₀ Σ (a F̂_i + ½ q_i F̂_i²)`` with ``W₀ = d (ε
+ c̄ d)`` (``c̄``: root mean square compliance), so that ``a ≤ 1`` and ``q_i ≤ 2√N`` whichever part dominates;
with ``c = 0`` it is the min-force program (``a = 1``, ``q = 0``). Its slack price is the largest ``Σ_i m_i F_i``
at ``F_max`` with the marginal costs ``m_i = a + q_i F̂_i``, ~``F_max / d`` times that of min force for soft
contacts; for wrenches the grasp cannot hold the duals reach that price, and float64 then stops some solves as
`STALLED` (a valid gap, the same verdict; gradients there less accurate). A QP's solution is set by the dual
residual through ``q`` as well (an LP's only by its active constraints), so it takes one more Newton step once the
tests pass. ``tests/test_solver_work.py`` checks ``W`` against scipy SLSQP on real cup grasps, for both friction
models and both dtypes.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._numerics import safe_div, safe_norm
from ..errors import JaxworkError
from ._conic import Conic, Objective, check_single, conic_form
from ._primal_dual import solve_conic
from ._problem import GraspProblem, SolverResult


def _concrete(value):
    """``value`` as a numpy array, or ``None`` under a transformation (no value to check)."""
    try:
        return np.asarray(value)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def _work_form(problem: GraspProblem, compliance: jax.Array, epsilon: jax.Array, conic: Conic,
               scale: jax.Array, options) -> tuple[Conic, jax.Array]:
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
    conic = dataclasses.replace(conic, rho=rho, objective=Objective(linear, quadratic))
    return conic, scale * unit


def min_work(problem: GraspProblem, compliance: jax.Array, epsilon, options) -> SolverResult:
    """`solve_min_work` (which documents it) under the `SolverOptions` ``options``, given explicitly."""
    check_single(problem, "solve_min_work")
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
    form = conic_form(problem, options)
    conic, work_scale = _work_form(problem, compliance, jnp.asarray(epsilon, dtype), form.conic, form.scale, options)
    return solve_conic(problem, options, form._replace(conic=conic), objective_scale=work_scale)
