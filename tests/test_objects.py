"""Object loading and validation, built-in objects (geometry facts checked by ray casts), paper objects."""

import json
import warnings

import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import PAPER_DATA, assert_one_sentence

from jaxwork.errors import JaxworkError
from jaxwork.objects import DEFAULT_STIFFNESS, ObjectModel, bottle, box, cup, load_object, paper_object
from jaxwork.stiffness import RIGID_THRESHOLD, StiffnessMap, write_stiffness_json


def hits(mesh, origin, direction):
    """Distances along a ray to every surface crossing, sorted."""
    locations, _, _ = mesh.ray.intersects_location([origin], [direction], multiple_hits=True)
    return np.sort(np.asarray(locations - np.asarray(origin)) @ np.asarray(direction))


def unit_box_mesh():
    return trimesh.creation.box(extents=(0.04, 0.03, 0.02))


# ---------------------------------------------------------------------------------------------- built-ins


def test_cup_is_a_watertight_shell_of_the_paper_cup_size(cup):
    mesh = cup.mesh
    assert isinstance(cup, ObjectModel) and cup.mass == 0.1
    assert mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.extents, [0.075, 0.075, 0.11], rtol=0.05)
    np.testing.assert_allclose(mesh.bounds[:, 2], [-0.055, 0.055], atol=1e-4)
    assert 3000 <= len(mesh.faces) <= 15000
    # A 0.5 mm shell over ~0.024 m^2 of wall and bottom encloses ~1.2e-5 m^3 (the paper cup: 1.4e-5).
    assert 0.8e-5 < mesh.volume < 1.6e-5


def test_cup_wall_is_half_a_millimetre(cup):
    # From the axis at mid-height the ray leaves the cavity through the inner then the outer wall.
    d = hits(cup.mesh, [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    assert len(d) == 2
    assert d[1] - d[0] == pytest.approx(0.0005, abs=0.05e-3)
    assert d[1] == pytest.approx((0.026 + 0.0375) / 2, abs=5e-4)  # the wall tapers linearly


def test_cup_is_open_at_the_top(cup):
    # Straight down (just off the axis): the first surface is the inside of the bottom, not a lid.
    d = hits(cup.mesh, [0.001, 0.0007, 0.2], [0.0, 0.0, -1.0])
    assert 0.2 - d[0] == pytest.approx(-0.0545, abs=0.05e-3)
    assert d[1] - d[0] == pytest.approx(0.0005, abs=0.05e-3)


def test_cup_stiffness_softer_at_rim_than_base(cup):
    smap = cup.stiffness
    z, s = smap.locations[:, 2], smap.stiffness
    assert len(smap) == 80 and len(np.unique(np.round(z, 6))) == 10
    assert s[z == z.max()].max() < s[z == z.min()].min()
    assert 437 <= s.min() and s.max() <= 2526  # the paper cup's measured range
    rim = float(smap.stiffness_at(jnp.array([0.0375, 0.0, 0.054])))
    base = float(smap.stiffness_at(jnp.array([0.0265, 0.0, -0.05])))
    assert rim < 600 < 2000 < base
    _, dist, _ = trimesh.proximity.closest_point(cup.mesh, smap.locations)
    assert dist.max() < 1e-4  # measured on the outer surface
    assert -0.02 < cup.center_of_mass[2] < 0.0  # towels in the lower part of the cup


def test_bottle_cap_rigid_body_soft():
    b = bottle()
    mesh, smap = b.mesh, b.stiffness
    assert mesh.is_watertight and b.mass == 0.3
    np.testing.assert_allclose(mesh.extents, [0.066, 0.066, 0.2], rtol=0.05)
    cap = smap.locations[:, 2] > 0.07
    assert cap.any() and np.all(smap.stiffness[cap] >= RIGID_THRESHOLD)
    assert np.all(smap.stiffness[~cap] < RIGID_THRESHOLD)
    assert bool(smap.is_rigid_at(jnp.asarray(smap.locations[cap][0])))
    # Between two cap measurement lines the cap is far stiffer than any soft part of the bottle.
    assert float(smap.stiffness_at(jnp.array([0.0106, 0.0106, 0.085]))) > 1e6
    mid_body = jnp.array([0.033 * np.cos(np.pi / 8), 0.033 * np.sin(np.pi / 8), -0.035])
    assert 1000 < float(smap.stiffness_at(mid_body)) < 5000
    shoulder = jnp.array([0.0, 0.02, 0.05])
    assert float(smap.stiffness_at(shoulder)) > float(smap.stiffness_at(mid_body))


@pytest.mark.parametrize("extents", [(0.066, 0.041, 0.08), (0.05, 0.03, 0.02)])
def test_box_matches_extents_and_layout(extents):
    b = box(extents=extents)
    mesh, smap = b.mesh, b.stiffness
    assert mesh.is_watertight
    np.testing.assert_allclose(mesh.extents, extents, atol=1e-12)
    assert mesh.volume == pytest.approx(np.prod(extents))
    # Axis-aligned edges are at most 5 mm (diagonals of the split squares up to ~sqrt(2) times that).
    assert mesh.edges_unique_length.max() <= 0.005 * np.sqrt(2) * 1.3
    face_centre = jnp.array([extents[0] / 2, 0.0, 0.0])
    assert 3000 <= float(smap.stiffness_at(face_centre)) <= 6000
    edge = jnp.array([extents[0] / 2, 0.0, 0.9 * extents[2] / 2])
    assert float(smap.stiffness_at(edge)) > float(smap.stiffness_at(face_centre))
    corner = np.array([extents[0] / 2, 0.9 * extents[1] / 2, 0.9 * extents[2] / 2])
    at_corner = np.all(np.isclose(smap.locations, corner), axis=1)
    assert at_corner.sum() == 1 and smap.stiffness[at_corner][0] >= RIGID_THRESHOLD
    assert float(smap.stiffness_at(jnp.asarray(corner))) > 1e6


def test_box_rejects_bad_extents():
    with pytest.raises(JaxworkError) as e:
        box(extents=(0.05, -0.01, 0.02))
    assert_one_sentence(e, "extents")


def test_builtins_are_deterministic():
    a, b = cup(), cup()
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    np.testing.assert_array_equal(a.stiffness.stiffness, b.stiffness.stiffness)


# ---------------------------------------------------------------------------------------------- loading


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb"])
def test_loads_common_formats(tmp_path, ext):
    path = tmp_path / f"thing.{ext}"
    unit_box_mesh().export(path)
    o = load_object(path, mass=0.2)
    assert o.name == "thing" and o.mesh.is_watertight
    np.testing.assert_allclose(o.mesh.extents, [0.04, 0.03, 0.02], atol=1e-6)
    np.testing.assert_allclose(o.center_of_mass, 0.0, atol=1e-9)


def test_scene_geometries_are_concatenated(tmp_path):
    a = unit_box_mesh()
    b = unit_box_mesh().apply_translation([0.1, 0.0, 0.0])
    path = tmp_path / "two.glb"
    trimesh.Scene([a, b]).export(path)
    o = load_object(path, mass=1.0)
    assert len(o.mesh.faces) == len(a.faces) + len(b.faces)
    assert o.center_of_mass[0] == pytest.approx(0.05)


def test_mass_from_density_and_explicit_centre_of_mass():
    o = load_object(unit_box_mesh(), density=1000.0, center_of_mass=[0.001, 0.0, 0.0])
    assert o.mass == pytest.approx(1000.0 * 0.04 * 0.03 * 0.02)
    np.testing.assert_array_equal(o.center_of_mass, [0.001, 0.0, 0.0])


def test_source_mesh_is_not_modified():
    mesh = unit_box_mesh()
    mesh.invert()
    before = mesh.faces.copy()
    with pytest.warns(UserWarning):
        load_object(mesh, mass=0.1)
    np.testing.assert_array_equal(mesh.faces, before)


def test_default_stiffness_is_uniform():
    o = load_object(unit_box_mesh(), mass=0.1)
    for p in ([0.02, 0.0, 0.0], [0.0, 0.015, 0.01], [-0.02, -0.015, -0.01]):
        assert float(o.stiffness.stiffness_at(jnp.array(p))) == pytest.approx(DEFAULT_STIFFNESS)


def test_stiffness_from_json_and_csv_paths(tmp_path):
    mesh = unit_box_mesh()
    on_surface = np.array([[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]])
    json_path = tmp_path / "s.json"
    write_stiffness_json(StiffnessMap.from_points(on_surface, [1500.0, 2500.0]), json_path)
    np.testing.assert_array_equal(
        load_object(mesh, mass=0.1, stiffness=json_path).stiffness.stiffness, [1500, 2500]
    )
    csv_path = tmp_path / "s.csv"
    rows = [f"{x},0,0,20,0.05,{L_e}" for x in (0.02, -0.02) for L_e in (0.04, 0.039, 0.041, 0.04, 0.045)]
    csv_path.write_text("x,y,z,F_c,L_s,L_e\n" + "\n".join(rows) + "\n")
    np.testing.assert_allclose(
        load_object(mesh, mass=0.1, stiffness=str(csv_path)).stiffness.stiffness, 2000.0
    )


def test_repairs_a_small_hole_with_a_warning():
    mesh = unit_box_mesh()
    mesh.update_faces(np.arange(1, len(mesh.faces)))  # drop one triangle
    with pytest.warns(UserWarning, match="watertight"):
        o = load_object(mesh, density=1000.0)
    assert o.mesh.is_watertight
    assert o.mass == pytest.approx(1000.0 * 0.04 * 0.03 * 0.02)


def open_mesh():
    mesh = unit_box_mesh().subdivide()
    mesh.update_faces(mesh.face_normals[:, 2] < 0.5)  # no lid: a hole that filling cannot close
    return mesh


def test_unrepairable_open_mesh_errors_only_when_the_volume_is_needed():
    with pytest.raises(JaxworkError) as e, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_object(open_mesh(), density=1000.0)
    assert_one_sentence(e, "the mesh", "not watertight")
    with pytest.warns(UserWarning, match="not watertight"):
        o = load_object(open_mesh(), mass=0.1)
    assert o.center_of_mass[2] < 0  # area-weighted: the open top carries no area


def test_inverted_normals_fixed_or_rejected():
    mesh = unit_box_mesh()
    mesh.invert()
    with pytest.warns(UserWarning, match="inverted"):
        o = load_object(mesh, mass=0.1)
    assert o.mesh.volume > 0
    with pytest.raises(JaxworkError) as e:
        load_object(mesh, mass=0.1, repair=False)
    assert_one_sentence(e, "inverted")


def test_inconsistent_winding_fixed_or_rejected():
    mesh = unit_box_mesh().subdivide()
    faces = mesh.faces.copy()
    faces[[1, 7, 20]] = faces[[1, 7, 20], ::-1]
    bad = trimesh.Trimesh(mesh.vertices, faces, process=False)
    with pytest.warns(UserWarning, match="winding"):
        o = load_object(bad, density=1000.0)
    assert o.mesh.is_winding_consistent
    assert o.mass == pytest.approx(1000.0 * 0.04 * 0.03 * 0.02)
    with pytest.raises(JaxworkError) as e:
        load_object(bad, mass=0.1, repair=False)
    assert_one_sentence(e, "winding")


def test_degenerate_faces_removed_or_rejected():
    mesh = unit_box_mesh()
    faces = np.vstack([mesh.faces, [[0, 0, 1]]])  # a zero-area face
    bad = trimesh.Trimesh(mesh.vertices, faces, process=False)
    with pytest.warns(UserWarning, match="degenerate"):
        o = load_object(bad, mass=0.1)
    assert len(o.mesh.faces) == len(mesh.faces) and o.mesh.is_watertight
    with pytest.raises(JaxworkError) as e:
        load_object(bad, mass=0.1, repair=False)
    assert_one_sentence(e, "degenerate")


def test_missing_file(tmp_path):
    with pytest.raises(JaxworkError) as e:
        load_object(tmp_path / "nothing.obj", mass=0.1)
    assert_one_sentence(e, "nothing.obj", "does not exist")


@pytest.mark.parametrize(
    "name, words", [("notes.obj", ["no triangle mesh"]), ("notes.txt", ["could not be read"])]
)
def test_text_file_is_not_a_mesh(tmp_path, name, words):
    path = tmp_path / name
    path.write_text("shopping list: towels, cups\n")
    with pytest.raises(JaxworkError) as e:
        load_object(path, mass=0.1)
    assert_one_sentence(e, str(path), *words)


def test_empty_mesh():
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), process=False)
    with pytest.raises(JaxworkError) as e:
        load_object(empty, mass=0.1)
    assert_one_sentence(e, "the mesh", "no faces")


def test_faces_referring_to_missing_vertices():
    mesh = unit_box_mesh()
    faces = mesh.faces.copy()
    faces[0, 0] = 99
    with pytest.raises(JaxworkError) as e:
        load_object(trimesh.Trimesh(mesh.vertices, faces, process=False, validate=False), mass=0.1)
    assert_one_sentence(e, "the mesh", "missing vertices")


def test_nan_vertices(tmp_path):
    mesh = unit_box_mesh()
    vertices = mesh.vertices.copy()
    vertices[3, 1] = np.nan
    with pytest.raises(JaxworkError) as e:
        load_object(trimesh.Trimesh(vertices, mesh.faces, process=False), mass=0.1)
    assert_one_sentence(e, "the mesh", "NaN")
    path = tmp_path / "nan.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(JaxworkError) as e:
        load_object(path, mass=0.1)
    assert_one_sentence(e, str(path), "NaN")


def test_bad_stiffness_inputs(tmp_path):
    mesh = unit_box_mesh()
    on = [[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0]]
    with pytest.raises(JaxworkError) as e:
        load_object(mesh, mass=0.1, stiffness=StiffnessMap.from_points(on, [1000.0, 0.0]))
    assert_one_sentence(e, "<= 0")
    path = tmp_path / "nan.json"
    path.write_text(json.dumps({"stiffness_locations": on, "stiffness_map": [[1000.0], [float("nan")]]}))
    with pytest.raises(JaxworkError) as e:
        load_object(mesh, mass=0.1, stiffness=path)
    assert_one_sentence(e, str(path), "NaN")
    off = StiffnessMap.from_points([[0.03, 0.0, 0.0], [-0.02, 0.0, 0.0]], [1000.0, 1000.0])  # 1 cm out
    with pytest.raises(JaxworkError) as e:
        load_object(mesh, mass=0.1, stiffness=off)
    assert_one_sentence(e, "1 of 2", "10.00 mm")
    with pytest.raises(JaxworkError) as e:
        load_object(mesh, mass=0.1, stiffness=tmp_path / "s.yaml")
    assert_one_sentence(e, "s.yaml", ".json")


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({}, "mass"),
        ({"mass": -1.0}, "positive"),
        ({"mass": float("nan")}, "positive"),
        ({"mass": 0.1, "density": 1000.0}, "not both"),
        ({"density": 0.0}, "density"),
        ({"mass": 0.1, "center_of_mass": [0.0, np.inf, 0.0]}, "centre of mass"),
        ({"mass": 0.1, "center_of_mass": [0.0, 0.0]}, "centre of mass"),
    ],
)
def test_bad_mass_inputs(kwargs, word):
    with pytest.raises(JaxworkError) as e:
        load_object(unit_box_mesh(), **kwargs)
    assert_one_sentence(e, word)


# ---------------------------------------------------------------------------------------------- paper objects

PAPER = {  # README of the shared data: faces, extents (m), stiffness points
    "plastic_cup": (30744, (0.076, 0.076, 0.111), 80),
    "shampoo": (5584, (0.072, 0.045, 0.206), 116),
    "box": (3508, (0.066, 0.041, 0.080), 64),
}


@pytest.fixture(scope="module")
def data_dir():
    if not PAPER_DATA.is_dir():
        pytest.skip(f"shared paper data not found at {PAPER_DATA} (absent in a fresh clone)")
    return PAPER_DATA


@pytest.mark.parametrize("name", list(PAPER))
def test_paper_objects_load(data_dir, name):
    faces, extents, points = PAPER[name]
    o = paper_object(name, data_dir=data_dir)
    assert o.name == name and o.mass > 0 and o.mesh.is_watertight
    assert len(o.mesh.faces) == faces
    np.testing.assert_allclose(o.mesh.extents, extents, atol=1e-3)
    raw = json.loads((data_dir / "stiffness_maps" / f"{name}.json").read_text())
    np.testing.assert_array_equal(o.stiffness.locations, raw["stiffness_locations"])
    np.testing.assert_array_equal(o.stiffness.stiffness, np.ravel(raw["stiffness_map"]))
    assert len(o.stiffness) == points
    _, dist, _ = trimesh.proximity.closest_point(o.mesh, np.asarray(raw["stiffness_locations"]))
    assert dist.max() < 0.003


def test_paper_cup_stiffness_range(data_dir):
    s = paper_object("plastic_cup", data_dir=data_dir).stiffness
    values = [float(s.stiffness_at(jnp.asarray(p))) for p in s.locations[::7]]
    np.testing.assert_allclose(values, s.stiffness[::7], rtol=1e-3)  # neighbours ~1 cm apart
    assert 436 < min(values) and max(values) < 2527


def test_paper_object_data_dir_override(data_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXWORK_DATA", str(tmp_path / "elsewhere"))
    with pytest.raises(JaxworkError) as e:
        paper_object("box")
    assert_one_sentence(e, "elsewhere", "does not exist")
    assert paper_object("box", data_dir=data_dir, mass=0.5).mass == 0.5
    with pytest.raises(JaxworkError) as e:
        paper_object("teapot", data_dir=data_dir)
    assert_one_sentence(e, "teapot")
