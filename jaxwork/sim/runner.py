"""The dataset runner: objects (simulated stiffness maps), a trial plan, and trials in parallel processes.

A dataset is a folder in the format `jaxwork.evaluate.load_dataset` reads:

- ``objects/NAME.json`` (mesh, stiffness map, mass, friction, the shell's parameters),
  ``NAME.obj``, a mesh shell's mid-surface ``NAME.surface.EXT``, ``NAME.stiffness.json`` and
  ``NAME.measurements.json`` (every acquisition closing);
- ``plan.jsonl``: the trials to run (id, object, task, planned and executed grasp pose, squeeze force);
- ``trials.jsonl``: one row per finished trial, appended as each finishes, so a rerun skips what is done.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import time
from pathlib import Path

import numpy as np

from ..errors import JaxworkError
from ..stiffness import write_stiffness_json
from ..tasks import TASK_NAMES
from .scene import TABLE_CLEARANCE
from .shell import CupShell, shell_from_dict
from .trials import START_OVERLAP


def pose_to_params(T: np.ndarray) -> list[float]:
    """4x4 → jaxlie SE3 parameters (qw, qx, qy, qz, x, y, z)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    q = np.array([w, x, y, z]) * (1 if w >= 0 else -1)
    return [*map(float, q), *map(float, T[:3, 3])]


def params_to_pose(params) -> np.ndarray:
    """jaxlie SE3 parameters (qw, qx, qy, qz, x, y, z) → 4x4."""
    from scipy.spatial.transform import Rotation

    w, x, y, z, *t = params
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = t
    return T


def _write_json(path: Path, data) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------- objects


def _acquire(args):
    shell, repeats, seed = args
    from .acquisition import acquire_stiffness

    started = time.perf_counter()
    acquisition = acquire_stiffness(shell, repeats=repeats, seed=seed)
    return shell, acquisition, time.perf_counter() - started


def build_objects(folder, shells: dict[str, CupShell], *, repeats: int = 5, processes: int | None = None,
                  progress: bool = True) -> None:
    """Acquire each shell's stiffness map (one process per object) and write ``folder/objects/``."""
    from tqdm.auto import tqdm

    out = Path(folder) / "objects"
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(shell, repeats, i) for i, shell in enumerate(shells.values())]
    with multiprocessing.get_context("spawn").Pool(processes or min(len(jobs), os.cpu_count() or 1)) as pool:
        for shell, acquisition, seconds in tqdm(pool.imap_unordered(_acquire, jobs), total=len(jobs),
                                                desc="stiffness acquisition", disable=not progress):
            smap = acquisition.stiffness_map
            tqdm.write(acquisition.summary(shell.name))
            description = shell.to_dict()
            if description.get("kind") == "mesh":  # the dataset keeps its own copy of the mid-surface, named relatively
                surface = f"{shell.name}.surface{Path(shell.path).suffix}"
                shutil.copyfile(shell.path, out / surface)
                description["path"] = surface
            shell.mesh().export(out / f"{shell.name}.obj")
            write_stiffness_json(smap, out / f"{shell.name}.stiffness.json")
            _write_json(out / f"{shell.name}.measurements.json", {"seconds": seconds, **acquisition.to_dict()})
            _write_json(out / f"{shell.name}.json", {
                "mesh": f"{shell.name}.obj", "stiffness": f"{shell.name}.stiffness.json", "mass": shell.total_mass,
                "center_of_mass": shell.center_of_mass().tolist(), "friction": shell.friction,
                "shell": description,
            })


def squeeze_report(folder, name: str, force: float = 20.0) -> dict:
    """An acquired object's stiffness range and the squeeze fraction its map predicts at ``force`` (N per jaw):
    at each map location, closing through the axis, ``δ = Σ_j (F / s_j + ε) / L`` over both jaws
    (`metrics.squeeze_fraction` of `metrics.work`), ``L`` twice the location's distance from the axis, ``s`` its
    stiffness on both sides. Returns ``stiffness`` and ``squeeze`` as ``(min, median, max)`` and a one-line
    ``text``."""
    import jax.numpy as jnp

    from ..metrics import DEFAULT_EPSILON, squeeze_fraction, work
    from ..stiffness import read_stiffness_json

    objects = Path(folder) / "objects"
    smap = read_stiffness_json(objects / json.loads((objects / f"{name}.json").read_text())["stiffness"])
    s = np.asarray(smap.stiffness, np.float64)
    L = 2 * np.hypot(*np.asarray(smap.locations, np.float64)[:, :2].T)
    forces = jnp.full((len(s), 2), force)
    compliance = jnp.asarray(np.repeat(1 / s[:, None], 2, axis=1))
    delta = np.asarray(squeeze_fraction(work(forces, compliance, DEFAULT_EPSILON), forces, jnp.asarray(L)))
    stats = {key: [float(np.min(x)), float(np.median(x)), float(np.max(x))] for key, x in
             (("stiffness", s), ("squeeze", delta))}
    (s0, s1, s2), (d0, d1, d2) = stats["stiffness"], stats["squeeze"]
    text = (f"{name}: stiffness {s0:,.0f} to {s2:,.0f} N/m (median {s1:,.0f}) over {len(s)} map points; predicted "
            f"squeeze at {force:g} N {100 * d0:.1f} to {100 * d2:.1f} % of the width (median {100 * d1:.1f} %)")
    return {**stats, "force": force, "text": text}


def load_shell(folder, name: str) -> CupShell:
    path = Path(folder) / "objects" / f"{name}.json"
    if not path.exists():
        raise JaxworkError(f"No object {name!r} in {path.parent}; run `python -m jaxwork.sim objects` first.")
    data = json.loads(path.read_text())["shell"]
    if data.get("kind") == "mesh" and not Path(data["path"]).is_absolute():  # a copy in the dataset's objects/
        data = {**data, "path": str(path.parent / data["path"])}
    return shell_from_dict(data)


def has_object(folder, name: str) -> bool:
    """Whether ``folder/objects/`` holds an acquired object ``name`` (its description and stiffness map)."""
    description = Path(folder) / "objects" / f"{name}.json"
    return description.exists() and (description.parent / json.loads(description.read_text())["stiffness"]).exists()


def load_object_model(folder, name: str):
    """The jaxwork `ObjectModel` of an acquired object: its shell with the stiffness map its description names."""
    objects = Path(folder) / "objects"
    stiffness = json.loads((objects / f"{name}.json").read_text())["stiffness"]
    return load_shell(folder, name).object_model(objects / stiffness)


# ------------------------------------------------------------------------------------------------ plan


ARMS = ("floor", "planned")
"""How hard a trial squeezes: ``"floor"``, the paper's robot, at the gripper's least force (``squeeze_force``,
20 N for the 2F-85) whatever the grasp needs; ``"planned"``, an arm that squeezes with `PLANNED_FACTOR` times
the grasp's minimal force (`planned_forces`)."""

PLANNED_FACTOR = 1.3
"""A planned-force arm's squeeze over the grasp's minimal force (the margin a controller would keep)."""

PLANNED_RANGE = (0.5, 235.0)
"""The planned-force arm's force range per pad (N): a finer gripper than the 2F-85 below, its 235 N above."""


def planned_forces(obj, poses: np.ndarray, widths: np.ndarray, task: str, friction: float) -> np.ndarray:
    """The planned-force arm's squeeze per pad ``(n,)`` (N) for grasps ``(n, 4, 4)``, ``(n,)`` on ``obj`` (an
    `objects.ObjectModel`, Coulomb ``friction``): `PLANNED_FACTOR` times the larger jaw's minimal force
    (`jaxwork.score` at the planned pose in float32, no perturbations, the worst task pose), within
    `PLANNED_RANGE`; a grasp that cannot hold the task within the range squeezes at its top."""
    import jax.numpy as jnp
    import jaxlie

    from ..gripper import Grasp, ParallelJawGripper
    from ..scoring import score

    low, high = PLANNED_RANGE
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, jnp.float32)), jnp.asarray(widths, jnp.float32))
    scores = score(obj, grasps, task, num_perturbations=0, gripper=ParallelJawGripper(min_force=low, max_force=high),
                   friction=friction, progress=False)
    need = np.asarray(scores.forces, np.float64)[:, 0].max(axis=(1, 2))  # (n,): the larger jaw, the worst pose
    held = np.asarray(scores.resisted)[:, 0].all(axis=1)
    return np.where(held, np.clip(PLANNED_FACTOR * need, low, high), high)


def pads_clear_table(T: np.ndarray, width: float, gripper) -> bool:
    """Whether both pads (the corners of ``gripper``'s pad faces, a `jaxwork.ParallelJawGripper`) of the grasp
    ``T`` opened ``width`` stay `TABLE_CLEARANCE` above the table."""
    corners = np.array([[0, sy * gripper.pad_width / 2, sz * gripper.pad_height / 2]
                        for sy in (-1, 1) for sz in (-1, 1)])
    pads = [(T[:3, :3] @ (corners + [side * width / 2, 0, 0]).T).T + T[:3, 3] for side in (-1, 1)]
    return bool(np.concatenate(pads)[:, 2].min() >= TABLE_CLEARANCE)


def grasp_region(T_object_gripper: np.ndarray, regions) -> str:
    """The name of the band of ``regions`` (``(name, z_low, z_high)``, a shell's `regions`) holding the grasp's
    centre."""
    z = float(T_object_gripper[2, 3])
    for name, low, high in regions:
        if low <= z < high:
            return name
    return regions[0][0] if z < regions[0][1] else regions[-1][0]


def select_by_region(grasps, regions, count: int) -> list[tuple[np.ndarray, float, str]]:
    """``count`` of ``grasps`` (``(T, width)`` in sampled order) taken from the ``regions`` in turn, bottom up, so that
    each region has its share while it has grasps (the paper planned grasps per region); each with its region's name."""
    queues = {name: [] for name, _, _ in regions}
    for T, width in grasps:
        queues[grasp_region(T, regions)].append((T, width))
    chosen: list = []
    while len(chosen) < count and any(queues.values()):
        for name, queue in queues.items():
            if queue and len(chosen) < count:
                T, width = queue.pop(0)
                chosen.append((T, width, name))
    return chosen


MAX_REDRAWS = 20
"""How often `plan_trials` draws an execution error again whose pads start inside the wall."""

def starts_inside_wall(scene, T_object_gripper: np.ndarray, width: float) -> bool:
    """Whether a pad overlaps the wall of ``scene``'s cup at rest with the hand at the pose, jaws ``width`` apart."""
    scene.reset(T_object_gripper, width)
    return scene.penetration() > START_OVERLAP


def draw_execution(noise, grasps, stds: tuple[float, float], scene):
    """An execution error (gripper-frame twist ``(6,)``, Gaussian with ``stds`` m and rad per axis) shared by the
    planned grasps ``[(T, width), ...]``, drawn again up to `MAX_REDRAWS` times while a pad of any of them starts
    inside the wall of ``scene`` (None: never); returns ``(twist, executed poses, redraws)``."""
    from ..sampling import se3_exp

    redraws = 0
    while True:
        twist = np.concatenate([noise.normal(0, stds[0], 3), noise.normal(0, stds[1], 3)])
        executed = [T @ se3_exp(twist[None])[0] for T, _ in grasps]
        if scene is None or redraws == MAX_REDRAWS or not any(
                starts_inside_wall(scene, E, width) for E, (_, width) in zip(executed, grasps, strict=True)):
            return twist, executed, redraws
        redraws += 1


def plan_grasps(shell, count: int, seed: int, gripper=None, pinches: bool = False
                ) -> list[tuple[np.ndarray, float, str]]:
    """``count`` antipodal grasps ``(T, width, region)`` on ``shell``: sampled area-uniformly (8× as many), kept
    where both pads clear the table, taken from the shell's regions in turn (`select_by_region`). ``pinches``:
    thin-wall pinches with one finger inside an open container may be among them (`sample_antipodal_grasps`)."""
    from ..gripper import ParallelJawGripper
    from ..sampling import sample_antipodal_grasps

    gripper = gripper or ParallelJawGripper()
    poses, widths, _ = sample_antipodal_grasps(shell.mesh(), 8 * count, gripper, shell.friction, seed,
                                               pinches=pinches)
    clear = [(T, float(width)) for T, width in zip(poses, widths, strict=True) if pads_clear_table(T, width, gripper)]
    chosen = select_by_region(clear, shell.regions(), count)
    if len(chosen) < count:
        raise JaxworkError(f"Only {len(chosen)} of {count} grasps on {shell.name} clear the table.")
    return chosen


def plan_trials(folder, names, *, grasps_per_object: int = 40, tasks=TASK_NAMES,
                squeeze_force: float = 20.0, repeats: int = 2, translation_std: float | None = None,
                rotation_std: float | None = None, seed: int = 0, arms=("floor",), append: bool = False,
                redraw_overlaps: bool = False, pinches: bool = False) -> int:
    """Sample antipodal grasps over each object (area-uniform, so they cover it; good and bad alike), keep
    those whose pads clear the table, take them from the shell's regions in turn (`select_by_region`: rim, middle
    and bottom of a cup; cap, neck, shoulder, body and base of a bottle), and write ``repeats`` trials per grasp,
    task and arm (`ARMS`) to
    ``plan.jsonl``; a ``"floor"`` trial squeezes at ``squeeze_force``, a ``"planned"`` one at the grasp's
    `planned_forces` for its task (scored on the object's acquired stiffness map).

    Each trial executes its grasp with a pose error, as a robot does (the paper repeated each real grasp 5
    times): a gripper-frame twist with Gaussian translation and rotation of ``translation_std`` m and
    ``rotation_std`` rad per axis, by default the perturbations the metrics assume
    (`gripper.TRANSLATION_STD`, `gripper.ROTATION_STD`); 0 executes the planned pose. A row holds the planned
    pose (``T_object_gripper``, what the metrics score) and the executed one.

    With ``redraw_overlaps`` an execution error whose pads start inside the wall (`starts_inside_wall`) is
    drawn again, up to `MAX_REDRAWS` times (a robot's pad cannot start in the wall; the stored dataset was planned
    without it, and 51 of its 270 trials started so); the row's ``redraws`` says how often.

    With ``pinches`` the grasps may pinch a wall with one finger inside an open container (`plan_grasps`).

    With ``append`` an existing plan keeps the trials of other objects (`python -m jaxwork.sim build` adds
    objects to a dataset); planning is deterministic in ``seed``, so replanned trials keep their ids and a
    rerun skips those already run.

    Returns the number of trials in the plan.
    """
    from ..gripper import ROTATION_STD, TRANSLATION_STD
    from .scene import Scene

    translation_std = TRANSLATION_STD if translation_std is None else translation_std
    rotation_std = ROTATION_STD if rotation_std is None else rotation_std
    if repeats < 1:
        raise JaxworkError(f"repeats must be at least 1, got {repeats}.")
    unknown = [arm for arm in arms if arm not in ARMS]
    if unknown or not arms:
        raise JaxworkError(f"Unknown arms {unknown or list(arms)}; choose from {', '.join(ARMS)}.")
    noise = np.random.default_rng(seed)

    rows = []
    for name in names:
        shell = load_shell(folder, name)
        chosen = plan_grasps(shell, grasps_per_object, seed, pinches=pinches)
        forces = {("floor", task): np.full(len(chosen), squeeze_force) for task in tasks}
        if "planned" in arms:
            obj = load_object_model(folder, name)
            for task in tasks:
                forces["planned", task] = planned_forces(obj, np.array([c[0] for c in chosen]),
                                                         np.array([c[1] for c in chosen]), task, shell.friction)
        scene = Scene(shell) if redraw_overlaps else None
        for kept, (T, width, region) in enumerate(chosen):
            for task in tasks:
                for arm in arms:
                    for r in range(repeats):
                        twist, (executed,), redraws = draw_execution(noise, [(T, width)],
                                                                     (translation_std, rotation_std), scene)
                        label = "" if arm == "floor" else f"-{arm}"  # floor ids as in the stored dataset
                        rows.append({"id": f"{name}-{kept:03d}-{task}{label}-{r}", "object": name, "task": task,
                                     "grasp": kept, "region": region, "repeat": r, "arm": arm,
                                     "T_object_gripper": pose_to_params(T),
                                     "width": width, "squeeze_force": float(forces[arm, task][kept]),
                                     "force_range": list(PLANNED_RANGE) if arm == "planned" else None,
                                     "executed_T_object_gripper": pose_to_params(executed),
                                     "execution_twist": twist.tolist(),
                                     **({"redraws": redraws} if scene is not None else {})})
    path = Path(folder) / "plan.jsonl"
    if append and path.exists():  # other objects' planned trials stay; these objects' are planned anew
        kept_rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        rows = [r for r in kept_rows if r["object"] not in set(names)] + rows
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
    os.replace(tmp, path)
    return len(rows)


# ---------------------------------------------------------------------------------------------- trials

_SCENES: dict = {}


def _trial(args):
    folder, spec = args
    from .scene import Scene
    from .trials import run_trial

    row = dict(spec)
    try:
        if spec["object"] not in _SCENES:
            _SCENES[spec["object"]] = Scene(load_shell(folder, spec["object"]))
        pose = spec.get("executed_T_object_gripper", spec["T_object_gripper"])
        outcome = run_trial(_SCENES[spec["object"]], params_to_pose(pose), spec["width"], spec["task"],
                            squeeze_force=spec["squeeze_force"])
        row.update(outcome)
    except Exception as error:  # one failed simulation must not stop the dataset; it is recorded
        row["error"] = f"{type(error).__name__}: {error}"
    return row


def run_trials(folder, *, processes: int | None = None, limit: int | None = None, progress: bool = True) -> int:
    """Run the planned trials not yet in ``trials.jsonl``, one process per core, appending rows as they
    finish. Returns the number run now."""
    from tqdm.auto import tqdm

    folder = Path(folder)
    plan_path = folder / "plan.jsonl"
    if not plan_path.exists():
        raise JaxworkError(f"No plan in {folder}; run `python -m jaxwork.sim plan` first.")
    plan = [json.loads(line) for line in plan_path.read_text().splitlines() if line.strip()]
    out = folder / "trials.jsonl"
    done = set()
    if out.exists():
        for line in out.read_text().splitlines():
            try:
                done.add(json.loads(line)["id"])
            except (json.JSONDecodeError, KeyError):
                continue  # a line cut off by an interrupted run is rerun
    todo = [spec for spec in plan if spec["id"] not in done][:limit]
    if not todo:
        return 0
    with out.open("a") as f, multiprocessing.get_context("spawn").Pool(processes or os.cpu_count() or 1) as pool:
        for row in tqdm(pool.imap_unordered(_trial, [(str(folder), s) for s in todo]), total=len(todo),
                        desc="grasp trials", disable=not progress):
            f.write(json.dumps(row) + "\n")
            f.flush()
    return len(todo)
