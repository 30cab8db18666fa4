"""Work and grasp quality (Xu et al. 2020, "Metrics", Eq. 2–3).

For one grasp, ``K`` pose perturbations ``k`` and ``T`` task poses ``t``, the minimal-force solver gives the
jaw forces ``F_{k,t,j}`` and whether the disturbance is resisted, ``r_{k,t}``. With the object stiffness
``s_j`` at each jaw's centre of pressure:

- work (Eq. 2): ``W = Σ_j F_j (F_j / s_j + ε)``; ``ε`` (m) keeps rigid contacts (``s → ∞``) counting as
  minimal force, so the metric applies to rigid objects and rigid parts;
- grasp reliability ``q_r = (1/K) Σ_k r_k``;
- minimal force ``q_f = (1/K) Σ_k r_k (1 − F_k / F_max)`` with ``F_k = Σ_j F_{k,j}`` and ``F_max = N ·
  gripper.max_force``, the largest total grip the ``N`` jaws can apply (so ``q_f ∈ [0, 1]``);
- minimal work (Eq. 3) ``q_w = (1/K) Σ_k r_k max(0, 1 − W_k / W_max)``. The paper's ``W_max`` is "the product
  of the maximal grasp force and the object's deformation of collected data": here ``W_max = F_max (d_max +
  ε)`` with ``d_max = F_c / min_j s_j`` the largest deformation in the stiffness data, measured closing the
  gripper with ``F_c`` (20 N for the published maps). For a rigid object ``d_max ≈ 0`` and ``q_w = q_f``.
  A grasp that needs more work than ``W_max`` scores 0 for that perturbation (the clip; it never binds in
  the paper's regime, where ``W ≪ W_max``).

The paper's robot could squeeze no lighter than 20 N, "much larger than the planned force", which "causes large
object deformations and false positives" (Discussion). The **applied-force work** (``QualitySpec(forces="applied")`` in
`scoring.score`) measures what the object then feels: each jaw presses with ``F_a = max(F_min, F_j)``, the
gripper's least force or the minimal force, whichever is larger, and ``W_a = Σ_j F_a (F_a / s_j + ε)``; ``q_w``
is then taken over ``W_a``.

The paper's ``W_max`` makes the softest measured point of every object the edge of failure, so ``W / W_max`` is
relative to each object's own map and says nothing of how far a squeeze is from crushing *this* object. The
**squeeze normalisation** (``QualitySpec(normalization="squeeze")``) compares the work with the work of flattening
the object between the jaws instead: the squeeze fraction ``δ_k = W_k / (F̄_k L_k)``, with ``F̄_k`` the jaws'
mean force and ``L_k`` the distance between their centres of pressure, is (for equal jaw forces) the part of
the object's width the jaws press away, ``Σ_j (F_j / s_j + ε) / L``. The quality is then
``q_w = (1/K) Σ_k r_k exp(−δ_k / δ_0)``: the chance of holding times a wall that survives a squeeze of ``δ``
with an exponential tolerance ``δ_0`` (`SQUEEZE_SCALE`), a number in ``[0, 1]`` on the same scale as ``q_r``
for every object.

A perturbation that cannot resist the disturbance contributes 0 to all three. A task with several poses takes
the lowest quality over its poses (the paper, "Simulation results"). Everything here is per grasp, batched
with ``vmap``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .errors import JaxworkError

DEFAULT_EPSILON = 1e-4
"""``ε`` (m) in ``W = Σ F (F / s + ε)``: 0.1 mm, below the displacement of a soft contact at 1 N (~0.4–2 mm on
the paper's cup) and far above that of a rigid one (< 1 µm at 1e6 N/m)."""

ACQUISITION_FORCE = 20.0
"""``F_c`` (N): the closing force of the stiffness measurements (the published maps: a Robotiq 2F-85 at 20 N)."""


SQUEEZE_SCALE = 0.1
"""``δ_0`` of the squeeze normalisation: a squeeze of a tenth of the object's width costs a factor ``1/e``. Fixed,
not fitted per object; on the oracle's 20 N arm the balanced accuracy of ``q_w`` so normalised changes little
for ``δ_0`` from 0.02 to 0.2 (`jaxwork.evaluate`'s ``q_w_squeeze``)."""


@dataclasses.dataclass(frozen=True)
class Normalization:
    """The scales of ``q_f`` and ``q_w`` for one object and gripper (plain floats on the host, arrays when traced;
    a pytree).

    Attributes:
        max_total_force: ``F_max = N · gripper.max_force`` (N).
        max_work: ``W_max = F_max (d_max + ε)`` (J).
        max_deformation: ``d_max = F_c / min s`` (m), the largest deformation in the stiffness data.
        epsilon: ``ε`` (m).
    """

    max_total_force: float
    max_work: float
    max_deformation: float
    epsilon: float

    @staticmethod
    def for_object(stiffness_values, max_force: float, num_contacts: int = 2, epsilon: float = DEFAULT_EPSILON,
                   acquisition_force: float = ACQUISITION_FORCE) -> Normalization:
        """From the measured stiffness values ``(S,)`` (N/m) of a map and the per-jaw ``max_force`` (N)."""
        values = np.asarray(stiffness_values, dtype=np.float64)
        if values.size == 0 or not np.all(values > 0):
            raise JaxworkError("The stiffness map must hold positive values to normalise the work.")
        if not (np.isfinite(epsilon) and epsilon >= 0):
            raise JaxworkError(f"epsilon must be a non-negative length (m), got {epsilon}.")
        if not (np.isfinite(acquisition_force) and acquisition_force > 0):
            raise JaxworkError(f"The acquisition force must be positive (N), got {acquisition_force}.")
        total = num_contacts * float(max_force)
        d_max = acquisition_force / float(values.min())
        return Normalization(total, total * (d_max + epsilon), d_max, float(epsilon))

    def astype(self, dtype) -> Normalization:
        """The same scales as ``dtype`` arrays (for a compiled step, where they are data, not constants)."""
        return jax.tree.map(lambda x: jnp.asarray(x, dtype), self)


jax.tree_util.register_dataclass(Normalization, data_fields=[f.name for f in dataclasses.fields(Normalization)],
                                 meta_fields=[])


# ---------------------------------------------------------------------------------------------------------
# Which work, normalised how: the quality spec. A new variant of q_w is one entry of `WORK_COSTS` (and, for new
# forces, of `WORK_FORCES`); the command line, refinement and evaluation take their choices from here.


def max_work_cost(work_done: jax.Array, squeeze: jax.Array, norm: Normalization, spec: QualitySpec) -> jax.Array:
    """The paper's (Eq. 3): ``W / W_max``."""
    return work_done / norm.max_work


def squeeze_cost(work_done: jax.Array, squeeze: jax.Array, norm: Normalization, spec: QualitySpec) -> jax.Array:
    """The squeeze normalisation: ``1 − exp(−δ / δ_0)`` (as ``expm1``, so that small costs keep their digits)."""
    return -jnp.expm1(-squeeze / spec.squeeze_scale)


def squeeze_ratio_cost(work_done: jax.Array, squeeze: jax.Array, norm: Normalization, spec: QualitySpec) -> jax.Array:
    """The squeeze ratio: ``δ / (δ + δ_0)``, so ``1 − c = 1 / (1 + δ / δ_0)``: the same order in ``δ`` as
    `squeeze_cost` at one perturbation, but a squeeze of most of the width still leaves a readable value
    (``δ = 0.9`` gives 0.1, where ``exp(−δ / δ_0)`` gives 1e-4)."""
    return squeeze / (squeeze + spec.squeeze_scale)


WORK_COSTS = {"max_work": max_work_cost, "squeeze": squeeze_cost, "squeeze_ratio": squeeze_ratio_cost}
"""Normalisation name → the per-perturbation cost ``c`` of the work, ``q_w = (1/K) Σ_k r_k max(0, 1 − c_k)``; each
function takes the work ``W`` (J), the squeeze fraction ``δ`` (`squeeze_fraction`), the `Normalization` and the
`QualitySpec`, all ``(*,)`` but the last two."""

WORK_NORMALIZATIONS = tuple(WORK_COSTS)
"""How ``q_w`` scales the work: by the paper's ``W_max`` (``1 − W / W_max``) or by the squeeze fraction
(``exp(−δ / δ_0)`` or ``1 / (1 + δ / δ_0)``)."""

WORK_FORCES = ("minimal", "applied")
"""Whose work ``W`` is: the minimal forces' (the paper's Eq. 2) or the forces the jaws apply (`applied_forces`)."""


@dataclasses.dataclass(frozen=True)
class QualitySpec:
    """Which minimal work ``q_w`` measures (hashable; a static setting of every compiled step).

    Attributes:
        forces: whose work: ``"minimal"`` (the paper: the minimal grasp forces) or ``"applied"`` (each jaw at
            least the gripper's least force, `applied_forces`), one of `WORK_FORCES`.
        normalization: ``"max_work"`` (the paper's ``1 − W / W_max``), ``"squeeze"`` (``exp(−δ / δ_0)``) or
            ``"squeeze_ratio"`` (``1 / (1 + δ / δ_0)``), one of `WORK_NORMALIZATIONS` (`WORK_COSTS`).
        exact: minimise the work itself (`solver.solve_min_work`, a second convex solve per problem) instead of
            taking the work of the minimal forces; with ``forces="minimal"`` only. ``q_f`` is that of the
            minimal force either way.
        squeeze_scale: ``δ_0`` of the squeeze normalisation (default `SQUEEZE_SCALE`).

    ``QualitySpec()`` is the paper's ``q_w``; `QUALITY_VARIANTS` names the others by their column names.
    """

    forces: str = "minimal"
    normalization: str = "max_work"
    exact: bool = False
    squeeze_scale: float = SQUEEZE_SCALE

    def __post_init__(self):
        if self.forces not in WORK_FORCES:
            raise JaxworkError(f"Unknown work forces {self.forces!r}; choose one of {', '.join(WORK_FORCES)}.")
        if self.normalization not in WORK_COSTS:
            raise JaxworkError(f"Unknown work normalisation {self.normalization!r}; choose one of "
                               f"{', '.join(WORK_NORMALIZATIONS)}.")
        if self.exact and self.forces != "minimal":
            raise JaxworkError("The exact minimal work is that of the minimal forces (forces='minimal').")
        if not (np.isfinite(self.squeeze_scale) and self.squeeze_scale > 0):
            raise JaxworkError(f"The squeeze scale must be a positive fraction of the width, got {self.squeeze_scale}.")

    @property
    def name(self) -> str:
        """The column name of this ``q_w``: ``"q_w"`` for the paper's, else the key in `QUALITY_VARIANTS` or a
        name built from every field (``"q_w_minimal_squeeze"``)."""
        for name, spec in QUALITY_VARIANTS.items():
            if spec == self:
                return name
        parts = (["exact"] if self.exact else []) + [self.forces, self.normalization]
        if self.squeeze_scale != SQUEEZE_SCALE:
            parts.append(f"{self.squeeze_scale:g}")
        return "_".join(["q_w", *parts])

    def cost(self, work_done: jax.Array, squeeze: jax.Array, norm: Normalization) -> jax.Array:
        """The per-perturbation cost ``c`` (`WORK_COSTS`) of work ``W`` with squeeze fraction ``δ``, ``(*,)``."""
        return WORK_COSTS[self.normalization](work_done, squeeze, norm, self)

    def work_forces(self, forces: jax.Array, least_force: jax.Array) -> jax.Array:
        """The jaw forces ``(*, N)`` whose work counts: ``forces`` or `applied_forces` of them."""
        return applied_forces(forces, least_force) if self.forces == "applied" else forces


QUALITY_VARIANTS = {
    "q_w": QualitySpec(),
    "q_w_applied": QualitySpec(forces="applied"),
    "q_w_squeeze": QualitySpec(forces="applied", normalization="squeeze"),
    "q_w_squeeze_ratio": QualitySpec(forces="applied", normalization="squeeze_ratio"),
    "q_w_exact": QualitySpec(exact=True),
}
"""The named kinds of ``q_w``: the paper's; over the applied forces' work (``W_a``); that work with the squeeze
normalisation, exponential or as a ratio; the exact minimal work (`solver.solve_min_work`)."""


def work(forces: jax.Array, compliance: jax.Array, epsilon: float | jax.Array = DEFAULT_EPSILON) -> jax.Array:
    """``W = Σ_j F_j (F_j / s_j + ε)`` (J) over the last axis: ``forces (*, N)`` (N) and the compliance
    ``1 / s_j`` ``(*, N)`` (m/N; 0 for a rigid contact, so no division by a huge stiffness)."""
    return jnp.sum(forces * (forces * compliance + epsilon), axis=-1)


def squeeze_fraction(work_done: jax.Array, forces: jax.Array, separation: jax.Array) -> jax.Array:
    """``δ = W / (F̄ L)`` ``(*,)``: the work ``(*,)`` (J) over the jaws' mean force ``F̄`` (of ``forces (*, N)``,
    N) times the distance ``L`` ``(*,)`` (m) between their centres of pressure; for equal jaw forces the part
    of the width the jaws press away. 0 where no force presses or the centres coincide (``F̄ L = 0``), with zero
    gradients there rather than NaN. (A jaw that meets nothing still has a centre, on its pad, so ``L > 0``
    there; such a perturbation does not resist, and its ``δ`` never counts.)"""
    scale = jnp.mean(forces, axis=-1) * separation
    tiny = jnp.finfo(work_done.dtype).tiny
    pressing = scale > 1e6 * tiny
    return jnp.where(pressing, work_done / jnp.where(pressing, scale, 1.0), 0.0)


def applied_forces(forces: jax.Array, least_force: float | jax.Array) -> jax.Array:
    """``F_a = max(F_min, F_j)`` ``(*, N)``: what each jaw presses with when the gripper cannot squeeze below its
    least force ``F_min`` (N; `gripper.ParallelJawGripper.min_force`, 20 N for the 2F-85)."""
    return jnp.maximum(forces, least_force)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Qualities:
    """Qualities of one grasp (batch axes ``*`` in front when vmapped).

    Attributes:
        q_r, q_f, q_w: grasp reliability, minimal force, minimal work: the lowest over task poses, ``(*,)``.
        pose_q_r, pose_q_f, pose_q_w: the same at each task pose, ``(*, T)``.
        resisted_fraction: fraction of all perturbation–pose pairs resisted, ``(*,)``.
        expected_force, expected_work: mean total force (N) and work (J) over the resisted pairs;
            ``F_max`` and ``W_max`` where none is resisted, ``(*,)``.
    """

    q_r: jax.Array
    q_f: jax.Array
    q_w: jax.Array
    pose_q_r: jax.Array
    pose_q_f: jax.Array
    pose_q_w: jax.Array
    resisted_fraction: jax.Array
    expected_force: jax.Array
    expected_work: jax.Array


def grasp_qualities(total_force: jax.Array, work_done: jax.Array, resisted: jax.Array, norm: Normalization,
                    squeeze: jax.Array | None = None, spec: QualitySpec = QualitySpec()) -> Qualities:
    """Qualities from one grasp's outcomes under ``K`` perturbations at ``T`` poses: ``total_force (K, T)``
    (N), ``work_done (K, T)`` (J), ``resisted (K, T)`` bool, and the squeeze fractions ``squeeze (K, T)``
    (`squeeze_fraction`; needed by the squeeze normalisation), with ``q_w`` as ``spec`` says (`QualitySpec`)."""
    if total_force.ndim != 2:
        raise ValueError(f"grasp_qualities takes one grasp's (K, T) outcomes, got {total_force.shape} (vmap).")
    if squeeze is None:
        if spec.normalization != "max_work":
            raise ValueError("The squeeze normalisation needs the squeeze fractions (K, T).")
        squeeze = jnp.zeros_like(work_done)
    r = resisted.astype(total_force.dtype)
    f_k = r * (1.0 - total_force / norm.max_total_force)
    w_k = r * jnp.maximum(0.0, 1.0 - spec.cost(work_done, squeeze, norm))
    pose_r, pose_f, pose_w = (jnp.mean(q, axis=0) for q in (r, f_k, w_k))
    count = jnp.sum(r)
    any_held = count > 0
    per_held = 1.0 / jnp.where(any_held, count, 1.0)
    expected_force = jnp.where(any_held, jnp.sum(r * total_force) * per_held, norm.max_total_force)
    expected_work = jnp.where(any_held, jnp.sum(r * work_done) * per_held, norm.max_work)
    return Qualities(
        q_r=jnp.min(pose_r), q_f=jnp.min(pose_f), q_w=jnp.min(pose_w),
        pose_q_r=pose_r, pose_q_f=pose_f, pose_q_w=pose_w,
        resisted_fraction=jnp.mean(r),
        expected_force=expected_force.astype(total_force.dtype),
        expected_work=expected_work.astype(total_force.dtype),
    )
