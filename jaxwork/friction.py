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

from ._numerics import safe_normalize
from .contact import ContactPatch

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
        s = self.directions[:, None, :]
        arm = relative_points[None, :, :] - self.offsets[:, None, :]
        phi = self.pitch_angles[:, None, None]
        return jnp.sin(phi) * s + jnp.cos(phi) * jnp.cross(s, arm)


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


def friction_wrenches(patch: ContactPatch, twists: ScrewTwists, friction: float | jax.Array = 0.5) -> jax.Array:
    """Friction wrenches ``(T, 6)`` of one patch (unit normal force), scaled: ``(force, torque / L)``.

    Torques are about the pressure centre; multiply the last three entries by `patch_length` for N·m.
    """
    c = patch.center_of_pressure
    length = patch_length(patch)
    arm = (patch.points - c) / length  # (P, 3), unit-free
    u = twists.velocities(arm)  # (T, P, 3)
    n = patch.normals
    u_t = u - jnp.sum(u * n, axis=-1, keepdims=True) * n
    direction, _ = safe_normalize(u_t)  # zero at the instantaneous centre: friction is set-valued there
    f = -friction * patch.weights[None, :, None] * direction
    force = jnp.sum(f, axis=1)
    torque = jnp.sum(jnp.cross(arm[None], f), axis=1)
    return jnp.concatenate([force, torque], axis=-1)
