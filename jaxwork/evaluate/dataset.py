"""The dataset of grasp trials: its folder format, loading and checking it, and scoring every trial.

A dataset is a folder:

- ``trials.jsonl``: one JSON object per line with (at least) ``object`` (a name in ``objects/``), ``task``
  (one of `jaxwork.tasks.TASK_NAMES`), ``T_object_gripper`` (7 floats, jaxlie's ``wxyz_xyz``: the gripper pose
  in the object frame), ``width`` (opening before closing, m) and ``success`` (the label); usually also
  ``id``, ``squeeze_force`` (N per pad; the scoring gripper's maximum force, see `score_dataset`), ``arm``,
  ``force_range``, ``settled`` (false where the squeeze never settled: `tables.table` leaves such trials out)
  and measured extras, which are kept but not used. Rows with ``"error"`` set (a
  failed simulation) are skipped and counted.
- ``objects/NAME.json``: ``{"mesh": "NAME.obj", "stiffness": "NAME.stiffness.json", "mass": kg,
  "center_of_mass": [x, y, z] or null, "friction": mu}``, paths relative to ``objects/``.

The default dataset is ``jaxwork/data/sim_trials/`` inside the package.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ..errors import JaxworkError
from ..tasks import TASK_NAMES

_DATA = Path(__file__).parent.parent / "data"  # jaxwork/data, the package data

DEFAULT_DATASET = _DATA / "sim_trials"
"""The dataset `load_dataset` reads when given no path: 270 trials on three procedural cups at 20 N, before the
oracle released its cups (``held`` and ``intact`` only)."""

ORACLE_DATASET = _DATA / "oracle_trials"
"""The second stored dataset (`python -m jaxwork.sim build`): four cups with fills resting on the bottom, both
tasks, both arms (``floor`` at 20 N and ``planned``), 15 planned grasps per object and 5 noisy executions per
grasp, task and arm, with the release (``recovered``) and the spill proxy (``spilled``)."""

METRICS = ("q_r", "q_f", "q_w")
"""The paper's quality metrics, in its column order."""

VARIANTS = ("q_w_applied", "q_w_squeeze", "q_w_squeeze_ratio", "applied_work")
"""Predictors beside the paper's: ``q_w_applied``, q_w over the applied-force work ``W_a``
(``QualitySpec(forces="applied")``, `metrics.applied_forces`); ``q_w_squeeze``, q_w over ``W_a`` with the
squeeze normalisation (``normalization="squeeze"``: ``mean_k r_k exp(−δ_k / δ_0)``, `metrics`);
``q_w_squeeze_ratio``, the same with ``mean_k r_k / (1 + δ_k / δ_0)`` (``normalization="squeeze_ratio"``);
``applied_work``, ``1 / E[W_a]`` (1/J) over the resisted perturbations alone (less work predicts success)."""

BASELINES = ("stiffness", "neg_squeeze", "object_identity", "intact")
"""Trivial predictors beside the metrics. ``stiffness``: the harmonic mean of the map's stiffness at the two
nominal contacts (N/m), no mechanics; ``neg_squeeze``: ``−δ``, minus the squeeze fraction of the nominal grasp
(`metrics.squeeze_fraction` of the applied-force work, the ``δ`` that ``q_w_squeeze`` discounts by, at the
unperturbed pose; the largest over a task's poses), so that a shallower squeeze predicts success;
``object_identity``: the success rate of the trial's object on the training folds, a predictor that knows only
which object it is (computed by `tables.table` from the labels, not stored with the scores; an object absent
from the training trials, as in leave-one-object-out, gets the pooled training rate, a constant);
``intact``: the oracle's own ``intact`` flag of the trial (1 or 0, present when every row has it), a ceiling
rather than a predictor: it knows whether the trial crushed, and only the drops are left to guess."""

PREDICTORS = (*METRICS, *VARIANTS, *BASELINES)
"""Every column `table` scores, when the scores hold it (the paper's three are required; ``object_identity``
is always scored)."""

OBJECT_IDENTITY = "object_identity"
"""The baseline `table` derives from the trials' objects and labels (no score column)."""

DIAGNOSTICS = ("expected_work", "contact_stiffness")
DEFAULT_SQUEEZE_FORCE = 20.0  # N per pad, the 2F-85's least and the paper's grasping force

_REQUIRED = ("object", "task", "T_object_gripper", "width", "success")


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Grasp trials and the objects they were run on.

    Attributes:
        rows: the usable trials (dicts as read, in file order; rows with ``"error"`` set are left out).
        objects: object name -> `jaxwork.objects.ObjectModel`, for every object the rows name.
        friction: object name -> friction coefficient.
        path: the dataset folder.
        skipped: how many rows were left out for an ``"error"``.
        lines: the line of ``trials.jsonl`` each row came from (1-based), aligned with ``rows``.
    """

    rows: list[dict]
    objects: dict
    friction: dict[str, float]
    path: Path
    skipped: int = 0
    lines: list[int] = dataclasses.field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rows)

    def labels(self) -> np.ndarray:
        """``success`` of every row, ``(n,)`` bool."""
        return np.array([bool(row["success"]) for row in self.rows], dtype=bool)

    def ids(self) -> list[str]:
        """The trial id of every row: its ``id`` field, else ``"line N"`` (its line in ``trials.jsonl``).

        Raises:
            JaxworkError: when two rows share an id.
        """
        lines = self.lines or range(1, len(self.rows) + 1)
        ids = [str(row["id"]) if row.get("id") is not None else f"line {n}"
               for row, n in zip(self.rows, lines, strict=True)]
        if len(set(ids)) != len(ids):
            twice = next(i for i in ids if ids.count(i) > 1)
            raise JaxworkError(f"Trial id {twice!r} names more than one trial of {self.path / 'trials.jsonl'}.")
        return ids

    def settled(self) -> np.ndarray:
        """Whether each row's squeeze settled before the lift, ``(n,)`` bool: False only where ``"settled"`` is
        false (rows without the field count as settled)."""
        return np.array([row.get("settled") is not False for row in self.rows], dtype=bool)

    def only_settled(self) -> Dataset:
        """This dataset without the rows whose squeeze did not settle (`settled`), counted in ``skipped``."""
        keep = self.settled()
        return dataclasses.replace(self, rows=[row for row, k in zip(self.rows, keep, strict=True) if k],
                                   skipped=self.skipped + int((~keep).sum()))

    def planned_grasps(self) -> np.ndarray:
        """The planned grasp of every row as an integer code ``(n,)``: rows of one object with the same planned
        pose and opening (the repeated executions of one grasp, whatever the task) share it."""
        keys = [(row["object"], tuple(row["T_object_gripper"]), row["width"]) for row in self.rows]
        codes = {key: k for k, key in enumerate(dict.fromkeys(keys))}
        return np.array([codes[key] for key in keys], dtype=np.int64)

    def arms(self) -> list[str]:
        """The arm of every row: its ``arm`` field, else its squeeze force (``"20 N"``; 20 N when absent)."""
        def arm(row):
            if row.get("arm"):
                return str(row["arm"])
            return f"{float(row.get('squeeze_force', DEFAULT_SQUEEZE_FORCE)):g} N"

        return [arm(row) for row in self.rows]


def load_dataset(path=None, *, objects: bool = True) -> Dataset:
    """Read the dataset folder ``path`` (default `DEFAULT_DATASET`) and load the objects its trials name
    (``objects=False``: only check that each has its ``objects/NAME.json``, and leave ``Dataset.objects`` and
    ``Dataset.friction`` empty; what the tables need, without meshes or JAX).

    Every usable row is checked: the required keys (``object``, ``task``, ``T_object_gripper``, ``width``,
    ``success``), a known task, 7 finite pose numbers with a unit quaternion (it is renormalised), a positive
    width, a boolean label. Unknown keys are kept and ignored.

    Raises:
        JaxworkError: for a missing folder or ``trials.jsonl``, a malformed line (named by its number), a row
            naming an object without ``objects/NAME.json``, a bad object file, or no usable rows at all.
    """
    default = path is None
    folder = Path(DEFAULT_DATASET if default else path)
    if not folder.is_dir():
        if default:
            raise JaxworkError(f"The default dataset {folder} does not exist yet; give the folder of a dataset "
                               "of grasp trials.")
        raise JaxworkError(f"Dataset folder {folder} does not exist.")
    trials = folder / "trials.jsonl"
    if not trials.is_file():
        raise JaxworkError(f"Dataset folder {folder} has no trials.jsonl.")

    rows, skipped, first_line, lines = [], 0, {}, []
    with open(trials, encoding="utf-8") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            where = f"{trials}, line {number}"
            try:
                row = json.loads(line)
            except json.JSONDecodeError as e:
                raise JaxworkError(f"{where} is not valid JSON ({e.msg}).") from None
            if not isinstance(row, dict):
                raise JaxworkError(f"{where} is not a JSON object.")
            if row.get("error"):  # a failed simulation: no outcome to predict
                skipped += 1
                continue
            rows.append(_checked_row(row, where))
            lines.append(number)
            first_line.setdefault(row["object"], number)
    if not rows:
        raise JaxworkError(f"{trials} has no usable trials ({skipped} skipped for errors).")

    models, friction = {}, {}
    for name, number in first_line.items():
        where = f"{trials}, line {number}"
        if not objects:
            if not (folder / "objects" / f"{name}.json").is_file():
                raise JaxworkError(f"{where} names object {name!r}, but {folder / 'objects' / name}.json does not "
                                   "exist.")
            continue
        models[name], friction[name] = _load_object(folder / "objects", name, where)
    return Dataset(rows=rows, objects=models, friction=friction, path=folder, skipped=skipped, lines=lines)


def _checked_row(row: dict, where: str) -> dict:
    missing = [key for key in _REQUIRED if key not in row]
    if missing:
        raise JaxworkError(f"{where} lacks {', '.join(missing)}.")
    if not isinstance(row["object"], str) or not row["object"]:
        raise JaxworkError(f"{where}: object must be a name, got {row['object']!r}.")
    if row["task"] not in TASK_NAMES:
        raise JaxworkError(f"{where}: unknown task {row['task']!r}; expected one of {', '.join(TASK_NAMES)}.")
    if not isinstance(row["success"], bool):
        raise JaxworkError(f"{where}: success must be true or false, got {row['success']!r}.")
    try:
        pose = np.asarray(row["T_object_gripper"], dtype=np.float64)
        width = float(row["width"])
    except (TypeError, ValueError):
        raise JaxworkError(f"{where}: T_object_gripper must be 7 numbers and width a number.") from None
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise JaxworkError(f"{where}: T_object_gripper must be 7 finite numbers (qw qx qy qz x y z).")
    norm = float(np.linalg.norm(pose[:4]))
    if abs(norm - 1) > 1e-3:  # more than rounding: not a rotation at all
        raise JaxworkError(f"{where}: the quaternion of T_object_gripper has norm {norm:.4g}, not 1.")
    if not (math.isfinite(width) and width > 0):
        raise JaxworkError(f"{where}: width must be a positive number of metres, got {row['width']!r}.")
    pose[:4] /= norm
    return {**row, "T_object_gripper": pose.tolist(), "width": width}


def _load_object(objects_dir: Path, name: str, where: str):
    from ..friction import DEFAULT_FRICTION
    from ..objects import load_object

    spec_path = objects_dir / f"{name}.json"
    if not spec_path.is_file():
        raise JaxworkError(f"{where} names object {name!r}, but {spec_path} does not exist.")
    try:
        spec = json.loads(spec_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise JaxworkError(f"Object file {spec_path} is not valid JSON ({type(e).__name__}).") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("mesh"), str) or "mass" not in spec:
        raise JaxworkError(f"Object file {spec_path} must be a JSON object with a mesh file name and a mass.")
    friction = spec.get("friction", DEFAULT_FRICTION)
    if isinstance(friction, bool) or not isinstance(friction, int | float) or not friction > 0:
        raise JaxworkError(f"Object file {spec_path}: friction must be a positive number, got {friction!r}.")
    stiffness = spec.get("stiffness")
    if stiffness is not None and not isinstance(stiffness, str):
        raise JaxworkError(f"Object file {spec_path}: stiffness must be a file name or null, got {stiffness!r}.")
    obj = load_object(objects_dir / spec["mesh"], mass=spec["mass"], center_of_mass=spec.get("center_of_mass"),
                      stiffness=None if stiffness is None else objects_dir / stiffness, name=name)
    return obj, float(friction)



# ---------------------------------------------------------------------------------------------- scoring


def score_dataset(dataset: Dataset, *, num_perturbations: int | None = None, seed: int = 0, dtype=np.float32,
                  max_force: float | None = None, progress: bool = True) -> dict[str, np.ndarray]:
    """q_r, q_f and q_w of every trial, ``{"q_r": (n,), "q_f": (n,), "q_w": (n,)}`` float64 aligned with
    ``dataset.rows``, the `VARIANTS` and `BASELINES` (all but ``object_identity``, which `tables.table` derives
    from the labels), and two diagnostics: ``expected_work`` (J, the mean work
    over resisted perturbations) and ``contact_stiffness`` (N/m, the same as ``stiffness``).

    Each object's distinct planned grasps (pose ``T_object_gripper``, opening, squeeze force) are scored
    once, for all the tasks its rows ask for, in one `jaxwork.score_tasks` call (contacts computed once;
    the object's friction, ``num_perturbations`` pose perturbations drawn from ``seed``, default
    `jaxwork.gripper.DEFAULT_PERTURBATIONS`, in ``dtype``);
    repeated executions of one planned grasp share its score. The gripper's ``max_force`` is, as in the
    paper (§V: "F_max is the maximal grasp force used in the experiments"), the force the trial squeezed
    with (its ``squeeze_force``, 20 N when absent): a grasp needing more cannot hold, and ``F_max`` and
    ``W_max`` normalise q_f and q_w. Give ``max_force`` (N per jaw) to score every trial with one gripper
    instead (235 N: the 2F-85's rated maximum). The gripper's least force (for ``W_a``) is 20 N, or the squeeze
    force where that is lower. A row with ``force_range`` ``[least, most]`` (N per jaw; the planned-force arm's
    gripper, `jaxwork.sim.runner.PLANNED_RANGE`) is scored with that gripper instead. The variants come from a
    second scoring with ``QualitySpec(forces="applied")`` (the same perturbations, so the same contacts and verdicts),
    ``q_w_squeeze`` from its outcomes with the squeeze normalisation (`scoring.Scores.with_quality`);
    ``neg_squeeze`` from a third, of the unperturbed grasps alone (``num_perturbations=0``, applied forces).
    """
    import jax.numpy as jnp
    import jaxlie

    from ..gripper import DEFAULT_PERTURBATIONS, Grasp, ParallelJawGripper
    from ..metrics import QUALITY_VARIANTS
    from ..scoring import score_tasks
    from ..tasks import Task

    if max_force is not None and not (np.isfinite(max_force) and max_force > 0):
        raise JaxworkError(f"max_force must be a positive force (N), got {max_force}.")
    num_perturbations = DEFAULT_PERTURBATIONS if num_perturbations is None else num_perturbations
    scored_columns = [p for p in PREDICTORS if p != OBJECT_IDENTITY]
    out = {metric: np.full(len(dataset.rows), np.nan) for metric in (*scored_columns, *DIAGNOSTICS)}
    groups: dict[tuple[str, float, float], list[int]] = {}
    for i, row in enumerate(dataset.rows):
        if max_force is not None:
            low, high = min(20.0, max_force), max_force
        elif row.get("force_range"):
            low, high = map(float, row["force_range"])
        else:
            high = float(row.get("squeeze_force", DEFAULT_SQUEEZE_FORCE))
            low = min(20.0, high)
        groups.setdefault((row["object"], low, high), []).append(i)
    for (name, low, high), index in groups.items():
        keys = {i: (tuple(dataset.rows[i]["T_object_gripper"]), dataset.rows[i]["width"]) for i in index}
        unique = list(dict.fromkeys(keys.values()))
        where = {key: k for k, key in enumerate(unique)}
        tasks = [t for t in TASK_NAMES if any(dataset.rows[i]["task"] == t for i in index)]
        gripper = ParallelJawGripper(min_force=low, max_force=high)
        params = np.array([key[0] for key in unique], dtype=np.float64)
        width = np.array([key[1] for key in unique], dtype=np.float64)
        grasps = Grasp(jaxlie.SE3(jnp.asarray(params, dtype)), jnp.asarray(width, dtype))
        scored, applied, nominal = (score_tasks(dataset.objects[name], grasps, [Task.named(t) for t in tasks],
                                                friction=dataset.friction[name], gripper=gripper,
                                                num_perturbations=k, seed=seed, dtype=dtype, progress=progress,
                                                quality=QUALITY_VARIANTS[spec])
                                    for spec, k in (("q_w", num_perturbations), ("q_w_applied", num_perturbations),
                                                    ("q_w_applied", 0)))
        for task, scores in scored.items():
            rows = [i for i in index if dataset.rows[i]["task"] == task]
            at = np.array([where[keys[i]] for i in rows])
            for metric in METRICS:
                out[metric][rows] = np.asarray(getattr(scores, metric), np.float64)[at]
            out["q_w_applied"][rows] = np.asarray(applied[task].q_w, np.float64)[at]
            squeezed = applied[task].with_quality(QUALITY_VARIANTS["q_w_squeeze"])
            out["q_w_squeeze"][rows] = np.asarray(squeezed.q_w, np.float64)[at]
            ratio = applied[task].with_quality(QUALITY_VARIANTS["q_w_squeeze_ratio"])
            out["q_w_squeeze_ratio"][rows] = np.asarray(ratio.q_w, np.float64)[at]
            out["applied_work"][rows] = 1.0 / np.asarray(applied[task].expected_work, np.float64)[at]
            squeeze = np.asarray(nominal[task].squeeze, np.float64)  # (n, 1, T): the unperturbed pose alone
            out["neg_squeeze"][rows] = -squeeze.max(axis=(1, 2))[at]
            out["expected_work"][rows] = np.asarray(scores.expected_work, np.float64)[at]
            stiffness = np.asarray(scores.contact_stiffness, np.float64)[at]
            out["contact_stiffness"][rows] = out["stiffness"][rows] = 2.0 / np.sum(1.0 / stiffness, axis=-1)
    if all("intact" in row for row in dataset.rows):
        out["intact"] = np.array([float(bool(row["intact"])) for row in dataset.rows])
    else:
        del out["intact"]
    return out
