"""Parallel-jaw gripper parameters, grasp poses and SE(3) perturbations.

Gripper frame: origin midway between the pads, ``x`` the closing axis, ``z`` the approach
direction, ``y = z × x`` along the pad width. Jaw 0 sits at ``-x · width/2`` and closes along ``+x``; jaw 1
sits at ``+x · width/2`` and closes along ``-x``. So ``Grasp.from_contacts(p1, p2)`` puts jaw 0 on ``p1``.
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from ._numerics import safe_normalize
from .errors import JaxworkError

JAW_SIDES = (-1.0, 1.0)  # jaw j sits at JAW_SIDES[j] * width / 2 along x


@dataclasses.dataclass(frozen=True)
class ParallelJawGripper:
    """A parallel-jaw gripper with soft rectangular pads (defaults: Robotiq 2F-85 with soft pads).

    Attributes:
        pad_width: pad extent along the gripper ``y`` axis (m). Default 22 mm.
        pad_height: pad extent along the approach axis ``z`` (m). Default 36 mm; with ``pad_width`` this
            approximates the 2F-85's standard fingertip pad.
        grid: pad samples ``(n_y, n_z)``; a patch holds ``P = n_y * n_z`` samples, one per pad cell.
        contact_depth: how far the soft pad presses in past the first touch, ``δ_max`` (m). Default 2 mm.
        max_opening: stroke (m); 85 mm for the 2F-85.
        min_force, max_force: grip force range (N); 20–235 N for the 2F-85.
    """

    pad_width: float = 0.022
    pad_height: float = 0.036
    grid: tuple[int, int] = (8, 12)
    contact_depth: float = 0.002
    max_opening: float = 0.085
    min_force: float = 20.0
    max_force: float = 235.0

    def __post_init__(self):
        from .errors import JaxworkError

        for name in ("pad_width", "pad_height", "contact_depth", "max_opening", "max_force"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise JaxworkError(f"Gripper parameter {name} must be a positive finite number, got {value}.")
        if not (0 <= self.min_force <= self.max_force):
            raise JaxworkError(
                f"Gripper force range must satisfy 0 <= min_force <= max_force, got {self.min_force}, "
                f"{self.max_force}."
            )
        if len(self.grid) != 2 or min(self.grid) < 1:
            raise JaxworkError(f"Gripper grid must be two positive counts (n_y, n_z), got {self.grid}.")
        object.__setattr__(self, "grid", (int(self.grid[0]), int(self.grid[1])))

    @property
    def num_samples(self) -> int:
        """Samples per patch, ``P``."""
        return self.grid[0] * self.grid[1]

    @property
    def cell_area(self) -> float:
        """Pad area that one sample stands for (m²)."""
        return self.pad_width * self.pad_height / self.num_samples

    @cached_property
    def pad_samples(self) -> np.ndarray:
        """Pad sample positions ``(P, 2)``: ``(y, z)`` cell centres in the gripper frame (m)."""
        n_y, n_z = self.grid
        ys = (np.arange(n_y) + 0.5) / n_y * self.pad_width - self.pad_width / 2
        zs = (np.arange(n_z) + 0.5) / n_z * self.pad_height - self.pad_height / 2
        yy, zz = np.meshgrid(ys, zs, indexing="ij")
        return np.stack([yy.ravel(), zz.ravel()], axis=-1)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Grasp:
    """A parallel-jaw grasp: the gripper pose in the object frame and the opening before closing.

    Attributes:
        T_object_gripper: gripper pose, ``jaxlie.SE3`` with parameters ``(*, 7)``.
        width: opening between the pads before they close (m), ``(*,)``.
    """

    T_object_gripper: jaxlie.SE3
    width: jax.Array

    @staticmethod
    def from_axis(center, axis, approach_angle=0.0, width=0.085) -> Grasp:
        """Grasp from a centre ``(3,)``, a closing axis ``(3,)`` and a rotation of the approach about it.

        ``approach_angle = 0`` puts the approach axis ``z`` as close to the object's ``-z`` (from above) as
        the closing axis allows; the angle turns it about the closing axis (rad).
        """
        center = jnp.asarray(center)
        x, _ = safe_normalize(jnp.asarray(axis, dtype=center.dtype))
        # Reference "down" direction; switch to -y when the axis is nearly vertical (piecewise, documented).
        down = jnp.array([0.0, 0.0, -1.0], dtype=center.dtype)
        alt = jnp.array([0.0, -1.0, 0.0], dtype=center.dtype)
        ref = jnp.where(jnp.abs(x @ down) > 0.9, alt, down)
        z0, _ = safe_normalize(ref - (ref @ x) * x)
        c, s = jnp.cos(approach_angle), jnp.sin(approach_angle)
        z = c * z0 + s * jnp.cross(x, z0)
        y = jnp.cross(z, x)
        rotation = jaxlie.SO3.from_matrix(jnp.stack([x, y, z], axis=-1))
        pose = jaxlie.SE3.from_rotation_and_translation(rotation, center)
        return Grasp(pose, jnp.asarray(width, dtype=center.dtype))

    @staticmethod
    def from_contacts(p1, p2, approach_angle=0.0, clearance=0.005) -> Grasp:
        """Grasp whose jaw 0 closes onto ``p1`` and jaw 1 onto ``p2`` (both ``(3,)``).

        The opening is the contact distance plus ``clearance`` on each side (m).
        """
        p1, p2 = jnp.asarray(p1), jnp.asarray(p2)
        axis = p2 - p1
        distance = jnp.sqrt(jnp.sum(axis**2) + jnp.finfo(p1.dtype).tiny)
        return Grasp.from_axis(0.5 * (p1 + p2), axis, approach_angle, distance + 2 * clearance)

    @property
    def center(self) -> jax.Array:
        """Grasp centre in the object frame, ``(*, 3)``."""
        return self.T_object_gripper.translation()

    @property
    def axes(self) -> jax.Array:
        """Rotation matrix ``(*, 3, 3)`` whose columns are the gripper ``x`` (closing), ``y``, ``z`` axes."""
        return self.T_object_gripper.rotation().as_matrix()

    def perturbed(self, tangent: jax.Array) -> Grasp:
        """The grasp moved by a gripper-frame twist ``tangent: (6,)`` (translation, rotation), by retraction.

        ``T_object_gripper ← T_object_gripper · exp(tangent)``; the width is kept.
        """
        # jaxlie promotes float32 to float64 when x64 is enabled: keep the grasp's dtype.
        moved = self.T_object_gripper @ jaxlie.SE3.exp(tangent)
        return Grasp(jaxlie.SE3(moved.wxyz_xyz.astype(self.width.dtype)), self.width)


def as_grasp_batch(grasps, dtype=None) -> Grasp:
    """``grasps`` checked to be a batched `Grasp` ``(n,)`` with ``n ≥ 1`` and finite poses and widths, in
    ``dtype`` (default the grasps' own floating dtype, else float32)."""
    if not isinstance(grasps, Grasp):
        raise JaxworkError(f"grasps must be a jaxwork Grasp (batched), got {type(grasps).__name__}.")
    width = jnp.asarray(grasps.width)
    params = jnp.asarray(grasps.T_object_gripper.wxyz_xyz)
    if width.ndim != 1 or params.shape != width.shape + (7,):
        raise JaxworkError(f"grasps must be a batch (n,) of grasps; got poses {params.shape} and widths {width.shape}.")
    if width.shape[0] == 0:
        raise JaxworkError("There are no grasps to score.")
    if not (np.all(np.isfinite(np.asarray(params))) and np.all(np.isfinite(np.asarray(width)))):  # on the host
        raise JaxworkError("The grasps hold NaN or inf in their poses or widths.")
    dtype = dtype or (params.dtype if jnp.issubdtype(params.dtype, jnp.floating) else jnp.float32)
    return Grasp(jaxlie.SE3(params.astype(dtype)), width.astype(dtype))


DEFAULT_PERTURBATIONS = 20
"""``K``, as in the paper ("Simulation results": "20 perturbations of grasp poses for each object pose of the task")."""

TRANSLATION_STD = 0.002
"""Perturbation spread (m per gripper axis, Gaussian): 2 mm, about the repeatability of arm and camera."""

ROTATION_STD = 0.05
"""Perturbation spread (rad per gripper axis, Gaussian): ~3°."""


def sample_perturbations(key, num, translation_std=TRANSLATION_STD, rotation_std=ROTATION_STD,
                         dtype=jnp.float32) -> jax.Array:
    """``num`` gripper-frame tangent perturbations ``(num, 6)``: Gaussian, ``translation_std`` in m per axis and
    ``rotation_std`` in rad per axis. Draws depend only on ``key``, so every grasp can share them."""
    noise = jax.random.normal(key, (num, 6), dtype=dtype)
    scale = jnp.array([translation_std] * 3 + [rotation_std] * 3, dtype=dtype)
    return noise * scale
