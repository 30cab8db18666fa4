"""Simulated grasp trials, the paper's protocol (Sec. V-B): squeeze, then lift, or lift and rotate 90°.

A trial places the hand at the grasp (object frame = world frame while the cup stands on the table),
squeezes with ``squeeze_force`` per pad (20 N by default, the 2F-85's least), lifts 5 cm, and for
``lift-rotate`` turns the hand 90° about the object's ``x`` axis (a pouring tilt, as `tasks.Task.lift_and_rotate`).

Then the hand opens and the cup is **released** for `RELEASE_TIME` in the falling frame (gravity off: a cup let
go falls freely, and uniform gravity loads nothing in free fall), and its shape is compared with its rest shape.

Success (the label) needs all of:

- **held**: at the end of the task the cup has slipped less than `MAX_SLIP` (10 mm) and `MAX_TURN` (15°)
  relative to the hand since the squeeze settled, and it is off the table;
- **intact**: the volume enclosed by the wall and its rim never shrank by more than `MAX_VOLUME_LOSS`
  (10 %) during the trial: a wall pressed that far is near buckling (see the note below);
- **recovered** (the paper's "returned into its original shape when the grasp force is released"): the
  released wall springs back to within `MAX_RESIDUAL` (1 mm) of its rest shape after the best rigid fit
  (`residual_deformation`). This converges under mesh refinement (issue 38: `scripts/mesh_refinement.py`); the
  elastic wall fails it only when it stays buckled, or when the simulation broke down. The peak strain
  (`Scene.wall_strain`, ``peak_strain`` in the row) is recorded but no longer part of the label: averaged over
  centimetre edges it is a property of the mesh (it grows as the edges shrink), not of the cup; the stored
  datasets' ``recovered`` (until issue 38) also required ``peak_strain <= yield_strain``;
- **not spilled** (the paper's "content is not dislodged", which it measured by a balloon's inflation): the
  content fills ``fill_level`` of the cup's volume, so the squeeze displaces content past the rim (or, in a
  sealed bottle, forces the cap) once it takes more than the headroom ``1 - fill_level`` of the volume. The
  content is the paper's wet towels, which do not pour when the cup tilts, so the tilt is not counted. The fill
  level is the object's own (drawn with its spec in `shell.FAMILIES`' ``fill_level`` range, 0.85-0.98, so a
  spill happens at 2-15 % volume loss, mostly before the ``intact`` bound); the stored datasets' objects all
  have 0.9, which makes their ``spilled`` the same as not ``intact``.

A trial whose squeeze does not settle within `acquisition.SQUEEZE_TIME` is not lifted: its row says
``settled: false`` and carries no ``held``, ``recovered`` or ``spilled`` (None), and ``success`` false only
because a row needs a boolean; `jaxwork.evaluate` leaves it out of every accuracy (``--keep-unsettled`` judges it too).

The 270-trial dataset's trials predate the release and carry only ``held`` and ``intact``.

Everything measured is returned, not just the label.
"""

# As measured in the simulator: the procedural cups buckle at about a quarter of their volume; the released wall
# springs back to within 0.2 mm in 0.2 s even from a 40 % crush.

from __future__ import annotations

import math
import time

import numpy as np

from ..errors import JaxworkError
from ..tasks import TASK_NAMES
from . import scene as scene_module
from .acquisition import SQUEEZE_TIME, squeeze
from .scene import Scene

MAX_SLIP = 0.010  # m
MAX_TURN = 15.0  # degrees
MAX_VOLUME_LOSS = 0.10
MAX_RESIDUAL = 0.001  # m: the released wall's largest distance from its rest shape, after a rigid fit
RELEASE_TIME = 0.2  # s: long enough for a crushed wall to spring back (it takes about 0.1 s)
OPEN_FORCE = 5.0  # N: opening the jaws
START_OVERLAP = 1e-4  # m: a pad overlapping the wall this deep with the jaws open starts inside it
LIFT_HEIGHT = 0.05  # m


def _smooth(u: float) -> float:
    """Cosine ramp 0 → 1 on ``u`` in [0, 1] (zero velocity at both ends)."""
    u = min(max(u, 0.0), 1.0)
    return 0.5 - 0.5 * math.cos(math.pi * u)


def _relative(scene: Scene) -> np.ndarray:
    """The cup's pose in the hand frame (4x4)."""
    return np.linalg.inv(scene.hand_pose()) @ scene.object_pose()


def _turn_degrees(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (np.trace(R) - 1) / 2))))


def residual_deformation(scene: Scene) -> float:
    """The wall's largest distance from its rest shape after the best rigid fit (m)."""
    T = scene.object_pose()
    fitted = scene.rest_vertices @ T[:3, :3].T + T[:3, 3]
    return float(np.linalg.norm(scene.vertices() - fitted, axis=1).max())


def release(scene: Scene, duration: float = RELEASE_TIME) -> float:
    """Open the jaws and let the cup go for ``duration`` s in the falling frame (gravity off, restored after);
    returns its `residual_deformation`."""
    gravity = scene.model.opt.gravity.copy()
    scene.model.opt.gravity[:] = 0.0
    try:
        scene.set_grip(-OPEN_FORCE)
        scene.step(duration)
        return residual_deformation(scene)
    finally:
        scene.model.opt.gravity[:] = gravity


def _unsettled(scene, L_s, L_e, settle_time, volume_loss, strain, start_overlap, started, warnings_before) -> dict:
    """The row of a trial whose squeeze did not settle within `acquisition.SQUEEZE_TIME`: no lift, no outcome
    (``held``, ``recovered``, ``spilled`` None; ``success`` false only because a row needs a boolean:
    `jaxwork.evaluate.Dataset.settled` leaves it out)."""
    max_loss = float(max(volume_loss))
    return {
        "success": False, "held": None, "intact": bool(max_loss <= MAX_VOLUME_LOSS), "recovered": None,
        "spilled": None, "peak_strain": float(max(strain)), "residual": None, "contact": not math.isnan(L_s),
        "L_s": None if math.isnan(L_s) else float(L_s), "L_e": float(L_e),
        "squeeze": None if math.isnan(L_s) else float(L_s - L_e), "settled": False, "settle_time": settle_time,
        "slip": None, "turn": None, "lifted": None, "max_volume_loss": max_loss,
        "penetration": float(scene.penetration()), "start_overlap": bool(start_overlap),
        "healthy": bool(scene.healthy()), "sim_time": float(scene.data.time), "wall_s": time.perf_counter() - started,
        "solver_warnings": len(scene_module.WARNINGS) - warnings_before,
    }


def run_trial(scene: Scene, T_object_gripper: np.ndarray, width: float, task: str = "lift", *,
              squeeze_force: float = 20.0, lift_time: float = 0.3, rotate_time: float = 0.4,
              hold_time: float = 0.1, chunk: float = 0.001, squeeze_time: float = SQUEEZE_TIME) -> dict:
    """Run one trial; returns the outcome and what was measured (lengths in m, volumes as fractions).

    The squeeze must settle within ``squeeze_time`` (`acquisition.squeeze`) or the trial stops there, unlabelled
    (``settled`` false, ``held``, ``recovered``, ``spilled`` None).

    Keys: ``success``, ``held``, ``intact``, ``recovered``, ``spilled``, ``contact`` (both pads touched),
    ``L_s``, ``L_e``, ``squeeze`` (``L_s − L_e``), ``settled``, ``settle_time`` (s), ``slip`` (m), ``turn`` (deg),
    ``lifted`` (m the cup's lowest point rose), ``max_volume_loss``, ``peak_strain``, ``residual`` (m, after the
    release), ``penetration`` (deepest pad-wall overlap after the squeeze, m), ``start_overlap`` (pads overlapping
    the wall before closing), ``healthy`` (no NaN or runaway), ``sim_time``, ``wall_s``, ``solver_warnings``
    (MuJoCo warnings raised, e.g. an ill-conditioned solve on a crushed wall).
    """
    if task not in TASK_NAMES:
        raise JaxworkError(f"Unknown task {task!r}; choose one of {', '.join(TASK_NAMES)}.")
    started = time.perf_counter()
    warnings_before = len(scene_module.WARNINGS)
    T0 = np.asarray(T_object_gripper, dtype=float)
    scene.reset(T0, width)
    start_overlap = scene.penetration() > START_OVERLAP
    volume_loss, strain = [0.0], [0.0]

    def track():
        volume_loss.append(1.0 - scene.enclosed_volume() / scene.rest_volume)
        strain.append(scene.wall_strain())

    times: list = []
    L_s, L_e, settled = squeeze(scene, squeeze_force, times=times, max_time=squeeze_time)
    track()
    if not settled:  # the lift starts only from a settled squeeze: no label, `evaluate` leaves the trial out
        return _unsettled(scene, L_s, L_e, times[0], volume_loss, strain, start_overlap, started, warnings_before)
    contact = not math.isnan(L_s)
    penetration = scene.penetration()
    reference = _relative(scene)
    floor0 = scene.vertices()[:, 2].min()

    def move(duration, pose_at):
        t0 = scene.data.time
        while scene.data.time - t0 < duration - 1e-9:
            scene.set_hand(pose_at(min(1.0, (scene.data.time - t0 + chunk) / duration)))
            scene.step(chunk)
            track()
            if not scene.healthy():
                return False
        return True

    healthy = scene.healthy()
    lift = np.eye(4)

    def lifted_pose(u):
        lift[:3, 3] = [0.0, 0.0, LIFT_HEIGHT * _smooth(u)]
        return lift @ T0

    healthy = healthy and move(lift_time, lifted_pose) and move(hold_time, lambda u: lifted_pose(1.0))
    if task == "lift-rotate" and healthy:
        top = lifted_pose(1.0)

        def turned_pose(u):
            a = 0.5 * math.pi * _smooth(u)
            R = np.eye(4)
            R[1:3, 1:3] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
            pivot = top[:3, 3]
            R[:3, 3] = pivot - R[:3, :3] @ pivot  # rotate about the object's x axis through the grasp centre
            return R @ top

        healthy = move(rotate_time, turned_pose) and move(hold_time, lambda u: turned_pose(1.0))

    relative = _relative(scene)
    slip = float(np.linalg.norm(relative[:3, 3] - reference[:3, 3]))
    turn = _turn_degrees(reference[:3, :3].T @ relative[:3, :3])
    lifted = float(scene.vertices()[:, 2].min() - floor0)
    held = bool(healthy and contact and slip < MAX_SLIP and turn < MAX_TURN
                and lifted > LIFT_HEIGHT / 4)  # off the table: a cup left standing rises by ~0
    max_loss, peak_strain = float(max(volume_loss)), float(max(strain))
    intact = bool(max_loss <= MAX_VOLUME_LOSS)
    residual = release(scene) if healthy else float("nan")
    healthy = healthy and scene.healthy()
    recovered = bool(healthy and residual <= MAX_RESIDUAL)
    spilled = bool(max_loss > 1.0 - scene.shell.fill_level)
    return {
        "success": bool(held and intact and recovered and not spilled), "held": held, "intact": intact,
        "recovered": recovered, "spilled": spilled, "peak_strain": peak_strain,
        "residual": None if math.isnan(residual) else residual, "contact": contact,
        "L_s": None if math.isnan(L_s) else float(L_s), "L_e": float(L_e),
        "squeeze": None if math.isnan(L_s) else float(L_s - L_e), "settled": bool(settled),
        "settle_time": times[0],
        "slip": slip, "turn": turn, "lifted": lifted, "max_volume_loss": max_loss,
        "penetration": float(penetration), "start_overlap": bool(start_overlap), "healthy": bool(healthy),
        "sim_time": float(scene.data.time), "wall_s": time.perf_counter() - started,
        "solver_warnings": len(scene_module.WARNINGS) - warnings_before,
    }
