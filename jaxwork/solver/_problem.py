"""The solver's types: one grasp's problem (`GraspProblem`), its answer (`SolverResult`) and the result codes
(`Result`, with a message each), with the rule by which an answer's verdict is trusted (`SolverResult.held`)."""

from __future__ import annotations

import dataclasses
import enum

import jax
import jax.numpy as jnp

FRICTION_MODELS = ("ellipsoid", "linearized")

TRUSTED_BIAS = 0.01
"""A float32 lane that ends without converging can report "resisted" with a loose duality gap; its verdict is
trusted (`SolverResult.held`) only when the bias bound is below this fraction of the force (plus disturbance
scale)."""


class Result(enum.IntEnum):
    """Result codes (`SolverResult.result`); ``Result(code).message`` says what a code means."""

    CONVERGED = 0
    MAX_ITERATIONS = 1
    STALLED = 2
    UNCERTIFIED = 3

    @property
    def message(self) -> str:
        return _RESULT_MESSAGES[self]


RESULTS = Result
"""The result codes under optimistix's name for them."""

_RESULT_MESSAGES = {
    Result.CONVERGED: "converged: at the central point of the barrier weight (primal-dual), or the exact optimum "
                      "certified by its duality gap (dual), or a wrench shown unholdable",
    Result.MAX_ITERATIONS: "stopped by the iteration limit before the tolerances were met",
    Result.STALLED: "the steps shrank to rounding before the tolerances were met (the gap still bounds the bias)",
    Result.UNCERTIFIED: "the dual method's polish could not certify the verdict (nor could a second try, where "
                        "the batch solve `solver.solve_problems` gave one); counted as not resisted, with the "
                        "barrier's forces, coarse in float32",
}

CONVERGED, MAX_ITERATIONS, STALLED, UNCERTIFIED = Result
RUNNING = -1
"""The primal–dual method's code of a lane still iterating (never in a `SolverResult`)."""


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

    @property
    def held(self) -> jax.Array:
        """The trusted verdict, ``(*,)`` bool (a jnp expression: works under ``jit`` and ``vmap``): ``resisted``,
        and either `CONVERGED` or with a bias bound within `TRUSTED_BIAS` of ``total_force +
        disturbance_scale``. An unconverged primal–dual lane is trusted where its gap is small; an
        `UNCERTIFIED` dual lane is never ``resisted`` in the first place."""
        trusted = (self.result == CONVERGED) | (
            self.bias_bound <= TRUSTED_BIAS * (self.total_force + self.disturbance_scale))
        return self.resisted & trusted
