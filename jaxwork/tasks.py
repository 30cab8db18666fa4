"""Tasks (Xu et al. 2020, "Task modeling"): the disturbance wrenches a grasp must resist, one per task pose.

The paper models a task as gravity at a few object poses along its trajectory: one pose for vertical lifting
(gravity is the same all the way up), three along the rotation for "lifting and 90° rotation". A pose is the
object's orientation in the world, ``R_world_object``; gravity ``g = (0, 0, −9.81)`` acts at the centre of
mass, so in the object frame the grasp must balance ``t = m R_world_objectᵀ (g − a)`` with no torque about
the centre of mass (``a``: the object's linear acceleration in the world, zero unless given). Raw wrenches
(object frame, about the centre of mass) may be added to, or stand in for, gravity.

Host side (numpy): a task turns into a ``(T, 6)`` array of disturbances once per object.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import JaxworkError

GRAVITY = 9.81
"""Magnitude of gravity (m/s²); it points along the world's ``−z``."""


@dataclasses.dataclass(frozen=True, eq=False)
class Task:
    """A manipulation task as ``T`` object poses, each with the wrench the grasp must resist there.

    Attributes:
        name: a label (used for tables and figures).
        R_world_object: object orientation in the world at each pose, ``(T, 3, 3)``.
        accelerations: linear acceleration of the object in the world at each pose (m/s²), ``(T, 3)``.
        wrenches: extra wrench on the object at each pose, object frame, about the centre of mass
            (N, N·m), ``(T, 6)``.
        gravity: whether gravity acts (False for a task given by raw wrenches alone).
    """

    name: str
    R_world_object: np.ndarray
    accelerations: np.ndarray
    wrenches: np.ndarray
    gravity: bool = True

    def __post_init__(self):
        R = _finite(self.R_world_object, "The object orientations")
        if R.ndim != 3 or R.shape[1:] != (3, 3) or len(R) == 0:
            raise JaxworkError(f"The object orientations must be (T, 3, 3) with T >= 1, got {R.shape}.")
        if not np.allclose(np.einsum("tji,tjk->tik", R, R), np.eye(3), atol=1e-6) or np.any(np.linalg.det(R) < 0):
            raise JaxworkError("The object orientations must be rotation matrices.")
        a = _finite(self.accelerations, "The accelerations").reshape(-1, 3) if np.size(self.accelerations) else None
        w = _finite(self.wrenches, "The wrenches").reshape(-1, 6) if np.size(self.wrenches) else None
        a = np.zeros((len(R), 3)) if a is None else np.broadcast_to(a, (len(R), 3)) if len(a) == 1 else a
        w = np.zeros((len(R), 6)) if w is None else np.broadcast_to(w, (len(R), 6)) if len(w) == 1 else w
        if len(a) != len(R) or len(w) != len(R):
            raise JaxworkError(f"The task has {len(R)} poses but {len(a)} accelerations and {len(w)} wrenches.")
        object.__setattr__(self, "R_world_object", R)
        object.__setattr__(self, "accelerations", np.array(a))
        object.__setattr__(self, "wrenches", np.array(w))

    @property
    def num_poses(self) -> int:
        """``T``."""
        return len(self.R_world_object)

    def disturbances(self, mass: float) -> np.ndarray:
        """The wrench ``t`` (object frame, about the centre of mass) the grasp must balance at each pose,
        ``(T, 6)``, for an object of ``mass`` kg: ``m Rᵀ (g − a)`` plus the extra wrenches."""
        if not (np.isfinite(mass) and mass > 0):
            raise JaxworkError(f"The mass must be a positive number of kilograms, got {mass}.")
        g = np.array([0.0, 0.0, -GRAVITY]) if self.gravity else np.zeros(3)
        force = mass * np.einsum("tji,tj->ti", self.R_world_object, g - self.accelerations)
        return np.concatenate([force, np.zeros_like(force)], axis=1) + self.wrenches

    # ------------------------------------------------------------------------------------ constructors

    @staticmethod
    def lift() -> Task:
        """Vertical lifting: gravity at the upright pose (object frame = world frame), one pose."""
        return Task("lift", np.eye(3)[None], np.zeros((1, 3)), np.zeros((1, 6)))

    @staticmethod
    def lift_and_rotate(angle: float = math.pi / 2, num_poses: int = 3, axis=(1.0, 0.0, 0.0)) -> Task:
        """Lifting and rotation (the paper's "lifting and 90° rotation"): gravity at ``num_poses`` object
        poses evenly spaced from upright to a rotation by ``angle`` (rad, default 90°) about ``axis`` (the
        object's, default ``x``, a horizontal axis: the object tips onto its side as in pouring). The paper
        uses three poses; the first is the lifting pose."""
        if num_poses < 1:
            raise JaxworkError(f"A task needs at least one pose, got num_poses={num_poses}.")
        axis = _finite(axis, "The rotation axis").reshape(-1)
        if axis.shape != (3,) or np.linalg.norm(axis) == 0:
            raise JaxworkError("The rotation axis must be a nonzero 3-vector.")
        angles = np.linspace(0.0, angle, num_poses) if num_poses > 1 else np.array([angle])
        R = Rotation.from_rotvec(angles[:, None] * axis / np.linalg.norm(axis)).as_matrix()
        return Task("lift-rotate", R, np.zeros((num_poses, 3)), np.zeros((num_poses, 6)))

    @staticmethod
    def from_poses(R_world_object, accelerations=None, name: str = "poses") -> Task:
        """Gravity at user-given object orientations ``(T, 3, 3)`` (or one ``(3, 3)``), optionally with the
        object's linear accelerations in the world ``(T, 3)`` (m/s²; angular accelerations would need the
        object's inertia and are not modelled)."""
        R = np.asarray(R_world_object, dtype=np.float64)
        R = R[None] if R.ndim == 2 else R
        a = np.zeros((len(R), 3)) if accelerations is None else accelerations
        return Task(name, R, a, np.zeros((len(R), 6)))

    @staticmethod
    def from_wrenches(wrenches, gravity: bool = False, name: str = "wrenches") -> Task:
        """Raw disturbance wrenches ``(T, 6)`` (object frame, about the centre of mass; N, N·m) at the
        upright pose, without gravity unless ``gravity`` (then gravity is added to each)."""
        w = _finite(wrenches, "The wrenches")
        w = w[None] if w.ndim == 1 else w
        if w.ndim != 2 or w.shape[1] != 6 or len(w) == 0:
            raise JaxworkError(f"The wrenches must be (T, 6) with T >= 1, got {w.shape}.")
        return Task(name, np.tile(np.eye(3), (len(w), 1, 1)), np.zeros((len(w), 3)), w, gravity=gravity)

    @staticmethod
    def named(name: str) -> Task:
        """The task ``name`` (one of `TASK_NAMES`: ``"lift"`` or ``"lift-rotate"``, as the command line, the
        manifests and the datasets spell them), with its default poses."""
        if name not in _NAMED:
            raise JaxworkError(f"Unknown task {name!r}; choose one of {', '.join(TASK_NAMES)}.")
        return _NAMED[name]()


_NAMED = {"lift": Task.lift, "lift-rotate": Task.lift_and_rotate}

TASK_NAMES = tuple(_NAMED)
"""The names `Task.named` accepts, in this order (``("lift", "lift-rotate")``): the one tuple of task names that
the command line, the batch manifests, the datasets and the simulator check against."""


def _finite(value, what: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxworkError(f"{what} must be numbers.") from None
    if not np.all(np.isfinite(array)):
        raise JaxworkError(f"{what} must be finite (got NaN or inf).")
    return array
