"""The entry points for one problem: `solve_min_force` (by the method of its `SolverOptions`) and
`solve_min_work` (always by the primal–dual method)."""

from __future__ import annotations

import jax

from ._flat import min_force
from ._options import SolverOptions
from ._problem import GraspProblem, SolverResult
from ._work import min_work

_DEFAULT = SolverOptions()


def solve_min_force(problem: GraspProblem, options: SolverOptions = _DEFAULT, *,
                    second_try: bool = False) -> SolverResult:
    """Minimal total grasp force of one `GraspProblem` (``vmap`` over problems; ``jit`` with ``options``
    static), by the method ``options.solver``. Differentiable in every field of ``problem`` by implicit
    differentiation.

    ``second_try`` (dual method only; the primal–dual method ignores it): for a lane the first try left
    `UNCERTIFIED` (float32's barrier can stop far from the optimum, or where a held wrench and one just beyond
    the grasp look alike), the barrier from nearer the optimum (`SECOND_TRY_START_WEIGHTS`) and the polish in
    both of the slack's states. In a batch, `solve_problems` gives such lanes a second try, in compiled
    batches of `SECOND_TRY_BATCH` lanes (`second_try_batch`); `solve_flat` gives first tries only."""
    return min_force(problem, options, second_try)


def solve_min_work(problem: GraspProblem, compliance: jax.Array, epsilon=1e-4,
                   options: SolverOptions = _DEFAULT) -> SolverResult:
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
    return min_work(problem, compliance, epsilon, options)
