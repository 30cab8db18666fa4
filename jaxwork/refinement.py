"""Gradient-based grasp refinement: climb the smoothed robust minimal-work quality with optax.

Every grasp carries its own optimiser state. One compiled step takes a batch of grasps, differentiates the
objective with respect to a gripper-frame twist ``δ`` at each pose (``T ← T · exp(δ)``, the retraction of
the jaxlie SE(3) optimisation example; the twist is scaled so that one unit is `TRANSLATION_UNIT` m and
`ROTATION_UNIT` rad), asks optax for an update, adds exploration noise (Gaussian, `EXPLORATION_STD` per axis
times ``exploration``, cosine-decayed like the step), and proposes the longest of a few fractions of that twist
that keeps the grasp physical (below). The next step evaluates the proposals: one that beats its grasp's best
so far becomes the new best, where the gradient is taken next; one that does not is dropped and the next
proposal starts from the best again with fresh noise (elitist, a (1+1) evolution strategy whose mean step is
the optimiser's). The objective is rough at the scale of the perturbations (contact windows change, and draws
start or stop holding), so a gradient step alone seldom beats the start on the run's own draws; exploration
lets grasps reach other measured stiffness points (`benchmarks/refine_study.py --ablate` measures what it adds).
``exploration=0`` gives plain optimiser steps, every one taken (the pose returned is still chosen from the whole
trajectory); ``backtracking=True`` with it drops a proposal that does not beat the best and halves the update
from the best (a trust region per grasp, which on this landscape shrinks most grasps' steps within a few
rejections). The opening is not optimised: it follows from the contacts, the object's extent between the pads
plus the room each grasp started with.

The objective (to maximise) is the smoothed robust quality of a grasp: for perturbation ``k`` (``K``
reparameterised twists ``exp(τ_k)``, drawn once per run) and task pose ``t``,

    q̃_kt = c_kt − slack_weight · max(σ_kt − σ_tol, 0),

where, by default (``objective="squeeze_work"``), ``c_kt = exp(−δ_kt / δ_0)`` with ``δ_kt`` the squeeze
fraction of the work ``W_kt`` of the forces the jaws apply (each at least the gripper's least force,
`metrics.applied_forces`, `metrics.squeeze_fraction`); ``"applied_work"`` takes ``c_kt = 1 − W_kt / W_max`` of
that work, ``"work"`` takes the minimal grasp forces' (the
paper's ``q_w`` numerator), ``"force"`` ``ΣF / F_max`` and ``"exact_work"`` the minimal work of
`solver.solve_min_work`; ``σ_kt`` is the solver's
elastic slack (`solver.SolverResult.slack_fraction`, the unbalanced part of the disturbance; ``σ_tol`` its
"resisted" tolerance): zero where the grasp holds, so ``q̃`` is then the paper's per-perturbation ``q_w``;
where it cannot hold, the slack turns the paper's step down to 0 into a smooth penalty that points towards
holding. ``q̃`` is averaged over ``k`` and reduced over ``t`` by ``pose_reduction``: ``"min"`` (the paper's
task quality), ``"softmin"`` (a soft minimum, temperature ``temperature``) or ``"mean"``. Its gradient is the
pathwise derivative of the fixed draws, plus, for a grasp that fails on some draw, the likelihood-ratio
estimate ``mean_k (f_k − f̄) Σ⁻¹ τ_k`` of the Gaussian-smoothed objective's gradient (the perturbations are
Gaussian, so ``E_τ f`` is a smoothing of ``f``): a draw on which a pad slides off the object, or a grasp that
starts to hold, is a jump with no pathwise derivative, but it moves that estimate.

Constraints, enforced by projection (step rejection) rather than penalties, because a violated constraint
here has no useful gradient (a jaw that has slid off the object sees nothing): a step is taken only if, at
the new nominal pose, both pads touch the object (`contact.ContactPatch.touches`), no pad sample starts
inside it (`contact.ContactPatch.too_wide`, the fingers do not pass through it), the opening it needs fits the
gripper's stroke, the approach axis stays within ``max_approach_change`` of where it started (default 90°: the
same side), and the pose passes `sampling.check_grasps` at the opening it gets (pads outside the object, the
fingers' sweep in along the approach free). That last check casts rays on the host (Embree), called from the
compiled step through `jax.pure_callback` once per step for all proposals (a few hundred poses, milliseconds);
without it a trajectory can wander where the fingers would hit the object and every pose it found is
discarded at the end.

Which pose a grasp returns: the start and the best few poses of its trajectory that pass the host checks
are scored on *validation* perturbations (a third stream of the seed), and the best there wins, so that a
pose which only suits the run's fixed draws is not returned. `RefineResult.before` and ``after`` are then
scored on the seed's scoring stream, which neither the optimiser nor the selection has seen.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import optax
from tqdm import tqdm

from . import pipeline
from .chunking import map_in_chunks
from .errors import JaxworkError
from .feasibility import CLEARANCE, MIN_CLEARANCE, STEP_FRACTIONS, mesh_index, physical_batch, project
from .friction import DEFAULT_FRICTION
from .gripper import DEFAULT_PERTURBATIONS, ROTATION_STD, TRANSLATION_STD, Grasp, ParallelJawGripper, as_grasp_batch
from .metrics import ACQUISITION_FORCE, DEFAULT_EPSILON, QUALITY_VARIANTS, QualitySpec
from .runtime import CPU_COMPILER_OPTIONS
from .sampling import check_grasps
from .scoring import Scores, score
from .solver import SolverOptions, solve_flat
from .tasks import Task

OBJECTIVES = {"squeeze_work": "q_w_squeeze", "applied_work": "q_w_applied", "work": "q_w", "exact_work": "q_w_exact",
              "force": "q_w"}
"""What refinement can climb → the `metrics.QUALITY_VARIANTS` ``q_w`` it climbs and is judged by (``"force"``
climbs the minimal total force and is judged by the paper's ``q_w``)."""

POSE_REDUCTIONS = ("min", "softmin", "mean")


def objective_quality(objective: str) -> QualitySpec:
    """The `metrics.QualitySpec` of ``objective`` (`OBJECTIVES`): what it climbs, and what validation,
    re-scoring and search rank by."""
    _check_choice("objective", objective, tuple(OBJECTIVES))
    return QUALITY_VARIANTS[OBJECTIVES[objective]]

TRANSLATION_UNIT = 1e-3
"""m per unit of the optimised twist's translation (a step of length 1 moves up to 1 mm, or turns 0.02 rad)."""

ROTATION_UNIT = 0.02
"""rad per unit of the optimised twist's rotation (about 1.1°)."""

_NOISE_STREAM = 1  # refinement noise is drawn from fold_in(key(seed), 1); `score(seed=seed)` uses key(seed)
_VALIDATION_STREAM = 2  # the validation draws that pick the returned pose
_EXPLORE_STREAM = 3  # exploration noise of the proposals

EXPLORATION_STD = (0.006, 0.1)
"""m and rad per axis of the exploration noise at ``exploration=1``: steps larger than the gradient's, so that
proposals reach other measured stiffness points (the maps' points lie centimetres apart)."""


@functools.lru_cache(maxsize=16)  # one object per setting, so repeated runs reuse the compiled step
def default_optimizer(steps: int, learning_rate: float = 2.0) -> optax.GradientTransformation:
    """Normalised gradient ascent: a step of length ``learning_rate`` (scaled twist units) along the gradient,
    cosine-decayed to a tenth of it over ``steps`` updates (with exploration or ``backtracking=True`` only
    accepted steps count; the exploration noise decays with every step).

    Not Adam: Adam's per-coordinate scaling moves every axis by about the learning rate whatever its share of
    the gradient, which on this rough landscape (contact windows change) throws good grasps off: far more of
    them stay at their start.
    """
    schedule = optax.cosine_decay_schedule(learning_rate, max(steps, 1), alpha=0.1)
    # eps far below any gradient here (holding grasps: ~1e-6 per unit), so that a step is the full length.
    return optax.chain(optax.normalize_by_update_norm(eps=1e-20), optax.sgd(schedule))


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """Static settings of the objective and the compiled step (hashable; see `refinement_problem`)."""

    objective: str
    pose_reduction: str
    temperature: float
    slack_weight: float
    clearance: float
    min_approach_cos: float
    backtracking: bool = False
    explore: bool = False
    likelihood_ratio: bool = True
    solver_gradient: bool = True


class RefineSetup(NamedTuple):
    """Arrays the step needs besides the grasps (a pytree; shapes for ``K`` perturbations, ``T`` poses)."""

    model: pipeline.Setup  # the object, gripper, the run's K perturbations, the task poses and the quality
    twist_unit: jax.Array  # (6,) m and rad per unit of the optimised twist
    perturbation_std: jax.Array  # (6,) m and rad, of the perturbation twists' Gaussian
    mesh_index: jax.Array  # () int32: the object's mesh for the host checks (`feasibility.mesh_index`)


@dataclasses.dataclass(frozen=True, eq=False)
class RefinementProblem:
    """What a refinement climbs, built once by `refinement_problem` (a host-side container).

    Attributes:
        obj: the `objects.ObjectModel`.
        task: the `tasks.Task`.
        config: the static `RefineConfig` of the compiled step.
        setup: the `RefineSetup` arrays (the run's ``K`` perturbations among them).
        exploration: scale of the exploration noise, in units of `EXPLORATION_STD`.
        score_options: the keyword arguments of `scoring.score` that score grasps as this problem does (for
            validation and re-scoring).
    """

    obj: object
    task: Task
    config: RefineConfig
    setup: RefineSetup
    exploration: float
    score_options: dict

    @property
    def dtype(self):
        return self.setup.model.dtype

    def resampled(self, key) -> RefinementProblem:
        """The same problem with fresh perturbations drawn from ``key``."""
        options = self.score_options
        tangents = pipeline.perturbation_tangents(key, options["num_perturbations"], options["translation_std"],
                                                  options["rotation_std"], self.dtype)
        model = dataclasses.replace(self.setup.model, tangents=tangents)
        return dataclasses.replace(self, setup=self.setup._replace(model=model))


class RefineState(NamedTuple):
    """State of a refinement of ``n`` grasps: the pose to evaluate next and the best one so far."""

    grasps: Grasp  # (n,) the poses this step evaluates (proposed from `base`)
    base: Grasp  # (n,) the best pose so far on the run's perturbations
    base_shortfall: jax.Array  # (n,) its 1 − objective (inf before the first step)
    base_update: jax.Array  # (n, 6) the optimiser's update at `base` (scaled twist)
    trust: jax.Array  # (n,) fraction of that update tried (halved below a rejected proposal)
    taken: jax.Array  # (n,) fraction of trust × update the proposal took to stay physical (0: none)
    opt_state: optax.OptState  # per grasp at `base`, leading axis (n,)
    approach0: jax.Array  # (n, 3) starting approach axes (object frame)
    margin: jax.Array  # (n,) opening minus the extent between the pads at the start (kept along the way)
    noise: jax.Array  # (n, 6) exploration twist added to the next proposal (scaled units; zero without)
    step: jax.Array  # () steps taken


# ---------------------------------------------------------------------------------------------------------
# The objective


def _reduce_poses(per_pose: jax.Array, config: RefineConfig) -> jax.Array:
    """Shortfalls ``(T,)`` of the task poses → the grasp's: the worst (the quality's minimum), a soft maximum
    ``τ log Σ exp(s/τ)`` (within ``τ log T`` above the worst) or the mean."""
    if config.pose_reduction == "min":
        return jnp.max(per_pose, axis=-1)
    if config.pose_reduction == "mean":
        return jnp.mean(per_pose, axis=-1)
    tau = config.temperature
    return tau * jax.nn.logsumexp(per_pose / tau, axis=-1)


def grasp_shortfall(delta, out: pipeline.Outcomes, setup: RefineSetup, config: RefineConfig):
    """``1 − objective`` of one grasp moved by ``delta: (6,)`` from its `pipeline.Outcomes` ``(K, T)``, and
    diagnostics.

    Kept as the shortfall, not the quality: under the paper's normalisation holding grasps differ by
    ``W / W_max ~ 1e-5``, which float32 resolves as a shortfall but not next to 1.
    """
    model = setup.model
    if config.objective == "force":
        cost = out.total_force / model.norm.max_total_force
    else:  # the per-draw cost of the quality's work (`metrics.WORK_COSTS`)
        cost = model.quality.cost(out.work, out.squeeze, model.norm)
    # Only slack beyond the solver's "resisted" tolerance counts: below it the barrier leaves a residue of
    # about the smoothing (~1e-4 in float32) that would drown the work differences of holding grasps.
    tolerance = model.solver_options.resisted_tolerance_for(cost.dtype)
    unbalanced = jnp.maximum(out.slack_fraction - tolerance, 0.0)
    shortfall = cost + config.slack_weight * unbalanced  # (K, T): 1 − q̃
    per_pose = jnp.mean(shortfall, axis=0)
    value = _reduce_poses(per_pose, config)
    if config.likelihood_ratio:
        value = value + jump_gradient_term(delta, shortfall, per_pose, out.resisted, setup, config)
    return value, dict(resisted=jnp.mean(out.resisted.astype(cost.dtype)), cost=jnp.mean(cost),
                       slack=jnp.mean(out.slack_fraction))


def jump_gradient_term(delta, shortfall, per_pose, resisted, setup: RefineSetup, config: RefineConfig):
    """A term whose value is 0 and whose gradient is the likelihood-ratio (Stein) estimate of the Gaussian-smoothed
    shortfall's: ``∇_δ E_τ f(T·exp(δ)·exp(τ)) ≈ mean_k (f_k − f̄) Σ⁻¹ τ_k`` (to first order in the twists).

    The pathwise derivative of the fixed draws sees no hold/no-hold jump (a draw on which a pad slides off the
    object has no gradient); this estimate does, from the same ``K`` draws at no extra cost. Added only for grasps
    that fail on some draw: where all hold the objective is smooth and the pathwise derivative the better one.
    """
    weights = jax.grad(lambda m: _reduce_poses(m, config))(per_pose)  # (T,) how each pose enters the value
    per_draw = jax.lax.stop_gradient(shortfall @ weights)  # (K,)
    centred = per_draw - jnp.mean(per_draw)  # the mean as baseline: same expectation, less variance
    precision_tangents = setup.model.tangents / setup.perturbation_std**2 * setup.twist_unit  # (K, 6): Σ⁻¹τ, scaled
    estimate = jnp.mean(centred[:, None] * precision_tangents, axis=0)  # (6,)
    linear = jnp.where(jnp.any(~resisted), estimate @ delta, 0.0)
    return linear - jax.lax.stop_gradient(linear)


def batch_shortfall(deltas, grasps: Grasp, setup: RefineSetup, config: RefineConfig):
    """The shortfalls of grasps ``(n,)`` moved by the scaled twists ``deltas`` ``(n, 6)``, through the pipeline's
    chain on the flat batch of their ``n·K`` perturbed poses (as `scoring` runs it), and their sum (what the
    step differentiates)."""
    model = setup.model
    moved = jax.vmap(lambda d, g: g.perturbed(d * setup.twist_unit))(deltas, grasps)
    contacts = pipeline.contacts(model, pipeline.perturbed(moved, model.tangents))
    compliance = pipeline.problem_compliance(model, contacts) if model.quality.exact else None
    result = solve_flat(pipeline.problems(model, contacts), compliance, model.epsilon, model.solver_options)
    if not config.solver_gradient:  # forces and slack as constants: no reverse pass through the solver
        result = jax.lax.stop_gradient(result)
    out = pipeline.outcomes(model, contacts, result).per_grasp(model.tangents.shape[0])
    values, aux = jax.vmap(lambda d, o: grasp_shortfall(d, o, setup, config))(deltas, out)
    return jnp.sum(values), (values, aux)


@functools.partial(jax.jit, static_argnames=("optimizer", "config"), compiler_options=CPU_COMPILER_OPTIONS)
def _step(state: RefineState, setup: RefineSetup, *, optimizer, config: RefineConfig):
    """One refinement step of every grasp: evaluate the proposed poses, which become the base where the
    optimiser takes its gradient (with exploration or ``backtracking``: only where one beats the best so far;
    elsewhere the base stays, and the next proposal adds fresh noise or, backtracking, is half as long as the
    rejected one); then propose the next poses.
    Returns (new state, diagnostics: ``shortfall``, ``improved``, ``resisted``, ``cost``, ``slack``,
    ``grad_norm`` at the evaluated poses)."""
    deltas = jnp.zeros(state.grasps.width.shape + (6,), state.grasps.width.dtype)
    grads, (shortfall, aux) = jax.grad(batch_shortfall, has_aux=True)(deltas, state.grasps, setup, config)
    shortfall = shortfall.astype(state.base_shortfall.dtype)
    # No NaN reaches a pose: a non-finite gradient (never seen) would stop that grasp instead.
    grads = jnp.where(jnp.all(jnp.isfinite(grads), axis=-1, keepdims=True), grads, 0.0)
    improved = shortfall < state.base_shortfall  # (n,)
    # Elitist (exploration or backtracking): only a pose that beats the best becomes the base; plain optimiser
    # steps: every evaluated pose does.
    rebase = improved if (config.backtracking or config.explore) else jnp.ones_like(improved)
    updates, opt_state = jax.vmap(optimizer.update)(grads, state.opt_state, deltas)

    def keep(new, old):
        return jnp.where(rebase.reshape(rebase.shape + (1,) * (new.ndim - 1)), new, old)

    base = jax.tree.map(keep, state.grasps, state.base)
    base_update = keep(updates.astype(deltas.dtype), state.base_update)
    opt_state = jax.tree.map(keep, opt_state, state.opt_state)
    if config.explore:  # every proposal is the best's full update plus fresh noise
        trust = jnp.ones_like(state.trust)
    else:  # after a rejection, shorter than what was evaluated (a proposal that moved nothing was the base itself)
        evaluated = state.trust * jnp.where(state.taken > 0, state.taken, STEP_FRACTIONS[-1])
        trust = jnp.where(rebase, jnp.minimum(2.0 * state.trust, 1.0), 0.5 * evaluated).astype(state.trust.dtype)
    proposal, taken = jax.vmap(lambda g, u, a, m: project(g, u, a, m, setup, config))(
        base, trust[:, None] * base_update + state.noise, state.approach0, state.margin)
    info = dict(shortfall=shortfall, improved=improved, grad_norm=jnp.linalg.norm(grads, axis=-1), **aux)
    new_state = state._replace(grasps=proposal, base=base, base_update=base_update, trust=trust,
                               base_shortfall=jnp.where(rebase, shortfall, state.base_shortfall),
                               taken=taken.astype(trust.dtype), opt_state=opt_state, step=state.step + 1)
    return new_state, info


# ---------------------------------------------------------------------------------------------------------
# Public API


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RefineResult:
    """Outcome of `refine` for ``n`` grasps and ``S`` steps (a pytree; only the task's name is static).

    Attributes:
        grasps: the refined grasps, ``(n,)``: per grasp the pose of its trajectory that `refine` returns (the
            best on validation perturbations among the start and a few of the best poses that pass
            `sampling.check_grasps`), with the opening its contacts ask for.
        initial: the grasps refinement started from, ``(n,)``.
        objective: the smoothed robust quality on the run's perturbations at every evaluated pose of the
            trajectory, ``(S + 1, n)`` float64 numpy (row 0: the start; rejected proposals included).
        trajectory: the poses ``T_object_gripper`` along the way, ``(S + 1, n, 7)`` (jaxlie ``wxyz_xyz``).
        widths: the openings along the way, ``(S + 1, n)``.
        accepted: whether the pose proposed at step ``s`` beat grasp ``i``'s base (the pose before it; with
            exploration or ``backtracking=True`` the best so far, and only then did it become the base), ``(S, n)``.
        resisted: fraction of the run's perturbation–pose pairs held at every pose, ``(S + 1, n)``.
        collision_free: `sampling.check_grasps` passed at every pose of the trajectory, ``(S + 1, n)``.
        chosen_step: which trajectory pose each returned grasp is, ``(n,)``.
        before, after: `scoring.Scores` of ``initial`` and ``grasps`` by `scoring.score` with fresh
            perturbations (never seen by the optimiser), or ``None`` with ``rescore=False``.
        step_s: median wall time of a step (s), compile excluded, ``()``; NaN with fewer than two steps.
        compile_s: the first step's wall time (s), compilation included, ``()``.
        task_name: the task's name.
    """

    grasps: Grasp
    initial: Grasp
    objective: jax.Array
    trajectory: jax.Array
    widths: jax.Array
    accepted: jax.Array
    resisted: jax.Array
    collision_free: jax.Array
    chosen_step: jax.Array
    before: Scores | None
    after: Scores | None
    step_s: np.ndarray = dataclasses.field(default_factory=lambda: np.float64("nan"))
    compile_s: np.ndarray = dataclasses.field(default_factory=lambda: np.float64("nan"))
    task_name: str = dataclasses.field(default="", metadata=dict(static=True))

    @property
    def improved(self) -> jax.Array:
        """Re-scored ``q_w`` after is above ``q_w`` before, per grasp ``(n,)`` (needs ``rescore``)."""
        if self.before is None or self.after is None:
            raise JaxworkError("This refinement was not re-scored (rescore=False).")
        return self.after.q_w > self.before.q_w


class Trajectory(NamedTuple):
    """Every pose a refinement of ``n`` grasps evaluated over ``S`` steps, host side (numpy)."""

    poses: np.ndarray  # (S + 1, n, 7) wxyz_xyz, row 0 the start
    widths: np.ndarray  # (S + 1, n)
    shortfall: np.ndarray  # (S + 1, n) 1 − objective on the run's perturbations
    resisted: np.ndarray  # (S + 1, n) fraction of perturbation–pose pairs held
    accepted: np.ndarray  # (S, n) the proposal of step s beat its grasp's base


def _check_choice(name, value, allowed):
    if value not in allowed:
        raise JaxworkError(f"Unknown {name} {value!r}; choose one of {', '.join(allowed)}.")


def refinement_problem(obj, task: Task | str = "lift", *, dtype=jnp.float32,
                       num_perturbations: int = DEFAULT_PERTURBATIONS, seed: int = 0,
                       objective: str = "squeeze_work",
                       pose_reduction: str = "min", temperature: float = 0.01, slack_weight: float = 1.0,
                       max_approach_change: float = math.pi / 2, gripper: ParallelJawGripper | None = None,
                       friction: float = DEFAULT_FRICTION, translation_std: float = TRANSLATION_STD,
                       rotation_std: float = ROTATION_STD, num_twists: int = 64,
                       solver_options: SolverOptions | None = None, epsilon: float = DEFAULT_EPSILON,
                       acquisition_force: float = ACQUISITION_FORCE, exploration: float = 1.0,
                       backtracking: bool = False, likelihood_ratio: bool = True,
                       solver_gradient: bool | None = None) -> RefinementProblem:
    """Check the settings of a refinement of grasps on ``obj`` for ``task`` and set up what its compiled step
    needs, once (shared by `refine`, `refinement_objective`, the tests and the benchmark).

    Args:
        obj: an `objects.ObjectModel`.
        task: a `tasks.Task` or its name (``"lift"``, ``"lift-rotate"``).
        dtype: computation dtype (default float32, the fast choice; float64 needs ``jax_enable_x64``).
        num_perturbations: ``K``, the perturbations averaged over (default 20), drawn once from ``seed`` (with
            ``translation_std``, ``rotation_std``) and fixed for the run.
        objective: what to climb, one of `OBJECTIVES`, each with the `metrics.QualitySpec` it climbs and is
            re-scored by (`objective_quality`): ``"squeeze_work"`` (default: ``q_w_squeeze``, the work of the forces
            the jaws apply, each at least ``gripper.min_force``, with the squeeze normalisation, a shortfall
            ``1 − exp(−δ / δ_0)`` per draw), ``"applied_work"`` (``q_w_applied``: that work over ``W_max``),
            ``"work"`` (the paper's ``q_w``), ``"exact_work"`` (``q_w_exact``, `solver.solve_min_work`) or
            ``"force"`` (the minimal total force, judged by the paper's ``q_w``). Among the best grasps the
            paper's ``W / W_max`` differs far less than the squeeze-normalised work, which leaves room to climb
            (`benchmarks/refine_study.py` and its record in `benchmarks/results/`).
        pose_reduction: ``"min"`` (default, as ``q_w``), ``"softmin"`` (with ``temperature``) or ``"mean"``
            over the task poses.
        slack_weight: price of the unbalanced fraction of the disturbance (default 1: a perturbation that
            holds nothing costs as much as its whole quality).
        max_approach_change: how far (rad) the approach axis may turn from where it started (default π/2).
        num_twists: screw twists per limit-surface fit in the objective (default 64, half of `scoring.score`'s:
            the objective is a smoothed estimate anyway; re-scoring uses `scoring.score`'s 128).
        gripper, friction, solver_options, epsilon, acquisition_force: as for `scoring.score`.
        exploration: scale of the exploration noise added to every proposal, in units of `EXPLORATION_STD`
            (default 1: 6 mm and 0.1 rad per axis at the first step, cosine-decayed to a tenth); proposals that
            do not beat the grasp's best are dropped. 0: plain optimiser steps (module docstring).
        backtracking: with ``exploration=0`` only: drop proposals that do not beat the grasp's best so far and
            halve the step (default False: every step is taken).
        likelihood_ratio: for grasps that fail on some of the run's draws, add the likelihood-ratio estimate of
            the Gaussian-smoothed objective's gradient to the pathwise one (default True; `jump_gradient_term`):
            it sees the hold/no-hold jumps, which have no pathwise derivative.
        solver_gradient: differentiate through the solver (the forces' and the slack's dependence on the pose).
            Default: not for ``"squeeze_work"`` and ``"applied_work"``, whose jaws press with the gripper's least force
            wherever the grasp needs less (20 N against the ~1 N lifting a cup takes), so that the work's gradient is
            the pathwise one through the contacts and the stiffness map with the forces fixed, exact there; the slack
            then moves the step only through the likelihood-ratio estimate (the solver's reverse pass is most of the
            gradient's cost: `benchmarks/refine.py`). True for the other objectives, whose work moves with the forces.
    """
    task = Task.named(task) if isinstance(task, str) else task
    if not isinstance(task, Task):
        raise JaxworkError(f"task must be a jaxwork Task or a task name, got {type(task).__name__}.")
    if num_perturbations < 1:
        raise JaxworkError(f"num_perturbations must be at least 1, got {num_perturbations}.")
    _check_choice("pose_reduction", pose_reduction, POSE_REDUCTIONS)
    if not (temperature > 0 and slack_weight >= 0 and 0 <= max_approach_change <= math.pi):
        raise JaxworkError("temperature must be positive, slack_weight non-negative and max_approach_change in "
                           f"[0, π]; got {temperature}, {slack_weight}, {max_approach_change}.")
    if not (np.isfinite(exploration) and exploration >= 0):
        raise JaxworkError(f"exploration must be non-negative, got {exploration}.")
    quality = objective_quality(objective)
    config = RefineConfig(objective=objective, pose_reduction=pose_reduction, temperature=float(temperature),
                          slack_weight=float(slack_weight), clearance=CLEARANCE,
                          min_approach_cos=float(np.cos(max_approach_change)), backtracking=bool(backtracking),
                          explore=exploration > 0, likelihood_ratio=bool(likelihood_ratio),
                          solver_gradient=(quality.forces != "applied") if solver_gradient is None
                          else bool(solver_gradient))
    key = jax.random.fold_in(jax.random.key(seed), _NOISE_STREAM)
    tangents = pipeline.perturbation_tangents(key, num_perturbations, translation_std, rotation_std, dtype)
    model = pipeline.build_setup(obj, task.disturbances(obj.mass), tangents, gripper=gripper, friction=friction,
                                 num_twists=num_twists, quality=quality, solver_options=solver_options,
                                 epsilon=epsilon, acquisition_force=acquisition_force, dtype=dtype,
                                 hits_as_data=False)
    setup = RefineSetup(
        model=model,
        twist_unit=jnp.asarray([TRANSLATION_UNIT] * 3 + [ROTATION_UNIT] * 3, dtype),
        perturbation_std=jnp.asarray([translation_std] * 3 + [rotation_std] * 3, dtype),
        mesh_index=jnp.asarray(mesh_index(obj.mesh), jnp.int32),
    )
    score_options = dict(gripper=model.gripper, friction=friction, num_perturbations=num_perturbations,
                         translation_std=translation_std, rotation_std=rotation_std,
                         solver_options=model.solver_options, quality=quality, epsilon=epsilon,
                         acquisition_force=acquisition_force, progress=False)
    return RefinementProblem(obj=obj, task=task, config=config, setup=setup, exploration=float(exploration),
                             score_options=score_options)


def refine(obj, grasps: Grasp, task: Task | str = "lift", *, steps: int = 50,
           optimizer: optax.GradientTransformation | None = None, learning_rate: float = 2.0, seed: int = 0,
           dtype=None, candidates: int = 4, resample_every: int = 0, chunk_size: int = 64, rescore: bool = True,
           progress: bool | None = None, time_budget: float | None = None, validation_perturbations: int = 200,
           **options) -> RefineResult:
    """Refine ``grasps`` (a batched `Grasp`, ``(n,)``) on ``obj`` for ``task`` by gradient ascent on the
    smoothed robust quality (module docstring), all grasps in one compiled step.

    Args:
        obj: an `objects.ObjectModel`.
        grasps: the starting grasps, e.g. from `sampling.sample_grasps`.
        task: a `tasks.Task` or its name (``"lift"``, ``"lift-rotate"``).
        steps: optimiser steps (default 50).
        optimizer: any optax transformation, run per grasp on the scaled twist (units `TRANSLATION_UNIT`,
            `ROTATION_UNIT`) as a minimiser of the shortfall ``1 − q̃``; default `default_optimizer` (normalised
            gradient steps of length ``learning_rate``, default 2, cosine-decayed). The optimiser is a static
            argument of the compiled step: build yours once and reuse it, or every call compiles anew.
        seed: draws the run's perturbations, the exploration noise, the validation and the re-scoring
            perturbations (separate streams); run again with another ``seed`` (e.g. from ``result.grasps``) to
            resample them.
        dtype: computation dtype (default the grasps'; float32 is the fast choice).
        candidates: trajectory poses (the start among them) scored on validation perturbations to pick the
            one returned (default 4; 1 returns the best by the run's own objective, with no extra scoring).
        validation_perturbations: draws of that validation scoring (default 200: a grasp's candidates differ by
            less than a 20-draw estimate's noise, and one failing draw in ``N`` costs ``1 / N`` of ``q_w``, more
            than their work differs, so fewer draws return more poses worse than the start).
        resample_every: draw fresh perturbations every this many steps (default 0: fixed for the run, as the
            objective's smoothing assumes; at a resampling step the evaluated pose becomes the base, as
            shortfalls on different draws do not compare).
        chunk_size: grasps per compiled step (default 64); larger batches run as several chunks a step, since
            the gradient of many grasps × perturbations at once needs many GB.
        rescore: score the starting and refined grasps with `scoring.score` on fresh perturbations (``seed``'s
            scoring stream, which the optimiser never sees) and return them as ``before`` and ``after``.
        progress: show a progress bar (default: when there is more than one step).
        time_budget: stop stepping once this many seconds (wall time, the first step's compilation included)
            have gone into the steps, after at most ``steps`` (default None: all ``steps``); the selection and
            re-scoring come after it. ``RefineResult.objective`` then has a row per step taken, plus the start.
        **options: the objective's settings, as for `refinement_problem` (``num_perturbations``,
            ``objective``, ``exploration``, ``friction``, ``solver_options``, …).

    Returns:
        `RefineResult`: refined grasps, the objective's trajectory per grasp, and the re-scored qualities.
    """
    if steps < 0:
        raise JaxworkError(f"steps must be non-negative, got {steps}.")
    if time_budget is not None and not time_budget >= 0:
        raise JaxworkError(f"time_budget must be a non-negative number of seconds, got {time_budget}.")
    if validation_perturbations < 1:
        raise JaxworkError(f"validation_perturbations must be at least 1, got {validation_perturbations}.")
    if candidates < 1 or resample_every < 0 or chunk_size < 1:
        raise JaxworkError(f"candidates and chunk_size must be at least 1 and resample_every non-negative, got "
                           f"{candidates}, {chunk_size} and {resample_every}.")
    grasps = as_grasp_batch(grasps, dtype)
    problem = refinement_problem(obj, task, dtype=grasps.width.dtype, seed=seed, **options)
    optimizer = optimizer or default_optimizer(steps, learning_rate)

    path, times = _run(problem, grasps, optimizer, steps, seed, resample_every, chunk_size, progress, time_budget)
    passed = _host_checks(problem, path)
    chosen = _select(problem, path, passed, candidates, seed, validation_perturbations)
    n = grasps.width.shape[0]
    pick = lambda x: x[chosen, np.arange(n)]  # noqa: E731
    refined = Grasp(jaxlie.SE3(jnp.asarray(pick(path.poses), problem.dtype)),
                    jnp.asarray(pick(path.widths), problem.dtype))
    before = after = None
    if rescore:
        before, after = (score(obj, g, problem.task, seed=seed, **problem.score_options) for g in (grasps, refined))
    return RefineResult(
        grasps=refined, initial=grasps, objective=1.0 - path.shortfall.astype(np.float64),
        trajectory=jnp.asarray(path.poses), widths=jnp.asarray(path.widths), accepted=jnp.asarray(path.accepted),
        resisted=jnp.asarray(path.resisted), collision_free=jnp.asarray(passed), chosen_step=jnp.asarray(chosen),
        before=before, after=after, step_s=np.float64(np.median(times[1:]) if len(times) > 1 else np.nan),
        compile_s=np.float64(times[0] if times else np.nan), task_name=problem.task.name)


def initial_state(problem: RefinementProblem, grasps: Grasp, optimizer) -> RefineState:
    """The state before the first step: every grasp its own base, the room between its pads and the object
    measured at the start."""
    n, dtype = grasps.width.shape[0], problem.dtype
    approach0 = grasps.axes[:, :, 2]
    deltas = jnp.zeros((n, 6), dtype)
    # Each grasp keeps the room it started with between its pads and the object (the sampler measures it on
    # the grasp axis, the pads touch first where the object bulges): the opening changes only with the object.
    physical, extent = physical_batch(grasps, approach0, problem.setup, config=problem.config)
    margin = jnp.where(physical, jnp.maximum(grasps.width - extent, 2 * MIN_CLEARANCE), 2 * CLEARANCE)
    return RefineState(grasps=grasps, base=grasps, base_shortfall=jnp.full((n,), jnp.inf, dtype),
                       base_update=deltas, trust=jnp.ones((n,), dtype), taken=jnp.ones((n,), dtype),
                       opt_state=jax.vmap(optimizer.init)(deltas), approach0=approach0,
                       margin=margin.astype(dtype), noise=deltas, step=jnp.zeros((), jnp.int32))


def _run(problem: RefinementProblem, grasps: Grasp, optimizer, steps, seed, resample_every, chunk_size, progress,
         time_budget=None):
    """The step loop: every evaluated pose and its diagnostics as a `Trajectory`, and each step's wall time;
    it stops early once the steps have taken ``time_budget`` seconds."""
    n, dtype = grasps.width.shape[0], problem.dtype
    state = initial_state(problem, grasps, optimizer)
    explore_key = jax.random.fold_in(jax.random.key(seed), _EXPLORE_STREAM)
    explore_std = problem.exploration * jnp.asarray([EXPLORATION_STD[0] / TRANSLATION_UNIT] * 3
                                                    + [EXPLORATION_STD[1] / ROTATION_UNIT] * 3, dtype)
    noise_schedule = optax.cosine_decay_schedule(1.0, max(steps, 1), alpha=0.1)
    resample_key = jax.random.fold_in(jax.random.key(seed), _NOISE_STREAM)

    def step(state, problem):
        return map_in_chunks(lambda part: _step(part, problem.setup, optimizer=optimizer, config=problem.config),
                             state, n, chunk_size)

    history, times = [], []
    bar = tqdm(range(steps), desc=f"refining {n} grasps", unit="step", leave=False,
               disable=(progress is False) or (progress is None and steps <= 1))
    for k in bar:
        if time_budget is not None and sum(times) >= time_budget:
            break
        if resample_every and k and k % resample_every == 0:  # fresh draws: a stochastic gradient
            problem = problem.resampled(jax.random.fold_in(resample_key, k))
            # Shortfalls on other draws do not compare: every evaluated pose becomes the base.
            state = state._replace(base_shortfall=jnp.full((n,), jnp.inf, dtype))
        if problem.config.explore:
            noise = jax.random.normal(jax.random.fold_in(explore_key, k), (n, 6), dtype) * explore_std
            state = state._replace(noise=(noise * noise_schedule(k)).astype(dtype))
        start = time.perf_counter()
        new_state, info = step(state, problem)
        jax.block_until_ready(info)
        times.append(time.perf_counter() - start)
        history.append((state.grasps, info))
        state = new_state
        bar.set_postfix(best=f"{1 - float(jnp.mean(new_state.base_shortfall)):.5f}",
                        improved=f"{float(jnp.mean(info['improved'])):.2f}")
    bar.close()
    # The last proposals are evaluated by the step itself (its new state is dropped): one compiled program
    # for the whole run instead of a second, forward-only one.
    _, final = step(state, problem)

    def rows(field, last):
        return np.stack([np.asarray(i[field]) for _, i in history] + [np.asarray(last)])

    accepted = (np.stack([np.asarray(i["improved"]) for _, i in history[1:]]
                         + [np.asarray(final["shortfall"]) < np.asarray(state.base_shortfall)])
                if history else np.zeros((0, n), bool))
    path = Trajectory(
        poses=np.stack([np.asarray(g.T_object_gripper.wxyz_xyz) for g, _ in history]
                       + [np.asarray(state.grasps.T_object_gripper.wxyz_xyz)]),
        widths=np.stack([np.asarray(g.width) for g, _ in history] + [np.asarray(state.grasps.width)]),
        shortfall=rows("shortfall", final["shortfall"]), resisted=rows("resisted", final["resisted"]),
        accepted=accepted)
    return path, times


def _host_checks(problem: RefinementProblem, path: Trajectory) -> np.ndarray:
    """`sampling.check_grasps` at every pose of the trajectory, ``(S + 1, n)``: proposals passed them when
    proposed; the start passes if it was sampled (a given start may not, and is then returned only if nothing
    else qualifies)."""
    dtype = jnp.float64 if problem.dtype == jnp.float64 else jnp.float32
    matrices = np.asarray(jaxlie.SE3(jnp.asarray(path.poses.reshape(-1, 7), dtype)).as_matrix(), np.float64)
    return check_grasps(problem.obj.mesh, problem.setup.model.gripper, matrices,
                        path.widths.reshape(-1)).passed.reshape(path.widths.shape)


def _select(problem: RefinementProblem, path: Trajectory, passed, candidates: int, seed: int,
            validation_perturbations: int) -> np.ndarray:
    """Which trajectory pose each grasp returns, ``(n,)``.

    Candidates: the start (returned if nothing else qualifies, even if it fails the host checks) and the
    ``candidates − 1`` distinct poses with the least shortfall on the run's perturbations among those that pass
    `sampling.check_grasps`. The winner is the best by ``q_w`` on ``validation_perturbations`` draws (a stream of
    ``seed`` that neither the optimiser nor the re-scoring sees; ties keep the start), so that a pose that only
    suits the run's fixed draws is not returned. ``candidates = 1``: the best passing pose by the run's
    shortfall, or the start.
    """
    poses, shortfall = path.poses, path.shortfall
    n = shortfall.shape[1]
    picks = np.zeros((max(candidates, 1), n), np.int64)  # unfilled slots repeat the start
    for i in range(n):
        order = np.argsort(np.where(passed[:, i], shortfall[:, i], np.inf), kind="stable")
        # With validation the start holds slot 0; alone, the start competes on the run's shortfall like the rest.
        seen, slot = ({poses[0, i].tobytes()}, 1) if candidates > 1 else (set(), 0)
        for row in order:
            if slot == len(picks) or not passed[row, i] or not np.isfinite(shortfall[row, i]):
                break
            key = poses[row, i].tobytes()
            if key not in seen:
                seen.add(key)
                picks[slot, i] = row
                slot += 1
    if candidates <= 1:
        return picks[0]
    validation = int(jax.random.randint(jax.random.fold_in(jax.random.key(seed), _VALIDATION_STREAM), (), 0,
                                        2**31 - 1))

    # Every candidate of every grasp in one scoring call, on more draws than the run's (`refine`'s
    # validation_perturbations): the candidates differ by less than a 20-draw estimate's noise.
    columns = np.tile(np.arange(n), len(picks))
    rows = picks.reshape(-1)
    grasps = Grasp(jaxlie.SE3(jnp.asarray(poses[rows, columns], problem.dtype)),
                   jnp.asarray(path.widths[rows, columns], problem.dtype))
    options = {**problem.score_options, "num_perturbations": validation_perturbations}
    q = np.asarray(score(problem.obj, grasps, problem.task, seed=validation, **options).q_w, np.float64)
    q = np.nan_to_num(q.reshape(len(picks), n), nan=-np.inf)
    return picks[np.argmax(q, axis=0), np.arange(n)]  # the first maximum: the start on ties


def refinement_objective(obj, grasps: Grasp, task: Task | str = "lift", *, num_perturbations: int = 4,
                         dtype=None, **options):
    """The objective `refine` climbs, as a function ``f(deltas: (n, 6)) -> (n,)`` of the scaled twists at
    ``grasps`` (units `TRANSLATION_UNIT`, `ROTATION_UNIT`): for inspection, plotting and gradient checks.
    ``options`` as for `refinement_problem`, except ``num_perturbations`` (default 4 here, for cheap checks);
    the likelihood-ratio term is left out (its value is 0; it only shapes `refine`'s gradient)."""
    grasps = as_grasp_batch(grasps, dtype)
    options = {"max_approach_change": math.pi, **options, "likelihood_ratio": False}
    problem = refinement_problem(obj, task, dtype=grasps.width.dtype, num_perturbations=num_perturbations,
                                 **options)

    def f(deltas):
        return 1.0 - batch_shortfall(jnp.asarray(deltas, problem.dtype), grasps, problem.setup, problem.config)[1][0]

    return f
