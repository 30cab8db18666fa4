"""Figures: the paper's Fig. 3 (object, stiffness map, grasp qualities per task and metric) for any object.

`plot_grasp_qualities` lays out, as in Xu et al. (ICRA 2020), Fig. 3: (a) the object, (b) its interpolated
stiffness map, then one row per task (the paper's (c) lifting and (d) lifting with a 90 degree rotation)
with one 3D panel per metric, each grasp drawn as the segment between its two contacts coloured by its
quality. `plot_stiffness_map` draws panel (b) alone.

Host side only (numpy, matplotlib). Figures are built with matplotlib's object-oriented API on an Agg
canvas and never touch `pyplot`'s global state, so they are safe in scripts, notebooks and the CLI.
matplotlib is imported on first use, so that `import jaxwork` stays light.
"""

from __future__ import annotations

import math
import string
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .arguments import checked_int, output_path
from .errors import JaxworkError
from .io import atomic_open
from .stiffness import RIGID_THRESHOLD

if TYPE_CHECKING:  # matplotlib is imported lazily at run time
    import matplotlib.axes
    import matplotlib.figure

METRIC_LABELS = {"q_r": "grasp reliability $q_r$", "q_f": "minimal force $q_f$", "q_w": "minimal work $q_w$"}
"""The metrics `plot_grasp_qualities` draws, in this column order, and their panel titles."""

QUALITY_CMAP = "RdYlGn"
"""Colormap of the grasp qualities: red (worst in the panel) to green (best); higher quality is better."""

STIFFNESS_CMAP = "viridis"
"""Colormap of the stiffness map (log scale): dark soft, yellow stiff."""

RIGID_COLOR = "#e0115f"
"""Colour of rigid (>= `RIGID_THRESHOLD`) surface in the stiffness panel, outside `STIFFNESS_CMAP`."""

_LIGHT = np.array([0.35, -0.55, 0.76])  # a light from the upper front-left of the default view
_VIEW = {"elev": 18.0, "azim": -60.0}  # object upright (z up), seen slightly from above
_PANEL_SIZE = (3.0, 3.1)  # inches per panel: width, height


# ---------------------------------------------------------------------------------------------- public


def plot_grasp_qualities(
    obj,
    contacts,
    qualities,
    path=None,
    *,
    top: int = 10,
    max_faces: int = 4000,
    title: str | None = None,
    dpi: int = 120,
    scale: str = "rank",
) -> matplotlib.figure.Figure:
    """The paper's Fig. 3 for ``obj``: object, stiffness map and grasp qualities per task and metric.

    Layout: one row per task. Column 0 holds (a) the object, shaded grey, in the first row and (b) the
    stiffness map in the second (with one task, (b) gets its own column). Then one 3D panel per metric
    present, in the order `q_r`, `q_f`, `q_w`: the object drawn light and translucent, every grasp the
    segment between its two contacts (small markers at the contacts) coloured by its quality on one
    colormap (`QUALITY_CMAP`) scaled to the panel's min-max (its colourbar), the ``top`` best drawn thicker
    and on top. The rows are lettered (c), (d), ... after the task names.

    For programmatic checks the axes carry labels (`ax.get_label()`): ``"object"``, ``"stiffness"`` and
    ``"quality:<task>:<metric>"``; in a quality panel the Line3DCollection with gid ``"grasps"`` holds all
    n grasps in input order, the one with gid ``"top"`` the best ``top`` in ascending quality.

    Args:
        obj: a `jaxwork.objects.ObjectModel`.
        contacts: (n, 2, 3) the two nominal contacts (centres of pressure) of each grasp, object frame (m).
        qualities: task name -> {metric name -> (n,) qualities}, metric names among `METRIC_LABELS`; higher
            is better. Tasks may hold different metrics; a task lacking a metric leaves that panel empty.
        path: if given, the PNG is written there atomically (a temp file in the same folder, then
            `os.replace`), so a failure never leaves a partial file.
        top: how many of the best grasps of each panel to highlight.
        max_faces: meshes with more faces are decimated for drawing (vertex clustering), which keeps large
            meshes quick to draw.
        title: the figure title; defaults to the object's name.
        dpi: resolution of the PNG; the figure is (3.0 x columns) by (3.1 x rows) inches.
        scale: the quality colour scale over each panel's min-max: ``"rank"`` (default) spreads the colours
            over the distinct values in order, so bunched qualities stay apart, with a colourbar stretched
            to match; ``"linear"`` is proportional to the value.

    Returns:
        The `matplotlib.figure.Figure` (on an Agg canvas; `pyplot` is not used).

    Raises:
        JaxworkError: for mismatched shapes, an empty `qualities`, unknown metric names, NaN or inf values,
            or a `path` whose folder does not exist; nothing is written then.
    """
    contacts, tasks = _checked_grasps(contacts, qualities)
    top = checked_int(top, "top", minimum=0)
    max_faces = checked_int(max_faces, "max_faces", minimum=1)
    dpi = checked_int(dpi, "dpi", minimum=1)
    if scale not in ("rank", "linear"):
        raise JaxworkError(f"The quality colour scale must be 'rank' or 'linear', got {scale!r}.")
    path = None if path is None else output_path(path, what="figure")

    from matplotlib.gridspec import GridSpec

    metrics = [m for m in METRIC_LABELS if any(m in task for task in tasks.values())]
    n_tasks = len(tasks)
    lead_cols = 1 if n_tasks >= 2 else 2  # (a) and (b) stacked in column 0, or side by side
    n_cols, n_rows = lead_cols + len(metrics), n_tasks
    width, height = _PANEL_SIZE[0] * n_cols, _PANEL_SIZE[1] * n_rows
    fig = new_figure(figsize=(width, height), dpi=dpi)
    fig.suptitle(title if title is not None else getattr(obj, "name", "object"), fontsize=12, y=1 - 0.08 / height)
    # Fixed margins in inches: room for the title above the row headings, whatever the number of rows.
    fig.subplots_adjust(left=0.01, right=1 - 0.45 / width, bottom=0.02, top=1 - 0.75 / height, wspace=0.12,
                        hspace=0.3)

    vertices, faces = _display_mesh(obj.mesh, max_faces)
    bounds = _bounds(vertices, contacts)
    slots = GridSpec(n_rows, n_cols, figure=fig)

    ax = fig.add_subplot(slots[0, 0], projection="3d")
    _draw_mesh(ax, vertices, faces, base=np.array([0.72, 0.72, 0.74]), alpha=1.0)
    _style_3d(ax, bounds, "(a) object")
    ax.set_label("object")

    ax = fig.add_subplot(slots[0, 1] if n_tasks == 1 else slots[1, 0], projection="3d")
    _stiffness_panel(ax, obj, vertices, faces, bounds, "(b) stiffness map")
    ax.set_label("stiffness")

    for row, (task, task_metrics) in enumerate(tasks.items()):
        letter = string.ascii_lowercase[2 + row] if 2 + row < 26 else str(3 + row)
        for col, metric in enumerate(metrics):
            if metric not in task_metrics:
                continue
            ax = fig.add_subplot(slots[row, lead_cols + col], projection="3d")
            _quality_panel(ax, vertices, faces, contacts, task_metrics[metric], top, scale)
            _style_3d(ax, bounds, METRIC_LABELS[metric])
            ax.set_label(f"quality:{task}:{metric}")
        # The row's letter and task, like the paper's "(c) lifting", above its first metric column.
        first = slots[row, lead_cols].get_position(fig)
        fig.text(first.x0, first.y1 + 0.3 / height, f"({letter}) {task}", fontsize=11, weight="bold")

    if path is not None:
        save_png(fig, path, dpi)
    return fig


def plot_stiffness_map(obj, ax=None, *, max_faces: int = 4000) -> matplotlib.axes.Axes:
    """Panel (b) alone: ``obj``'s mesh coloured by its interpolated stiffness, measured locations as dots.

    Log colour scale over the measured soft values with a colourbar in N/m; surface at or above
    `RIGID_THRESHOLD` (1e9 N/m) in `RIGID_COLOR`, noted in the legend.

    Args:
        obj: a `jaxwork.objects.ObjectModel`.
        ax: a 3D axes to draw into; by default a new figure (Agg canvas, no `pyplot`) with one axes.
        max_faces: meshes with more faces are decimated for drawing.

    Returns:
        The axes (its figure is `ax.figure`).
    """
    max_faces = checked_int(max_faces, "max_faces", minimum=1)
    if ax is None:
        fig = new_figure(figsize=(4.0, 4.0))
        ax = fig.add_subplot(1, 1, 1, projection="3d")
    elif getattr(ax, "name", None) != "3d":
        raise JaxworkError("plot_stiffness_map needs a 3D axes (projection='3d').")
    vertices, faces = _display_mesh(obj.mesh, max_faces)
    _stiffness_panel(ax, obj, vertices, faces, _bounds(vertices), "stiffness map")
    return ax


# ---------------------------------------------------------------------------------------------- checks


def _checked_grasps(contacts, qualities) -> tuple[np.ndarray, dict[str, dict[str, np.ndarray]]]:
    """Contacts as (n, 2, 3) float64 and qualities as {task: {metric: (n,) float64}}, validated."""
    try:
        contacts = np.asarray(contacts, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxworkError("The contacts must be a numeric array of shape (n, 2, 3).") from None
    if contacts.ndim != 3 or contacts.shape[1:] != (2, 3):
        raise JaxworkError(f"The contacts must have shape (n, 2, 3) (two per grasp), got {contacts.shape}.")
    n = contacts.shape[0]
    if n == 0:
        raise JaxworkError("There are no grasps to plot (contacts of shape (0, 2, 3)).")
    if not np.all(np.isfinite(contacts)):
        raise JaxworkError("The contacts contain NaN or inf coordinates.")
    if not isinstance(qualities, Mapping) or len(qualities) == 0:
        raise JaxworkError("The qualities must be a non-empty mapping of task name to {metric: (n,) array}.")
    tasks = {}
    for task, metrics in qualities.items():
        if not isinstance(metrics, Mapping) or len(metrics) == 0:
            raise JaxworkError(f"Task {task!r} must map metric names ({', '.join(METRIC_LABELS)}) to arrays.")
        unknown = [m for m in metrics if m not in METRIC_LABELS]
        if unknown:
            raise JaxworkError(
                f"Task {task!r} has unknown metric(s) {', '.join(map(repr, unknown))}; "
                f"use {', '.join(METRIC_LABELS)}."
            )
        checked = {}
        for metric, values in metrics.items():
            try:
                values = np.asarray(values, dtype=np.float64)
            except (TypeError, ValueError):
                raise JaxworkError(f"Quality {metric} of task {task!r} is not a numeric array.") from None
            if values.shape != (n,):
                raise JaxworkError(
                    f"Quality {metric} of task {task!r} must have shape ({n},) like the contacts, "
                    f"got {values.shape}."
                )
            if not np.all(np.isfinite(values)):
                raise JaxworkError(f"Quality {metric} of task {task!r} contains NaN or inf values.")
            checked[metric] = values
        tasks[str(task)] = checked
    return contacts, tasks


# ---------------------------------------------------------------------------------------------- drawing


def new_figure(**kwargs) -> matplotlib.figure.Figure:
    """A matplotlib `Figure` (``kwargs`` as for it) on an Agg canvas, so that it renders without touching
    `pyplot` or the global backend."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kwargs)
    FigureCanvasAgg(fig)
    return fig


def save_png(fig, path: Path, dpi: int) -> None:
    """Write ``fig`` to ``path`` as PNG, whole or not at all."""
    with atomic_open(path, binary=True, what="figure") as f:
        fig.savefig(f, format="png", dpi=dpi)


def _display_mesh(mesh, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices and (F, 3) faces of ``mesh``, with F <= max_faces, for drawing only.

    Vertex clustering: vertices in one cube of a grid merge at their mean, collapsed and repeated faces go.
    Unlike dropping random faces it leaves no holes. The cell starts where a surface of area A yields about
    2 A / h^2 faces and grows until the count fits.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces
    area = float(np.asarray(mesh.area))
    cell = 0.8 * math.sqrt(2.0 * area / max_faces)
    origin = vertices.min(axis=0)
    for _ in range(60):
        keys = np.floor((vertices - origin) / cell).astype(np.int64)
        _, cluster = np.unique(keys, axis=0, return_inverse=True)
        cluster = cluster.reshape(-1)
        f = cluster[faces]
        f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
        _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
        f = f[np.sort(first)]
        if len(f) <= max_faces:
            break
        cell *= 1.15
    if len(f) == 0:  # max_faces far below what clustering can reach: random faces (fixed seed) instead
        keep = np.random.default_rng(0).choice(len(faces), size=max_faces, replace=False)
        return vertices, faces[np.sort(keep)]
    counts = np.bincount(cluster).astype(np.float64)
    merged = np.stack([np.bincount(cluster, weights=vertices[:, k]) for k in range(3)], axis=1) / counts[:, None]
    return merged, f


def _face_shading(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) Lambert intensity in [0, 1] of each face; two-sided, since shells and winding vary."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    normal = normal / np.where(length > 0, length, 1.0)
    return np.abs(normal @ (_LIGHT / np.linalg.norm(_LIGHT)))


def _draw_mesh(ax, vertices, faces, base, alpha: float, face_rgb=None, zorder: float = 1.0):
    """Add the mesh as a shaded Poly3DCollection: colour `base` (3,) or per face `face_rgb` (F, 3)."""
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    shade = 0.45 + 0.55 * _face_shading(vertices, faces)
    rgb = (np.broadcast_to(base, (len(faces), 3)) if face_rgb is None else face_rgb) * shade[:, None]
    rgba = np.concatenate([np.clip(rgb, 0.0, 1.0), np.full((len(faces), 1), alpha)], axis=1)
    poly = Poly3DCollection(vertices[faces], facecolors=rgba, edgecolors="none", linewidths=0.0, zorder=zorder)
    ax.add_collection3d(poly)
    return poly


def _facing_viewer(mesh, points: np.ndarray) -> np.ndarray:
    """(P,) bool: whether the surface at each of ``points`` (P, 3) faces the default view (or is edge-on)."""
    import trimesh

    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    _, _, triangle = trimesh.proximity.closest_point(mesh, points)
    elev, azim = np.radians(_VIEW["elev"]), np.radians(_VIEW["azim"])
    eye = np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)])
    return np.asarray(mesh.face_normals)[triangle] @ eye > -0.15


def _bounds(vertices: np.ndarray, contacts: np.ndarray | None = None) -> np.ndarray:
    points = vertices if contacts is None else np.concatenate([vertices, contacts.reshape(-1, 3)])
    return np.stack([points.min(axis=0), points.max(axis=0)])


def _style_3d(ax, bounds: np.ndarray, title: str) -> None:
    """Equal scaling on the bounding box (2, 3), z up, no axes, and a title."""
    center, half = bounds.mean(axis=0), (bounds[1] - bounds[0]) / 2
    half = np.maximum(half, 1e-3 * max(half.max(), 1e-9))  # a flat object still gets a box
    ax.set_xlim(center[0] - half[0], center[0] + half[0])
    ax.set_ylim(center[1] - half[1], center[1] + half[1])
    ax.set_zlim(center[2] - half[2], center[2] + half[2])
    ax.set_box_aspect(tuple(half))  # equal scale on all axes
    ax.view_init(**_VIEW)
    ax.set_axis_off()
    ax.set_title(title, fontsize=10, pad=0)


def _stiffness_panel(ax, obj, vertices, faces, bounds, title: str) -> None:
    """Panel (b): faces coloured by the interpolated stiffness at their centroids (log scale)."""
    import jax
    import jax.numpy as jnp
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LogNorm, to_rgb
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    smap = obj.stiffness
    centroids = vertices[faces].mean(axis=1)
    face_s = np.asarray(jax.jit(jax.vmap(smap.stiffness_at))(jnp.asarray(centroids)), dtype=np.float64)
    measured = np.asarray(smap.stiffness, dtype=np.float64)
    face_rigid = face_s >= RIGID_THRESHOLD
    soft = measured[measured < RIGID_THRESHOLD]

    cmap = colormaps[STIFFNESS_CMAP]
    rgb = np.tile(np.asarray(to_rgb(RIGID_COLOR)), (len(faces), 1))
    norm = None
    if len(soft):
        lo, hi = float(soft.min()), float(soft.max())
        if hi <= lo * 1.0001:  # a uniform map: a decade around its value
            lo, hi = lo / math.sqrt(10), hi * math.sqrt(10)
        # The colours span the measured soft values; interpolation next to a rigid location can exceed them.
        norm = LogNorm(vmin=lo, vmax=hi, clip=True)
        rgb[~face_rigid] = cmap(norm(face_s[~face_rigid]))[:, :3]
    _draw_mesh(ax, vertices, faces, base=None, alpha=1.0, face_rgb=rgb)

    locations = np.asarray(smap.locations, dtype=np.float64)
    rigid = measured >= RIGID_THRESHOLD
    # The dots are drawn over the surface (no per-point depth sorting), so hide those on its far side.
    facing = _facing_viewer(obj.mesh, locations)
    locations, rigid = locations[facing], rigid[facing]
    ax.computed_zorder = False  # the dots on the surface, not hidden by depth sorting against it
    ax.scatter(*locations[~rigid].T, s=4, c="black", depthshade=False, zorder=3, linewidths=0)
    ax.scatter(*locations[rigid].T, s=12, c=RIGID_COLOR, depthshade=False, zorder=4, edgecolors="black",
               linewidths=0.4)
    _style_3d(ax, bounds, title)

    handles = [Line2D([], [], ls="none", marker="o", ms=2.5, color="black", label="measured")] if np.any(~rigid) else []
    rigid_label = f"rigid ($\\geq${_format_stiffness(RIGID_THRESHOLD)} N/m)"
    if np.any(rigid):
        handles.append(Line2D([], [], ls="none", marker="o", ms=4, color=RIGID_COLOR, mec="black", mew=0.4,
                              label=f"measured, {rigid_label}"))
    if np.any(face_rigid):
        handles.append(Patch(color=RIGID_COLOR, label=f"surface, {rigid_label}"))
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(-0.02, -0.02), fontsize=6.5, frameon=False,
              borderaxespad=0, handletextpad=0.3)
    if norm is not None:
        extend = "max" if np.any(face_s[~face_rigid] > norm.vmax) else "neither"
        bar = ax.figure.colorbar(
            ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.6, pad=0.0, fraction=0.06, extend=extend
        )
        bar.set_ticks(_log_ticks(norm.vmin, norm.vmax))
        bar.minorticks_off()
        bar.ax.yaxis.set_major_formatter(_format_stiffness)
        bar.set_label("stiffness (N/m)", fontsize=8)
        bar.ax.tick_params(labelsize=7)


def _log_ticks(lo: float, hi: float) -> list[float]:
    """Round colourbar ticks in [lo, hi] on a log axis: decades, else 1-3 or 1-2-5 steps, else the ends."""
    decades = range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
    for mantissas in ((1,), (1, 3), (1, 2, 5)):
        ticks = [m * 10.0**e for e in decades for m in mantissas if lo <= m * 10.0**e <= hi * (1 + 1e-9)]
        if len(ticks) >= 3:
            return ticks
    return sorted({lo, hi, *ticks})


def _format_stiffness(x: float, _pos=None) -> str:
    """A stiffness tick (N/m): plain below 10^5 except round powers of ten, which are 10^k from 10^4 on."""
    exponent = round(math.log10(x))
    if exponent >= 4 and math.isclose(x, 10.0**exponent):
        return f"$10^{{{exponent}}}$"
    if x < 1e5:
        return f"{x:.4g}" if x < 1e4 else f"{x:.0f}"
    return f"{x:.1e}"


def _quality_panel(ax, vertices, faces, contacts, values, top: int, scale: str) -> None:
    """One metric panel: translucent object, one segment per grasp coloured by its quality.

    Artists (found by their gid): "grasps", a Line3DCollection of all n grasps in input order; "top", the
    ``top`` best, best last so drawn on top.
    """
    from matplotlib import colormaps
    from matplotlib import patheffects as pe
    from matplotlib.cm import ScalarMappable
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    cmap = colormaps[QUALITY_CMAP]
    norm, ticks = _quality_norm(values, scale)
    colors = cmap(norm(values))

    # Drawn in this order, not by depth: the object is translucent, and the best grasps must stay visible.
    ax.computed_zorder = False
    _draw_mesh(ax, vertices, faces, base=np.array([0.80, 0.80, 0.83]), alpha=0.12, zorder=1)
    lines = Line3DCollection(contacts, colors=colors, linewidths=0.9, zorder=2)
    lines.set_gid("grasps")
    ax.add_collection3d(lines)
    points = contacts.reshape(-1, 3)
    ax.scatter(*points.T, s=3, c=np.repeat(colors, 2, axis=0), depthshade=False, zorder=3, linewidths=0)

    best = np.argsort(values, kind="stable")[len(values) - min(top, len(values)) :]  # ascending: best last
    if len(best):
        strong = Line3DCollection(contacts[best], colors=colors[best], linewidths=2.6, zorder=4)
        strong.set_path_effects([pe.Stroke(linewidth=3.8, foreground="black"), pe.Normal()])
        strong.set_gid("top")
        ax.add_collection3d(strong)
        ends = contacts[best].reshape(-1, 3)
        ax.scatter(*ends.T, s=14, c=np.repeat(colors[best], 2, axis=0), depthshade=False, zorder=5,
                   edgecolors="black", linewidths=0.5)

    bar = ax.figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.6, pad=0.0, fraction=0.06)
    bar.set_ticks(ticks, labels=_distinct_labels(ticks))
    bar.minorticks_off()
    bar.ax.tick_params(labelsize=7)


def _quality_norm(values: np.ndarray, scale: str):
    """The colour scale of one panel over its min-max, and colourbar ticks (min, middle, max).

    ``"linear"``: colour proportional to the value. ``"rank"``: colour by rank among the distinct values
    (a piecewise-linear map through them), so that qualities bunched near 1, as real ones are (most grasps
    resist the task with a small fraction of the gripper's force), still spread over the colormap; the
    colourbar is stretched to match, its ticks at the values a quarter of the distinct values apart.
    """
    from matplotlib.colors import FuncNorm, Normalize

    lo, hi = float(values.min()), float(values.max())
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):  # all equal: a small range around the value
        pad = max(0.05 * abs(hi), 1e-3)
        return Normalize(vmin=lo - pad, vmax=hi + pad), np.array([lo - pad, lo, hi + pad])
    if scale == "linear":
        return Normalize(vmin=lo, vmax=hi), np.array([lo, (lo + hi) / 2, hi])
    levels = np.unique(values)
    ranks = np.linspace(0.0, 1.0, len(levels))

    def forward(x):
        return _interp_extrapolated(x, levels, ranks)

    def inverse(y):
        return _interp_extrapolated(y, ranks, levels)

    # Ticks evenly spaced along the bar: the values at rank fractions 0, 1/4, ..., 1.
    return FuncNorm((forward, inverse), vmin=lo, vmax=hi), inverse(np.linspace(0.0, 1.0, 5))


def _interp_extrapolated(x, xp: np.ndarray, fp: np.ndarray):
    """`np.interp`, continued linearly beyond the ends (the colourbar's scale must stay invertible)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.interp(x, xp, fp)
    low, high = (fp[1] - fp[0]) / (xp[1] - xp[0]), (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return np.where(x < xp[0], fp[0] + (x - xp[0]) * low, np.where(x > xp[-1], fp[-1] + (x - xp[-1]) * high, y))


def _distinct_labels(ticks: np.ndarray) -> list[str]:
    """Tick labels with the fewest significant digits (3 to 6) that tell neighbouring ticks apart."""
    for digits in range(3, 7):
        labels = [f"{t:.{digits}g}" for t in ticks]
        if all(a != b for a, b in zip(labels, labels[1:], strict=False)):
            break
    return labels


def plot_refinement(obj, result, path=None, *, max_faces: int = 4000, title: str | None = None,
                    dpi: int = 120) -> matplotlib.figure.Figure:
    """Before and after a `refine.refine` run: (a) the grasps on the object, (b) re-scored quality, (c) the
    objective along the way.

    (a) draws each starting grasp as a thin grey segment between its contacts, each refined grasp as a
    segment coloured by its gain in re-scored ``q_w`` (`QUALITY_CMAP`, red worse, green better), and the path
    of its centre through the evaluated poses (rejected proposals included) up to the returned one. (b) plots
    ``1 − q_w`` after against before on log axes (below the diagonal: better; ``q_w = 1`` drawn at 1e-6).
    (c) the smoothed robust objective on the run's perturbations per grasp, best so far (thin), and its mean
    (bold), with the returned poses marked.
    Axes labels: ``"grasps"``, ``"before-after"``, ``"objective"``.

    Args:
        obj: the `objects.ObjectModel` refined on; result: the `refine.RefineResult` (re-scored).
        path: if given, the PNG is written there atomically.
        max_faces, title, dpi: as for `plot_grasp_qualities`.
    """
    before, after = getattr(result, "before", None), getattr(result, "after", None)
    if before is None or after is None:
        raise JaxworkError("plot_refinement needs a re-scored RefineResult (refine(..., rescore=True)).")
    max_faces = checked_int(max_faces, "max_faces", minimum=1)
    dpi = checked_int(dpi, "dpi", minimum=1)
    path = None if path is None else output_path(path, what="figure")

    from matplotlib import colormaps
    from matplotlib.colors import TwoSlopeNorm
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    q0, q1 = np.asarray(before.q_w, np.float64), np.asarray(after.q_w, np.float64)
    c0, c1 = np.asarray(before.contact_points, np.float64), np.asarray(after.contact_points, np.float64)
    objective = np.asarray(result.objective, np.float64)  # (S + 1, n)
    centres = np.asarray(result.trajectory, np.float64)[..., 4:7]  # (S + 1, n, 3)
    chosen = np.asarray(result.chosen_step)
    n = q0.size

    fig = new_figure(figsize=(11.0, 3.6), dpi=dpi)
    fig.suptitle(title if title is not None else f"{getattr(obj, 'name', 'object')}: refinement, "
                 f"{getattr(result, 'task_name', '')}", fontsize=12)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.14, top=0.84, wspace=0.35)

    ax = fig.add_subplot(1, 3, 1, projection="3d")
    vertices, faces = _display_mesh(obj.mesh, max_faces)
    ax.computed_zorder = False
    _draw_mesh(ax, vertices, faces, base=np.array([0.80, 0.80, 0.83]), alpha=0.12, zorder=1)
    gain = q1 - q0
    span = max(float(np.max(np.abs(gain))), 1e-9)
    colors = colormaps[QUALITY_CMAP](TwoSlopeNorm(0.0, -span, span)(gain))
    ax.add_collection3d(Line3DCollection(c0, colors=[(0.45, 0.45, 0.45, 0.6)], linewidths=0.7, zorder=2))
    paths = [centres[: chosen[i] + 1, i] for i in range(n) if chosen[i] > 0]
    if paths:
        ax.add_collection3d(Line3DCollection(paths, colors=[(0.1, 0.2, 0.6, 0.8)], linewidths=0.8, zorder=3))
    lines = Line3DCollection(c1, colors=colors, linewidths=1.8, zorder=4)
    lines.set_gid("refined")
    ax.add_collection3d(lines)
    _style_3d(ax, _bounds(vertices, np.concatenate([c0, c1])), "(a) start (grey), refined (gain), path")
    ax.set_label("grasps")

    ax = fig.add_subplot(1, 3, 2)
    floor = 1e-6
    x, y = np.clip(1.0 - q0, floor, 1.0), np.clip(1.0 - q1, floor, 1.0)
    ax.scatter(x, y, s=12, c=colors, edgecolors="black", linewidths=0.3)
    ax.plot([floor, 1.0], [floor, 1.0], color="grey", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("$1 - q_w$ before")
    ax.set_ylabel("$1 - q_w$ after")
    ax.set_title(f"(b) re-scored: mean $q_w$ {q0.mean():.4f} → {q1.mean():.4f},\n"
                 f"{int(np.sum(q1 > q0))} of {n} better, {int(np.sum(q1 < q0))} worse", fontsize=9)
    ax.set_label("before-after")

    ax = fig.add_subplot(1, 3, 3)
    steps = np.arange(objective.shape[0])
    best = np.fmax.accumulate(objective, axis=0)  # rejected proposals are not kept: the best so far is
    ax.plot(steps, best, color="grey", lw=0.5, alpha=0.5)
    ax.plot(steps, best.mean(axis=1), color="black", lw=2.0, label="mean")
    ax.scatter(chosen, objective[chosen, np.arange(n)], s=10, color="tab:green", zorder=3, label="returned")
    lo = np.quantile(best, 0.1)
    ax.set_ylim(max(lo - 0.05 * (1 - lo), best.min()), min(1.0, best.max()) + 0.02 * (1 - lo))
    ax.set_xlabel("step")
    ax.set_ylabel("smoothed robust quality")
    ax.set_title("(c) best objective so far, run's perturbations", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.set_label("objective")

    if path is not None:
        save_png(fig, path, dpi)
    return fig
