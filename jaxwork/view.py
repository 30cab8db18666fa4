"""The interactive 3D viewer: an object coloured by its stiffness, its map's probe points, and scored grasps as
gripper glyphs, in the browser (viser, the ``view`` extra: ``pip install 'jaxwork[view]'``).

    viewer = jw.view.view(obj, scores=scores)   # or a table's path; prints and holds viewer.url
    viewer.select(3)                            # what a click on grasp 3's glyph does
    viewer.export("scene.html")                 # a self-contained page (viser's own embedded player)

The scene is built by the pure functions of `jaxwork.view_scene` (re-exported here: `object_scene`,
`grasp_glyphs`, `shown_grasps`, `metric_colors`, `grasp_row`, `clicked_patches`, …), so it is tested without a
browser; `view` only hands that data to viser and wires its controls. `jaxwork.viz` stays the static figures.
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import sys
import time
from pathlib import Path

import numpy as np

from .errors import JaxworkError
from .gripper import ParallelJawGripper
from .io import atomic_open
from .view_scene import (  # noqa: F401  (re-exported: the scene is part of this module's API)
    BASE_METRICS,
    COLOR_SCALES,
    METRIC_COLORMAP,
    MISSING_COLOR,
    PAD_THICKNESS,
    ROW_FIELDS,
    START_PREFIX,
    STEM_LENGTH,
    STIFFNESS_COLORMAP,
    TABLE_READ_SUFFIXES,
    Glyphs,
    ObjectScene,
    ViewTable,
    clicked_patches,
    colorbar_image,
    colors_from_values,
    grasp_glyphs,
    grasp_row,
    metric_colors,
    metric_range,
    metric_scale,
    object_scene,
    patch_points,
    pick_grasp,
    read_view_table,
    refinement_segments,
    row_markdown,
    shown_grasps,
    table_from_scores,
)

# ------------------------------------------------------------------------------------------------ viewer


def check_port(host: str, port: int) -> None:
    """Raise `JaxworkError` when ``port`` cannot be bound on ``host`` (in use, or not a port)."""
    if not 0 < port < 65536:
        raise JaxworkError(f"The port must lie between 1 and 65535, got {port}.")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server does: a closed port's TIME_WAIT
        try:
            s.bind((host, port))
        except OSError as e:
            raise JaxworkError(f"Port {port} on {host} cannot be used ({e.strerror or e}).") from None


def free_port(host: str = "127.0.0.1") -> int:
    """A port that is free on ``host`` now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _require_viser():
    try:
        import viser
    except ImportError:
        raise JaxworkError("The viewer needs viser (the view extra): pip install 'jaxwork[view]'.") from None
    return viser


class Viewer:
    """A running viewer (`view`): the viser server, its controls and the scene's registry.

    Attributes:
        server: the `viser.ViserServer`.
        url: the address it serves.
        table: the `ViewTable` shown (or None), obj: the object, gripper: the gripper of the glyphs.
        glyphs: the `Glyphs` on screen now; selected: the row clicked last (or None); patches: its
            `contact.ContactPatch` (or None).
    """

    def __init__(self, obj, table: ViewTable | None, gripper: ParallelJawGripper, *, host: str, port: int,
                 refined: ViewTable | None = None, top_k: int = 200, verbose: bool = True):
        viser = _require_viser()
        self.obj, self.table, self.gripper = obj, table, gripper
        self.selected, self.patches, self.glyphs = None, None, None
        quiet = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO())
        with quiet:  # viser prints its banner whatever its verbose says
            self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        self.url = f"http://{host}:{self.server.get_port()}"
        server = self.server
        scene = object_scene(obj)
        self.object = scene
        server.scene.set_up_direction("+z")
        center = 0.5 * (scene.vertices.min(0) + scene.vertices.max(0))
        size = float(np.linalg.norm(scene.vertices.max(0) - scene.vertices.min(0)))
        server.initial_camera.position = tuple(center + size * np.array([1.1, -1.1, 0.8]))
        server.initial_camera.look_at = tuple(center)
        self._add_object(scene, size)
        gui = server.gui
        gui.add_markdown(scene.legend)
        gui.add_image(colorbar_image(STIFFNESS_COLORMAP), label="stiffness", format="png")
        self._probes_box = gui.add_checkbox("show probe points", True)
        self._probes_box.on_update(lambda _: setattr(self._probe_handle, "visible", self._probes_box.value))
        if refined is not None:
            segments = refinement_segments(refined)
            server.scene.add_line_segments("/refined/paths", segments, colors=(255, 80, 0), thickness=0.0015)
            server.scene.add_point_cloud("/refined/ends", segments[:, 1], colors=(255, 80, 0), point_size=0.004,
                                         point_shape="circle")
            gui.add_markdown(f"**Refinement**: {len(segments)} trajectories (start → end, orange)")
        if table is not None:
            self._add_controls(table, top_k)
        if verbose:
            print(f"jaxwork view: {self.url}", flush=True)

    # -------------------------------------------------------------------------------- scene pieces

    def _add_object(self, scene: ObjectScene, size: float) -> None:
        import trimesh

        mesh = trimesh.Trimesh(scene.vertices, scene.faces, process=False)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(
            [scene.vertex_colors, np.full((len(scene.vertex_colors), 1), 255, np.uint8)], axis=1))
        self._mesh_handle = self.server.scene.add_mesh_trimesh("/object/mesh", mesh)
        self._probe_handle = self.server.scene.add_point_cloud(
            "/object/probes", scene.probes, colors=scene.probe_colors, point_size=max(size * 0.012, 1e-4),
            point_shape="circle")

    def _add_controls(self, table: ViewTable, top_k: int) -> None:
        gui = self.server.gui
        metrics = table.metrics
        first = "q_w" if "q_w" in metrics else (metrics[0] if metrics else None)
        self._metric = gui.add_dropdown("metric", metrics, initial_value=first) if metrics else None
        self._scale = gui.add_dropdown("colour scale", COLOR_SCALES, initial_value="rank") if metrics else None
        tasks = table.task_names
        self._task = gui.add_dropdown("task", tasks, initial_value=tasks[0]) if len(tasks) > 1 else None
        n = max(len(table), 1)
        self._top_k = gui.add_slider("top k", min=1, max=n, step=1, initial_value=min(top_k, n))
        self._threshold = gui.add_slider("threshold", min=0.0, max=1.0, step=0.001, initial_value=0.0)
        self._show_patches = gui.add_checkbox("show contact patches", True)
        self._metric_bar = gui.add_image(colorbar_image(METRIC_COLORMAP), label="metric", format="png")
        self._range = gui.add_markdown("")
        self._count = gui.add_markdown("")
        self._row = gui.add_markdown("*Click a grasp to see its row and its contact patches.*")
        for control in (self._metric, self._scale, self._task, self._top_k, self._threshold):
            if control is not None:
                control.on_update(lambda _: self.refresh())
        self._show_patches.on_update(lambda _: self._draw_patches())
        self.refresh()

    @property
    def metric(self) -> str | None:
        """The metric chosen now (None for a table without one)."""
        return None if self._metric is None else self._metric.value

    @property
    def task(self) -> str:
        """The task shown now."""
        return self.table.task_names[0] if self._task is None else self._task.value

    def set_metric(self, metric: str) -> None:
        """Choose the colouring metric (as the dropdown does)."""
        if metric not in self.table.metrics:
            raise JaxworkError(f"The table has no metric {metric!r}; it has {', '.join(self.table.metrics)}.")
        self._metric.value = metric  # fires refresh through on_update
        self.refresh()

    def refresh(self) -> None:
        """Redraw the glyphs for the controls' values now."""
        table, metric = self.table, self.metric
        threshold = None
        if metric is not None:
            lo, hi = metric_range(table.columns[metric])
            threshold = lo + float(self._threshold.value) * (hi - lo) if self._threshold.value > 0 else None
            _, ticks = metric_scale(table, metric, self._scale.value)
            self._range.content = (f"**{metric}** by {self._scale.value} (bar above, left to right): "
                                   f"{' · '.join(f'{t:.4g}' for t in ticks)}; threshold {threshold or lo:.4g}")
        rows = shown_grasps(table, metric, self.task, int(self._top_k.value), threshold)
        colors = metric_colors(table, metric, rows, self._scale.value) if metric is not None else None
        self.glyphs = glyphs = grasp_glyphs(table, rows, self.gripper, colors)
        scene = self.server.scene
        if len(glyphs):
            box = _unit_box()
            self._pads = scene.add_batched_meshes_simple(
                "/grasps/pads", box.vertices, box.faces, batched_wxyzs=glyphs.pad_wxyz,
                batched_positions=glyphs.pad_positions, batched_scales=glyphs.pad_scales,
                batched_colors=glyphs.pad_colors, lod="off", cast_shadow=False, receive_shadow=False)
            self._pads.on_click(self._on_click)
            scene.add_line_segments("/grasps/frames", glyphs.segments, colors=glyphs.segment_colors,
                                    thickness=0.0012)
        else:
            for name in ("/grasps/pads", "/grasps/frames"):
                scene.remove_by_name(name) if hasattr(scene, "remove_by_name") else None
        self._count.content = f"{len(glyphs)} of {len(table)} grasps shown"

    def _on_click(self, event) -> None:
        glyphs = self.glyphs
        index = getattr(event, "instance_index", None)
        if index is not None and 0 <= index < 2 * len(glyphs):
            row = int(glyphs.rows[index // 2])
        else:
            row = pick_grasp(glyphs, event.ray_origin, event.ray_direction)
        if row is not None:
            self.select(row)

    def select(self, row: int) -> None:
        """Show row ``row``'s values and draw its two contact patches (what clicking its glyph does)."""
        self.selected = int(row)
        self._row.content = row_markdown(self.table, self.selected)
        self.patches = clicked_patches(self.obj, self.table, self.selected, self.gripper)
        self._draw_patches()

    def _draw_patches(self) -> None:
        if self.patches is None:
            return
        points, colors = patch_points(self.patches)
        if len(points) == 0:
            points, colors = np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
        self.server.scene.add_point_cloud("/selected/patches", points, colors=colors, point_size=0.0015,
                                          point_shape="circle", visible=bool(self._show_patches.value))

    def export(self, path) -> Path:
        """Write the scene now (object, probes, glyphs, the selected grasp's patches) as one self-contained HTML
        page (viser's embedded player, its scripts inlined: no network, no Python to open it); atomically."""
        path = Path(path)
        if path.suffix.lower() not in (".html", ".htm"):
            raise JaxworkError(f"The export {path} must end in .html.")
        html = self.server.get_scene_serializer().as_html()
        with atomic_open(path, what="export") as f:
            f.write(html)
        return path

    def stop(self) -> None:
        """Stop the server."""
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()


def _unit_box():
    import trimesh

    return trimesh.creation.box(extents=(1.0, 1.0, 1.0))


def _as_table(scores, gripper, grasp_format=None) -> ViewTable | None:
    if scores is None or isinstance(scores, ViewTable):
        return scores
    if isinstance(scores, str | os.PathLike):
        return read_view_table(scores, gripper, grasp_format)
    return table_from_scores(scores)


def view(obj, scores=None, *, gripper: ParallelJawGripper | None = None, refined=None, host: str = "127.0.0.1",
         port: int | None = None, top_k: int = 200, verbose: bool = True) -> Viewer:
    """Start the viewer of ``obj`` (an `objects.ObjectModel`) with the grasps of ``scores`` (a `scoring.Scores`,
    a dict of them by task, a `ViewTable`, or a table's or grasp file's path) and, where given, the trajectories
    of a refine table ``refined``; serve it on ``host:port`` (default a free port) and return the `Viewer`
    (its ``url``; ``viewer.stop()`` ends it).

    Raises:
        JaxworkError: when viser is not installed, the port is in use, or a table cannot be read.
    """
    gripper = gripper or (getattr(scores, "gripper", None) if hasattr(scores, "table") else None) \
        or ParallelJawGripper()
    port = free_port(host) if port is None else int(port)
    check_port(host, port)
    table = _as_table(scores, gripper)
    refined_table = _as_table(refined, gripper)
    return Viewer(obj, table, gripper, host=host, port=port, refined=refined_table, top_k=top_k, verbose=verbose)


def serve_forever(viewer: Viewer) -> int:
    """Keep ``viewer`` serving until Ctrl-C; returns 0."""
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print("jaxwork view: stopped", file=sys.stderr)
    finally:
        viewer.stop()
    return 0


__all__ = [  # sorted
    "BASE_METRICS", "COLOR_SCALES", "Glyphs", "METRIC_COLORMAP", "MISSING_COLOR", "ObjectScene", "PAD_THICKNESS",
    "ROW_FIELDS", "START_PREFIX", "STEM_LENGTH", "STIFFNESS_COLORMAP", "TABLE_READ_SUFFIXES", "ViewTable", "Viewer",
    "check_port", "clicked_patches", "colorbar_image", "colors_from_values", "free_port", "grasp_glyphs",
    "grasp_row", "metric_colors", "metric_range", "metric_scale", "object_scene", "patch_points", "pick_grasp",
    "read_view_table", "refinement_segments", "row_markdown", "serve_forever", "shown_grasps", "table_from_scores",
    "view",
]
