"""What the viewer shows, as plain numpy data: the tables it reads (`read_view_table`), colours from values
(`metric_colors`, `colors_from_values`), the object coloured by its stiffness (`object_scene`), the grasps as
gripper glyphs (`grasp_glyphs`, `shown_grasps`), a click (`pick_grasp`, `grasp_row`, `clicked_patches`) and
refinement segments. Pure functions, tested without a browser; `jaxwork.view` hands their output to viser.

The glyph of a grasp: its two pads (boxes of the gripper's pad width and height, `PAD_THICKNESS` thick, their
faces at the grasp's opening), a finger behind each pad along ``−z``, the palm joining them and a stem along
the approach direction (the gripper comes in along ``+z`` of its frame), coloured by the chosen metric.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os

import numpy as np

from .errors import JaxworkError
from .gripper import Grasp, ParallelJawGripper
from .io import GRASP_COLUMNS

PAD_THICKNESS = 0.004
"""Thickness of a glyph's pad boxes along the closing axis (m); the pad's face lies at the grasp's opening."""

STEM_LENGTH = 0.03
"""Length of a glyph's approach stem behind the palm (m)."""

BASE_METRICS = ("q_r", "q_f", "q_w")
"""The metrics every `Scores` table holds; a table's other ``q_*`` columns (variants) are offered too."""

METRIC_COLORMAP = "viridis"
STIFFNESS_COLORMAP = "plasma"
MISSING_COLOR = (150, 150, 150)
"""Colour of a value that is not finite (a grasp file without scores) or of a rigid region (grey)."""

TABLE_READ_SUFFIXES = (".json", ".csv", ".parquet", ".npz")
"""Scores tables `read_view_table` reads itself; any other file goes to `grasp_formats.read_grasps`."""


# ------------------------------------------------------------------------------------------------ the data


@dataclasses.dataclass(frozen=True)
class ViewTable:
    """Grasps to show, with their table's columns (host side, numpy).

    Attributes:
        poses: ``T_object_gripper`` as ``(qw, qx, qy, qz, x, y, z)``, ``(n, 7)``.
        widths: openings (m), ``(n,)``.
        columns: every numeric column of the table by name, each ``(n,)`` (the metrics among them).
        tasks: each row's task name, ``(n,)`` strings (``""`` for a table without a ``task`` column).
        source: where the rows came from (a path or ``"scores"``).
    """

    poses: np.ndarray
    widths: np.ndarray
    columns: dict
    tasks: np.ndarray
    source: str = "scores"

    def __len__(self) -> int:
        return len(self.widths)

    @property
    def metrics(self) -> tuple[str, ...]:
        """The metric columns: q_r, q_f, q_w first (those present), then the table's other ``q_*`` columns."""
        extra = sorted(k for k in self.columns if k.startswith("q_") and k not in BASE_METRICS)
        return tuple(m for m in BASE_METRICS if m in self.columns) + tuple(extra)

    @property
    def task_names(self) -> tuple[str, ...]:
        """The distinct task names, in order of first appearance."""
        return tuple(dict.fromkeys(str(t) for t in self.tasks))

    def grasp(self, i: int) -> Grasp:
        """Row ``i`` as one (unbatched, float32) `Grasp`."""
        import jax.numpy as jnp
        import jaxlie

        q = np.array(self.poses[i], np.float64)
        q[:4] /= max(np.linalg.norm(q[:4]), 1e-12)
        return Grasp(jaxlie.SE3(jnp.asarray(q, jnp.float32)), jnp.asarray(self.widths[i], jnp.float32))


def table_from_scores(scores) -> ViewTable:
    """A `ViewTable` of a `scoring.Scores` (its `Scores.table` columns) or of a dict of such tables by task
    name (`scoring.score_tasks`' result)."""
    if isinstance(scores, dict) and scores and all(hasattr(s, "table") for s in scores.values()):
        parts = [(name, s.table()) for name, s in scores.items()]
    elif hasattr(scores, "table"):
        parts = [(scores.task_name, scores.table())]
    else:
        raise JaxworkError("Give the scores as a Scores, a dict of Scores by task, or a table's path.")
    columns = {k: np.concatenate([np.asarray(p[k]) for _, p in parts]) for k in parts[0][1]}
    tasks = np.concatenate([np.full(len(p["width"]), name, dtype=object) for name, p in parts])
    return _table_from_columns(columns, tasks, "scores")


def read_view_table(path, gripper: ParallelJawGripper | None = None, grasp_format: str | None = None) -> ViewTable:
    """The grasps of a scores table as ``score``, ``refine`` and ``batch`` write it (``.json``, ``.csv``,
    ``.npz``, ``.parquet``: columns ``pose_qw … pose_z``, ``width``, the metrics, ...), or of any grasp file
    `grasp_formats.read_grasps` reads (no metrics: the glyphs are grey).

    Raises:
        JaxworkError: when the file is missing or unreadable, holds no rows, lacks the pose columns, or holds
            NaN or inf in a pose or a non-positive width.
    """
    path = str(path)
    suffix = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise JaxworkError(f"Scores table {path} does not exist.")
    if suffix not in TABLE_READ_SUFFIXES or grasp_format not in (None, "table") or _is_pose_npz(path):
        return _grasp_file_table(path, grasp_format, gripper)
    try:
        if suffix == ".json":
            with open(path) as f:
                data = json.load(f)
            rows = data.get("grasps", []) if isinstance(data, dict) else data
            if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
                raise JaxworkError(f"Scores table {path} must list one record per grasp.")
            names = list(dict.fromkeys(k for r in rows for k in r))
            raw = {k: [r.get(k) for r in rows] for k in names}
        elif suffix == ".csv":
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            raw = {k: [r.get(k) for r in rows] for k in (rows[0] if rows else {})}
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                raw = {k: data[k] for k in data.files if data[k].ndim == 1}
        else:
            import pyarrow.parquet as pq

            raw = pq.read_table(path).to_pydict()
    except JaxworkError:
        raise
    except (OSError, ValueError, KeyError, TypeError, json.JSONDecodeError) as e:
        raise JaxworkError(f"Scores table {path} could not be read ({type(e).__name__}).") from None
    except Exception as e:  # pyarrow's own errors (ArrowInvalid) are not OSError
        raise JaxworkError(f"Scores table {path} could not be read ({type(e).__name__}).") from None
    missing = [c for c in GRASP_COLUMNS if c not in raw]
    if missing:
        raise JaxworkError(f"Scores table {path} has no grasp poses (it lacks the column(s) {', '.join(missing)}).")
    tasks = np.asarray(["" if t is None else str(t) for t in raw["task"]], dtype=object) if "task" in raw else None
    columns = {}
    for name, values in raw.items():
        try:
            column = np.asarray([np.nan if v in (None, "") else v for v in values], np.float64)
        except (TypeError, ValueError):
            continue  # a text column (object, status, ...)
        if column.ndim == 1:
            columns[name] = column
    n = len(columns["width"])
    return _table_from_columns(columns, tasks if tasks is not None else np.full(n, "", dtype=object), path)


def _is_pose_npz(path: str) -> bool:
    """An ``.npz`` of poses ``(n, 4, 4)`` and widths (`io.read_grasps`'s), not a scores table."""
    if not path.lower().endswith(".npz"):
        return False
    try:
        with np.load(path, allow_pickle=False) as data:
            return "poses" in data.files and "pose_qw" not in data.files
    except (OSError, ValueError):
        return False


def _grasp_file_table(path: str, grasp_format: str | None, gripper) -> ViewTable:
    """A grasp file's grasps (`grasp_formats.read_grasps`) with its numeric per-grasp labels as columns."""
    from .grasp_formats import read_grasps

    grasp_set = read_grasps(path, grasp_format, gripper)
    poses = _wxyz_xyz(np.asarray(grasp_set.T_object_gripper, np.float64))
    columns = {"width": np.asarray(grasp_set.widths, np.float64),
               **{name: poses[:, i] for i, name in enumerate(GRASP_COLUMNS[:7])}}
    columns.update({k.replace("/", "_"): np.asarray(v, np.float64) for k, v in grasp_set.labels.items()
                    if np.asarray(v).shape == (len(grasp_set),) and np.asarray(v).dtype.kind in "biuf"})
    return _table_from_columns(columns, np.full(len(grasp_set), "", dtype=object), path)


def _wxyz_xyz(T: np.ndarray) -> np.ndarray:
    """Poses ``(n, 4, 4)`` as ``(n, 7)`` ``(qw, qx, qy, qz, x, y, z)``."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    return np.concatenate([xyzw[:, 3:], xyzw[:, :3], T[:, :3, 3]], axis=1)


def _table_from_columns(columns: dict, tasks: np.ndarray, source: str) -> ViewTable:
    poses = np.stack([np.asarray(columns[c], np.float64) for c in GRASP_COLUMNS[:7]], axis=1)
    widths = np.asarray(columns["width"], np.float64)
    if len(widths) == 0:
        raise JaxworkError(f"Scores table {source} holds no grasps.")
    if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(widths))):
        raise JaxworkError(f"Scores table {source} holds NaN or inf in a grasp pose or width.")
    if np.any(widths <= 0) or np.any(np.linalg.norm(poses[:, :4], axis=1) < 1e-9):
        raise JaxworkError(f"Scores table {source} holds a non-positive width or a zero quaternion.")
    numeric = {k: np.asarray(v, np.float64) for k, v in columns.items() if np.asarray(v).dtype.kind in "biuf"}
    return ViewTable(poses=poses, widths=widths, columns=numeric, tasks=np.asarray(tasks, dtype=object),
                     source=source)


# --------------------------------------------------------------------------------------------- colours


def colors_from_values(values, lo: float, hi: float, colormap: str = METRIC_COLORMAP, log: bool = False
                       ) -> np.ndarray:
    """RGB ``uint8`` colours ``(n, 3)`` of ``values`` on ``colormap`` over ``[lo, hi]`` (log10 where ``log``);
    values outside are clipped, non-finite values (and with ``log`` non-positive ones) are `MISSING_COLOR`."""
    import matplotlib

    values = np.asarray(values, np.float64)
    finite = np.isfinite(values) & ((values > 0) if log else True)
    x, lo_, hi_ = values, float(lo), float(hi)
    if log:
        x = np.log10(np.where(finite, values, 1.0))
        lo_, hi_ = np.log10(max(lo_, 1e-300)), np.log10(max(hi_, 1e-300))
    t = np.clip((x - lo_) / (hi_ - lo_), 0.0, 1.0) if hi_ > lo_ else np.full(values.shape, 0.5)
    rgb = (np.asarray(matplotlib.colormaps[colormap](np.where(finite, t, 0.0)))[..., :3] * 255).round()
    rgb = rgb.astype(np.uint8)
    rgb[~finite] = MISSING_COLOR
    return rgb


def metric_range(values) -> tuple[float, float]:
    """The colour range of a metric: ``[min, max]`` of its finite values (``(0, 1)`` if there are none)."""
    values = np.asarray(values, np.float64)
    values = values[np.isfinite(values)]
    return (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)


COLOR_SCALES = ("rank", "linear")
"""How a metric maps to colour: ``"rank"`` by rank among the table's distinct values (qualities bunch near 1, as
`viz` says: a piecewise-linear map through them spreads them over the colormap), ``"linear"`` over its range."""


def metric_scale(table: ViewTable, metric: str, scale: str = "rank"):
    """``(to_unit, ticks)``: the map from ``metric``'s values to ``[0, 1]`` on the colour bar (`COLOR_SCALES`),
    and the values at its fractions 0, ¼, ½, ¾, 1."""
    if metric not in table.columns:
        raise JaxworkError(f"The table has no metric {metric!r}; it has {', '.join(table.metrics) or 'none'}.")
    if scale not in COLOR_SCALES:
        raise JaxworkError(f"Unknown colour scale {scale!r}; choose {' or '.join(COLOR_SCALES)}.")
    values = table.columns[metric]
    levels = np.unique(values[np.isfinite(values)])
    lo, hi = metric_range(values)
    if scale == "linear" or len(levels) < 2:
        span = hi - lo if hi > lo else 1.0
        return (lambda x: (np.asarray(x, np.float64) - lo) / span), lo + span * np.linspace(0.0, 1.0, 5)
    ranks = np.linspace(0.0, 1.0, len(levels))
    return (lambda x: np.interp(np.asarray(x, np.float64), levels, ranks)), np.interp(np.linspace(0, 1, 5), ranks,
                                                                                     levels)


def metric_colors(table: ViewTable, metric: str, rows=None, scale: str = "rank") -> np.ndarray:
    """Colours ``(len(rows), 3)`` of ``rows`` (default all) by ``metric`` over the whole table (`metric_scale`);
    grey where the value is not finite."""
    to_unit, _ = metric_scale(table, metric, scale)
    rows = np.arange(len(table)) if rows is None else np.asarray(rows, int)
    values = table.columns[metric][rows]
    return colors_from_values(np.where(np.isfinite(values), to_unit(np.nan_to_num(values)), np.nan), 0.0, 1.0)


def colorbar_image(colormap: str, width: int = 256, height: int = 16) -> np.ndarray:
    """A horizontal colour bar, ``(height, width, 3)`` ``uint8``, low values on the left."""
    row = colors_from_values(np.linspace(0.0, 1.0, width), 0.0, 1.0, colormap)
    return np.broadcast_to(row[None], (height, width, 3)).copy()


def _format_stiffness(s: float) -> str:
    return f"{s / 1e3:.3g} kN/m" if s >= 1e3 else f"{s:.3g} N/m"


# ------------------------------------------------------------------------------------------- the object


@dataclasses.dataclass(frozen=True)
class ObjectScene:
    """The object's part of the scene (plain numpy).

    Attributes:
        vertices, faces: the mesh, ``(V, 3)`` (m) and ``(F, 3)``.
        vertex_stiffness: the interpolated stiffness at each vertex (N/m), ``(V,)`` (`StiffnessMap.stiffness_at`).
        vertex_colors: ``(V, 3)`` ``uint8``, log scale over ``stiffness_range``; rigid vertices grey.
        probes: the map's measured locations ``(S, 3)``; probe_stiffness ``(S,)``; probe_colors ``(S, 3)``.
        stiffness_range: ``(lo, hi)`` of the colour scale (N/m): the non-rigid probe values' range.
        legend: markdown naming the scale's ends.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_stiffness: np.ndarray
    vertex_colors: np.ndarray
    probes: np.ndarray
    probe_stiffness: np.ndarray
    probe_colors: np.ndarray
    stiffness_range: tuple[float, float]
    legend: str


def object_scene(obj) -> ObjectScene:
    """The mesh of ``obj`` (an `objects.ObjectModel`) coloured by its interpolated stiffness on a log scale,
    and its stiffness map's probe points."""
    import jax
    import jax.numpy as jnp

    from .stiffness import RIGID_THRESHOLD

    vertices = np.asarray(obj.mesh.vertices, np.float64)
    smap = obj.stiffness
    at = jax.jit(jax.vmap(smap.stiffness_at))(jnp.asarray(vertices, jnp.float32))
    s = np.asarray(at, np.float64)
    probes, probe_s = np.asarray(smap.locations, np.float64), np.asarray(smap.stiffness, np.float64)
    soft = probe_s[probe_s < RIGID_THRESHOLD]
    lo, hi = (float(soft.min()), float(soft.max())) if soft.size else (1.0, RIGID_THRESHOLD)
    if hi <= lo:
        lo, hi = lo / 2, hi * 2

    def colored(values):
        rgb = colors_from_values(values, lo, hi, STIFFNESS_COLORMAP, log=True)
        rgb[values >= RIGID_THRESHOLD] = MISSING_COLOR
        return rgb

    legend = (f"**Stiffness** (log scale): {_format_stiffness(lo)} (left) to {_format_stiffness(hi)} (right); grey: "
              f"rigid; {len(probe_s)} probe points")
    return ObjectScene(vertices=vertices, faces=np.asarray(obj.mesh.faces, np.int64), vertex_stiffness=s,
                       vertex_colors=colored(s), probes=probes, probe_stiffness=probe_s, probe_colors=colored(probe_s),
                       stiffness_range=(lo, hi), legend=legend)


# -------------------------------------------------------------------------------------------- the grasps


@dataclasses.dataclass(frozen=True)
class Glyphs:
    """Gripper glyphs of ``n`` grasps (plain numpy), in the object frame.

    Attributes:
        pad_wxyz: each pad box's orientation ``(2n, 4)`` (the grasp's), pads of grasp ``i`` at ``2i, 2i + 1``.
        pad_positions: box centres ``(2n, 3)``.
        pad_scales: box extents ``(2n, 3)``: `PAD_THICKNESS`, the pad width, the pad height.
        segments: fingers, palm and approach stem, ``(4n, 2, 3)``, grasp ``i``'s at ``4i … 4i + 3``.
        rows: the table rows shown, ``(n,)``.
        colors: each grasp's colour ``(n, 3)`` ``uint8``.
    """

    pad_wxyz: np.ndarray
    pad_positions: np.ndarray
    pad_scales: np.ndarray
    segments: np.ndarray
    rows: np.ndarray
    colors: np.ndarray

    def __len__(self) -> int:
        return len(self.rows)

    def color_of(self) -> dict:
        """Each shown row's colour, by table row."""
        return {int(r): tuple(int(c) for c in rgb) for r, rgb in zip(self.rows, self.colors, strict=True)}

    @property
    def pad_colors(self) -> np.ndarray:
        """``(2n, 3)``: each grasp's colour for both its pads."""
        return np.repeat(self.colors, 2, axis=0)

    @property
    def segment_colors(self) -> np.ndarray:
        """``(4n, 2, 3)``: each grasp's colour at both ends of its segments."""
        return np.repeat(np.repeat(self.colors, 4, axis=0)[:, None], 2, axis=1)


def _rotations(wxyz: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.asarray(wxyz, np.float64).reshape(-1, 4)
    return Rotation.from_quat(np.concatenate([q[:, 1:], q[:, :1]], axis=1)).as_matrix()


def grasp_glyphs(table: ViewTable, rows, gripper: ParallelJawGripper | None = None, colors=None) -> Glyphs:
    """The glyphs of ``table``'s ``rows`` for ``gripper`` (default `ParallelJawGripper()`), coloured ``colors``
    (``(len(rows), 3)``; default grey)."""
    gripper = gripper or ParallelJawGripper()
    rows = np.asarray(rows, int).reshape(-1)
    n = len(rows)
    poses, widths = table.poses[rows], table.widths[rows]
    R = _rotations(poses[:, :4]) if n else np.zeros((0, 3, 3))
    p = poses[:, 4:]
    height = gripper.pad_height or gripper.pad_width
    x = 0.5 * widths + 0.5 * PAD_THICKNESS  # pad box centres along the closing axis
    local_pads = np.stack([np.stack([-x, np.zeros(n), np.zeros(n)], -1), np.stack([x, np.zeros(n), np.zeros(n)], -1)],
                          axis=1)  # (n, 2, 3)
    pad_positions = p[:, None] + np.einsum("nij,nkj->nki", R, local_pads)
    top, palm = -0.5 * height, -0.5 * height - gripper.finger_length
    local = np.zeros((n, 4, 2, 3))
    for k, sign in enumerate((-1.0, 1.0)):
        local[:, k, 0] = np.stack([sign * x, np.zeros(n), np.full(n, top)], -1)
        local[:, k, 1] = np.stack([sign * x, np.zeros(n), np.full(n, palm)], -1)
    local[:, 2, 0] = np.stack([-x, np.zeros(n), np.full(n, palm)], -1)
    local[:, 2, 1] = np.stack([x, np.zeros(n), np.full(n, palm)], -1)
    local[:, 3, 0] = np.stack([np.zeros(n), np.zeros(n), np.full(n, palm)], -1)
    local[:, 3, 1] = np.stack([np.zeros(n), np.zeros(n), np.full(n, palm - STEM_LENGTH)], -1)
    segments = p[:, None, None] + np.einsum("nij,nksj->nksi", R, local)
    q = poses[:, :4] / np.linalg.norm(poses[:, :4], axis=1, keepdims=True).clip(1e-12)
    colors = np.broadcast_to(np.asarray(MISSING_COLOR, np.uint8), (n, 3)) if colors is None else colors
    colors = np.asarray(colors, np.uint8).reshape(n, 3)
    return Glyphs(pad_wxyz=np.repeat(q, 2, axis=0), pad_positions=pad_positions.reshape(-1, 3),
                  pad_scales=np.tile([PAD_THICKNESS, gripper.pad_width, height], (2 * n, 1)),
                  segments=segments.reshape(-1, 2, 3), rows=rows, colors=colors)


def shown_grasps(table: ViewTable, metric: str | None = None, task: str | None = None, top_k: int | None = None,
                 threshold: float | None = None) -> np.ndarray:
    """The rows to show: those of ``task`` (default the first) whose ``metric`` is at least ``threshold``, the
    best ``top_k`` of them under ``metric`` (ties by row order), best first. Without a metric (a grasp file),
    the first ``top_k`` rows of the task."""
    names = table.task_names
    task = names[0] if task is None else task
    if task not in names:
        raise JaxworkError(f"The table has no task {task!r}; it has {', '.join(names)}.")
    rows = np.flatnonzero(table.tasks == task)
    if metric is not None:
        if metric not in table.columns:
            raise JaxworkError(f"The table has no metric {metric!r}; it has {', '.join(table.metrics) or 'none'}.")
        values = np.nan_to_num(table.columns[metric][rows], nan=-np.inf)
        if threshold is not None:
            keep = values >= threshold
            rows, values = rows[keep], values[keep]
        rows = rows[np.argsort(-values, kind="stable")]
    return rows if top_k is None else rows[: max(int(top_k), 0)]


def pick_grasp(glyphs: Glyphs, ray_origin, ray_direction) -> int | None:
    """The table row of the glyph whose pads pass nearest a click's ray (world = object frame), or None when
    no glyph is shown."""
    if len(glyphs) == 0:
        return None
    o, d = np.asarray(ray_origin, np.float64), np.asarray(ray_direction, np.float64)
    d = d / max(np.linalg.norm(d), 1e-12)
    v = glyphs.pad_positions - o
    along = np.clip(v @ d, 0.0, None)
    distance = np.linalg.norm(v - along[:, None] * d, axis=1)
    return int(glyphs.rows[int(np.argmin(distance)) // 2])


ROW_FIELDS = (("resisted_fraction", "resisted fraction", "{:.3f}"),
              ("expected_force", "minimal force E[F]", "{:.2f} N"), ("expected_work", "work E[W]", "{:.3g} J"),
              ("stiffness_jaw0", "stiffness jaw 0", "{:,.0f} N/m"),
              ("stiffness_jaw1", "stiffness jaw 1", "{:,.0f} N/m"), ("width", "opening", "{:.4f} m"))


def grasp_row(table: ViewTable, row: int) -> dict:
    """Row ``row`` of the table as plain Python: every numeric column, and the task."""
    out = {k: float(v[row]) for k, v in table.columns.items()}
    out["task"] = str(table.tasks[row])
    out["row"] = int(row)
    return out


def row_markdown(table: ViewTable, row: int) -> str:
    """The clicked grasp's row as a markdown table: qualities, minimal force, work, contact stiffness, the
    resisted fraction, the opening."""
    values = grasp_row(table, row)
    grasp_id = int(values["grasp"]) if np.isfinite(values.get("grasp", np.nan)) else row
    lines = [f"**Grasp {grasp_id}**" + (f" ({values['task']})" if values["task"] else ""), "", "| | |", "|---|---|"]
    for m in table.metrics:
        lines.append(f"| {m} | {values[m]:.4f} |")
    for key, label, fmt in ROW_FIELDS:
        if key in values and np.isfinite(values[key]):
            lines.append(f"| {label} | {fmt.format(values[key])} |")
    return "\n".join(lines)


def clicked_patches(obj, table: ViewTable, row: int, gripper: ParallelJawGripper | None = None):
    """Both jaws' REACH contact patches of row ``row`` (`contact.grasp_patches` on `contact.baked_geometry`, as
    scoring computes them): a `contact.ContactPatch` with fields ``(2, ...)``."""
    from .contact import baked_geometry, grasp_patches

    gripper = gripper or ParallelJawGripper()
    return grasp_patches(baked_geometry(obj, gripper), gripper, table.grasp(row))


def patch_points(patches) -> tuple[np.ndarray, np.ndarray]:
    """The in-contact samples of both jaws' patches, ``(m, 3)``, and their colours by pressure weight."""
    mask = np.asarray(patches.mask, bool)
    points = np.asarray(patches.points, np.float64)[mask]
    weights = np.asarray(patches.weights, np.float64)[mask]
    colors = colors_from_values(weights, 0.0, max(float(weights.max(initial=0.0)), 1e-12), "inferno")
    return points, colors


# ------------------------------------------------------------------------------------------- refinement


START_PREFIX = "start_"
"""A refine table (``jaxwork refine --out``, without ``--pool``) holds the start grasp of each row in
``start_pose_qw … start_pose_z`` and ``start_width`` beside the refined grasp's ``pose_*`` and ``width``."""


def refinement_segments(table: ViewTable) -> np.ndarray:
    """Start → end segments of a refine table's grasp centres, ``(n, 2, 3)``.

    Raises:
        JaxworkError: when the table lacks the ``start_pose_x``, ``start_pose_y``, ``start_pose_z`` columns.
    """
    names = [f"{START_PREFIX}pose_{a}" for a in "xyz"]
    missing = [c for c in names if c not in table.columns]
    if missing:
        raise JaxworkError(f"Refine table {table.source} lacks the column(s) {', '.join(missing)}; write it with "
                           "jaxwork refine --out.")
    start = np.stack([table.columns[c] for c in names], axis=1)
    return np.stack([start, table.poses[:, 4:]], axis=1)
