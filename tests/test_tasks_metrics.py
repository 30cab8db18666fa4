"""Tasks (gravity at object poses) and the metrics' formulas, against hand-computed values."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_one_sentence

from jaxwork.errors import JaxworkError
from jaxwork.metrics import QUALITY_VARIANTS, Normalization, QualitySpec, grasp_qualities, squeeze_fraction, work
from jaxwork.tasks import GRAVITY, Task


def test_lift_is_gravity_down_without_torque():
    t = Task.lift().disturbances(0.3)
    np.testing.assert_allclose(t, [[0, 0, -0.3 * GRAVITY, 0, 0, 0]])


def test_lift_and_rotate_turns_gravity_into_the_object_frame():
    task = Task.lift_and_rotate()
    t = task.disturbances(1.0)
    assert task.num_poses == 3
    # Rotating the object by θ about its x axis turns world gravity by −θ in the object frame.
    for theta, row in zip((0.0, math.pi / 4, math.pi / 2), t, strict=True):
        np.testing.assert_allclose(row[:3], GRAVITY * np.array([0.0, -math.sin(theta), -math.cos(theta)]),
                                   atol=1e-12)
        np.testing.assert_allclose(row[3:], 0.0)
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), GRAVITY)


def test_acceleration_adds_inertial_load_and_raw_wrenches_add():
    task = Task.from_poses(np.eye(3), accelerations=[[0.0, 0.0, 2.0]])
    np.testing.assert_allclose(task.disturbances(0.5)[0, :3], [0, 0, -0.5 * (GRAVITY + 2.0)])
    raw = Task.from_wrenches([[1.0, 2, 3, 0.1, 0.2, 0.3]])
    np.testing.assert_allclose(raw.disturbances(2.0), [[1.0, 2, 3, 0.1, 0.2, 0.3]])
    both = Task.from_wrenches([0.0, 1.0, 0, 0, 0, 0], gravity=True)
    np.testing.assert_allclose(both.disturbances(1.0)[0, :3], [0, 1.0, -GRAVITY])


@pytest.mark.parametrize("make, needle", [
    (lambda: Task.from_poses(2 * np.eye(3)), "rotation"),
    (lambda: Task.from_wrenches(np.zeros((2, 5))), "(T, 6)"),
    (lambda: Task.lift_and_rotate(num_poses=0), "at least one pose"),
    (lambda: Task.named("pour"), "Unknown task"),
    (lambda: Task.lift().disturbances(0.0), "positive"),
    (lambda: Task.from_wrenches([np.nan] * 6), "finite"),
])
def test_bad_tasks_are_one_sentence(make, needle):
    with pytest.raises(JaxworkError, match=None) as e:
        make()
    assert needle in str(e.value)


def test_work_formula_and_rigid_contacts():
    forces = jnp.array([2.0, 3.0])
    compliance = jnp.array([1 / 500.0, 0.0])  # second contact rigid
    assert float(work(forces, compliance, 1e-4)) == pytest.approx(2 * (2 / 500 + 1e-4) + 3 * 1e-4)


def test_normalization_definition():
    norm = Normalization.for_object([437.0, 2526.0, 8e10], max_force=235.0, epsilon=1e-4, acquisition_force=20.0)
    assert norm.max_total_force == 470.0
    assert norm.max_deformation == pytest.approx(20.0 / 437.0)
    assert norm.max_work == pytest.approx(470.0 * (20.0 / 437.0 + 1e-4))


def test_qualities_by_hand():
    norm = Normalization(max_total_force=10.0, max_work=2.0, max_deformation=0.1, epsilon=1e-4)
    # K = 2 perturbations, T = 2 poses; perturbation 1 fails at pose 1.
    total = jnp.array([[2.0, 4.0], [3.0, 9.0]])
    w = jnp.array([[0.5, 1.0], [0.2, 3.0]])
    resisted = jnp.array([[True, True], [True, False]])
    q = jax.jit(lambda f, w, r: grasp_qualities(f, w, r, norm))(total, w, resisted)
    pose_f = [np.mean([1 - 2 / 10, 1 - 3 / 10]), np.mean([1 - 4 / 10, 0.0])]
    pose_w = [np.mean([1 - 0.5 / 2, 1 - 0.2 / 2]), np.mean([1 - 1.0 / 2, 0.0])]
    np.testing.assert_allclose(q.pose_q_r, [1.0, 0.5])
    np.testing.assert_allclose(q.pose_q_f, pose_f)
    np.testing.assert_allclose(q.pose_q_w, pose_w)
    assert float(q.q_r) == 0.5 and float(q.q_f) == pytest.approx(min(pose_f))
    assert float(q.q_w) == pytest.approx(min(pose_w))
    assert float(q.resisted_fraction) == 0.75
    assert float(q.expected_force) == pytest.approx(3.0) and float(q.expected_work) == pytest.approx(1.7 / 3)


def test_nothing_resisted_scores_zero_and_stays_finite():
    norm = Normalization(10.0, 2.0, 0.1, 1e-4)
    q = grasp_qualities(jnp.full((3, 1), 20.0, jnp.float32), jnp.full((3, 1), 5.0, jnp.float32),
                        jnp.zeros((3, 1), bool), norm)
    assert float(q.q_r) == float(q.q_f) == float(q.q_w) == 0.0
    assert float(q.expected_force) == 10.0 and float(q.expected_work) == 2.0
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(q))


def test_work_beyond_w_max_clips_to_zero():
    norm = Normalization(10.0, 2.0, 0.1, 1e-4)
    q = grasp_qualities(jnp.array([[1.0]]), jnp.array([[3.0]]), jnp.array([[True]]), norm)
    assert float(q.q_w) == 0.0 and float(q.q_f) == pytest.approx(0.9)


def test_squeeze_fraction_is_the_width_pressed_away():
    """Equal jaw forces F on stiffness s_j, L apart: δ = Σ_j (F / s_j + ε) / L."""
    forces = jnp.array([[20.0, 20.0]])
    compliance = jnp.array([[1 / 2000.0, 1 / 4000.0]])
    W = work(forces, compliance, 1e-4)
    delta = jax.jit(squeeze_fraction)(W, forces, jnp.array([0.06]))
    assert float(delta[0]) == pytest.approx((20 / 2000 + 20 / 4000 + 2e-4) / 0.06, rel=1e-6)


def test_squeeze_normalised_qualities_by_hand():
    norm = Normalization(10.0, 2.0, 0.1, 1e-4)
    spec = QualitySpec(forces="applied", normalization="squeeze", squeeze_scale=0.1)
    resisted = jnp.array([[True], [False]])
    squeeze = jnp.array([[0.05], [0.0]])
    q = jax.jit(lambda r, d: grasp_qualities(jnp.ones((2, 1)), jnp.ones((2, 1)), r, norm, d, spec))(resisted, squeeze)
    assert float(q.q_w) == pytest.approx(np.exp(-0.5) / 2)
    assert float(q.q_r) == 0.5
    with pytest.raises(JaxworkError, match="squeeze scale"):
        QualitySpec(normalization="squeeze", squeeze_scale=0.0)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_squeeze_ratio_by_hand_with_finite_gradients(dtype):
    norm = Normalization(10.0, 2.0, 0.1, 1e-4)
    spec = QUALITY_VARIANTS["q_w_squeeze_ratio"]
    resisted = jnp.array([[True], [True], [False]])

    def q_w(squeeze):
        return grasp_qualities(jnp.ones((3, 1)), jnp.ones((3, 1)), resisted, norm, squeeze, spec).q_w

    squeeze = jnp.array([[0.9], [0.0], [0.3]], dtype)
    assert float(jax.jit(q_w)(squeeze)) == pytest.approx((1 / (1 + 9) + 1) / 3, rel=1e-6)  # δ = 0.9 keeps 0.1
    grad = jax.grad(q_w)(squeeze)
    assert grad.dtype == dtype and bool(jnp.all(jnp.isfinite(grad)))
    assert float(grad[1, 0]) == pytest.approx(-1 / (3 * 0.1), rel=1e-5)  # d/dδ of 1/(1+δ/δ0) at 0 is −1/δ0


def test_quality_spec_names_and_bad_choices():
    """Every named variant is its own spec and names itself; a bad choice is one sentence."""
    from jaxwork.metrics import QUALITY_VARIANTS

    assert {spec.name for spec in QUALITY_VARIANTS.values()} == set(QUALITY_VARIANTS)
    assert QualitySpec() == QUALITY_VARIANTS["q_w"] and hash(QualitySpec()) == hash(QUALITY_VARIANTS["q_w"])
    assert QualitySpec(normalization="squeeze").name == "q_w_minimal_squeeze"
    assert QualitySpec(forces="applied", normalization="squeeze", squeeze_scale=0.2).name == "q_w_applied_squeeze_0.2"
    for bad, word in ((dict(forces="planned"), "planned"), (dict(normalization="relative"), "relative"),
                      (dict(forces="applied", exact=True), "exact")):
        with pytest.raises(JaxworkError) as error:
            QualitySpec(**bad)
        assert_one_sentence(error, word)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
@pytest.mark.parametrize("forces, separation", [((0.0, 0.0), 0.05), ((20.0, 20.0), 0.0)],
                         ids=["no-force", "centres-coincide"])
def test_no_force_or_no_separation_gives_zero_squeeze_and_finite_gradients(dtype, forces, separation):
    """Nothing pressing (a jaw that meets nothing) or jaws whose centres coincide: δ = 0, no NaN in the gradient."""
    forces, separation = jnp.asarray(forces, dtype), jnp.asarray(separation, dtype)

    def f(forces, separation):
        return squeeze_fraction(jnp.sum(forces * (forces / 2000.0 + 1e-4)), forces, separation)

    value = f(forces, separation)
    grads = jax.grad(f, argnums=(0, 1))(forces, separation)
    assert float(value) == 0.0 and value.dtype == dtype
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
