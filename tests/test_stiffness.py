"""Stiffness maps: measurement formula, interpolation (values, gradients, dtypes, jit/vmap), file formats."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from helpers import assert_one_sentence
from jax.test_util import check_grads

from jaxwork.errors import JaxworkError
from jaxwork.stiffness import (
    RIGID_STIFFNESS_VALUE,
    RIGID_THRESHOLD,
    StiffnessMap,
    read_measurements_csv,
    read_stiffness_json,
    stiffness_from_measurement,
    write_stiffness_json,
)

# Four locations 4-6 cm apart, so the regularising distance changes values at a location by < 1e-8.
LOCATIONS = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.06]])
VALUES = np.array([500.0, 1000.0, 2000.0, 4000.0])


@pytest.fixture
def smap():
    return StiffnessMap.from_points(LOCATIONS, VALUES)


def test_measurement_formula_on_hand_numbers():
    # 20 N squeezes the opening from 50 mm to 40 mm: 20 N / 0.01 m = 2000 N/m.
    assert stiffness_from_measurement(20.0, 0.05, 0.04) == pytest.approx(2000.0)
    np.testing.assert_allclose(
        stiffness_from_measurement([20.0, 10.0], [0.06, 0.03], [0.02, 0.029]), [500, 1e4]
    )


@pytest.mark.parametrize(
    "args, word", [((0.0, 0.05, 0.04), "F_c"), ((20.0, 0.04, 0.04), "L_s"), ((np.nan, 0.05, 0.04), "finite")]
)
def test_measurement_formula_rejects_bad_input(args, word):
    with pytest.raises(JaxworkError) as e:
        stiffness_from_measurement(*args)
    assert_one_sentence(e, word)


def test_reproduces_measurements_and_stays_within_range(smap):
    for loc, s in zip(LOCATIONS, VALUES, strict=True):
        assert float(smap.compliance_at(jnp.asarray(loc))) == pytest.approx(1 / s, rel=1e-6)
        assert float(smap.stiffness_at(jnp.asarray(loc))) == pytest.approx(s, rel=1e-6)
    points = np.random.default_rng(0).uniform(-0.05, 0.1, size=(200, 3))
    c = np.asarray(jax.vmap(smap.compliance_at)(jnp.asarray(points)))
    assert np.all(c >= 1 / VALUES.max() * (1 - 1e-12)) and np.all(c <= 1 / VALUES.min() * (1 + 1e-12))


def test_matches_inverse_distance_formula_by_hand(smap):
    p = np.array([0.01, 0.02, 0.005])
    w = 1 / (np.linalg.norm(LOCATIONS - p, axis=1) ** 3 + 1e-4**3)
    assert float(smap.compliance_at(jnp.asarray(p))) == pytest.approx(
        np.sum(w / VALUES) / np.sum(w), rel=1e-12
    )


def test_rigid_locations_contribute_zero_compliance():
    m = StiffnessMap.from_points([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]], [8e10, 1000.0])
    mid = float(m.compliance_at(jnp.array([0.01, 0.0, 0.0])))
    assert 0.0 < mid < 1e-3
    assert mid == pytest.approx(0.5e-3, rel=1e-9)  # equidistant: half the soft compliance
    assert bool(m.is_rigid_at(jnp.zeros(3))) and not bool(m.is_rigid_at(jnp.array([0.02, 0.0, 0.0])))
    rigid = StiffnessMap.from_points([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]], [8e10, 2e9])
    assert float(rigid.compliance_at(jnp.array([0.01, 0.003, 0.0]))) == 0.0
    assert float(rigid.stiffness_at(jnp.array([0.01, 0.003, 0.0]))) == RIGID_STIFFNESS_VALUE
    assert RIGID_THRESHOLD == 1e9


def test_gradients_finite_at_measurement_points_and_match_finite_differences(smap):
    mixed = StiffnessMap.from_points(LOCATIONS, [8e10, 1000.0, 2000.0, 4000.0])
    for m in (smap, mixed):
        for f in (m.compliance_at, m.stiffness_at):
            for loc in LOCATIONS:
                g = jax.grad(f)(jnp.asarray(loc))
                assert np.all(np.isfinite(np.asarray(g)))
    check_grads(
        smap.compliance_at, (jnp.array([0.01, 0.02, 0.005]),), order=1, modes=("fwd", "rev"), eps=1e-6
    )
    check_grads(mixed.stiffness_at, (jnp.array([0.02, 0.01, 0.01]),), order=1, modes=("fwd", "rev"), eps=1e-6)


def test_gradient_is_finite_for_an_all_rigid_map():
    rigid = StiffnessMap.from_points(LOCATIONS, np.full(4, 8e10))
    g = jax.grad(rigid.stiffness_at)(jnp.asarray(LOCATIONS[1]))
    np.testing.assert_array_equal(np.asarray(g), 0.0)


def test_float32_in_float32_out(smap):
    p = jnp.array([0.01, 0.02, 0.005], dtype=jnp.float32)
    for f in (smap.compliance_at, smap.stiffness_at):
        assert f(p).dtype == jnp.float32
        assert jax.grad(f)(p).dtype == jnp.float32
    assert float(smap.stiffness_at(p)) == pytest.approx(
        float(smap.stiffness_at(p.astype(jnp.float64))), rel=1e-5
    )
    at = jnp.asarray(LOCATIONS[2], dtype=jnp.float32)
    assert float(smap.stiffness_at(at)) == pytest.approx(2000.0, rel=1e-5)
    assert np.all(np.isfinite(np.asarray(jax.grad(smap.compliance_at)(at))))


def test_jit_vmap_and_pytree(smap):
    points = jnp.asarray(np.random.default_rng(1).uniform(-0.02, 0.06, size=(16, 3)))
    batched = jax.jit(jax.vmap(lambda m, p: m.stiffness_at(p), in_axes=(None, 0)))(smap, points)
    np.testing.assert_allclose(batched, [float(smap.stiffness_at(p)) for p in points], rtol=1e-12)
    leaves, treedef = jax.tree_util.tree_flatten(smap)
    assert len(leaves) == 2
    doubled = jax.tree_util.tree_map(lambda x: x, smap)
    assert isinstance(doubled, StiffnessMap) and doubled.power == smap.power
    stiffer = StiffnessMap(smap.locations, 2 * smap.stiffness, power=smap.power)  # gradient w.r.t. the map
    g = jax.grad(lambda m: m.compliance_at(points[0]))(stiffer)
    assert np.all(np.isfinite(np.asarray(g.stiffness)))


def test_rejects_batched_point(smap):
    with pytest.raises(JaxworkError) as e:
        smap.compliance_at(jnp.zeros((2, 3)))
    assert_one_sentence(e, "shape")


def test_len_and_repr(smap):
    assert len(smap) == 4
    r = repr(smap)
    assert "S=4" in r and "\n" not in r and len(r) < 100


def test_json_round_trip(tmp_path, smap):
    path = tmp_path / "map.json"
    write_stiffness_json(smap, path)
    data = json.loads(path.read_text())
    assert np.shape(data["stiffness_locations"]) == (4, 3) and np.shape(data["stiffness_map"]) == (4, 1)
    back = read_stiffness_json(path)
    np.testing.assert_array_equal(back.locations, LOCATIONS)
    np.testing.assert_array_equal(back.stiffness, VALUES)
    write_stiffness_json(StiffnessMap.from_points(LOCATIONS[:2], [1.0, 2.0]), path)  # overwrite in place
    assert len(read_stiffness_json(path)) == 2
    assert [p.name for p in tmp_path.iterdir()] == ["map.json"]  # no temp file left behind


def test_json_accepts_flat_values(tmp_path):
    path = tmp_path / "flat.json"
    path.write_text(json.dumps({"stiffness_locations": LOCATIONS.tolist(), "stiffness_map": VALUES.tolist()}))
    np.testing.assert_array_equal(read_stiffness_json(path).stiffness, VALUES)


def write_csv(path, rows, header="x,y,z,F_c,L_s,L_e"):
    path.write_text(header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")


def test_measurements_csv_median_over_five_repeats(tmp_path):
    # Two locations, 5 repeats each; one repeat per location is an outlier that the median ignores.
    a, b = [0.01, 0.02, -0.03], [0.0, -0.025, 0.04]
    rows = [a + [20.0, 0.050, L_e] for L_e in (0.0400, 0.0401, 0.0399, 0.0300, 0.0400)]
    rows += [[b[0] + 1e-8, b[1], b[2], 20.0, 0.060, L_e] for L_e in (0.050, 0.051, 0.049, 0.050, 0.059)]
    path = tmp_path / "m.csv"
    write_csv(path, rows)
    m = read_measurements_csv(path)
    np.testing.assert_allclose(m.locations, [a, b], atol=1e-7)
    # medians: L_e = 0.0400 -> 20 / 0.010; L_e = 0.050 -> 20 / 0.010
    np.testing.assert_allclose(m.stiffness, [2000.0, 2000.0], rtol=1e-9)


def test_measurements_csv_ignores_extra_columns_and_order(tmp_path):
    path = tmp_path / "m.csv"
    path.write_text("L_e,note,x,y,z,L_s,F_c\n0.045,ok,0,0,0,0.05,10\n")
    np.testing.assert_allclose(read_measurements_csv(path).stiffness, [2000.0])


@pytest.mark.parametrize(
    "content, words",
    [
        ("x,y,z,F_c,L_s\n0,0,0,20,0.05\n", ["lacks", "L_e"]),
        ("x,y,z,F_c,L_s,L_e\n0,0,0,20,0.05\n", ["malformed row 2"]),
        ("x,y,z,F_c,L_s,L_e\n0,0,0,20,0.05,abc\n", ["malformed row 2"]),
        ("x,y,z,F_c,L_s,L_e\n0,0,0,20,0.04,0.05\n", ["L_s <= L_e"]),
        ("x,y,z,F_c,L_s,L_e\n0,0,0,-1,0.05,0.04\n", ["F_c"]),
        ("x,y,z,F_c,L_s,L_e\n0,0,nan,20,0.05,0.04\n", ["NaN"]),
        ("x,y,z,F_c,L_s,L_e\n", ["no measurements"]),
        ("", ["empty"]),
    ],
)
def test_measurements_csv_rejects_bad_files(tmp_path, content, words):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(JaxworkError) as e:
        read_measurements_csv(path)
    assert_one_sentence(e, str(path), *words)


@pytest.mark.parametrize(
    "locations, values, word",
    [
        (LOCATIONS, VALUES[:3], "3 stiffness values"),
        (np.zeros((0, 3)), np.zeros(0), "empty"),
        (LOCATIONS, [500.0, np.nan, 1.0, 2.0], "NaN"),
        (LOCATIONS, [500.0, np.inf, 1.0, 2.0], "inf"),
        (np.where(np.eye(4, 3) > 0, np.nan, LOCATIONS), VALUES, "locations"),
        (LOCATIONS, [500.0, 0.0, 1.0, 2.0], "<= 0"),
        (LOCATIONS, [500.0, -3.0, 1.0, 2.0], "<= 0"),
        (LOCATIONS[:, :2], VALUES, "(S, 3)"),
    ],
)
def test_from_points_rejects_bad_input(locations, values, word):
    with pytest.raises(JaxworkError) as e:
        StiffnessMap.from_points(locations, values)
    assert_one_sentence(e, word)


@pytest.mark.parametrize(
    "content, word",
    [
        ("{not json", "not valid JSON"),
        ('{"stiffness_locations": [[0, 0, 0]]}', "stiffness_map"),
        ("[1, 2, 3]", "lacks"),
        ('{"stiffness_locations": [[0, 0, 0]], "stiffness_map": [[-5.0]]}', "<= 0"),
        ('{"stiffness_locations": [[0, 0, 0]], "stiffness_map": [[NaN]]}', "NaN"),
        ('{"stiffness_locations": [[0, 0, 0], [1, 1, 1]], "stiffness_map": [[5.0]]}', "2 locations"),
    ],
)
def test_from_json_rejects_bad_files(tmp_path, content, word):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(JaxworkError) as e:
        read_stiffness_json(path)
    assert_one_sentence(e, str(path), word)


@pytest.mark.parametrize("loader", [read_stiffness_json, read_measurements_csv])
def test_missing_files(tmp_path, loader):
    with pytest.raises(JaxworkError) as e:
        loader(tmp_path / "nope.file")
    assert_one_sentence(e, "nope.file", "does not exist")


def test_validate_on_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    on = sphere.vertices[::50]
    StiffnessMap.from_points(on, np.full(len(on), 1000.0)).validate_on_mesh(sphere)
    off = on.copy()
    off[:3] *= 1.2  # 1 cm outside
    with pytest.raises(JaxworkError) as e:
        StiffnessMap.from_points(off, np.full(len(on), 1000.0)).validate_on_mesh(sphere)
    assert_one_sentence(e, f"3 of {len(on)}", "10.0")
