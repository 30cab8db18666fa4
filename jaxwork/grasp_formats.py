"""Grasp sets from the field (host side): ACRONYM/GraspGen HDF5 and JSON, isaac_grasp YAML, graspnetAPI arrays,
DefGraspSim poses, and jaxwork's own tables; and scores written back beside an ACRONYM file's labels.

`read_grasps` detects a file's format (`detect_format`: from the suffix, then the contents) and returns a
`GraspSet`: the poses in jaxwork's gripper frame (origin midway between the pads, ``x`` the closing axis,
``z`` the approach direction), the widths, the object the file names and its labels, and a one-line note that
says which format and which frame conversion it assumed. `write_grasps` writes each format (the inverse
conversion), and `write_acronym_scores` a copy of an ACRONYM/GraspGen HDF5 file with
``grasps/qualities/jaxwork/{q_r, q_f, q_w, ...}`` added.

Frame conversions, one per format (the gripper's numbers come from `gripper.ParallelJawGripper`):

- ``acronym``, ``graspgen-json``, ``isaac-grasp``, ``defgraspsim``: the file gives the *hand* frame (the Franka
  hand's for ACRONYM: approach ``+z``, fingers along ``±x``); `gripper.hand_to_gripper` moves it
  ``gripper.pad_offset`` along ``z`` to the pad centre (0.1034 m for the ``franka`` preset), axes unchanged.
  The opening is twice ACRONYM's per-finger ``gripper/configuration`` (0.04 m for an open Panda), else the
  gripper's stroke, never more than the stroke.
- ``graspnet``: graspnetAPI's gripper frame has the approach along its ``x``, the closing (width) along its
  ``y`` and the pad height along its ``z`` (graspnetAPI's ``plot_gripper_pro_max``); so jaxwork's axes are
  graspnet's ``(y, z, x)`` columns. The translation, the grasp point the fingertips pass by graspnet's
  ``depth``, is taken as the pad centre (an assumption: the pads are centred on the planned grasp point); the
  width is graspnet's.
- ``table``: jaxwork's own (`io.read_grasps`), unchanged.
"""

from __future__ import annotations

import dataclasses
import io
import json
import os
import warnings
from pathlib import Path

import numpy as np

from .errors import JaxworkError
from .gripper import PRESETS, Grasp, ParallelJawGripper, gripper_to_hand, hand_to_gripper
from .io import TABLE_SUFFIXES, atomic_open
from .io import read_grasps as read_table_grasps

GRASP_FORMATS = ("table", "acronym", "graspgen-json", "isaac-grasp", "graspnet", "defgraspsim")
"""The formats `read_grasps` reads and `write_grasps` writes (``table``: read only here, `io.write_table`
writes it)."""

HAND_FRAME_FORMATS = ("acronym", "graspgen-json", "isaac-grasp", "defgraspsim")
"""The formats whose poses are of the gripper's hand frame (`gripper.hand_to_gripper`)."""

GRIPPER_NAMES = {"panda": "franka", "franka": "franka", "franka_panda": "franka", "robotiq_2f_85": "robotiq-2f85",
                 "robotiq-2f85": "robotiq-2f85", "robotiq_2f_140": "robotiq-2f140",
                 "robotiq-2f140": "robotiq-2f140"}
"""Gripper names as grasp files write them, and the preset (`gripper.PRESETS`) each stands for."""

MESH_UNIT_LIMIT = 2.0
"""A mesh whose bounding box is larger than this (m) along some axis is likely in other units (mm, or a
dataset's own): loading it warns and names ``--scale``."""

DEFGRASPSIM_KEYS = ("poses", "grasp_poses", "grasp_candidate_poses")
"""Datasets of a DefGraspSim pose file tried in turn, each ``(N, 7)`` ``[px, py, pz, w, x, y, z]``."""

GRASPNET_COLUMNS = 17
"""graspnetAPI's grasp array: ``[score, width, height, depth, R (9, row-major), t (3), object_id]``."""

JAXWORK_LABELS = ("q_r", "q_f", "q_w", "resisted_fraction", "expected_force", "expected_work")
"""The per-grasp scores `write_acronym_scores` writes under ``grasps/qualities/jaxwork``."""


@dataclasses.dataclass(frozen=True)
class GraspSet:
    """Grasps read from a file, in jaxwork's gripper frame (float64, host side).

    Attributes:
        T_object_gripper: poses ``(n, 4, 4)`` in the (scaled) object frame.
        widths: openings ``(n,)`` (m).
        format: one of `GRASP_FORMATS`.
        note: one line: the format assumed and the frame conversion made.
        gripper: the gripper the conversion used.
        path: the file read.
        object_file: the object's mesh the file names, resolved against the file's folder, or ``None``.
        scale: the factor the file says brings that mesh to metres, or ``None``.
        labels: the file's per-grasp labels by name, each ``(n,)`` (ACRONYM's ``flex/object_in_gripper``,
            graspnet's ``score``, isaac_grasp's ``confidence``, ...).
        extra: what a writer needs to give the file back unchanged besides the poses (graspnet's height,
            depth and object id).
    """

    T_object_gripper: np.ndarray
    widths: np.ndarray
    format: str
    note: str
    gripper: ParallelJawGripper
    path: str
    object_file: str | None = None
    scale: float | None = None
    labels: dict = dataclasses.field(default_factory=dict)
    extra: dict = dataclasses.field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.widths)

    def grasps(self, dtype=None) -> Grasp:
        """The grasps as a batched `Grasp` ``(n,)`` in ``dtype`` (default float32)."""
        import jax.numpy as jnp
        import jaxlie

        dtype = dtype or jnp.float32
        pose = jaxlie.SE3.from_matrix(jnp.asarray(self.T_object_gripper, jnp.float64 if dtype == jnp.float64
                                                  else jnp.float32))
        return Grasp(jaxlie.SE3(pose.wxyz_xyz.astype(dtype)), jnp.asarray(self.widths, dtype))


# ---------------------------------------------------------------------------------------------------------
# Detection


def _is_hdf5(path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == b"\x89HDF\r\n\x1a\n"
    except OSError:
        return False


def detect_format(path) -> str:
    """The format (`GRASP_FORMATS`) of a grasp file, from its suffix and, where a suffix is shared, its contents.

    Raises:
        JaxworkError: when the file is missing or in none of the formats.
    """
    path = str(path)
    if not os.path.isfile(path):
        raise JaxworkError(f"Grasp file {path} does not exist.")
    suffix = os.path.splitext(path)[1].lower()
    if suffix in (".h5", ".hdf5") or _is_hdf5(path):
        import h5py

        try:
            with h5py.File(path, "r") as f:
                if "grasps" in f and isinstance(f["grasps"], h5py.Group):
                    return "acronym"
                if any(k in f and getattr(f[k], "shape", None) is not None and f[k].shape[-1:] == (7,)
                       for k in DEFGRASPSIM_KEYS):
                    return "defgraspsim"
        except OSError as e:
            raise JaxworkError(f"Grasp file {path} could not be read as HDF5 ({type(e).__name__}).") from None
        raise JaxworkError(f"HDF5 grasp file {path} has neither grasps/transforms (ACRONYM) nor an (N, 7) "
                           f"{'/'.join(DEFGRASPSIM_KEYS)} dataset (DefGraspSim).")
    if suffix == ".npy":
        return "graspnet"
    if suffix in (".yaml", ".yml"):
        return "isaac-grasp"
    if suffix == ".json":
        try:
            with open(path) as f:
                data = json.load(f)
        except (OSError, ValueError) as e:
            raise JaxworkError(f"Grasp file {path} could not be read ({type(e).__name__}).") from None
        if isinstance(data, dict) and isinstance(data.get("grasps"), dict):
            return "graspgen-json"
        return "table"
    if suffix in TABLE_SUFFIXES:
        return "table"
    raise JaxworkError(f"Grasp file {path} is in no known format (by its suffix); give one of "
                       f"{', '.join(GRASP_FORMATS)}.")


# ---------------------------------------------------------------------------------------------------------
# Reading


def read_grasps(path, format: str | None = None, gripper: ParallelJawGripper | None = None) -> GraspSet:
    """Grasps from a file in any of `GRASP_FORMATS` (``format=None``: `detect_format`), converted to jaxwork's
    gripper frame as the module docstring says, for ``gripper`` (default: the gripper the file names, e.g. the
    ``franka`` preset for an ACRONYM Panda file, else `ParallelJawGripper()`).

    Raises:
        JaxworkError: when the file is missing, unreadable, in another format than ``format``, lacks its
            format's poses (e.g. an HDF5 file without ``grasps/transforms``), is empty, or holds NaN or inf.
    """
    path = str(path)
    if format is not None and format not in GRASP_FORMATS:
        raise JaxworkError(f"Unknown grasp format {format!r}; the formats are {', '.join(GRASP_FORMATS)}.")
    detected = format or detect_format(path)
    if not os.path.isfile(path):
        raise JaxworkError(f"Grasp file {path} does not exist.")
    readers = {"table": _read_table, "acronym": _read_acronym, "graspgen-json": _read_graspgen_json,
               "isaac-grasp": _read_isaac, "graspnet": _read_graspnet, "defgraspsim": _read_defgraspsim}
    try:
        out = readers[detected](path, gripper)
    except JaxworkError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        raise JaxworkError(f"Grasp file {path} could not be read as {detected} ({type(e).__name__}).") from None
    T, widths = out.T_object_gripper, out.widths
    if len(widths) == 0:
        raise JaxworkError(f"Grasp file {path} holds no grasps.")
    if not (np.all(np.isfinite(T)) and np.all(np.isfinite(widths))):
        raise JaxworkError(f"Grasp file {path} holds NaN or inf.")
    if np.any(widths <= 0):
        raise JaxworkError(f"Grasp file {path} holds a non-positive width.")
    return out


def _named_gripper(name, gripper: ParallelJawGripper | None) -> tuple[ParallelJawGripper, str]:
    """The gripper to use for a file naming ``name``, and how it was chosen (for the note)."""
    if gripper is not None:
        return gripper, f"gripper {gripper.name}"
    if isinstance(name, bytes):
        name = name.decode()
    preset = GRIPPER_NAMES.get(str(name).strip().lower()) if name is not None else None
    if preset is not None:
        return PRESETS[preset], f"gripper {preset} (the file's {name})"
    return ParallelJawGripper(), f"gripper {ParallelJawGripper().name} (the default)"


def _hand_set(path, fmt, T_hand, gripper, how, widths=None, **fields) -> GraspSet:
    T_hand = np.asarray(T_hand, np.float64)
    if T_hand.ndim != 3 or T_hand.shape[1:] != (4, 4):
        raise JaxworkError(f"Grasp file {path} must hold poses (n, 4, 4), got {T_hand.shape}.")
    T = hand_to_gripper(gripper, T_hand)
    if widths is None:
        widths, width_how = np.full(len(T), gripper.max_opening), "its stroke"
    else:
        widths, width_how = np.minimum(np.asarray(widths, np.float64), gripper.max_opening), "the file's opening"
    note = (f"read {len(T)} grasps from {path} as {fmt}: hand frame moved {gripper.pad_offset:g} m along its "
            f"approach axis to the pad centre ({how}), opening {width_how}")
    return GraspSet(T, np.broadcast_to(widths, (len(T),)).copy(), fmt, note, gripper, path, **fields)


def _object_file(path, value) -> str | None:
    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode()
    value = str(value)
    p = Path(value).expanduser()
    return str(p if p.is_absolute() else Path(path).resolve().parent / p)


def _read_table(path, gripper) -> GraspSet:
    grasps = read_table_grasps(path)
    T = np.asarray(grasps.T_object_gripper.as_matrix(), np.float64)
    return GraspSet(T, np.asarray(grasps.width, np.float64), "table", f"read {len(T)} grasps from {path} as a "
                    "jaxwork table (gripper frame as is)", gripper or ParallelJawGripper(), path)


def _h5_labels(group, n, prefix="") -> dict:
    import h5py

    out = {}
    for key, item in group.items():
        if isinstance(item, h5py.Group):
            out.update(_h5_labels(item, n, f"{prefix}{key}/"))
        elif item.shape == (n,):
            out[prefix + key] = np.asarray(item)
    return out


def _read_acronym(path, gripper) -> GraspSet:
    import h5py

    with h5py.File(path, "r") as f:
        if "grasps/transforms" not in f:
            raise JaxworkError(f"HDF5 grasp file {path} has no grasps/transforms dataset (ACRONYM's poses).")
        T_hand = np.asarray(f["grasps/transforms"], np.float64)
        gripper, how = _named_gripper(f["gripper/type"][()] if "gripper/type" in f else None, gripper)
        widths = None
        if "gripper/configuration" in f:
            config = np.asarray(f["gripper/configuration"], np.float64).ravel()
            if config.size in (1, len(T_hand)):
                widths = 2 * config  # per finger
        labels = _h5_labels(f["grasps/qualities"], len(T_hand)) if "grasps/qualities" in f else {}
        object_file = _object_file(path, f["object/file"][()]) if "object/file" in f else None
        scale = float(np.asarray(f["object/scale"]).ravel()[0]) if "object/scale" in f else None
    return _hand_set(path, "acronym", T_hand, gripper, how, widths, object_file=object_file, scale=scale,
                     labels=labels)


def _flat_labels(value, n, prefix="") -> dict:
    out = {}
    for key, item in value.items():
        if isinstance(item, dict):
            out.update(_flat_labels(item, n, f"{prefix}{key}/"))
        elif key != "transforms" and isinstance(item, list) and len(item) == n:
            out[prefix + key] = np.asarray(item)
    return out


def _read_graspgen_json(path, gripper) -> GraspSet:
    with open(path) as f:
        data = json.load(f)
    grasps = data.get("grasps") if isinstance(data, dict) else None
    if not isinstance(grasps, dict) or "transforms" not in grasps:
        raise JaxworkError(f"JSON grasp file {path} has no grasps.transforms (GraspGen's poses).")
    T_hand = np.asarray(grasps["transforms"], np.float64)
    n = len(T_hand)
    info = data.get("gripper") if isinstance(data.get("gripper"), dict) else {}
    gripper, how = _named_gripper(info.get("type", info.get("name")), gripper)
    widths = None
    if "configuration" in info:
        config = np.asarray(info["configuration"], np.float64).ravel()
        if config.size in (1, n):
            widths = 2 * config
    obj = data.get("object") if isinstance(data.get("object"), dict) else {}
    scale = obj.get("scale")
    return _hand_set(path, "graspgen-json", T_hand, gripper, how, widths,
                     object_file=_object_file(path, obj.get("file")),
                     scale=None if scale is None else float(scale), labels=_flat_labels(grasps, n))


def _quaternion_matrices(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(n, 3, 3)`` of quaternions ``(n, 4)`` ``(w, x, y, z)`` (normalised first)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(wxyz, np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if np.any(norm < 1e-12) or not np.all(np.isfinite(q)):
        raise JaxworkError("A grasp orientation is not a finite non-zero quaternion.")
    return Rotation.from_quat((q / norm)[:, [1, 2, 3, 0]]).as_matrix()


def _matrix_quaternions(R: np.ndarray) -> np.ndarray:
    """Quaternions ``(n, 4)`` ``(w, x, y, z)`` with ``w ≥ 0`` of rotation matrices ``(n, 3, 3)``."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    return np.where(q[:, :1] < 0, -q, q)


def _poses(positions, wxyz) -> np.ndarray:
    T = np.tile(np.eye(4), (len(positions), 1, 1))
    T[:, :3, :3] = _quaternion_matrices(wxyz)
    T[:, :3, 3] = positions
    return T


def _read_isaac(path, gripper) -> GraspSet:
    import yaml

    with open(path) as f:
        data = yaml.safe_load(f)
    grasps = data.get("grasps") if isinstance(data, dict) else None
    if not isinstance(grasps, dict) or not grasps:
        raise JaxworkError(f"YAML grasp file {path} has no grasps mapping (isaac_grasp's).")
    names = list(grasps)
    try:
        positions = np.array([grasps[k]["position"] for k in names], np.float64).reshape(-1, 3)
        wxyz = np.array([[grasps[k]["orientation"]["w"], *grasps[k]["orientation"]["xyz"]] for k in names],
                        np.float64).reshape(-1, 4)
    except (KeyError, TypeError, ValueError):
        raise JaxworkError(f"YAML grasp file {path}: every grasp needs position [x, y, z] and orientation "
                           "{w, xyz}.") from None
    labels = {"confidence": np.array([float(grasps[k].get("confidence", np.nan)) for k in names])}
    gripper, how = _named_gripper(data.get("gripper") if isinstance(data.get("gripper"), str) else None, gripper)
    out = _hand_set(path, "isaac-grasp", _poses(positions, wxyz), gripper, how, labels=labels,
                    extra={"names": names})
    return out


def _read_graspnet(path, gripper) -> GraspSet:
    array = np.load(path, allow_pickle=False)
    if array.ndim != 2 or array.shape[1] != GRASPNET_COLUMNS:
        raise JaxworkError(f"graspnetAPI grasp file {path} must hold an (N, {GRASPNET_COLUMNS}) array, got "
                           f"{array.shape}.")
    array = np.asarray(array, np.float64)
    R_net = array[:, 4:13].reshape(-1, 3, 3)
    T = np.tile(np.eye(4), (len(array), 1, 1))
    T[:, :3, :3] = R_net[:, :, [1, 2, 0]]  # jaxwork x, y, z = graspnet y (closing), z (height), x (approach)
    T[:, :3, 3] = array[:, 13:16]
    gripper = gripper or ParallelJawGripper()
    note = (f"read {len(T)} grasps from {path} as graspnet: axes (x, y, z) = graspnet's (y, z, x), the grasp "
            f"point as the pad centre, graspnet's widths (gripper {gripper.name})")
    return GraspSet(T, array[:, 1].copy(), "graspnet", note, gripper, path, labels={"score": array[:, 0].copy()},
                    extra={"height": array[:, 2].copy(), "depth": array[:, 3].copy(),
                           "object_id": array[:, 16].copy()})


def _read_defgraspsim(path, gripper) -> GraspSet:
    import h5py

    with h5py.File(path, "r") as f:
        key = next((k for k in DEFGRASPSIM_KEYS if k in f), None)
        if key is None:
            raise JaxworkError(f"HDF5 grasp file {path} has no {'/'.join(DEFGRASPSIM_KEYS)} dataset (DefGraspSim's "
                               "poses).")
        poses = np.asarray(f[key], np.float64)
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise JaxworkError(f"DefGraspSim grasp file {path} must hold {key} (N, 7), got {poses.shape}.")
    gripper, how = _named_gripper("franka" if gripper is None else None, gripper)
    return _hand_set(path, "defgraspsim", _poses(poses[:, :3], poses[:, 3:]), gripper, how)


# ---------------------------------------------------------------------------------------------------------
# Writing


def _as_arrays(grasps) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(grasps, GraspSet):
        return grasps.T_object_gripper, grasps.widths
    if isinstance(grasps, Grasp):
        return (np.asarray(grasps.T_object_gripper.as_matrix(), np.float64).reshape(-1, 4, 4),
                np.asarray(grasps.width, np.float64).reshape(-1))
    T, widths = grasps
    return np.asarray(T, np.float64), np.asarray(widths, np.float64)


def write_grasps(path, grasps, format: str, gripper: ParallelJawGripper | None = None, *,
                 object_file: str | None = None, scale: float | None = None, labels: dict | None = None,
                 extra: dict | None = None) -> Path:
    """Write grasps (a `GraspSet`, a batched `Grasp`, or ``(T_object_gripper (n, 4, 4), widths (n,))``) to
    ``path`` in ``format`` (`GRASP_FORMATS` but ``table``), converted from jaxwork's gripper frame as the
    module docstring says (so `read_grasps` gives them back), atomically. ``labels`` (each ``(n,)``) go where
    the format keeps them (ACRONYM's ``grasps/qualities``, graspnet's ``score``, isaac_grasp's ``confidence``);
    ``extra`` is graspnet's height, depth and object id (defaults 0.02 m, 0.02 m, -1). Returns the path.
    """
    if format not in GRASP_FORMATS or format == "table":
        raise JaxworkError(f"Cannot write grasp format {format!r}; write one of "
                           f"{', '.join(f for f in GRASP_FORMATS if f != 'table')}.")
    T, widths = _as_arrays(grasps)
    if isinstance(grasps, GraspSet):
        gripper = gripper or grasps.gripper
        labels = grasps.labels if labels is None else labels
        extra = grasps.extra if extra is None else extra
        object_file = object_file or grasps.object_file
        scale = grasps.scale if scale is None else scale
    gripper = gripper or ParallelJawGripper()
    labels, extra = dict(labels or {}), dict(extra or {})
    path = Path(path)
    n = len(T)
    T_hand = gripper_to_hand(gripper, T)
    if format in ("acronym", "defgraspsim"):
        import h5py

        buffer = io.BytesIO()  # h5py needs a file it can read back: build it in memory, write it atomically
        with h5py.File(buffer, "w") as h5:
            if format == "acronym":
                h5["grasps/transforms"] = T_hand
                h5["gripper/type"] = gripper.name
                h5["gripper/configuration"] = 0.5 * widths
                for name, value in labels.items():
                    h5[f"grasps/qualities/{name}"] = np.asarray(value)
                if object_file is not None:
                    h5["object/file"] = str(object_file)
                if scale is not None:
                    h5["object/scale"] = float(scale)
            else:
                h5["poses"] = np.concatenate([T_hand[:, :3, 3], _matrix_quaternions(T_hand[:, :3, :3])], axis=1)
        with atomic_open(path, binary=True, what="grasp file") as f:
            f.write(buffer.getvalue())
    elif format == "graspgen-json":
        record = {"object": {"file": object_file, "scale": scale},
                  "gripper": {"type": gripper.name, "configuration": (0.5 * widths).tolist()},
                  "grasps": {"transforms": T_hand.tolist(),
                             **{k: np.asarray(v).tolist() for k, v in labels.items()}}}
        with atomic_open(path, what="grasp file") as f:
            json.dump(record, f)
    elif format == "isaac-grasp":
        import yaml

        q = _matrix_quaternions(T_hand[:, :3, :3])
        names = extra.get("names") or [f"grasp_{i}" for i in range(n)]
        confidence = np.asarray(labels.get("confidence", np.ones(n)), np.float64)
        record = {"format": "isaac_grasp", "format_version": 1.0, "gripper": gripper.name,
                  "grasps": {str(name): {"confidence": float(c), "position": T_hand[i, :3, 3].tolist(),
                                         "orientation": {"w": float(q[i, 0]), "xyz": q[i, 1:].tolist()}}
                             for i, (name, c) in enumerate(zip(names, confidence, strict=True))}}
        with atomic_open(path, what="grasp file") as f:
            yaml.safe_dump(record, f, sort_keys=False)
    else:  # graspnet
        array = np.zeros((n, GRASPNET_COLUMNS))
        array[:, 0] = labels.get("score", np.zeros(n))
        array[:, 1] = widths
        array[:, 2] = extra.get("height", np.full(n, 0.02))
        array[:, 3] = extra.get("depth", np.full(n, 0.02))
        array[:, 4:13] = T[:, :3, :3][:, :, [2, 0, 1]].reshape(n, 9)  # graspnet x, y, z = jaxwork z, x, y
        array[:, 13:16] = T[:, :3, 3]
        array[:, 16] = extra.get("object_id", np.full(n, -1.0))
        with atomic_open(path, binary=True, what="grasp file") as f:
            np.save(f, array)
    return path


def write_acronym_scores(source, out, scores, settings: dict | None = None) -> Path:
    """A copy of the ACRONYM/GraspGen HDF5 file ``source`` at ``out`` with ``scores`` (a `scoring.Scores` of the
    file's grasps, in its order) added as ``grasps/qualities/jaxwork/{q_r, q_f, q_w, resisted_fraction,
    expected_force, expected_work}`` beside the original labels, and ``settings`` (plain values) as that
    group's HDF5 attributes; written whole or not at all.

    Raises:
        JaxworkError: when ``source`` is not such a file, ``out`` is ``source`` or does not end in ``.h5``/
            ``.hdf5``, or the scores are not one per grasp.
    """
    import h5py

    source, out = Path(source), Path(out)
    if out.suffix.lower() not in (".h5", ".hdf5"):
        raise JaxworkError(f"Output file {out} must end in .h5 or .hdf5 to hold an ACRONYM copy.")
    if out.resolve() == source.resolve():
        raise JaxworkError(f"Output file {out} is the grasp file itself; write the scores to a copy.")
    if not out.parent.is_dir():
        raise JaxworkError(f"Cannot write output file {out}: its folder does not exist.")
    try:
        buffer = io.BytesIO(source.read_bytes())  # the copy, changed in memory, then written atomically
    except OSError as e:
        raise JaxworkError(f"Grasp file {source} could not be read ({type(e).__name__}).") from None
    with h5py.File(buffer, "r+") as h5:
        if "grasps/transforms" not in h5:
            raise JaxworkError(f"HDF5 grasp file {source} has no grasps/transforms dataset (ACRONYM's poses).")
        n = h5["grasps/transforms"].shape[0]
        if len(scores) != n:
            raise JaxworkError(f"The scores hold {len(scores)} grasps, the file {source} {n}.")
        group = h5.require_group("grasps/qualities")
        if "jaxwork" in group:
            del group["jaxwork"]
        ours = group.create_group("jaxwork")
        for name in JAXWORK_LABELS:
            ours[name] = np.asarray(getattr(scores, name), np.float64)
        for key, value in (settings or {}).items():
            plain = isinstance(value, str | int | float | bool) and value is not None
            ours.attrs[key] = value if plain else json.dumps(value)
    with atomic_open(out, binary=True, what="output file") as f:
        f.write(buffer.getvalue())
    return out


# ---------------------------------------------------------------------------------------------------------
# The object a grasp file names


def mesh_unit_warning(mesh, label: str) -> str | None:
    """One line when ``mesh``'s bounding box exceeds `MESH_UNIT_LIMIT` along some axis (likely mm or a
    dataset's own units), naming ``--scale``; ``None`` otherwise."""
    extent = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
    if extent > MESH_UNIT_LIMIT:
        return (f"the mesh {label} is {extent:.3g} units across, which as metres is more than {MESH_UNIT_LIMIT:g} m: "
                f"if it is in mm, give --scale 0.001")
    return None


def load_scaled_mesh(path, scale: float | None = None, warn: bool = True):
    """The mesh at ``path`` (anything trimesh reads) with its vertices times ``scale`` (default 1), as a
    `trimesh.Trimesh`; warns (`mesh_unit_warning`) when it looks like another unit than metres.

    Raises:
        JaxworkError: when the file is missing or unreadable, or ``scale`` is not a positive finite number.
    """
    import trimesh

    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise JaxworkError(f"The mesh scale must be a positive finite number, got {scale}.")
    if not os.path.isfile(path):
        raise JaxworkError(f"Mesh file {path} does not exist.")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:  # noqa: BLE001 - trimesh raises many error types
        raise JaxworkError(f"Mesh file {path} could not be read ({type(e).__name__}).") from None
    if scale is not None and scale != 1:
        mesh = mesh.copy()
        mesh.apply_scale(float(scale))
    message = mesh_unit_warning(mesh, str(path)) if warn else None
    if message:
        warnings.warn(message, stacklevel=2)
    return mesh


__all__ = [  # sorted
    "DEFGRASPSIM_KEYS", "GRASPNET_COLUMNS", "GRASP_FORMATS", "GRIPPER_NAMES", "GraspSet", "HAND_FRAME_FORMATS",
    "JAXWORK_LABELS", "MESH_UNIT_LIMIT", "detect_format", "load_scaled_mesh", "mesh_unit_warning", "read_grasps",
    "write_acronym_scores", "write_grasps",
]
