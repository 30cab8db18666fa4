"""`SolverOptions`: the static settings of a solve, and the method they resolve to (`SolverOptions.solver`)."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from ..errors import JaxworkError
from ._methods import Dual, PrimalDual
from ._problem import FRICTION_MODELS

METHODS = ("auto", "primal-dual", "dual")
"""The method names `SolverOptions` takes (besides the method objects themselves)."""

_BY_NAME = {PrimalDual.name: PrimalDual(), Dual.name: Dual()}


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
            linearised one), ``"primal-dual"`` (`PrimalDual`, the primal–dual interior point method) or
            ``"dual"`` (`Dual`; exact ellipsoid only, both dtypes: a fixed ``dual_steps`` damped Newton steps on
            the Lagrange dual's barrier, one 6×6 solve each, to the central point of ``smoothing`` or as near as
            float32 resolves; then the exact optimality conditions are solved from there and the answer
            certified by its duality gap, so a held wrench gets the exact optimum, not the smoothed one, and an
            unholdable one its exact least penalised slack; a verdict it cannot certify is `UNCERTIFIED` and not
            resisted), or one of those method objects. `solver` is the method object. `solve_min_work` always
            uses the primal–dual method.
        dual_steps: Newton steps of the ``"dual"`` method; default 50 in float64 and 28 in float32, whose
            barrier stops earlier, where its cone gaps stop being resolvable, so that more steps change no
            answer (`benchmarks/solver.py` compares float32 with float64; its results are in
            `benchmarks/results/solver-cpu-2core.json`).
    """

    model: str = "ellipsoid"
    num_directions: int = 256
    smoothing: float | None = None
    penalty: float = 10.0
    resisted_tolerance: float | None = None
    max_iterations: int = 50
    method: str | PrimalDual | Dual = "auto"
    dual_steps: int | None = None

    def __post_init__(self):
        if self.model not in FRICTION_MODELS:
            raise JaxworkError(f"Unknown friction model {self.model!r}; use one of {FRICTION_MODELS}.")
        if self.num_directions < 12:
            raise JaxworkError(f"The linearised model needs at least 12 directions, got {self.num_directions}.")
        if not (isinstance(self.method, PrimalDual | Dual) or self.method in METHODS):
            raise JaxworkError(f"Unknown solver method {self.method!r}; use one of {METHODS} or a method object "
                               f"(PrimalDual(), Dual()).")
        self.solver.check(self)
        if self.smoothing is not None and not 0 < self.smoothing < 1:
            raise JaxworkError(f"smoothing must lie in (0, 1), got {self.smoothing}.")
        if self.dual_steps is not None and self.dual_steps < 1:
            raise JaxworkError(f"dual_steps must be at least 1, got {self.dual_steps}.")

    @property
    def solver(self) -> PrimalDual | Dual:
        """The method object `solve_min_force` runs: ``method``, a name resolved (``"auto"`` by the model)."""
        if not isinstance(self.method, str):
            return self.method
        if self.method == "auto":
            return Dual() if self.model == "ellipsoid" else PrimalDual()
        return _BY_NAME[self.method]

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
