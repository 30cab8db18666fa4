"""Sample, then refine: the grasp search users run, with refinement as the polish on the best of a sampled pool.

`search` samples a pool of antipodal grasps, scores it (`scoring.score`), takes its best ``top`` grasps and refines
them (`refinement.refine`) for at most ``steps`` steps or until a wall-time budget is spent, and returns the best
grasp found, with when each stage ended, so that a caller can weigh what each second bought. By default it climbs
the squeeze-normalised applied-force work (``objective="squeeze_work"``: the jaws squeeze at least the gripper's
least force, so the work varies with where the pads sit on the stiffness map, and ``q_w = mean r exp(−δ / δ_0)``
over the part of the width they press away has room to climb; it is the ``q_w`` that predicts the simulated
oracle best, issue 24); ``objective="applied_work"`` takes that work over the paper's ``W_max``;
``objective="work"`` climbs the paper's ``q_w``, whose top grasps differ by ``W / W_max ~ 1e-5``.

Qualities are ``q_w`` over the objective's work and normalisation (`refinement.objective_quality`), on ``seed``'s
scoring perturbations for the pool and for the refined grasps alike; the best is picked on more, fresh draws
(``final_perturbations``).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from .errors import JaxworkError
from .friction import DEFAULT_FRICTION
from .gripper import DEFAULT_PERTURBATIONS, Grasp
from .refinement import RefineResult, objective_quality, refine
from .sampling import no_grasp_fits, sample_grasps
from .scoring import Scores, score
from .tasks import Task

FINAL_STREAM = 4
"""The final re-scoring's draws: ``score(seed=...)`` with a seed drawn from ``fold_in(key(seed), FINAL_STREAM)``,
apart from the pool's and refinement's streams."""


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Outcome of `search` (host-side; qualities float64 numpy).

    Attributes:
        best: the best grasp found, a batched `Grasp` of one, ``(1,)``.
        best_quality: its quality ``q_w`` (over the objective's work) on the final draws, ``()``.
        best_from: ``"pool"`` (a sampled grasp) or ``"refined"``.
        pool: `scoring.Scores` of the sampled pool, ``(P,)``.
        top: indices of the pool's best ``top`` (those refined, when there was refinement), best first, ``(k,)``.
        refinement: the `refinement.RefineResult` of those grasps (``None`` without refinement).
        finalists: the candidates re-scored on the final draws: the pool's best ``finalists`` and the refined
            grasps, a batched `Grasp` ``(m,)``, with their final qualities ``final_quality`` ``(m,)`` and whether
            each is refined, ``final_refined`` ``(m,)``.
        pool_best_quality: the pool's best quality on the final draws, ``()``: what sampling alone found.
        sample_s, score_s, refine_s, final_s: wall time of sampling, scoring the pool, refining (its steps,
            selection and re-scoring) and the final re-scoring, s.
        steps_taken: refinement steps taken (fewer than asked when the budget ran out).
    """

    best: Grasp
    best_quality: float
    best_from: str
    pool: Scores
    top: np.ndarray
    refinement: RefineResult | None
    finalists: Grasp
    final_quality: np.ndarray
    final_refined: np.ndarray
    pool_best_quality: float
    sample_s: float
    score_s: float
    refine_s: float
    final_s: float
    steps_taken: int

    @property
    def total_s(self) -> float:
        """Wall time of the whole search (s)."""
        return self.sample_s + self.score_s + self.refine_s + self.final_s

    @property
    def refined_quality(self) -> np.ndarray:
        """Quality of each refined grasp on the seed's scoring draws (as the pool's), ``(k,)`` (empty without)."""
        if self.refinement is None:
            return np.zeros(0)
        return np.asarray(self.refinement.after.q_w, np.float64)


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    jax.block_until_ready(jax.tree.leaves(out))
    return out, time.perf_counter() - start


def search(obj, task: Task | str = "lift", *, pool: int = 1024, top: int = 8, steps: int = 30,
           time_budget: float | None = None, objective: str = "squeeze_work", finalists: int = 8,
           final_perturbations: int = 400, num_perturbations: int = DEFAULT_PERTURBATIONS,
           friction: float = DEFAULT_FRICTION, seed: int = 0, dtype=None, progress: bool | None = None,
           gripper=None, **refine_options) -> SearchResult:
    """Sample ``pool`` grasps on ``obj``, score them for ``task``, refine the best ``top`` and return the best found.

    The best is picked among the pool's best ``finalists`` and the refined grasps re-scored on
    ``final_perturbations`` fresh draws: among the top grasps the work differs by about 1e-3 of ``q_w``, while a
    grasp that fails on one draw in ``N`` loses ``1 / N``, so a 20-draw estimate cannot tell a robust grasp from a
    fragile one, and the best of many such estimates is the most inflated (the winner's curse). So the last choice
    is made on hundreds of draws (16 grasps × 400 draws, a small part of a default search).

    Args:
        obj: an `objects.ObjectModel`.
        task: a `tasks.Task` or its name.
        pool: antipodal grasps to sample and score (default 1,024; `sampling.sample_grasps`, ``seed``).
        top: how many of the pool's best to refine (default 8; 0: sampling alone).
        steps: at most this many refinement steps (default 30).
        time_budget: wall seconds for the whole search (default None: no limit); refinement stops stepping when
            sampling, scoring and its steps have used it (its selection and the final re-scoring follow).
        objective: what to climb: ``"squeeze_work"`` (default) or any of `refinement.OBJECTIVES`; grasps are ranked
            by the ``q_w`` of `refinement.objective_quality` (over the applied forces' work for the applied objectives,
            squeeze-normalised for ``"squeeze_work"``; over the minimal forces' work otherwise).
        finalists: how many of the pool's best join the refined grasps in the final re-scoring (default 8).
        final_perturbations: draws of the final re-scoring (default 400; `FINAL_STREAM`).
        num_perturbations, friction, seed: as for `scoring.score` and `refinement.refine` (both use ``seed``'s
            scoring stream, so pool and refined grasps are scored on the same draws).
        dtype: computation dtype (default float32).
        progress: progress bars (default: on for long stages).
        gripper: the `gripper.ParallelJawGripper` sampled, scored and refined with (default the 2F-85's).
        **refine_options: passed to `refinement.refine` (``learning_rate``, ``exploration``, ``candidates``, …).
    """
    import jax.numpy as jnp

    if pool < 1 or top < 0 or steps < 0 or finalists < 1 or final_perturbations < 1:
        raise JaxworkError(f"pool, finalists and final_perturbations must be at least 1 and top and steps "
                           f"non-negative, got {pool}, {finalists}, {final_perturbations}, {top} and {steps}.")
    if time_budget is not None and not time_budget > 0:
        raise JaxworkError(f"time_budget must be a positive number of seconds, got {time_budget}.")
    task = Task.named(task) if isinstance(task, str) else task
    dtype = jnp.float32 if dtype is None else dtype
    quality_options = dict(quality=objective_quality(objective))
    grasps, sample_s = _timed(sample_grasps, obj, pool, seed=seed, friction=friction, dtype=dtype, gripper=gripper)
    if grasps.width.shape[0] == 0:
        raise no_grasp_fits(obj.name)
    scores, score_s = _timed(score, obj, grasps, task, num_perturbations=num_perturbations, friction=friction,
                             seed=seed, progress=progress, gripper=gripper, **quality_options)
    quality = np.nan_to_num(np.asarray(scores.q_w, np.float64), nan=-np.inf)
    ranked = np.argsort(-quality, kind="stable")
    order = ranked[:min(top, quality.size)]
    refinement, refine_s, steps_taken = None, 0.0, 0
    candidates = [jax.tree.map(lambda x: x[jnp.asarray(ranked[:finalists])], grasps)]
    remaining = None if time_budget is None else max(time_budget - sample_s - score_s, 0.0)
    if order.size and steps and remaining != 0.0:
        chosen = jax.tree.map(lambda x: x[jnp.asarray(order)], grasps)
        refinement, refine_s = _timed(refine, obj, chosen, task, steps=steps, seed=seed, objective=objective,
                                      num_perturbations=num_perturbations, friction=friction, progress=progress,
                                      time_budget=remaining, gripper=gripper, **refine_options)
        steps_taken = int(np.asarray(refinement.objective).shape[0]) - 1
        candidates.append(refinement.grasps)
    final = jax.tree.map(lambda *xs: jnp.concatenate(xs), *candidates)
    is_refined = np.arange(final.width.shape[0]) >= candidates[0].width.shape[0]
    final_seed = int(jax.random.randint(jax.random.fold_in(jax.random.key(seed), FINAL_STREAM), (), 0, 2**31 - 1))
    final_scores, final_s = _timed(score, obj, final, task, num_perturbations=final_perturbations,
                                   friction=friction, seed=final_seed, progress=False, gripper=gripper,
                                   **quality_options)
    final_quality = np.nan_to_num(np.asarray(final_scores.q_w, np.float64), nan=-np.inf)
    best = int(np.argmax(final_quality))  # the first maximum: a pool grasp on ties
    return SearchResult(best=jax.tree.map(lambda x: x[best:best + 1], final), best_quality=float(final_quality[best]),
                        best_from="refined" if is_refined[best] else "pool", pool=scores, top=order,
                        refinement=refinement, finalists=final, final_quality=final_quality,
                        final_refined=is_refined, pool_best_quality=float(final_quality[~is_refined].max()),
                        sample_s=sample_s, score_s=score_s, refine_s=refine_s, final_s=final_s,
                        steps_taken=steps_taken)
