"""The Fig. 3 figure (`jaxwork.viz`): files, layout, colour order, decimation and input errors."""


import numpy as np
import pytest
import trimesh
from scipy.stats import rankdata

pytest.importorskip("matplotlib")
import matplotlib.figure  # noqa: E402
from matplotlib import colormaps  # noqa: E402
from matplotlib.colors import to_rgba_array  # noqa: E402
from matplotlib.image import imread  # noqa: E402

from jaxwork import objects, viz  # noqa: E402
from jaxwork.errors import JaxworkError  # noqa: E402
from jaxwork.stiffness import RIGID_THRESHOLD  # noqa: E402

N = 12
FAST = {"max_faces": 1200, "dpi": 50}  # enough to check layout and colours, fast on two cores


@pytest.fixture(scope="module")
def grasps(cup):
    """(N, 2, 3) contact pairs on the cup's surface and two tasks of distinct random qualities."""
    points, _ = trimesh.sample.sample_surface(cup.mesh, 2 * N, seed=3)
    rng = np.random.default_rng(7)
    tasks = {
        "lifting": {m: rng.random(N) for m in ("q_w", "q_r", "q_f")},  # out of order on purpose
        "lifting + 90° rotation": {m: rng.random(N) for m in ("q_r", "q_f", "q_w")},
    }
    return points.reshape(N, 2, 3), tasks


def _panels(fig):
    return {ax.get_label(): ax for ax in fig.axes if ax.name == "3d"}


def _collection(ax, gid):
    (found,) = [c for c in ax.collections if c.get_gid() == gid]
    return found


def test_two_tasks_png_size_content_and_layout(cup, grasps, tmp_path):
    contacts, qualities = grasps
    path = tmp_path / "fig3.png"
    fig = viz.plot_grasp_qualities(cup, contacts, qualities, path, **FAST)
    assert isinstance(fig, matplotlib.figure.Figure)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fig3.png"]  # no temp file left behind

    # One row per task; (a) over (b) in column 0, then q_r, q_f, q_w: 4 columns of 3.0 x 3.1 inches.
    image = imread(path)
    assert image.shape[:2] == (round(2 * 3.1 * FAST["dpi"]), round(4 * 3.0 * FAST["dpi"]))
    assert image[..., :3].std() > 0.05  # not blank

    panels = _panels(fig)
    expected = {"object", "stiffness"} | {f"quality:{t}:{m}" for t in qualities for m in ("q_r", "q_f", "q_w")}
    assert set(panels) == expected
    # Column order q_r, q_f, q_w whatever the dict order; the stiffness panel sits under the object.
    row0 = sorted((ax.get_position().x0, label) for label, ax in panels.items() if label.startswith("quality:lifting:"))
    assert [label.rsplit(":", 1)[1] for _, label in row0] == ["q_r", "q_f", "q_w"]
    a, b = panels["object"].get_position(), panels["stiffness"].get_position()
    assert a.x1 < 0.25 and b.x1 < 0.25 and a.y0 > b.y0  # both in the first of 4 columns
    assert panels["quality:lifting:q_r"].get_title() == "grasp reliability $q_r$"


def test_segment_colours_follow_the_qualities(cup, grasps):
    contacts, qualities = grasps
    fig = viz.plot_grasp_qualities(cup, contacts, qualities, top=3, **FAST)
    cmap = colormaps[viz.QUALITY_CMAP]
    for task, metrics in qualities.items():
        for metric, q in metrics.items():
            ax = _panels(fig)[f"quality:{task}:{metric}"]
            lines = _collection(ax, "grasps")
            colors = to_rgba_array(lines.get_color())
            assert colors.shape == (N, 4)
            # Independent of the panel's scaling: along the colormap, colour order is quality order.
            lut = cmap(np.linspace(0.0, 1.0, 256))
            position = np.argmin(((colors[:, None, :3] - lut[None, :, :3]) ** 2).sum(-1), axis=1)
            assert np.all(np.diff(position[np.argsort(q)]) >= 0)
            np.testing.assert_allclose(colors[np.argmax(q)], cmap(1.0))  # the best: the top colour
            np.testing.assert_allclose(colors[np.argmin(q)], cmap(0.0))
            np.testing.assert_allclose(np.asarray(lines._segments3d), contacts, atol=1e-12)

            top = _collection(ax, "top")
            best = np.argsort(q)[-3:]  # ascending: the best drawn last
            np.testing.assert_allclose(np.asarray(top._segments3d), contacts[best], atol=1e-12)
            np.testing.assert_allclose(to_rgba_array(top.get_color()), colors[best])
            assert top.get_linewidth()[0] > lines.get_linewidth()[0]


def test_colour_scales_rank_and_linear(cup, grasps):
    contacts, _ = grasps
    q = np.array([0.0, 0.99, 0.995, 0.995, 0.999, 1.0, 0.5, 0.999, 0.98, 0.0, 0.997, 0.996])  # bunched near 1
    cmap = colormaps[viz.QUALITY_CMAP]
    for scale, expected in (
        ("linear", (q - q.min()) / (q.max() - q.min())),
        ("rank", (rankdata(q, method="dense") - 1) / (len(np.unique(q)) - 1)),  # evenly over distinct values
    ):
        fig = viz.plot_grasp_qualities(cup, contacts, {"lift": {"q_f": q}}, scale=scale, **FAST)
        lines = _collection(_panels(fig)["quality:lift:q_f"], "grasps")
        np.testing.assert_allclose(to_rgba_array(lines.get_color()), cmap(expected), atol=1e-12)
    with pytest.raises(JaxworkError):
        viz.plot_grasp_qualities(cup, contacts, {"lift": {"q_f": q}}, scale="log", **FAST)


def test_single_task_layout_and_no_pyplot_state(cup, grasps, tmp_path):
    plt = pytest.importorskip("matplotlib.pyplot")
    before = plt.get_fignums()
    contacts, qualities = grasps
    fig = viz.plot_grasp_qualities(cup, contacts, {"lift": {"q_w": qualities["lifting"]["q_w"]}}, title="x",
                                   **FAST)
    assert plt.get_fignums() == before  # built without pyplot
    assert list(tmp_path.iterdir()) == []  # no path: nothing written
    panels = _panels(fig)
    assert set(panels) == {"object", "stiffness", "quality:lift:q_w"}
    x0 = [panels[k].get_position().x0 for k in ("object", "stiffness", "quality:lift:q_w")]
    assert x0 == sorted(x0)  # (a), (b), then the metric, side by side
    assert fig.get_size_inches()[0] == pytest.approx(3 * 3.0)


@pytest.mark.parametrize(
    "case",
    ["contacts_shape", "quality_shape", "empty", "empty_task", "nan", "unknown_metric", "no_folder", "no_grasps"],
)
def test_bad_inputs_raise_and_write_nothing(cup, grasps, tmp_path, case):
    contacts, qualities = grasps
    good = {"lift": {"q_w": qualities["lifting"]["q_w"]}}
    path = tmp_path / "out.png"
    args = {
        "contacts_shape": (contacts.reshape(N, 6), good, path),
        "quality_shape": (contacts, {"lift": {"q_w": np.ones(N - 1)}}, path),
        "empty": (contacts, {}, path),
        "empty_task": (contacts, {"lift": {}}, path),
        "nan": (contacts, {"lift": {"q_f": np.where(np.arange(N) == 2, np.nan, 0.5)}}, path),
        "unknown_metric": (contacts, {"lift": {"q_x": np.ones(N)}}, path),
        "no_folder": (contacts, good, tmp_path / "missing" / "out.png"),
        "no_grasps": (np.zeros((0, 2, 3)), {"lift": {"q_w": np.zeros(0)}}, path),
    }[case]
    with pytest.raises(JaxworkError):
        viz.plot_grasp_qualities(cup, *args, **FAST)
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_old_file(cup, grasps, tmp_path, monkeypatch):
    contacts, qualities = grasps
    path = tmp_path / "fig.png"
    path.write_bytes(b"old")

    def broken(self, f, **kwargs):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken)
    with pytest.raises(OSError):
        viz.plot_grasp_qualities(cup, contacts, {"lift": {"q_w": qualities["lifting"]["q_w"]}}, path, **FAST)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["fig.png"]


def test_display_mesh_is_small_and_close_to_the_surface(cup):
    vertices, faces = viz._display_mesh(cup.mesh, 2000)
    assert 1000 <= len(faces) <= 2000 < len(cup.mesh.faces)
    shown = trimesh.Trimesh(vertices, faces, process=False)
    # Both ways within 3 mm (the cup is 75 mm wide): no holes, no stray faces.
    for a, b in ((cup.mesh, shown), (shown, cup.mesh)):
        points, _ = trimesh.sample.sample_surface(a, 300, seed=0)
        _, distance, _ = trimesh.proximity.closest_point(b, points)
        assert distance.max() < 0.003
    same_v, same_f = viz._display_mesh(cup.mesh, len(cup.mesh.faces))
    assert len(same_f) == len(cup.mesh.faces)  # small meshes are drawn as they are


def test_stiffness_map_scale_and_rigid_legend():
    box = objects.box()
    ax = viz.plot_stiffness_map(box, max_faces=1500)
    s = np.asarray(box.stiffness.stiffness)
    soft = s[s < RIGID_THRESHOLD]
    (bar,) = [a for a in ax.figure.axes if a is not ax]
    norm = bar._colorbar.norm
    assert (norm.vmin, norm.vmax) == pytest.approx((soft.min(), soft.max()))  # log scale over measured soft
    assert type(norm).__name__ == "LogNorm"
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("rigid" in label for label in labels)
    with pytest.raises(JaxworkError):
        viz.plot_stiffness_map(box, ax=ax.figure.add_subplot(2, 2, 4))  # not a 3D axes
