"""`score`: the analytic box, the properties a user would check, chunking, degenerate grasps, output files."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import stack, take

import jaxwork as jw
from jaxwork.errors import JaxworkError
from jaxwork.metrics import SQUEEZE_SCALE
from jaxwork.scoring import score_tasks
from jaxwork.stiffness import StiffnessMap
from jaxwork.tasks import GRAVITY, Task

SMALL = dict(num_perturbations=2, chunk_size=8, progress=False)  # one compiled shape: 4 grasps × 2 perturbations


def box_grasps(box, dtype):
    """Pads on the two 66 × 80 mm faces of the built-in box, centred on its centre of mass (closing along y)."""
    c = jnp.asarray(box.center_of_mass, dtype)
    return stack([jw.Grasp.from_axis(c, jnp.array([0.0, 1.0, 0.0], dtype), a, 0.041 + 0.01) for a in (0.0, 0.7)])


@pytest.mark.parametrize("dtype", [jnp.float64, pytest.param(jnp.float32, marks=pytest.mark.slow)])
def test_box_held_at_its_centre_needs_mg_over_mu(dtype):
    # float32 in, float32 out is checked fast by tests/test_evaluate.py (`score` on float32 grasps).
    """Analytic: two flat pads lifting a box at its centre of mass need a total grip of m g / μ."""
    box = jw.box()
    s = jw.score(box, box_grasps(box, dtype), "lift", num_perturbations=0, friction=0.5, chunk_size=8,
                 progress=False)
    expected = box.mass * GRAVITY / 0.5
    total = np.asarray(s.total_force)[:, 0, 0]
    print("box total force", total, "m g / mu", expected)
    np.testing.assert_allclose(total, expected, rtol=0.03)
    assert s.q_w.dtype == dtype and s.forces.dtype == dtype
    norm = s.normalization
    np.testing.assert_allclose(s.q_r, 1.0)
    np.testing.assert_allclose(s.q_f, 1 - total / (2 * 235.0), rtol=1e-5)
    # q_w by hand: W = Σ F (F / s + ε) with the stiffness of the map at the jaws' centres of pressure.
    forces = np.asarray(s.forces, np.float64)[:, 0, 0]
    stiffness = np.asarray(s.contact_stiffness, np.float64)
    W = np.sum(forces * (forces / stiffness + 1e-4), axis=1)
    assert norm.max_work == pytest.approx(470.0 * (20.0 / np.min(np.asarray(box.stiffness.stiffness)) + 1e-4))
    np.testing.assert_allclose(s.q_w, 1 - W / norm.max_work, rtol=1e-5)
    # The applied-force work: each jaw presses with at least the gripper's least force (20 N here, far above
    # m g / 2μ), the same solves otherwise.
    applied = jw.score(box, box_grasps(box, dtype), "lift", num_perturbations=0, friction=0.5, chunk_size=8,
                       progress=False, quality=jw.QualitySpec(forces="applied"))
    np.testing.assert_array_equal(applied.forces, s.forces)
    assert np.all(forces < 20.0)
    W_a = np.sum(20.0 * (20.0 / stiffness + 1e-4), axis=1)
    np.testing.assert_allclose(np.asarray(applied.work, np.float64)[:, 0, 0], W_a, rtol=1e-5)
    np.testing.assert_allclose(applied.q_w, 1 - W_a / norm.max_work, rtol=1e-5)
    np.testing.assert_array_equal(applied.q_f, s.q_f)
    # The squeeze normalisation: the pads' centres of pressure lie on the faces 41 mm apart, so the jaws press
    # away δ = Σ_j (20 / s_j + ε) / 0.041 of the width, and q_w = exp(−δ / δ_0).
    squeezed = jw.score(box, box_grasps(box, dtype), "lift", num_perturbations=0, friction=0.5, chunk_size=8,
                        progress=False, quality=jw.QualitySpec(forces="applied", normalization="squeeze"))
    delta = np.sum(20.0 / stiffness + 1e-4, axis=1) / 0.041
    np.testing.assert_allclose(np.asarray(squeezed.squeeze, np.float64)[:, 0, 0], delta, rtol=1e-4)
    np.testing.assert_allclose(squeezed.q_w, np.exp(-delta / SQUEEZE_SCALE), rtol=1e-4)
    assert squeezed.q_w.dtype == dtype


@pytest.mark.parametrize("normalization", [dict(), dict(quality=jw.QualitySpec(forces="applied",
                                                                               normalization="squeeze"))])
def test_a_grasp_that_misses_scores_zero_without_nan(cup, cup_grasps, normalization):
    grasps = cup_grasps
    far = jw.Grasp.from_axis(jnp.array([1.0, 1.0, 1.0]), jnp.array([1.0, 0.0, 0.0]))
    closed = jw.Grasp.from_axis(jnp.zeros(3), jnp.array([1.0, 0.0, 0.0]), width=0.0001)  # jaws inside the cup
    g = stack([far, closed, take(grasps, 0)])
    s = jw.score(cup, g, "lift-rotate", **normalization, **SMALL)
    for leaf in jax.tree.leaves(s):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    assert float(s.q_r[0]) == float(s.q_f[0]) == float(s.q_w[0]) == 0.0
    assert not np.any(np.asarray(s.resisted)[0])


def test_chunking_and_grasp_order_change_nothing(cup, cup_grasps):
    """Every grasp meets the same perturbation draws, whatever batch or chunk it lands in."""
    grasps = cup_grasps
    whole = jw.score(cup, grasps, "lift", **SMALL)
    # Six grasps, reversed: other chunk boundaries, other neighbours, a padded last chunk; same compiled shape.
    reversed_ = jw.score(cup, jax.tree.map(lambda x: x[5::-1], grasps), "lift", **SMALL)
    for name in ("q_r", "q_f", "q_w", "total_force", "contact_stiffness"):
        np.testing.assert_allclose(np.asarray(getattr(reversed_, name))[::-1], np.asarray(getattr(whole, name))[:6],
                                   rtol=1e-7, atol=1e-9, err_msg=name)


def test_tasks_share_contacts_and_match_separate_calls(cup, cup_grasps):
    grasps = cup_grasps
    both = score_tasks(cup, grasps, [Task.lift(), Task.lift_and_rotate()], **SMALL)
    alone = jw.score(cup, grasps, Task.lift_and_rotate(), **SMALL)
    np.testing.assert_allclose(both["lift-rotate"].q_w, alone.q_w, rtol=1e-7)
    # Lifting is the rotation's first pose, and a multi-pose task takes the lowest quality over its poses.
    np.testing.assert_allclose(both["lift"].q_w, alone.pose_q_w[:, 0], rtol=1e-7)
    assert np.all(np.asarray(alone.q_w) <= np.asarray(alone.pose_q_w).min(axis=1) + 1e-12)
    assert alone.forces.shape == (8, 2, 3, 2) and alone.pose_q_w.shape == (8, 3)


def test_physical_properties(cup, cup_grasps):
    """Doubling the mass doubles the force (within bounds); more friction never needs more force; a stiffer
    object never needs more work."""
    grasps = cup_grasps
    base = jw.score(cup, grasps, "lift", **SMALL)
    heavy = jw.score(dataclasses.replace(cup, mass=2 * cup.mass), grasps, "lift", **SMALL)
    grippy = jw.score(cup, grasps, "lift", friction=0.8, **SMALL)
    stiff_map = StiffnessMap.from_points(np.asarray(cup.stiffness.locations), 3 * np.asarray(cup.stiffness.stiffness))
    stiff = jw.score(dataclasses.replace(cup, stiffness=stiff_map), grasps, "lift", **SMALL)
    both = np.asarray(base.resisted) & np.asarray(heavy.resisted)
    assert both.sum() >= 4
    np.testing.assert_allclose(np.asarray(heavy.total_force)[both], 2 * np.asarray(base.total_force)[both], rtol=1e-4)
    held = np.asarray(base.resisted)
    assert np.all(np.asarray(grippy.resisted)[held])
    assert np.all(np.asarray(grippy.total_force)[held] <= np.asarray(base.total_force)[held] * (1 + 1e-6))
    np.testing.assert_allclose(stiff.total_force, base.total_force, rtol=1e-9)
    assert np.all(np.asarray(stiff.work)[held] < np.asarray(base.work)[held])


def test_nominal_only_and_bad_input(cup, cup_grasps):
    grasps = cup_grasps
    s = jw.score(cup, grasps, "lift", num_perturbations=0, chunk_size=8, progress=False)  # the box's shape
    assert s.total_force.shape == (8, 1, 1) and set(np.unique(np.asarray(s.q_r))) <= {0.0, 1.0}
    with pytest.raises(JaxworkError, match="positive"):
        jw.score(cup, grasps, "lift", friction=0.0)
    with pytest.raises(JaxworkError, match="Grasp"):
        jw.score(cup, np.zeros((3, 7)), "lift")
    with pytest.raises(JaxworkError, match="no grasps"):
        jw.score(cup, jax.tree.map(lambda x: x[:0], grasps), "lift")
    with pytest.raises(JaxworkError, match="NaN"):
        jw.score(cup, jw.Grasp(grasps.T_object_gripper, grasps.width.at[0].set(jnp.nan)), "lift")
    with pytest.raises(JaxworkError, match="work forces"):
        jw.score(cup, grasps, "lift", quality=jw.QualitySpec(forces="planned"))
    with pytest.raises(JaxworkError, match="work normalisation"):
        jw.score(cup, grasps, "lift", quality=jw.QualitySpec(normalization="relative"))


@pytest.mark.parametrize("suffix", [".json", ".csv", ".npz"])
def test_saved_tables_read_back_as_grasps(cup, cup_grasps, tmp_path, suffix):
    from jaxwork.io import read_grasps

    grasps = cup_grasps
    s = jw.score(cup, grasps, "lift", **SMALL)
    path = tmp_path / f"scores{suffix}"
    s.save(path)
    table = s.table()
    assert set(("q_r", "q_f", "q_w", "stiffness_jaw0", "width")) <= set(table)
    if suffix == ".json":
        rows = json.loads(path.read_text())["grasps"]
        assert [r["q_w"] for r in rows] == pytest.approx(np.asarray(s.q_w).tolist())
    if suffix != ".npz":
        back = read_grasps(str(path))
        np.testing.assert_allclose(np.asarray(back.T_object_gripper.as_matrix()),
                                   np.asarray(grasps.T_object_gripper.as_matrix()), atol=1e-6)
    with pytest.raises(JaxworkError, match="must end in"):
        s.save(tmp_path / "scores.txt")
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # nothing half-written left behind


def test_two_pass_solve_equals_one_pass(cup, cup_grasps, monkeypatch):
    """The first pass stops every lane at FIRST_PASS_ITERATIONS; the unconverged are solved again in full."""
    from jaxwork.solver import _methods

    grasps = cup_grasps
    one = jw.score(cup, grasps, "lift-rotate", **SMALL)
    monkeypatch.setattr(_methods, "FIRST_PASS_ITERATIONS", 6)  # forces a second pass on most lanes
    two = jw.score(cup, grasps, "lift-rotate", **SMALL)
    for name in ("forces", "total_force", "work", "resisted", "solver_result", "q_w"):
        np.testing.assert_allclose(np.asarray(getattr(two, name), np.float64),
                                   np.asarray(getattr(one, name), np.float64), rtol=1e-9, atol=1e-12, err_msg=name)
