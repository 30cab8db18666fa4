"""Simulated stiffness acquisition, the paper's protocol (Sec. V-A; `stiffness.stiffness_from_measurement`).

At each location pair the gripper closes with the force ``F_c`` (force-controlled, 20 N by default as the
2F-85 could do no less), records the opening at first contact ``L_s`` and once the squeeze has settled
``L_e``, and repeats; ``s = F_c / (L_s − L_e)``, the median over repeats. The simulator is deterministic,
so repeats differ only by a small seeded jitter of the placement (±0.5 mm in height, ±1° about the axis),
standing in for the robot's placement error. Locations are horizontal closings through the cup's axis on a
grid of angles and heights; each measurement is assigned to both contact points, as in the published maps
(or, given probe points, one closing through each point towards the axis, assigned to that point).

Before any closing, each probe is checked against the wall's profile (`plan_probes`): where the jaws would meet
no wall, meet it only at a grazing angle (the wall's slope where a pad first touches it steeper than
`MAX_INCIDENCE`), or open wider than the stroke, the probe is moved along the surface (up or down, in 1 mm
steps) to the nearest height where they meet it squarely, at most `MAX_PROBE_SHIFT` away, or else skipped; a probe
whose closings all find no contact in the simulation is skipped too. Every move and skip is recorded
(`Acquisition.probes`, the ``probes`` of the measurements file) and told in one line (`Acquisition.summary`).
The acquisition fails only when fewer than `MIN_PROBE_FRACTION` of the planned probes (and fewer than two)
were measured.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import JaxworkError
from ..stiffness import StiffnessMap, stiffness_from_measurement
from .scene import TABLE_CLEARANCE, Scene
from .shell import CupShell

CONTACT_FORCE = 0.1  # N per pad: first contact
SETTLE_TOLERANCE = 1e-5  # m of opening change per `SETTLE_WINDOW` (0.5 mm/s): settled
SETTLE_WINDOW = 0.02  # s
SETTLE_FORCE = 0.95  # the pads' mean force along the closing axis must reach this fraction of the commanded force
SQUEEZE_TIME = 3.0
"""The longest a squeeze may take to settle (s), for trials and acquisition alike. Measured (issue 38,
`scripts/settle_check.py`, 48 squeezes and 24 closings across the families): the jaws close at about 0.1 m/s each,
so a crush through most of the opening takes 0.5-0.7 s before it reaches its force; squeezes settled in 0.24 s
(median), 1.26 s (95th percentile), 1.77 s at the longest, so 3 s leaves margin. The old 0.5 s left 742 of the
1,020 stored squeezes unsettled (with the old rule: each pad's normal force, and `scene.IMPRATIO` 10)."""

MAX_INCIDENCE = math.radians(30)
"""The steepest wall (its angle from the vertical, so the contact normal's from the closing axis) a pad may first
touch for a probe to count: steeper, the pad meets the wall at a grazing angle and slides along it."""

MAX_PROBE_SHIFT = 0.015
"""How far (m, along the height) a probe may move to where the jaws meet the wall squarely before it is skipped."""

MIN_PROBE_FRACTION = 0.5
"""The least fraction of planned probes that must be measured (and at least two) for a map to be interpolated."""

PROFILE_STEP = 0.001  # m: the wall profile's sampling along the height, and a moved probe's step
TOUCH_BAND = 0.001  # m: wall within this of the widest under a pad touches it with the widest
CLEARANCE = 0.005  # m: the jaws start this far off the widest wall under the pads (less where the stroke ends)
MIN_CLEARANCE = 0.001  # m: ... and at least this far, or the probe is wider than the stroke


@dataclasses.dataclass(frozen=True)
class Probe:
    """One planned closing after the profile check (heights in m, angle in rad, the object frame).

    ``status`` is ``"kept"``, ``"moved"`` (from ``planned_height`` to ``height``) or ``"skipped"`` (``reason`` says
    why); ``touch_heights`` are where each pad first meets the wall, ``opening`` the jaws' start (m); ``point`` the
    map location ``(3,)`` the measurement is given to (a probe point, or the wall at ``height`` on side ``angle``)."""

    planned_height: float
    angle: float
    height: float
    status: str
    reason: str = ""
    touch_heights: tuple[float, float] = (math.nan, math.nan)
    opening: float = math.nan
    points: tuple = ()

    def describe(self) -> str:
        where = f"{self.planned_height:.3f} m at {self.angle:.2f} rad"
        if self.status == "moved":
            return f"{where} moved {1e3 * (self.height - self.planned_height):+.0f} mm ({self.reason})"
        return f"{where} skipped ({self.reason})"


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
    settle_time: float = math.nan  # s the squeeze took (to settle, or until it gave up)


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


def squeeze(scene: Scene, force: float, *, closing_speed: float = 0.05, max_time: float = SQUEEZE_TIME,
            chunk: float = 0.002, times: list | None = None) -> tuple[float, float, bool]:
    """Close the jaws with ``force`` per pad; return ``(L_s, L_e, settled)``: the opening at first contact
    (both pads' normal forces above `CONTACT_FORCE`), at the end, and whether the squeeze settled before
    ``max_time``: the opening still (it moved less than `SETTLE_TOLERANCE` over the last `SETTLE_WINDOW`) and the
    pads' mean force along the closing axis (`Scene.grip_forces`) above `SETTLE_FORCE` of ``force``. ``times``, a
    list, gets the time the squeeze took (s).

    The mean, not each pad's force: the two jaws are coupled (the 2F-85's linkage), so a cup standing off the
    hand's centre is held by the table's friction against the difference of the pads' forces (up to 10 % of the
    force on the stored data's light cups), and the lesser pad alone may never reach 95 %. Along the closing axis,
    not the normal force: on a slanted or curved wall (a vase) part of the grip is carried by friction, and the
    normal forces stayed at 93 % of the force with the jaws still. A squeeze that stalls with one pad on the wall
    (too weak to push the cup to the hand's centre over the table: that pad carries both jaws' force) has
    settled too, without contact (``L_s`` NaN): the trial lifts it and the cup stays behind, as it would.

    ``L_s`` is NaN when the pads never both touched the wall.
    """
    scene.set_grip(force, closing_speed)
    L_s, history, start = math.nan, [], scene.data.time
    window = int(round(SETTLE_WINDOW / chunk))
    settled = False
    while scene.data.time - start < max_time:
        scene.step(chunk)
        forces = scene.pad_forces()  # a Python loop over the contacts: once per chunk
        if math.isnan(L_s) and np.all(forces > CONTACT_FORCE):
            L_s = scene.opening()
        history.append(scene.opening())
        if (len(history) > window and abs(history[-1] - history[-1 - window]) < SETTLE_TOLERANCE
                and scene.grip_forces().mean() > SETTLE_FORCE * force):
            settled = True
            break
        if scene.opening() < 1e-3:  # closed on nothing
            break
    if times is not None:
        times.append(float(scene.data.time - start))
    return L_s, scene.opening(), settled


def measure(scene: Scene, height: float, angle: float, force: float = 20.0, clearance: float = CLEARANCE,
            opening: float | None = None, **squeeze_options) -> Measurement:
    """One closing at (``height``, ``angle``) with the jaws starting ``opening`` apart (default: ``clearance`` off
    the wall at ``height``; `plan_probes` gives the widest wall under the pads)."""
    width = 2 * float(scene.shell.outer_radius(height)) + 2 * clearance if opening is None else opening
    scene.reset(side_grasp_pose(height, angle), min(width, scene.gripper.max_opening))
    times: list = []
    L_s, L_e, settled = squeeze(scene, force, times=times, **squeeze_options)
    s = float(stiffness_from_measurement(force, L_s, L_e)) if L_s > L_e else math.nan
    return Measurement(height, angle, force, L_s, L_e, s, scene.penetration(), settled, times[0])


def _side(shell, height: float, angle: float, pad: float):
    """Where a pad closing at ``height`` on side ``angle`` first meets the wall: ``(touch height, radius, why not)``
    with ``why not`` empty when it meets it squarely."""
    zs = np.arange(height - pad / 2, height + pad / 2 + PROFILE_STEP / 2, PROFILE_STEP)
    r = shell.outer_radius_along(zs, angle)
    if not np.any(np.isfinite(r)):
        return math.nan, math.nan, "no wall"
    widest = np.nanmax(r)
    touching = np.flatnonzero(r >= widest - TOUCH_BAND)
    k = int(touching[np.argmin(np.abs(zs[touching] - height))])
    neighbours = [j for j in (k - 2, k + 2) if 0 <= j < len(zs) and np.isfinite(r[j])]
    if neighbours:
        slope = max(abs(r[j] - r[k]) / abs(zs[j] - zs[k]) for j in neighbours)
        if math.atan(slope) > MAX_INCIDENCE:
            return float(zs[k]), float(r[k]), "grazing"
    return float(zs[k]), float(widest), ""


def _check(shell, height: float, angle: float, gripper, low: float, high: float):
    """``(touch heights, opening, why not)`` of a closing at ``height`` and ``angle`` (``why not`` empty: it counts)."""
    if not low - 1e-9 <= height <= high + 1e-9:
        return (math.nan, math.nan), math.nan, "pads on the table" if height < low else "above the object"
    sides = [_side(shell, height, a, gripper.pad_height) for a in (angle, angle + math.pi)]
    touch = (sides[0][0], sides[1][0])
    why = next((s[2] for s in sides if s[2]), "")
    if why:
        return touch, math.nan, why
    widest = 2 * max(sides[0][1], sides[1][1])  # the jaws close about the axis
    if widest + 2 * MIN_CLEARANCE > gripper.max_opening:
        return touch, math.nan, "wider than the stroke"
    return touch, min(widest + 2 * CLEARANCE, gripper.max_opening), ""


def plan_probes(shell, heights, angles, gripper=None, points=None) -> list[Probe]:
    """Check each closing (``heights`` and ``angles``, paired, ``(n,)``) against the wall's profile, and move or skip
    it (the module's rule: `MAX_INCIDENCE`, `MAX_PROBE_SHIFT`). Closings stay between the pads' clearing the table
    (half the pad's height plus `scene.TABLE_CLEARANCE`) and the top. With ``points`` ``(n, 3)`` each closing is
    given to that point (unless moved), else to the wall where each pad first meets it."""
    from ..gripper import ParallelJawGripper

    gripper = gripper or ParallelJawGripper()
    low, high = gripper.pad_height / 2 + TABLE_CLEARANCE, float(shell.height)
    shifts = [s * k * PROFILE_STEP for k in range(1, int(round(MAX_PROBE_SHIFT / PROFILE_STEP)) + 1) for s in (1, -1)]
    probes = []
    for i, (h, a) in enumerate(zip(np.asarray(heights, float), np.asarray(angles, float), strict=True)):
        touch, opening, why = _check(shell, h, a, gripper, low, high)
        height, status, reason = h, "kept", ""
        if why:
            status, reason = "skipped", f"{why}, nothing squarely within {MAX_PROBE_SHIFT * 1e3:.0f} mm"
            for shift in sorted(shifts, key=lambda d: (abs(d), -d)):
                touch2, opening2, why2 = _check(shell, h + shift, a, gripper, low, high)
                if not why2:
                    height, status, reason, touch, opening = h + shift, "moved", why, touch2, opening2
                    break
        if status == "kept" and points is not None:
            located = (tuple(map(float, points[i])),)
        else:
            sides = list(zip((a, a + math.pi), touch, strict=True))[:1 if points is not None else 2]
            located = tuple((float(r) * math.cos(side), float(r) * math.sin(side), float(z)) for side, z in sides
                            for r in shell.outer_radius_along([z], side) if np.isfinite(r))
        probes.append(Probe(float(h), float(a), float(height), status, reason, touch, float(opening),
                            located if status != "skipped" else ()))
    return probes


@dataclasses.dataclass(frozen=True)
class Acquisition:
    """What `acquire_stiffness` measured: the map, every closing, and every probe as planned, moved or skipped."""

    stiffness_map: StiffnessMap
    measurements: list[Measurement]
    probes: list[Probe]

    def summary(self, name: str = "") -> str:
        """One line: how many probes were measured, and each moved or skipped one."""
        changed = [p for p in self.probes if p.status != "kept"]
        measured = sum(p.status != "skipped" for p in self.probes)
        tail = "; ".join(p.describe() for p in changed) if changed else "none moved or skipped"
        return f"stiffness probes{' of ' + name if name else ''}: {measured} of {len(self.probes)} measured; {tail}"

    def to_dict(self) -> dict:
        return {"measurements": [dataclasses.asdict(m) for m in self.measurements],
                "probes": [dataclasses.asdict(p) for p in self.probes]}


def default_probes(shell) -> tuple[np.ndarray, np.ndarray]:
    """The default grid: 6 heights from 25 mm above the base to 8 mm below the top (the pad is 36 mm tall, so lower
    closings would hit the table), each at 0 and π/2 rad; ``(heights (12,), angles (12,))``."""
    heights = np.linspace(0.025, shell.height - 0.008, 6)
    angles = np.array([0.0, np.pi / 2])
    return np.repeat(heights, len(angles)), np.tile(angles, len(heights))


def acquire_stiffness(shell: CupShell, *, heights=None, angles=None, points=None, force: float = 20.0,
                      repeats: int = 5, seed: int = 0, scene: Scene | None = None,
                      progress: bool = False) -> Acquisition:
    """Measure a stiffness map of ``shell`` by the paper's protocol.

    Args:
        heights, angles: closing heights (m) and directions (rad, each measures two opposite points), a grid;
            default `default_probes`.
        points: instead, probe points ``(n, 3)`` (object frame): one closing through each point horizontally
            towards the axis, its stiffness given to that point.
        force: ``F_c`` (N).
        repeats: closings per location; the median stiffness is kept.
        progress: a progress bar over the probes.

    Returns:
        The `Acquisition`: the `StiffnessMap` on the outer surface, every `Measurement` and every `Probe`. Raises a
        `JaxworkError` when fewer than `MIN_PROBE_FRACTION` of the probes (or fewer than two) were measured.
    """
    from tqdm.auto import tqdm

    if repeats < 1:
        raise JaxworkError(f"repeats must be at least 1, got {repeats}.")
    scene = scene or Scene(shell)
    if points is not None:
        points = np.asarray(points, float).reshape(-1, 3)
        heights, angles = points[:, 2], np.arctan2(points[:, 1], points[:, 0])
    elif heights is None and angles is None:
        heights, angles = default_probes(shell)
    else:
        grid_h = np.linspace(0.025, shell.height - 0.008, 6) if heights is None else np.asarray(heights, float)
        grid_a = np.array([0.0, np.pi / 2]) if angles is None else np.asarray(angles, float)
        heights, angles = np.repeat(grid_h, len(grid_a)), np.tile(grid_a, len(grid_h))
    probes = plan_probes(shell, heights, angles, scene.gripper, points)
    rng = np.random.default_rng(seed)
    locations, values, measurements = [], [], []
    for i, probe in enumerate(tqdm(probes, desc="stiffness probes", disable=not progress)):
        if probe.status == "skipped":
            continue
        runs = []
        for _ in range(repeats):
            dz, da = rng.uniform(-5e-4, 5e-4), rng.uniform(-1, 1) * math.pi / 180
            m = measure(scene, probe.height + dz, probe.angle + da, force, opening=probe.opening)
            measurements.append(m)
            runs.append(m.stiffness if m.settled else math.nan)  # an unsettled closing measures no stiffness
        if np.all(np.isnan(runs)):
            touched = any(not math.isnan(m.L_s) for m in measurements[-repeats:])
            reason = "no closing settled" if touched else "no contact in the simulation"
            probes[i] = dataclasses.replace(probe, status="skipped", reason=reason, points=())
            continue
        for point in probe.points:
            locations.append(point)
            values.append(float(np.nanmedian(runs)))
    measured = sum(p.status != "skipped" for p in probes)
    needed = max(2, math.ceil(MIN_PROBE_FRACTION * len(probes)))
    if measured < needed:
        raise JaxworkError(f"Stiffness acquisition of {getattr(shell, 'name', 'the shell')} measured {measured} of "
                           f"{len(probes)} probe locations, fewer than the {needed} needed to interpolate a map.")
    return Acquisition(StiffnessMap.from_points(np.array(locations), np.array(values)), measurements, probes)
