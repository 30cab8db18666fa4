"""The solver's methods as objects (as optimistix's solvers are): `PrimalDual` and `Dual`, frozen and
hashable, each with what differs between the methods: how one problem is solved (``solve``), and how a batch
is finished on the host (``second_tries``, ``solve_problems``: the primal–dual method's second pass, the dual
method's second tries). `SolverOptions.solver` resolves the method names to them."""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax
import numpy as np

from ..chunking import pad_rows
from ..errors import JaxworkError
from ._conic import ConicForm
from ._dual_method import solve_dual
from ._flat import SECOND_TRY_BATCH, second_try_batch, solve_batch
from ._primal_dual import solve_conic
from ._problem import MAX_ITERATIONS, UNCERTIFIED, GraspProblem, SolverResult

FIRST_PASS_ITERATIONS = 20
"""Newton steps every lane of a primal–dual batch gets before the unconverged few are solved again with the
full `SolverOptions.max_iterations` (`PrimalDual.solve_problems`; most lanes converge well within it)."""


@dataclasses.dataclass(frozen=True)
class PrimalDual:
    """The primal–dual interior point method (`_primal_dual`) to the central point of the smoothing: both
    friction models; `solve_min_work` always uses it. A batch runs in two passes (`solve_problems`)."""

    name: ClassVar[str] = "primal-dual"

    def check(self, options) -> None:
        """Raise a `JaxworkError` where the `SolverOptions` ``options`` do not suit the method (never)."""

    def solve(self, problem: GraspProblem, options, form: ConicForm, second_try: bool = False) -> SolverResult:
        """One problem's minimal force from its conic form (jittable); ``second_try`` changes nothing."""
        return solve_conic(problem, options, form)

    def second_tries(self, problems, result: SolverResult, options) -> SolverResult:
        """``result`` as it is: the method has no second tries."""
        return result

    def solve_problems(self, problems, options, compliance=None, epsilon=None) -> SolverResult:
        """A flat batch's minimal force (or work, with ``compliance``), as one `solve_batch` call with
        ``options`` would give it, but faster.

        Under ``vmap`` a batch iterates as long as its slowest lane, and a few lanes take many more Newton steps
        than most. So all lanes run to `FIRST_PASS_ITERATIONS`, and only those that stopped there unconverged
        are solved again from the start with the full budget, gathered into smaller batches. Every lane follows
        the same steps as in a single call, and the batch no longer waits on its slowest lanes.
        """
        first = dataclasses.replace(options, max_iterations=min(FIRST_PASS_ITERATIONS, options.max_iterations))
        result = solve_batch(problems, compliance, epsilon, first)
        if first.max_iterations == options.max_iterations:
            return result
        redo = np.flatnonzero(np.asarray(result.result) == MAX_ITERATIONS)
        if redo.size == 0:
            return result
        # Sub-batches of one fixed size per batch shape (an eighth of it, a power of two), so the compiled shapes
        # do not depend on how many lanes need the second pass; padding repeats a lane, whose result it rewrites.
        total = result.result.shape[0]
        size = min(total, max(64, 1 << int(-(-total // 8) - 1).bit_length()))
        for start in range(0, redo.size, size):
            part = redo[start:start + size]
            index = np.concatenate([part, np.full(size - part.size, part[-1])])
            again = solve_batch(jax.tree.map(lambda x, i=index: x[i], problems),
                                None if compliance is None else compliance[index], epsilon, options)
            result = jax.tree.map(lambda a, b, i=index: a.at[i].set(b), result, again)
        return result


@dataclasses.dataclass(frozen=True)
class Dual:
    """The exact ellipsoid model through its Lagrange dual (`_dual`), then the exact optimum and its
    certificate (`_polish`): a fixed number of Newton steps, no iteration limit. A lane left `UNCERTIFIED` gets
    a second try in a batch (`second_tries`). Minimal work (a ``compliance``) is solved by `PrimalDual`."""

    name: ClassVar[str] = "dual"

    def check(self, options) -> None:
        """Raise a `JaxworkError` where the `SolverOptions` ``options`` do not suit the method."""
        if options.model != "ellipsoid":
            raise JaxworkError("The dual method solves the exact ellipsoid model only (model='ellipsoid').")

    def solve(self, problem: GraspProblem, options, form: ConicForm, second_try: bool = False) -> SolverResult:
        """One problem's minimal force from its conic form (jittable); ``second_try``: from nearer the optimum
        and polished in both of the slack's states (`_dual_method.solve_dual`)."""
        return solve_dual(problem, options, form, second_try)

    def second_tries(self, problems, result: SolverResult, options) -> SolverResult:
        """``result`` (of the flat batch ``problems``) with a second try (`second_try_batch`) for every lane
        left `UNCERTIFIED`, in batches of `SECOND_TRY_BATCH` (a program of its own, compiled when first
        needed), kept where it certified the verdict. Few lanes need one (float32 more than float64;
        `benchmarks/solver.py` reports how many stay uncertified). A host function: one look at the result codes
        per call."""
        redo = np.flatnonzero(np.asarray(result.result) == UNCERTIFIED).astype(np.int32)
        for start in range(0, redo.size, SECOND_TRY_BATCH):
            lanes = pad_rows(redo[start:start + SECOND_TRY_BATCH], SECOND_TRY_BATCH)
            result = second_try_batch(problems, result, lanes, options)
        return result

    def solve_problems(self, problems, options, compliance=None, epsilon=None) -> SolverResult:
        """A flat batch's minimal force with second tries (`second_tries`); its minimal work (``compliance``
        given) as `PrimalDual.solve_problems` solves it."""
        if compliance is not None:
            return PrimalDual().solve_problems(problems, options, compliance, epsilon)
        return self.second_tries(problems, solve_batch(problems, None, None, options), options)
