"""Files in and out (host side): grasp files, per-grasp tables, and writing a file whole or not at all.

`read_grasps` reads the grasps a table holds (the one `write_table` writes: ``.json``/``.csv`` with columns
``pose_qw … pose_z`` and ``width``; or ``.npz`` with ``poses (n, 4, 4)`` and ``widths (n,)``). `write_table`
writes a table of columns as ``.json`` (records plus metadata), ``.csv`` or ``.npz`` (plus extra arrays).
`atomic_open` is how every output file of the package is written: to a temporary file beside it, moved into
place on success, so a failure never leaves a half-written file.
"""

from __future__ import annotations

import contextlib
import csv
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .arguments import output_path
from .errors import JaxworkError

GRASP_COLUMNS = ("pose_qw", "pose_qx", "pose_qy", "pose_qz", "pose_x", "pose_y", "pose_z", "width")
"""The columns of a table that give its grasps: the pose ``T_object_gripper`` as ``wxyz_xyz`` and the jaw
opening in m."""

TABLE_SUFFIXES = (".json", ".csv", ".npz")
"""The formats `write_table` writes and `read_grasps` reads."""


@contextlib.contextmanager
def atomic_open(path, binary: bool = False, what: str = "file"):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``, on any error it is
    removed, so a failure never leaves a half-written file. ``what`` names the file in the error message."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise JaxworkError(f"Cannot write {what} {path} ({type(e).__name__}).") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", newline=None if binary else "") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _plain(x):
    return x.item() if hasattr(x, "item") else x


def write_table(path, columns: dict[str, np.ndarray], meta: dict | None = None,
                extra: dict[str, np.ndarray] | None = None) -> Path:
    """Write a table of equally long ``columns`` (one row per grasp) to ``path``, atomically (`atomic_open`).

    ``.json``: ``{"meta": meta, "grasps": [one record per row]}``; ``.csv``: a header and one line per row
    (``meta`` and ``extra`` are not written); ``.npz``: the columns and the ``extra`` arrays (any shape).
    Returns the path.

    Raises:
        JaxworkError: when ``path`` does not end in ``.json``, ``.csv`` or ``.npz``, or cannot be written.
    """
    path = output_path(path, TABLE_SUFFIXES)
    suffix = path.suffix.lower()
    columns = {k: np.asarray(v) for k, v in columns.items()}
    n = len(next(iter(columns.values()))) if columns else 0
    with atomic_open(path, binary=suffix == ".npz", what="output file") as f:
        if suffix == ".json":
            rows = [{k: _plain(v[i]) for k, v in columns.items()} for i in range(n)]
            json.dump({"meta": dict(meta or {}), "grasps": rows}, f, indent=1)
        elif suffix == ".csv":
            writer = csv.writer(f)
            writer.writerow(columns)
            writer.writerows(zip(*(v.tolist() for v in columns.values()), strict=True))
        else:
            np.savez(f, **columns, **{k: np.asarray(v) for k, v in (extra or {}).items()})
    return path


def read_grasps(path):
    """Grasps from a file: the table `write_table` (`Scores.save`) writes (.json or .csv: columns ``pose_qw …
    pose_z`` and ``width``), or .npz with ``poses (n, 4, 4)`` and ``widths (n,)``. Returns a float32 `Grasp`
    ``(n,)``.

    Raises:
        JaxworkError: when the file is missing, unreadable, in another format, empty, or holds NaN, inf or a
            non-positive width.
    """
    import jax.numpy as jnp
    import jaxlie

    from .gripper import Grasp

    suffix = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise JaxworkError(f"Grasp file {path} does not exist.")
    try:
        if suffix == ".npz":
            with np.load(path) as data:
                if "poses" not in data or "widths" not in data:
                    raise JaxworkError(f"Grasp file {path} must hold the arrays poses (n, 4, 4) and widths (n,).")
                poses, widths = np.asarray(data["poses"], np.float64), np.asarray(data["widths"], np.float64)
            if poses.ndim != 3 or poses.shape[1:] != (4, 4) or widths.shape != (len(poses),):
                raise JaxworkError(f"Grasp file {path} must hold poses (n, 4, 4) and widths (n,), got "
                                   f"{poses.shape} and {widths.shape}.")
            params = None
        elif suffix in (".json", ".csv"):
            with open(path, newline="") as f:
                if suffix == ".json":
                    data = json.load(f)
                    rows = data.get("grasps", []) if isinstance(data, dict) else data
                else:
                    rows = list(csv.DictReader(f))
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise JaxworkError(f"Grasp file {path} must list one record per grasp.")
            missing = [c for c in GRASP_COLUMNS if rows and c not in rows[0]]
            if missing:
                raise JaxworkError(f"Grasp file {path} lacks the column(s) {', '.join(missing)}.")
            table = np.array([[float(r[c]) for c in GRASP_COLUMNS] for r in rows], np.float64).reshape(-1, 8)
            params, widths = table[:, :7], table[:, 7]
        else:
            raise JaxworkError(f"Grasp file {path} must end in .json, .csv or .npz.")
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
        raise JaxworkError(f"Grasp file {path} could not be read ({type(e).__name__}).") from None
    if len(widths) == 0:
        raise JaxworkError(f"Grasp file {path} holds no grasps.")
    if not (np.all(np.isfinite(widths)) and (params is None or np.all(np.isfinite(params)))
            and (params is not None or np.all(np.isfinite(poses)))):
        raise JaxworkError(f"Grasp file {path} holds NaN or inf.")
    if np.any(widths <= 0):
        raise JaxworkError(f"Grasp file {path} holds a non-positive width.")
    if params is None:
        pose = jaxlie.SE3.from_matrix(jnp.asarray(poses, jnp.float32))
    else:
        params[:, :4] /= np.linalg.norm(params[:, :4], axis=1, keepdims=True).clip(1e-12)
        pose = jaxlie.SE3(jnp.asarray(params, jnp.float32))
    return Grasp(pose, jnp.asarray(widths, jnp.float32))
