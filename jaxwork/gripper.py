"""Parallel-jaw gripper parameters and presets, grasp poses and SE(3) perturbations.

Gripper frame: origin midway between the pads, ``x`` the closing axis, ``z`` the approach
direction, ``y = z × x`` along the pad width. Jaw 0 sits at ``-x · width/2`` and closes along ``+x``; jaw 1
sits at ``+x · width/2`` and closes along ``-x``. So ``Grasp.from_contacts(p1, p2)`` puts jaw 0 on ``p1``.

`PRESETS` holds the grippers known by name (`gripper_preset`); `load_gripper` reads a gripper from a TOML or
YAML file (its fields, optionally over a preset) or takes a preset's name.
"""

from __future__ import annotations

import dataclasses
import math
import os
from functools import cached_property

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from ._numerics import safe_normalize
from .errors import JaxworkError

JAW_SIDES = (-1.0, 1.0)  # jaw j sits at JAW_SIDES[j] * width / 2 along x

PAD_SHAPES = ("rectangle", "disk")
"""Pad shapes: a ``pad_width`` × ``pad_height`` rectangle, or a disk of diameter ``pad_width``."""

_DEFAULT_GRIDS = {"rectangle": (8, 12), "disk": (10, 10)}
_DEFAULT_PAD_HEIGHT = 0.036


@dataclasses.dataclass(frozen=True)
class ParallelJawGripper:
    """A parallel-jaw gripper with soft pads (defaults: Robotiq 2F-85 with its rectangular pads).

    Attributes:
        pad_width: pad extent along the gripper ``y`` axis (m); a disk pad's diameter. Default 22 mm.
        pad_height: pad extent along the approach axis ``z`` (m). Default 36 mm for a rectangle; with
            ``pad_width`` this approximates the 2F-85's standard fingertip pad. A disk's is its diameter
            (``None`` or equal to ``pad_width``).
        grid: pad samples ``(n_y, n_z)`` over the pad's bounding rectangle; a patch holds ``P = n_y * n_z``
            samples, one per cell. Default ``(8, 12)`` for a rectangle, ``(10, 10)`` for a disk.
        contact_depth: how far the soft pad presses in past the first touch, ``δ_max`` (m). Default 2 mm.
        max_opening: stroke (m); 85 mm for the 2F-85.
        min_force, max_force: grip force range (N); 20–235 N for the 2F-85.
        pad_shape: one of `PAD_SHAPES`. A disk keeps the grid over its bounding square; the cells whose
            centres lie outside the disk are masked (`pad_mask`) and never touch, and the others share the
            disk's area (`cell_area`).
        finger_thickness: pad plus finger depth behind the pad face along the closing axis (m), for the
            collision checks (`sampling.CollisionChecks`). Default 10 mm.
        finger_length: finger behind the pad along ``−z`` (m), for the collision checks. Default 40 mm.
        pad_offset: distance along the approach axis from the gripper's hand (mounting) frame, the frame that
            ACRONYM, GraspGen and isaac_grasp files give poses of, to the pad centre (m) (`hand_to_gripper`).
        friction: the friction coefficient the gripper's source suggests, or ``None`` (then the scoring's
            own default applies); recorded, never applied silently.
        name: a label recorded in outputs' metadata (the preset's name for a preset).
    """

    pad_width: float = 0.022
    pad_height: float | None = None
    grid: tuple[int, int] | None = None
    contact_depth: float = 0.002
    max_opening: float = 0.085
    min_force: float = 20.0
    max_force: float = 235.0
    pad_shape: str = "rectangle"
    finger_thickness: float = 0.01
    finger_length: float = 0.04
    pad_offset: float = 0.13
    friction: float | None = None
    name: str = "robotiq-2f85"

    def __post_init__(self):
        if self.pad_shape not in PAD_SHAPES:
            raise JaxworkError(f"Gripper pad_shape must be one of {', '.join(PAD_SHAPES)}, got {self.pad_shape!r}.")
        if self.pad_height is None:
            height = self.pad_width if self.pad_shape == "disk" else _DEFAULT_PAD_HEIGHT
            object.__setattr__(self, "pad_height", height)
        if self.grid is None:
            object.__setattr__(self, "grid", _DEFAULT_GRIDS[self.pad_shape])
        for name in ("pad_width", "pad_height", "contact_depth", "max_opening", "max_force"):
            value = getattr(self, name)
            if not (_is_number(value) and np.isfinite(value) and value > 0):
                raise JaxworkError(f"Gripper parameter {name} must be a positive finite number, got {value}.")
        for name in ("finger_thickness", "finger_length", "pad_offset", "min_force"):
            value = getattr(self, name)
            if not (_is_number(value) and np.isfinite(value) and value >= 0):
                raise JaxworkError(f"Gripper parameter {name} must be a non-negative finite number, got {value}.")
        if self.friction is not None and not (_is_number(self.friction) and np.isfinite(self.friction)
                                              and self.friction > 0):
            raise JaxworkError(f"Gripper friction must be a positive finite number or None, got {self.friction}.")
        if not self.min_force <= self.max_force:
            raise JaxworkError(
                f"Gripper force range must satisfy 0 <= min_force <= max_force, got {self.min_force}, "
                f"{self.max_force}."
            )
        if self.pad_shape == "disk" and not math.isclose(self.pad_height, self.pad_width, rel_tol=1e-9):
            raise JaxworkError(f"A disk pad's pad_height must equal its diameter pad_width ({self.pad_width} m), "
                               f"got {self.pad_height}.")
        grid = self.grid
        if (not isinstance(grid, tuple | list) or len(grid) != 2
                or not all(isinstance(n, int | np.integer) and not isinstance(n, bool) for n in grid)
                or min(grid) < 1):
            raise JaxworkError(f"Gripper grid must be two positive counts (n_y, n_z), got {grid}.")
        object.__setattr__(self, "grid", (int(grid[0]), int(grid[1])))
        if not isinstance(self.name, str):
            raise JaxworkError(f"Gripper name must be a string, got {self.name!r}.")
        if self.pad_shape == "disk" and not self.pad_mask.any():
            raise JaxworkError(f"Gripper grid {self.grid} puts no sample inside the disk pad.")
        for name in ("pad_width", "pad_height", "contact_depth", "max_opening", "min_force", "max_force",
                     "finger_thickness", "finger_length", "pad_offset"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def num_samples(self) -> int:
        """Samples per patch, ``P`` (masked ones included: the count is static)."""
        return self.grid[0] * self.grid[1]

    @property
    def pad_area(self) -> float:
        """The pad's area (m²): ``pad_width · pad_height``, or ``π (pad_width / 2)²`` for a disk."""
        if self.pad_shape == "disk":
            return math.pi * (0.5 * self.pad_width) ** 2
        return self.pad_width * self.pad_height

    @property
    def cell_area(self) -> float:
        """Pad area that one sample inside the pad stands for (m²): the pad's area over the samples inside it
        (so a flat patch face-on has exactly the pad's area)."""
        return self.pad_area / int(np.count_nonzero(self.pad_mask))

    @cached_property
    def pad_samples(self) -> np.ndarray:
        """Pad sample positions ``(P, 2)``: ``(y, z)`` cell centres in the gripper frame (m), over the pad's
        bounding rectangle, ``y``-major (sample ``i · n_z + k`` is cell ``(i, k)``)."""
        n_y, n_z = self.grid
        ys = (np.arange(n_y) + 0.5) / n_y * self.pad_width - self.pad_width / 2
        zs = (np.arange(n_z) + 0.5) / n_z * self.pad_height - self.pad_height / 2
        yy, zz = np.meshgrid(ys, zs, indexing="ij")
        return np.stack([yy.ravel(), zz.ravel()], axis=-1)

    @cached_property
    def pad_mask(self) -> np.ndarray:
        """Samples that lie on the pad, ``(P,)`` bool: all of a rectangle's; a disk's cell centres within it."""
        if self.pad_shape == "disk":
            radius = 0.5 * self.pad_width
            return np.sum(self.pad_samples**2, axis=-1) <= radius**2 * (1 + 1e-12)
        return np.ones(self.num_samples, dtype=bool)

    def describe(self) -> dict:
        """The gripper's fields as plain JSON values (for outputs' metadata)."""
        out = dataclasses.asdict(self)
        out["grid"] = list(self.grid)
        return out


def _is_number(value) -> bool:
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def hand_to_gripper(gripper: ParallelJawGripper, T_object_hand: np.ndarray) -> np.ndarray:
    """``T_object_gripper`` ``(n, 4, 4)`` of grasps given as the gripper's hand (mounting) frame
    ``T_object_hand`` ``(n, 4, 4)``, whose ``z`` is the approach and ``x`` the closing axis (the Franka hand's,
    as in ACRONYM, GraspGen and isaac_grasp files): the same axes, moved ``gripper.pad_offset`` along ``z``.
    `gripper_to_hand` inverts it. This is the one place the hand-frame convention lives."""
    T = np.array(T_object_hand, dtype=np.float64)
    T[..., :3, 3] += gripper.pad_offset * T[..., :3, 2]
    return T


def gripper_to_hand(gripper: ParallelJawGripper, T_object_gripper: np.ndarray) -> np.ndarray:
    """The inverse of `hand_to_gripper`: the hand frame ``(n, 4, 4)`` of grasps ``T_object_gripper``."""
    T = np.array(T_object_gripper, dtype=np.float64)
    T[..., :3, 3] -= gripper.pad_offset * T[..., :3, 2]
    return T


PRESETS: dict[str, ParallelJawGripper] = {
    "robotiq-2f85": ParallelJawGripper(),
    "robotiq-2f140": ParallelJawGripper(max_opening=0.140, min_force=10.0, max_force=125.0, pad_offset=0.19,
                                        name="robotiq-2f140"),
    "franka": ParallelJawGripper(pad_width=0.018, pad_height=0.020, grid=(8, 9), max_opening=0.080,
                                 min_force=10.0, max_force=70.0, finger_thickness=0.008, finger_length=0.03,
                                 pad_offset=0.1034, name="franka"),
    "robotiq-hand-e": ParallelJawGripper(pad_width=0.020, pad_height=0.030, grid=(8, 10), max_opening=0.050,
                                         min_force=20.0, max_force=185.0, pad_offset=0.15, name="robotiq-hand-e"),
    "yumi": ParallelJawGripper(pad_width=0.020, pad_shape="disk", grid=(10, 10), max_opening=0.050,
                               min_force=20.0, max_force=20.0, finger_thickness=0.008, finger_length=0.03,
                               pad_offset=0.13, friction=0.3, name="yumi"),
}
"""Grippers by name (`gripper_preset`). Sources, and what is assumed where a datasheet is silent:

- ``robotiq-2f85``: the Robotiq 2F-85 (Robotiq "2F-85 & 2F-140 Instruction Manual", specifications): 85 mm
  stroke, grip force 20–235 N; its standard fingertip pad approximated as 22 × 36 mm. The package's default
  `ParallelJawGripper()`.
- ``robotiq-2f140``: the Robotiq 2F-140 (same manual): 140 mm stroke, grip force 10–125 N. Pads assumed the
  2F-85's (22 × 36 mm).
- ``franka``: the Franka Emika Panda hand (Franka "Panda datasheet"/FCI documentation): 80 mm stroke (2 × 40
  mm), 70 N continuous and 140 N peak grip force; ``max_force`` is the continuous 70 N, ``min_force`` (10 N)
  an assumption (no least force is specified). The fingertip pads as ACRONYM's Panda model has them, 18 × 20 mm,
  their centre 0.1034 m along the approach axis from the hand frame (``pad_offset``).
- ``robotiq-hand-e``: the Robotiq Hand-E (Robotiq "Hand-E Instruction Manual", specifications): 50 mm stroke,
  grip force 20–185 N. Pads assumed 20 × 30 mm.
- ``yumi``: the ABB YuMi smart gripper's fingers as in the REACH contact-model experiments (Danielczuk et al.,
  "REACH: Reducing False Negatives in Robot Grasp Planning with a Robust Efficient Area Contact Hypothesis
  Model", ISRR 2019): round pads of radius 10 mm closed at 20 N (so ``min_force = max_force = 20 N``), with
  REACH's published friction μ = 0.3 (``friction``). The 50 mm stroke is ABB's YuMi gripper datasheet's
  (2 × 25 mm).

Finger thickness and length (the collision checks) are assumptions for every preset but the 2F-85's defaults,
and so is ``pad_offset`` for every preset but ``franka``: check them against the gripper's own description
before reading hand-frame grasp files of another gripper.
"""


def gripper_preset(name: str) -> ParallelJawGripper:
    """The gripper `PRESETS` names ``name``.

    Raises:
        JaxworkError: for a name not in `PRESETS` (the message lists the known ones).
    """
    if name not in PRESETS:
        raise JaxworkError(f"Unknown gripper preset {name!r}; the presets are {', '.join(PRESETS)}.")
    return PRESETS[name]


GRIPPER_FILE_SUFFIXES = (".toml", ".yaml", ".yml")
"""The gripper files `load_gripper` reads."""


def load_gripper(path_or_name) -> ParallelJawGripper:
    """A gripper from a preset's name (`PRESETS`) or a TOML/YAML file (`GRIPPER_FILE_SUFFIXES`).

    A file holds `ParallelJawGripper`'s fields (lengths in m, forces in N), and optionally ``preset = "NAME"``,
    the preset its fields override (default: the package's default gripper). A file's gripper is named after
    the file unless it sets ``name``.

    Raises:
        JaxworkError: for an unknown preset name, a missing or unreadable file, an unknown field, a value of
            the wrong type or out of range (a negative size, ``min_force > max_force``, ...).
    """
    text = str(path_or_name)
    if text in PRESETS:
        return PRESETS[text]
    suffix = os.path.splitext(text)[1].lower()
    if suffix not in GRIPPER_FILE_SUFFIXES:
        raise JaxworkError(f"Unknown gripper {text!r}: name a preset ({', '.join(PRESETS)}) or a .toml/.yaml file.")
    if not os.path.isfile(text):
        raise JaxworkError(f"Gripper file {text} does not exist.")
    try:
        if suffix == ".toml":
            import tomllib

            with open(text, "rb") as f:
                fields = tomllib.load(f)
        else:
            import yaml

            with open(text) as f:
                fields = yaml.safe_load(f)
    except Exception as e:  # noqa: BLE001 - tomllib and yaml raise their own error types
        raise JaxworkError(f"Gripper file {text} could not be read ({type(e).__name__}).") from None
    if not isinstance(fields, dict):
        raise JaxworkError(f"Gripper file {text} must hold a table of fields.")
    stem = os.path.splitext(os.path.basename(text))[0]
    return _gripper_from_fields(fields, f"Gripper file {text}", default_name=stem)


_FIELD_KINDS = {"pad_width": "number", "pad_height": "number", "grid": "grid", "contact_depth": "number",
                "max_opening": "number", "min_force": "number", "max_force": "number", "pad_shape": "string",
                "finger_thickness": "number", "finger_length": "number", "pad_offset": "number",
                "friction": "number", "name": "string"}


def _gripper_from_fields(fields: dict, where: str, default_name: str) -> ParallelJawGripper:
    fields = dict(fields)
    base_name = fields.pop("preset", None)
    if base_name is not None and not isinstance(base_name, str):
        raise JaxworkError(f"{where}: preset must be a preset's name, got {base_name!r}.")
    if base_name is not None and base_name not in PRESETS:
        raise JaxworkError(f"{where}: unknown preset {base_name!r}; the presets are {', '.join(PRESETS)}.")
    unknown = sorted(set(fields) - set(_FIELD_KINDS))
    if unknown:
        raise JaxworkError(f"{where} has unknown field(s) {', '.join(map(str, unknown))}; the fields are preset, "
                           f"{', '.join(_FIELD_KINDS)}.")
    for key, value in fields.items():
        kind = _FIELD_KINDS[key]
        ok = (_is_number(value) if kind == "number" else isinstance(value, str) if kind == "string"
              else isinstance(value, list | tuple) and len(value) == 2 and all(
                  isinstance(n, int) and not isinstance(n, bool) for n in value))
        if not ok:
            what = {"number": "a number", "string": "a string", "grid": "two whole numbers [n_y, n_z]"}[kind]
            raise JaxworkError(f"{where}: {key} must be {what}, got {value!r}.")
    if "grid" in fields:
        fields["grid"] = tuple(fields["grid"])
    base = PRESETS[base_name] if base_name is not None else ParallelJawGripper()
    if "pad_shape" in fields and fields["pad_shape"] != base.pad_shape:  # the shape's own defaults
        fields.setdefault("grid", None)
        fields.setdefault("pad_height", None)
    if not fields:  # a preset, unchanged
        return base
    fields.setdefault("name", default_name)
    try:
        return dataclasses.replace(base, **fields)
    except JaxworkError as e:
        raise JaxworkError(f"{where}: {str(e)[0].lower()}{str(e)[1:]}") from None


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
