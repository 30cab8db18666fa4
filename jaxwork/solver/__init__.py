"""Minimal grasp force and work (Xu et al. 2020, Eq. 1–2): smoothed cone programs, batched barrier method.

For contacts ``i`` with fitted limit surfaces ``A_i``, unit-pressure wrenches ``ŵ⊥_i`` about their pressure
centres ``c_i``, and a disturbance ``t`` about the centre of mass::

    min Σ_i F_i   s.t.   Σ_i G_i (f_i + F_i ŵ⊥_i) + t = 0,   f_i ∈ F_i·K_i,   0 ≤ F_i ≤ F_max,

with ``K_i`` the exact ellipsoid ``fᵀ A_i f ≤ 1`` (``"ellipsoid"``, a second-order cone) or the paper's
polytope of ``M`` tangent hyperplanes around it (``"linearized"``). With the Cholesky factor ``A = R Rᵀ`` and
``g = Rᵀ f`` both become unit sets in ``g``: ``|g| ≤ F`` and ``u_m · g ≤ F`` for the fixed directions ``u_m``
of `limit_surface.linearize` (``n_m · p_m = 1`` there). Every contact is then a block ``x_i = (F_i, g_i)``
with a ``6 × 7`` wrench map ``B_i``.

Every problem gets an elastic slack, so that a whole batch solves and a wrench the grasp cannot hold shows
as a residual with finite numbers (`SolverResult.resisted` false). Two methods, as objects (`PrimalDual`,
`Dual`; `SolverOptions.method` takes them or their names and `SolverOptions.solver` resolves it): a
primal–dual interior point method to the central point of a fixed smoothing (both friction models, and
`solve_min_work`), and, for the exact ellipsoid, the Lagrange dual's barrier followed by the exact optimum
and its certificate. `solve_problems` solves a flat batch on the host as its method finishes a batch;
`SolverResult.held` is the verdict a caller trusts.

Modules: `_problem` (types, result codes), `_options`, `_methods`, `_conic` (the non-dimensional form and
the report in SI units), `_primal_dual`, `_work` (minimal work), `_dual`, `_polish` and `_dual_method` (the
dual method), `_flat` (one problem's solve and the compiled batch programs), `_solve` (the entry points for
one problem), `batch` (batches on the host).
"""

from . import batch
from ._dual_method import SECOND_TRY_EXTRA_STEPS, SECOND_TRY_START_WEIGHTS, SLACK_USED_FRACTION
from ._flat import SECOND_TRY_BATCH, second_try_batch, solve_batch, solve_flat
from ._methods import FIRST_PASS_ITERATIONS, Dual, PrimalDual
from ._options import METHODS, SolverOptions
from ._problem import (
    CONVERGED,
    FRICTION_MODELS,
    MAX_ITERATIONS,
    RESULTS,
    STALLED,
    TRUSTED_BIAS,
    UNCERTIFIED,
    GraspProblem,
    Result,
    SolverResult,
    grasp_problem,
)
from ._solve import solve_min_force, solve_min_work
from .batch import flat_problems, problem_batch, solve_problems, solve_with_second_tries

__all__ = [  # sorted
    "CONVERGED", "FIRST_PASS_ITERATIONS", "FRICTION_MODELS", "MAX_ITERATIONS", "METHODS", "RESULTS",
    "SECOND_TRY_BATCH", "SECOND_TRY_EXTRA_STEPS", "SECOND_TRY_START_WEIGHTS", "SLACK_USED_FRACTION", "STALLED",
    "TRUSTED_BIAS", "UNCERTIFIED", "Dual", "GraspProblem", "PrimalDual", "Result", "SolverOptions", "SolverResult",
    "batch", "flat_problems", "grasp_problem", "problem_batch", "second_try_batch", "solve_batch", "solve_flat",
    "solve_min_force", "solve_min_work", "solve_problems", "solve_with_second_tries",
]
