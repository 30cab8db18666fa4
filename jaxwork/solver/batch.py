"""Batches of minimal-force problems: the flat batch of many contact pairs and task poses (`flat_problems`),
and its solve on the host (`solve_problems`), finished as its method finishes a batch: the primal–dual
method's second pass over the lanes its first pass left at the iteration limit, the dual method's second tries
for the lanes it left `UNCERTIFIED`. Inside a ``jit`` use `solve_flat` (first tries only)."""

from __future__ import annotations

import jax

from ._flat import solve_batch
from ._problem import SolverResult, grasp_problem


def flat_problems(patches, surfaces, disturbances, center_of_mass, max_force):
    """One `grasp_problem` per contact pair ``(B,)`` (patches and limit surfaces ``(B, 2)``) and disturbance
    ``(T, 6)``, flat: ``(B·T,)``, the poses varying fastest. For use inside a ``jit``; compiled on its own,
    `problem_batch`."""
    def one(patch, surface, t):
        return grasp_problem(patch, surface, center_of_mass, t, max_force)

    problems = jax.vmap(lambda p, s: jax.vmap(lambda t: one(p, s, t))(disturbances))(patches, surfaces)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), problems)


problem_batch = jax.jit(flat_problems)
"""`flat_problems`, compiled."""


def solve_problems(problems, options, *, compliance=None, epsilon=None) -> SolverResult:
    """The minimal force of every problem of the flat batch ``problems`` under the `SolverOptions` ``options``
    (or, with a ``compliance`` ``(B, N)``, one row per problem, and ``epsilon``, the minimal work, as
    `solve_min_work`), as one `solve_batch` call would give it, but with the method's work on a batch done
    (``options.solver.solve_problems``): the primal–dual method solves every lane to `FIRST_PASS_ITERATIONS`
    first and only the lanes left at `MAX_ITERATIONS` again with the full budget; the dual method gives every
    lane it left `UNCERTIFIED` a second try (minimal work: as the primal–dual method). A host function (it
    looks at the result codes), not for use inside a ``jit``; inside one, `solve_flat`."""
    return options.solver.solve_problems(problems, options, compliance=compliance, epsilon=epsilon)


def solve_with_second_tries(problems, options) -> SolverResult:
    """`solve_batch` (minimal force, one pass), then the method's second tries (`Dual.second_tries`: for every
    lane left `UNCERTIFIED`; the primal–dual method has none). A host function, not for use inside a ``jit``;
    `solve_problems` also gives the primal–dual method its second pass."""
    return options.solver.second_tries(problems, solve_batch(problems, None, None, options), options)
