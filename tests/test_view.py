"""The interactive viewer (`jaxwork.view`): the scene built as plain data (fast tier, no browser), the viser
server side, the ``view`` command's bad input, and (slow tier) the page in headless Chromium driven by Playwright.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import pytest
from helpers import assert_one_sentence

import jaxwork as jw
from jaxwork import view as jv
from jaxwork.cli import main
from jaxwork.io import GRASP_COLUMNS, write_table

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _columns(grasps, seed=0, tasks=("lift",)):
    """A scores-like table of ``grasps`` (pose and width columns as `Scores.table`) with random metrics, one copy
    of the rows per task."""
    pose = np.asarray(grasps.T_object_gripper.wxyz_xyz, np.float64)
    n = len(pose)
    rng = np.random.default_rng(seed)
    cols = {"grasp": np.tile(np.arange(n), len(tasks))}
    for name in ("q_r", "q_f", "q_w", "resisted_fraction", "expected_force", "expected_work"):
        cols[name] = rng.random(n * len(tasks))
    cols["stiffness_jaw0"] = cols["stiffness_jaw1"] = np.full(n * len(tasks), 900.0)
    for i, name in enumerate(GRASP_COLUMNS[:7]):
        cols[name] = np.tile(pose[:, i], len(tasks))
    cols["width"] = np.tile(np.asarray(grasps.width, np.float64), len(tasks))
    return cols


@pytest.fixture(scope="module")
def table(cup_grasps):
    cols = _columns(cup_grasps)
    return jv.ViewTable(poses=np.stack([cols[c] for c in GRASP_COLUMNS[:7]], 1), widths=cols["width"],
                        columns=cols, tasks=np.full(len(cols["width"]), "lift", dtype=object))


# ------------------------------------------------------------------------------------------ colours


def test_colours_follow_the_colormap_and_grey_out_missing_values():
    cmap = matplotlib.colormaps["viridis"]
    rgb = jv.colors_from_values([0.0, 1.0, 0.5, np.nan, 7.0], 0.0, 1.0)
    assert rgb.dtype == np.uint8 and rgb.shape == (5, 3)
    np.testing.assert_array_equal(rgb[0], np.round(np.asarray(cmap(0.0)[:3]) * 255))
    np.testing.assert_array_equal(rgb[1], np.round(np.asarray(cmap(1.0)[:3]) * 255))
    np.testing.assert_array_equal(rgb[3], jv.MISSING_COLOR)
    np.testing.assert_array_equal(rgb[4], rgb[1])  # clipped
    # log scale: 100 lies halfway between 10 and 1000
    log = jv.colors_from_values([100.0, 0.0], 10.0, 1000.0, "plasma", log=True)
    np.testing.assert_array_equal(log[0], np.round(np.asarray(matplotlib.colormaps["plasma"](0.5)[:3]) * 255))
    np.testing.assert_array_equal(log[1], jv.MISSING_COLOR)
    bar = jv.colorbar_image("viridis", width=32, height=4)
    assert bar.shape == (4, 32, 3) and (bar[0, 0] != bar[0, -1]).any()


def test_object_scene_colours_the_interpolated_stiffness(cup):
    scene = jv.object_scene(cup)
    assert scene.vertices.shape == np.asarray(cup.mesh.vertices).shape
    assert scene.vertex_colors.shape == scene.vertices.shape and scene.vertex_colors.dtype == np.uint8
    expected = jax.vmap(cup.stiffness.stiffness_at)(jnp.asarray(scene.vertices[:50], jnp.float32))
    np.testing.assert_allclose(scene.vertex_stiffness[:50], np.asarray(expected), rtol=1e-5)
    assert np.all(np.isfinite(scene.vertex_stiffness))
    assert len(scene.probes) == len(cup.stiffness) == len(scene.probe_colors)
    lo, hi = scene.stiffness_range
    assert 0 < lo < hi and "log scale" in scene.legend
    # the softest and stiffest vertices get the colour bar's two ends
    s = scene.vertex_stiffness
    soft, stiff = np.argmin(s), np.argmax(np.where(s < 1e9, s, 0))
    ends = jv.colors_from_values([lo, hi], lo, hi, jv.STIFFNESS_COLORMAP, log=True)
    assert np.abs(scene.vertex_colors[soft].astype(int) - ends[0]).max() <= 40
    assert np.abs(scene.vertex_colors[stiff].astype(int) - ends[1]).max() <= 40


# ------------------------------------------------------------------------------------------ tables


@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz", ".parquet"])
def test_tables_as_score_and_batch_write_them_read_back(cup_grasps, tmp_path, suffix):
    cols = _columns(cup_grasps, tasks=("lift", "lift-rotate"))
    path = tmp_path / f"scores{suffix}"
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        tasks = np.repeat(["lift", "lift-rotate"], len(cup_grasps.width))
        pq.write_table(pa.table({"object": np.full(len(tasks), "cup"), "task": tasks, **cols,
                                 "q_w_squeeze": cols["q_w"] ** 2, "status": np.full(len(tasks), "held")}), path)
    else:
        write_table(path, cols)
    t = jv.read_view_table(path)
    assert len(t) == len(cols["width"])
    np.testing.assert_allclose(t.widths, cols["width"])
    np.testing.assert_allclose(t.columns["q_w"], cols["q_w"])
    if suffix == ".parquet":
        assert t.task_names == ("lift", "lift-rotate") and t.metrics == ("q_r", "q_f", "q_w", "q_w_squeeze")
        assert "status" not in t.columns
    else:
        assert t.metrics == ("q_r", "q_f", "q_w")


def test_a_grasp_file_without_scores_reads_with_grey_glyphs(cup_grasps, tmp_path):
    path = tmp_path / "grasps.npz"
    poses = np.asarray(cup_grasps.T_object_gripper.as_matrix())
    np.savez(path, poses=poses, widths=np.asarray(cup_grasps.width))
    t = jv.read_view_table(path)
    assert t.metrics == () and len(t) == len(poses)
    np.testing.assert_allclose(t.poses[:, 4:], poses[:, :3, 3], atol=1e-9)
    glyphs = jv.grasp_glyphs(t, jv.shown_grasps(t))
    assert (glyphs.colors == jv.MISSING_COLOR).all()


def test_scores_and_score_tasks_results_make_tables(cup, cup_grasps):
    class FakeScores:  # what `table_from_scores` needs of a `Scores`
        def __init__(self, name, seed):
            self.task_name, self._cols = name, _columns(cup_grasps, seed)

        def table(self):
            return self._cols

    both = jv.table_from_scores({"lift": FakeScores("lift", 0), "lift-rotate": FakeScores("lift-rotate", 1)})
    assert both.task_names == ("lift", "lift-rotate") and len(both) == 2 * len(cup_grasps.width)
    with pytest.raises(jw.JaxworkError) as e:
        jv.table_from_scores([1, 2])
    assert_one_sentence(e, "Scores")


# ------------------------------------------------------------------------------------------ glyphs


def test_shown_grasps_top_k_threshold_and_task(table, cup_grasps):
    q = table.columns["q_w"]
    rows = jv.shown_grasps(table, "q_w", top_k=3)
    np.testing.assert_array_equal(rows, np.argsort(-q)[:3])
    above = jv.shown_grasps(table, "q_w", threshold=0.5)
    assert set(above) == set(np.flatnonzero(q >= 0.5))
    assert len(jv.shown_grasps(table, "q_w", top_k=0)) == 0
    two = jv.table_from_scores({"a": _Cols(cup_grasps, 0), "b": _Cols(cup_grasps, 1)})
    assert set(jv.shown_grasps(two, "q_r", task="b")) == set(range(len(cup_grasps.width), 2 * len(cup_grasps.width)))
    for bad in (dict(metric="q_x"), dict(metric="q_w", task="nope")):
        with pytest.raises(jw.JaxworkError) as e:
            jv.shown_grasps(table, **bad)
        assert_one_sentence(e, "the table has no")


class _Cols:
    def __init__(self, grasps, seed):
        self._cols = _columns(grasps, seed)

    task_name = ""

    def table(self):
        return self._cols


def test_glyphs_put_the_pads_at_the_opening_and_the_stem_behind(table):
    gripper = jw.ParallelJawGripper()
    rows = np.arange(len(table))
    glyphs = jv.grasp_glyphs(table, rows, gripper, jv.metric_colors(table, "q_w"))
    n = len(rows)
    assert glyphs.pad_positions.shape == (2 * n, 3) and glyphs.segments.shape == (4 * n, 2, 3)
    assert glyphs.pad_colors.shape == (2 * n, 3) and glyphs.segment_colors.shape == (4 * n, 2, 3)
    np.testing.assert_allclose(glyphs.pad_scales[0], [jv.PAD_THICKNESS, gripper.pad_width, gripper.pad_height])
    for i in range(n):
        T = np.asarray(table.grasp(i).T_object_gripper.as_matrix(), np.float64)
        x_axis, z_axis, center = T[:3, 0], T[:3, 2], T[:3, 3]
        a, b = glyphs.pad_positions[2 * i], glyphs.pad_positions[2 * i + 1]
        np.testing.assert_allclose(np.linalg.norm(b - a), table.widths[i] + jv.PAD_THICKNESS, rtol=1e-5)
        np.testing.assert_allclose((b - a) / np.linalg.norm(b - a), x_axis, atol=1e-5)
        np.testing.assert_allclose(0.5 * (a + b), center, atol=1e-6)
        stem = glyphs.segments[4 * i + 3]
        np.testing.assert_allclose((stem[0] - stem[1]) / jv.STEM_LENGTH, z_axis, atol=1e-5)  # pointing along +z
    assert np.all(np.isfinite(glyphs.segments))


def test_switching_the_metric_changes_the_colours(table):
    rows = jv.shown_grasps(table, "q_w")
    a, b = jv.metric_colors(table, "q_w", rows), jv.metric_colors(table, "q_r", rows)
    assert a.shape == b.shape == (len(rows), 3) and (a != b).any()
    # the best and the worst under the metric get the colormap's ends, on either scale
    ends = jv.colors_from_values([1.0, 0.0], 0.0, 1.0)
    for scale in jv.COLOR_SCALES:
        c = jv.metric_colors(table, "q_w", rows, scale)
        np.testing.assert_array_equal(c[[0, -1]], ends)
    # by rank the colours step evenly through the distinct values; linearly they follow the values
    to_unit, ticks = jv.metric_scale(table, "q_w", "rank")
    q = np.sort(table.columns["q_w"])
    np.testing.assert_allclose(to_unit(q), np.linspace(0, 1, len(q)))
    np.testing.assert_allclose(ticks[[0, -1]], q[[0, -1]])
    to_unit, _ = jv.metric_scale(table, "q_w", "linear")
    np.testing.assert_allclose(to_unit(q), (q - q[0]) / (q[-1] - q[0]))


def test_the_clicked_grasp_row_and_patches_are_those_of_scoring(cup, table):
    row = 3
    patches = jv.clicked_patches(cup, table, row)
    gripper = jw.ParallelJawGripper()
    expected = jw.grasp_patches(jw.baked_geometry(cup, gripper), gripper, table.grasp(row))
    for a, b in zip(jax.tree.leaves(patches), jax.tree.leaves(expected), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert bool(np.asarray(patches.touches).all())
    points, colors = jv.patch_points(patches)
    assert len(points) == int(np.asarray(patches.mask).sum()) > 0 and colors.shape == points.shape
    values = jv.grasp_row(table, row)
    assert values["q_w"] == table.columns["q_w"][row] and values["task"] == "lift"
    text = jv.row_markdown(table, row)
    for label in ("q_r", "q_f", "q_w", "minimal force", "work", "stiffness jaw 0", "resisted fraction"):
        assert label in text


def test_picking_by_ray_finds_the_grasp_under_the_click(table):
    glyphs = jv.grasp_glyphs(table, np.arange(len(table)))
    target = glyphs.pad_positions[7]
    origin = target + np.array([0.0, 0.0, 1.0])
    assert jv.pick_grasp(glyphs, origin, target - origin) == glyphs.rows[7 // 2]
    assert jv.pick_grasp(jv.grasp_glyphs(table, []), origin, -origin) is None


def test_refinement_segments_need_the_start_columns(table):
    cols = dict(table.columns, **{f"start_pose_{a}": table.poses[:, 4 + i] - 0.01 for i, a in enumerate("xyz")})
    refined = jv.ViewTable(table.poses, table.widths, cols, table.tasks)
    seg = jv.refinement_segments(refined)
    assert seg.shape == (len(table), 2, 3)
    np.testing.assert_allclose(seg[:, 1] - seg[:, 0], 0.01)
    with pytest.raises(jw.JaxworkError) as e:
        jv.refinement_segments(table)
    assert_one_sentence(e, "start_pose_x", "refine")


# ------------------------------------------------------------------------------------------ the server


def test_the_viewer_holds_the_mesh_the_glyphs_and_reacts_to_its_controls(cup, table, tmp_path):
    pytest.importorskip("viser")
    viewer = jv.view(cup, table, verbose=False, top_k=5)
    try:
        assert viewer.url.startswith("http://127.0.0.1:")
        assert len(viewer.glyphs) == 5 and viewer.metric == "q_w"
        np.testing.assert_array_equal(viewer.glyphs.rows, jv.shown_grasps(table, "q_w", top_k=5))
        viewer._top_k.value = len(table)
        viewer.refresh()
        before = viewer.glyphs.color_of()
        viewer.set_metric("q_r")
        assert viewer.metric == "q_r" and viewer.glyphs.color_of() != before and len(before) == len(table)
        np.testing.assert_array_equal(viewer.glyphs.colors, jv.metric_colors(table, "q_r", viewer.glyphs.rows))
        viewer._threshold.value = 0.999  # the slider: only the best under q_r
        viewer.refresh()
        assert len(viewer.glyphs) == 1
        viewer.select(2)
        assert viewer.selected == 2 and "Grasp 2" in viewer._row.content
        out = viewer.export(tmp_path / "scene.html")
        html = out.read_text()
        assert "__VISER_EMBED_DATA__" in html and "http://" not in html.split("__VISER_EMBED_DATA__")[1][:200]
    finally:
        viewer.stop()


# ------------------------------------------------------------------------------------------ bad input


def _run(capsys, *args):
    capsys.readouterr()
    try:
        code = main(list(args))
    except SystemExit as exit_:
        code = exit_.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _one_sentence_exit_2(code, err, *words):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxwork: error: ") and lines[0].endswith("."), err
    for w in words:
        assert w.lower() in err.lower(), err


def test_view_bad_input_is_one_sentence_and_exit_2(cup, tmp_path, capsys):
    mesh = tmp_path / "cup.obj"
    cup.mesh.export(mesh)
    no_poses = tmp_path / "no_poses.csv"
    no_poses.write_text("grasp,q_r,q_f,q_w\n0,1,0.5,0.5\n")
    code, _, err = _run(capsys, "view", str(mesh), "--scores", str(no_poses), "--export", str(tmp_path / "a.html"))
    _one_sentence_exit_2(code, err, "no grasp poses", "pose_qw")
    not_a_mesh = tmp_path / "notes.obj"
    not_a_mesh.write_text("this is not a mesh\n")
    code, _, err = _run(capsys, "view", str(not_a_mesh), "--export", str(tmp_path / "b.html"))
    _one_sentence_exit_2(code, err, "notes.obj")
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = _run(capsys, "view", str(mesh), "--port", str(port))
        _one_sentence_exit_2(code, err, f"port {port}")
    code, _, err = _run(capsys, "view", str(mesh), "--export", str(tmp_path / "c.png"))
    _one_sentence_exit_2(code, err, "c.png")
    assert not any(tmp_path.glob("*.html")) and not (tmp_path / "c.png").exists()


def test_view_export_writes_one_self_contained_page(cup, tmp_path, capsys):
    pytest.importorskip("viser")
    mesh, scores = tmp_path / "cup.obj", tmp_path / "scores.json"
    cup.mesh.export(mesh)
    write_table(scores, _columns(jw.sample_grasps(cup, 4, seed=1)))
    code, out, err = _run(capsys, "view", str(mesh), "--scores", str(scores), "--export", str(tmp_path / "s.html"))
    assert code == 0, err
    assert "wrote" in out and (tmp_path / "s.html").stat().st_size > 100_000


# ------------------------------------------------------------------------------------------ the browser


def _browser(playwright):
    """Debian's Chromium, headless, in a fresh profile (Playwright passes it as ``--user-data-dir``): a browser
    context and the profile folder to remove."""
    profile = tempfile.mkdtemp(prefix="jaxwork-chromium-")
    context = playwright.chromium.launch_persistent_context(
        profile, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True, viewport={"width": 1000, "height": 700})
    return context, profile


def _pixel_std(png: bytes) -> float:
    import io

    import matplotlib.image

    return float(np.asarray(matplotlib.image.imread(io.BytesIO(png), format="png"))[..., :3].std())


needs_browser = pytest.mark.skipif(not (os.path.exists(CHROMIUM) and shutil.which(CHROMIUM)),
                                   reason=f"{CHROMIUM} is absent (apt-get install chromium)")


@pytest.mark.slow
@needs_browser
def test_the_viewer_in_headless_chromium(cup, table, tmp_path):
    playwright_api = pytest.importorskip("playwright.sync_api")
    viewer = jv.view(cup, table, verbose=False)
    errors = []
    try:
        with playwright_api.sync_playwright() as p:
            browser, profile = _browser(p)
            try:
                page = browser.new_page()
                page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(viewer.url, wait_until="load")
                page.wait_for_selector("canvas", timeout=30_000)
                # the client connected and holds the scene: the server sees one client
                for _ in range(100):
                    if viewer.server.get_clients():
                        break
                    page.wait_for_timeout(100)
                assert len(viewer.server.get_clients()) == 1
                page.wait_for_timeout(3000)
                shot = page.screenshot()
                assert _pixel_std(shot) > 0.02, "blank screenshot"
                assert len(viewer.glyphs) == len(table)
                before = viewer.glyphs.color_of()
                metric_id = page.evaluate("() => Array.from(document.querySelectorAll('label'))"
                                          ".find(l => l.textContent === 'metric').htmlFor")
                page.locator(f"[id='{metric_id}']").click()  # the metric dropdown
                page.get_by_role("option", name="q_r", exact=True).click()
                for _ in range(50):
                    if viewer.metric == "q_r":
                        break
                    page.wait_for_timeout(100)
                assert viewer.metric == "q_r" and viewer.glyphs.color_of() != before
                page.wait_for_timeout(1000)
                assert _pixel_std(page.screenshot()) > 0.02
                (tmp_path / "viewer.png").write_bytes(shot)
            finally:
                browser.close()
                shutil.rmtree(profile, ignore_errors=True)
    finally:
        viewer.stop()
    assert errors == [], errors
    print(json.dumps({"page": "loaded", "clients": 1, "glyphs": len(table), "metric": "q_w -> q_r",
                      "colours_changed": True, "console_errors": len(errors)}))


@pytest.mark.slow
@needs_browser
def test_the_exported_page_opens_without_python(cup, table, tmp_path):
    playwright_api = pytest.importorskip("playwright.sync_api")
    viewer = jv.view(cup, table, verbose=False, top_k=6)
    try:
        page_path = viewer.export(tmp_path / "scene.html")
    finally:
        viewer.stop()
    errors = []
    with playwright_api.sync_playwright() as p:
        browser, profile = _browser(p)
        try:
            page = browser.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            requests = []
            page.on("request", lambda r: requests.append(r.url))
            page.goto(Path(page_path).as_uri(), wait_until="load")
            page.wait_for_selector("canvas", timeout=30_000)
            page.wait_for_timeout(3000)
            assert _pixel_std(page.screenshot()) > 0.02
            assert all(u.startswith(("file:", "data:", "blob:")) for u in requests), requests
        finally:
            browser.close()
            shutil.rmtree(profile, ignore_errors=True)
    assert errors == [], errors
