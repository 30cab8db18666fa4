"""Sample, then refine: the grasp search users run, with refinement as the polish on the best of a sampled pool.

`search` samples a pool of antipodal grasps, scores it (`scoring.score`), takes its best ``top`` grasps and refines
them (`refinement.refine`) for at most ``steps`` steps or until a wall-time budget is spent, and returns the best
grasp found, with when each stage ended, so that a caller can weigh what each second bought. By default it climbs
the applied-force work (``objective="applied_work"``: the jaws squeeze at least the gripper's least force, so the
work varies with where the pads sit on the stiffness map, and it predicts the simulated oracle best, issue 24);
``objective="work"`` climbs the paper's ``q_w``, whose top grasps differ by ``W / W_max ~ 1e-5``.

Qualities are the paper's ``q_w`` over the objective's work (``score(..., work_forces="applied")`` for the
applied-force work), on ``seed``'s scoring perturbations for the pool and for the refined grasps alike.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from .errors import JaxworkError
from .gripper import Grasp
from .refinement import RefineResult, refine
from .sampling import sample_grasps
from .scoring import DEFAULT_PERTURBATIONS, Scores, score
from .tasks import Task


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Outcome of `search` (host-side; qualities float64 numpy).

    Attributes:
        best: the best grasp found, a batched `Grasp` of one, ``(1,)``.
        best_quality: its quality ``q_w`` (over the objective's work), ``()``.
        best_from: ``"pool"`` (a sampled grasp that refinement did not beat) or ``"refined"``.
        pool: `scoring.Scores` of the sampled pool, ``(P,)``.
        top: indices of the refined grasps in the pool, best first, ``(k,)``.
        refinement: the `refinement.RefineResult` of those grasps (``None`` when ``top=0`` or ``steps=0``).
        pool_best_quality: the pool's best quality, ``()``: what sampling alone found.
        sample_s, score_s, refine_s: wall time of sampling, scoring the pool and refining (its steps, selection and
            re-scoring), s.
        steps_taken: refinement steps taken (fewer than asked when the budget ran out).
    """

    best: Grasp
    best_quality: float
    best_from: str
    pool: Scores
    top: np.ndarray
    refinement: RefineResult | None
    pool_best_quality: float
    sample_s: float
    score_s: float
    refine_s: float
    steps_taken: int

    @property
    def total_s(self) -> float:
        """Wall time of the whole search (s)."""
        return self.sample_s + self.score_s + self.refine_s

    @property
    def refined_quality(self) -> np.ndarray:
        """Quality of each refined grasp, ``(k,)`` (empty without refinement)."""
        if self.refinement is None:
            return np.zeros(0)
        return np.asarray(self.refinement.after.q_w, np.float64)


def _timed(fn, *args, **kwargs):
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    jax.block_until_ready(jax.tree.leaves(out))
    return out, time.perf_counter() - start


def search(obj, task: Task | str = "lift", *, pool: int = 1024, top: int = 8, steps: int = 30,
           time_budget: float | None = None, objective: str = "applied_work",
           num_perturbations: int = DEFAULT_PERTURBATIONS, friction: float = 0.5, seed: int = 0, dtype=None,
           progress: bool | None = None, **refine_options) -> SearchResult:
    """Sample ``pool`` grasps on ``obj``, score them for ``task``, refine the best ``top`` and return the best found.

    Args:
        obj: an `objects.ObjectModel`.
        task: a `tasks.Task` or its name.
        pool: antipodal grasps to sample and score (default 1,024; `sampling.sample_grasps`, ``seed``).
        top: how many of the pool's best to refine (default 8; 0: sampling alone).
        steps: at most this many refinement steps (default 30).
        time_budget: wall seconds for the whole search (default None: no limit); refinement stops stepping when
            sampling, scoring and its steps have used it (its selection and re-scoring follow, a few per cent).
        objective: what to climb and rank by: ``"applied_work"`` (default) or any of `refinement.OBJECTIVES`.
        num_perturbations, friction, seed: as for `scoring.score` and `refinement.refine` (both use ``seed``'s
            scoring stream, so pool and refined grasps are scored on the same draws).
        dtype: computation dtype (default float32).
        progress: progress bars (default: on for long stages).
        **refine_options: passed to `refinement.refine` (``learning_rate``, ``exploration``, ``candidates``, …).
    """
    import jax.numpy as jnp

    if pool < 1 or top < 0 or steps < 0:
        raise JaxworkError(f"pool must be at least 1 and top and steps non-negative, got {pool}, {top} and {steps}.")
    if time_budget is not None and not time_budget > 0:
        raise JaxworkError(f"time_budget must be a positive number of seconds, got {time_budget}.")
    task = Task.named(task) if isinstance(task, str) else task
    dtype = jnp.float32 if dtype is None else dtype
    work_forces = "applied" if objective == "applied_work" else "minimal"
    grasps, sample_s = _timed(sample_grasps, obj, pool, seed=seed, friction=friction, dtype=dtype)
    scores, score_s = _timed(score, obj, grasps, task, num_perturbations=num_perturbations, friction=friction,
                             seed=seed, work_forces=work_forces, progress=progress)
    quality = np.nan_to_num(np.asarray(scores.q_w, np.float64), nan=-np.inf)
    order = np.argsort(-quality, kind="stable")[:min(top, quality.size)]
    pool_best = float(quality[order[0]]) if order.size else float(quality.max())
    best_index, best_quality, best_grasps, best_from = int(np.argmax(quality)), pool_best, grasps, "pool"
    refinement, refine_s, steps_taken = None, 0.0, 0
    if order.size and steps:
        remaining = None if time_budget is None else max(time_budget - sample_s - score_s, 0.0)
        chosen = jax.tree.map(lambda x: x[jnp.asarray(order)], grasps)
        refinement, refine_s = _timed(refine, obj, chosen, task, steps=steps, seed=seed, objective=objective,
                                      num_perturbations=num_perturbations, friction=friction, progress=progress,
                                      time_budget=remaining, **refine_options)
        steps_taken = int(np.asarray(refinement.objective).shape[0]) - 1
        after = np.nan_to_num(np.asarray(refinement.after.q_w, np.float64), nan=-np.inf)
        if after.max() > best_quality:
            best_index, best_quality, best_grasps, best_from = int(np.argmax(after)), float(after.max()), \
                refinement.grasps, "refined"
    best = jax.tree.map(lambda x: x[best_index:best_index + 1], best_grasps)
    return SearchResult(best=best, best_quality=best_quality, best_from=best_from, pool=scores, top=order,
                        refinement=refinement, pool_best_quality=pool_best, sample_s=sample_s, score_s=score_s,
                        refine_s=refine_s, steps_taken=steps_taken)
