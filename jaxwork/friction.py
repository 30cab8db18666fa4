"""Friction wrenches of an area contact for sampled body twists (Xu et al., T-RO 2019).

A body twist moves patch point ``r_j`` with velocity ``u_j = v + ω × (r_j − c)`` about the pressure
centre ``c``. Coulomb friction opposes its tangential part: ``f_j = −μ w_j û_t,j``. The sum over samples is
the friction wrench (force, torque about ``c``) for unit normal force; over many twists these wrenches trace
the limit surface.

Twists are screws written in units of the patch length ``L`` (`patch_length`), so one fixed twist set serves
every patch: axis direction ``ŝ``, axis offset ``q̃`` (from ``c``, in units of ``L``), pitch angle ``φ``,
giving ``u(r) = sin φ ŝ + cos φ ŝ × ((r − c)/L − q̃)``. ``φ = ±π/2`` is a pure translation, ``φ = 0`` with
``q̃ = 0`` a pure torsion about an axis through ``c``, and everything between is covered.
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ._numerics import compact_positions, eps
from .contact import ContactPatch

DEFAULT_FRICTION = 0.5
"""The Coulomb friction coefficient ``μ`` between the gripper's pads and the object when none is given: the
default of every function, command and manifest that takes a ``friction``, and of the simulator's shells. It
stands for rubber-like pads on a plastic wall, the usual value in grasp analysis (not a measured one)."""

MIN_PATCH_LENGTH = 1e-4  # m; keeps the torque scale positive for single-point patches


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ScrewTwists:
    """``T`` unit-free screw twists.

    Attributes:
        directions: unit screw axes ``ŝ``, ``(T, 3)``.
        offsets: axis offsets ``q̃`` from the pressure centre, in units of ``L``, ``(T, 3)``.
        pitch_angles: ``φ`` in ``[−π/2, π/2]``, ``(T,)``.
    """

    directions: jax.Array
    offsets: jax.Array
    pitch_angles: jax.Array

    def velocities(self, relative_points: jax.Array) -> jax.Array:
        """Point velocities ``(T, P, 3)`` for points ``(r − c)/L`` given as ``(P, 3)``."""
        return jnp.stack(_velocity_components(self, relative_points), axis=-1)


def _velocity_components(twists: ScrewTwists, arm: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``u = v + ω × a`` by component, each ``(T, P)``, for unit-free arms ``a`` ``(P, 3)``.

    The screw folds into a body twist per twist, ``ω = cos φ ŝ`` and ``v = sin φ ŝ − ω × q̃``, so the
    ``(T, P)`` work is one cross product. Separate x/y/z arrays rather than a ``(…, 3)``-minor layout: XLA
    then keeps the whole per-sample computation in one fused loop instead of materialising ``(T, P, 3)``.
    """
    omega = jnp.cos(twists.pitch_angles)[:, None] * twists.directions
    v = jnp.sin(twists.pitch_angles)[:, None] * twists.directions - jnp.cross(omega, twists.offsets)
    (vx, vy, vz), (wx, wy, wz) = (tuple(x[:, k, None] for k in range(3)) for x in (v, omega))
    ax, ay, az = (arm[None, :, k] for k in range(3))
    return vx + (wy * az - wz * ay), vy + (wz * ax - wx * az), vz + (wx * ay - wy * ax)


@jax.custom_jvp
def _sums_over_last_axis(terms: tuple[jax.Array, ...]) -> tuple[jax.Array, ...]:
    """``tuple(jnp.sum(t, -1) for t in terms)`` as one variadic reduction: one pass over the fused producers.

    Six separate sums make XLA CPU recompute (or materialise) the shared per-sample work once per sum.
    """
    def add(a, b):
        return tuple(x + y for x, y in zip(a, b, strict=True))

    zero = jnp.zeros((), terms[0].dtype)
    return tuple(jax.lax.reduce(terms, (zero,) * len(terms), add, (terms[0].ndim - 1,)))


@_sums_over_last_axis.defjvp
def _sums_over_last_axis_jvp(primals, tangents):
    # Plain sums for the tangents: transposable, and far cheaper in reverse mode than JAX's generic rule for
    # a variadic reduce (a log-depth tree).
    (terms,), (dterms,) = primals, tangents
    return _sums_over_last_axis(terms), tuple(jnp.sum(t, axis=-1) for t in dterms)


def _fibonacci_sphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    theta = np.pi * (1 + 5**0.5) * i
    rho = np.sqrt(1 - z**2)
    return np.stack([rho * np.cos(theta), rho * np.sin(theta), z], axis=-1)


@lru_cache(maxsize=16)
def _screw_twists_numpy(num: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    n_trans = n_rot = num // 4
    n_screw = num - n_trans - n_rot
    dirs = np.concatenate([_fibonacci_sphere(n_trans), _fibonacci_sphere(n_rot), _fibonacci_sphere(n_screw)])
    offsets = np.zeros((num, 3))
    perp = rng.normal(size=(n_screw, 3))
    s = dirs[-n_screw:]
    perp -= np.sum(perp * s, axis=1, keepdims=True) * s
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    offsets[-n_screw:] = perp * rng.uniform(0.0, 2.0, size=(n_screw, 1))
    pitch = np.concatenate([np.full(n_trans, np.pi / 2), np.zeros(n_rot),
                            rng.uniform(-np.pi / 2, np.pi / 2, size=n_screw)])
    return dirs, offsets, pitch


def sample_screw_twists(num: int = 128, seed: int = 0, dtype=jnp.float32) -> ScrewTwists:
    """A fixed, deterministic twist set: a quarter pure translations and a quarter pure torsions (directions
    on a Fibonacci sphere), half general screws (offsets up to ``2 L``, pitch angles uniform)."""
    if num < 8:
        from .errors import JaxworkError

        raise JaxworkError(f"At least 8 twists are needed to fit a limit surface, got {num}.")
    dirs, offsets, pitch = _screw_twists_numpy(int(num), int(seed))
    return ScrewTwists(jnp.asarray(dirs, dtype), jnp.asarray(offsets, dtype), jnp.asarray(pitch, dtype))


def patch_length(patch: ContactPatch) -> jax.Array:
    """Characteristic patch length ``L = sqrt(Σ w_j |r_j − c|² + L_min²)`` (m), the torque scale."""
    arm = patch.points - patch.center_of_pressure[..., None, :]
    return jnp.sqrt(jnp.sum(patch.weights * jnp.sum(arm**2, axis=-1), axis=-1) + MIN_PATCH_LENGTH**2)


def friction_wrenches(patch: ContactPatch, twists: ScrewTwists,
                      friction: float | jax.Array = DEFAULT_FRICTION) -> jax.Array:
    """Friction wrenches ``(T, 6)`` of one patch (unit normal force), scaled: ``(force, torque / L)``.

    Torques are about the pressure centre; multiply the last three entries by `patch_length` for N·m.
    """
    return _sample_wrenches(patch.points, patch.normals, patch.weights, patch.center_of_pressure,
                            patch_length(patch), twists, friction)


def _sample_wrenches(points, normals, weights, center, length, twists, friction) -> jax.Array:
    """`friction_wrenches` summed over the samples given, ``(S, 3)``, ``(S, 3)``, ``(S,)``, about ``center``
    ``(3,)`` with torque scale ``length`` ``()``: any subset that holds every sample in contact gives the same."""
    arm = (points - center) / length  # (S, 3), unit-free
    ux, uy, uz = _velocity_components(twists, arm)  # (T, S) each
    nx, ny, nz = (normals[None, :, k] for k in range(3))
    un = ux * nx + uy * ny + uz * nz
    tx, ty, tz = ux - un * nx, uy - un * ny, uz - un * nz  # tangential velocity
    # f = −μ w û_t; û_t = 0 (and its gradient 0) where |u_t| ≤ 10 eps, at the instantaneous centre, where
    # friction is set-valued. One rsqrt and one select per pair: a sqrt, a division and three selects made
    # this loop twice as slow on CPU.
    sq = tx * tx + ty * ty + tz * tz
    moving = sq > (10.0 * eps(sq.dtype)) ** 2
    inverse_speed = jax.lax.rsqrt(jnp.where(moving, sq, 1.0))
    scale = jnp.where(moving, (-friction * weights)[None, :] * inverse_speed, 0.0)
    fx, fy, fz = scale * tx, scale * ty, scale * tz
    ax, ay, az = (arm[None, :, k] for k in range(3))
    wrench = _sums_over_last_axis((fx, fy, fz, ay * fz - az * fy, az * fx - ax * fz, ax * fy - ay * fx))
    return jnp.stack(wrench, axis=-1)


SAMPLE_BUDGETS = (16, 32, 48, 64)
"""In-contact samples per patch that `batch_friction_wrenches` sizes its groups for (beyond the last: all)."""
GROUP_SIZE = 128  # patches per group in `batch_friction_wrenches`


def batch_friction_wrenches(patches: ContactPatch, twists: ScrewTwists, friction: float | jax.Array = DEFAULT_FRICTION,
                            group_size: int = GROUP_SIZE) -> jax.Array:
    """`friction_wrenches` of a flat batch of patches ``(N,)``, ``(N, T, 6)``: the same values and gradients,
    at the cost of the samples in contact rather than all ``P``.

    Samples out of contact carry no pressure (nor any gradient: their weights are zero by selection), so only
    those in contact need the ``T × P`` loop, on average a third of a pad. Patches are sorted by how many they
    have and taken in groups of ``group_size``; each group runs at the smallest of `SAMPLE_BUDGETS` (or ``P``)
    that holds its largest patch, its in-contact samples moved to the front. Exact for every patch. Meant for
    a whole batch under ``jit``, not under ``vmap`` (there every group would run every budget).
    """
    num, num_samples = patches.weights.shape
    lengths, centers = patch_length(patches), patches.center_of_pressure
    counts = jnp.sum(patches.mask, axis=-1)
    groups = -(-num // group_size)
    # Padding repeats the patch with the most samples, which is last in the order and needs no budget beyond it.
    order = jnp.argsort(counts)
    order = jnp.concatenate([order, jnp.full(groups * group_size - num, order[-1])]).reshape(groups, group_size)
    # Each patch's in-contact samples first, in order; slots past its count repeat a sample, with no weight.
    front, filled, _ = jax.vmap(lambda m: compact_positions(m, num_samples))(patches.mask)
    budgets = tuple(b for b in SAMPLE_BUDGETS if b < num_samples) + (num_samples,)

    def branch(budget):
        def run(index):
            samples = front[index, :budget]  # (G, budget)
            points, normals = (jnp.take_along_axis(x[index], samples[..., None], axis=1)
                               for x in (patches.points, patches.normals))
            weights = jnp.where(filled[index, :budget], jnp.take_along_axis(patches.weights[index], samples, 1), 0.0)
            return jax.vmap(lambda p, n, w, c, s: _sample_wrenches(p, n, w, c, s, twists, friction))(
                points, normals, weights, centers[index], lengths[index])
        return run

    branches = [branch(b) for b in budgets]

    def group(index):
        tier = jnp.searchsorted(jnp.asarray(budgets), jnp.max(counts[index]))
        return jax.lax.switch(tier, branches, index)

    wrenches = jax.lax.map(group, order).reshape(groups * group_size, *twists.pitch_angles.shape, 6)
    rank = jnp.zeros(num, jnp.int32).at[order.reshape(-1)[:num]].set(jnp.arange(num, dtype=jnp.int32))
    return wrenches[rank]
