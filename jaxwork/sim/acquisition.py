"""Simulated stiffness acquisition, the paper's protocol (Sec. V-A; `stiffness.stiffness_from_measurement`).

At each location pair the gripper closes with the force ``F_c`` (force-controlled, 20 N by default as the
2F-85 could do no less), records the opening at first contact ``L_s`` and once the squeeze has settled
``L_e``, and repeats; ``s = F_c / (L_s − L_e)``, the median over repeats. The simulator is deterministic,
so repeats differ only by a small seeded jitter of the placement (±0.5 mm in height, ±1° about the axis),
standing in for the robot's placement error. Locations are horizontal closings through the cup's axis on a
grid of angles and heights; each measurement is assigned to both contact points, as in the published maps.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import JaxworkError
from ..stiffness import StiffnessMap, stiffness_from_measurement
from .scene import Scene
from .shell import CupShell

CONTACT_FORCE = 0.1  # N per pad: first contact
SETTLE_TOLERANCE = 1e-5  # m of opening change per 20 ms: settled


@dataclasses.dataclass(frozen=True)
class Measurement:
    """One closing: where, the openings at first contact and at ``force``, and the resulting stiffness."""

    height: float
    angle: float
    force: float
    L_s: float
    L_e: float
    stiffness: float
    penetration: float  # deepest pad-wall overlap at the end (m)
    settled: bool


def side_grasp_pose(height: float, angle: float) -> np.ndarray:
    """Gripper pose (4x4, object frame) closing horizontally through the axis at ``height``, at ``angle``.

    The approach is from above (gripper ``z`` = world ``−z``), so the pads stand upright on the wall.
    """
    x = np.array([math.cos(angle), math.sin(angle), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = [0.0, 0.0, height]
    return T


def squeeze(scene: Scene, force: float, *, closing_speed: float = 0.05, max_time: float = 0.8,
            chunk: float = 0.002) -> tuple[float, float, bool]:
    """Close the jaws with ``force`` per pad; return ``(L_s, L_e, settled)``: the opening at first contact
    (both pads above `CONTACT_FORCE`), at the end, and whether the opening settled before ``max_time``.

    ``L_s`` is NaN when the pads never both touched the wall.
    """
    scene.set_grip(force, closing_speed)
    L_s, history, start = math.nan, [], scene.data.time
    while scene.data.time - start < max_time:
        scene.step(chunk)
        forces = scene.pad_forces()  # a Python loop over the contacts: once per chunk
        if math.isnan(L_s) and np.all(forces > CONTACT_FORCE):
            L_s = scene.opening()
        history.append(scene.opening())
        window = int(0.02 / chunk)
        if (not math.isnan(L_s) and len(history) > window and forces.min() > 0.95 * force
                and abs(history[-1] - history[-1 - window]) < SETTLE_TOLERANCE):
            return L_s, history[-1], True
        if scene.opening() < 1e-3:  # closed on nothing
            break
    return L_s, scene.opening(), False


def measure(scene: Scene, height: float, angle: float, force: float = 20.0, clearance: float = 0.005,
            **squeeze_options) -> Measurement:
    """One closing at (``height``, ``angle``) with the jaws starting ``clearance`` off the wall."""
    width = 2 * float(scene.shell.outer_radius(height)) + 2 * clearance
    scene.reset(side_grasp_pose(height, angle), min(width, scene.gripper.max_opening))
    L_s, L_e, settled = squeeze(scene, force, **squeeze_options)
    s = float(stiffness_from_measurement(force, L_s, L_e)) if L_s > L_e else math.nan
    return Measurement(height, angle, force, L_s, L_e, s, scene.penetration(), settled)


def acquire_stiffness(shell: CupShell, *, heights=None, angles=None, force: float = 20.0, repeats: int = 5,
                      seed: int = 0, scene: Scene | None = None) -> tuple[StiffnessMap, list[Measurement]]:
    """Measure a stiffness map of ``shell`` by the paper's protocol.

    Args:
        heights: closing heights (m); default 6 from 25 mm above the base to 8 mm below the rim (the pad is
            36 mm tall, so lower closings would hit the table).
        angles: closing directions (rad, in ``[0, π)``; each measures two opposite points); default 0, π/2.
        force: ``F_c`` (N).
        repeats: closings per location; the median stiffness is kept.

    Returns:
        The `StiffnessMap` on the outer surface (2 points per location) and every `Measurement`.
    """
    if repeats < 1:
        raise JaxworkError(f"repeats must be at least 1, got {repeats}.")
    scene = scene or Scene(shell)
    heights = np.linspace(0.025, shell.height - 0.008, 6) if heights is None else np.asarray(heights, float)
    angles = np.array([0.0, np.pi / 2]) if angles is None else np.asarray(angles, float)
    rng = np.random.default_rng(seed)
    locations, values, measurements = [], [], []
    for h in heights:
        for a in angles:
            runs = []
            for _ in range(repeats):
                dz, da = rng.uniform(-5e-4, 5e-4), rng.uniform(-1, 1) * math.pi / 180
                m = measure(scene, h + dz, a + da, force)
                measurements.append(m)
                runs.append(m.stiffness)
            if np.all(np.isnan(runs)):
                raise JaxworkError(f"Stiffness acquisition found no contact at height {h:.3f} m, angle {a:.2f}.")
            s = float(np.nanmedian(runs))
            r = float(shell.outer_radius(h))
            for side in (a, a + math.pi):
                locations.append([r * math.cos(side), r * math.sin(side), h])
                values.append(s)
    return StiffnessMap.from_points(np.array(locations), np.array(values)), measurements
