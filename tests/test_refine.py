"""Grasp refinement (`jaxwork.refinement`): gradients of the whole chain, the likelihood-ratio term against its
analytic value, bad arguments; in the slow tier, no NaN on bad grasps, re-scored gains, the flat batch of
solves against single solves, and the command line.

The runs share one batch shape and step count (8 grasps, 8 perturbations, 3 steps), so the step compiles once
per worker, the command line included (run in process). The full study (64 grasps × 50 steps, four objects,
both tasks) is benchmarks/refine_study.py.
"""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest
from helpers import stack
from jax.test_util import check_grads

import jaxwork as jw
from jaxwork.cli import main
from jaxwork.io import read_grasps
from jaxwork.refinement import RefineResult, jump_gradient_term
from jaxwork.sampling import check_grasps
from jaxwork.stiffness import write_stiffness_json

N, K, STEPS = 8, 8, 3


@pytest.fixture(scope="module")
def cup():
    return jw.cup()


@pytest.fixture(scope="module")
def sampled(cup):
    grasps = jw.sample_grasps(cup, N, seed=3)
    assert grasps.width.shape == (N,)
    return grasps


def _with_bad_grasps(grasps):
    """Replace the last two grasps by one far from the object (both jaws miss) and one whose pads start
    inside the wall (too wide for its opening)."""
    params = np.array(grasps.T_object_gripper.wxyz_xyz)
    widths = np.array(grasps.width)
    params[-2, 4:] = [0.5, 0.5, 0.5]
    widths[-1] = 0.01
    return jw.Grasp(jaxlie.SE3(jnp.asarray(params, jnp.float32)), jnp.asarray(widths, jnp.float32))


@pytest.mark.slow  # the fast tier checks the whole chain's gradient in test_solver (compiles 40 s)
def test_gradients_of_the_whole_chain_pass_check_grads_in_float64(cup, sampled):
    """Pose → perturbed REACH patches → friction fit → implicit min-force gradients → work and slack.

    Checked on the shortfall relative to its value at the start (holding grasps' shortfalls are ~1e-4, their
    gradients ~1e-5 per unit: an absolute tolerance on the quality itself would pass anything)."""
    grasps = jax.tree.map(lambda x: jnp.asarray(x[:3], jnp.float64), sampled)
    f = jw.refinement_objective(cup, grasps, "lift", num_perturbations=2, dtype=jnp.float64, objective="work")
    deltas = jnp.zeros((3, 6), jnp.float64)
    values = jax.jit(f)(deltas)
    assert values.dtype == jnp.float64 and bool(jnp.all(jnp.isfinite(values)))
    scale = 1.0 - values
    relative = jax.jit(lambda d: (1.0 - f(d)) / scale)
    # Reverse mode only: the solver's gradients are a custom VJP (implicit differentiation).
    check_grads(relative, (deltas,), order=1, modes=("rev",), eps=1e-5, atol=1e-3, rtol=1e-3)


def test_jump_gradient_is_the_smoothed_step_derivative():
    """A draw that holds or not by the sign of its x translation: the Gaussian smoothing of that step has
    derivative φ(0)/σ_x along x and none elsewhere (analytic), the term's value is exactly 0, the pose the
    minimum picks is the one used, and a grasp that holds on every draw gets no term."""
    draws = 200_000
    std = jnp.asarray([0.002] * 3 + [0.05] * 3, jnp.float64)
    unit = jnp.asarray([1e-3] * 3 + [0.02] * 3, jnp.float64)
    tangents = jax.random.normal(jax.random.key(0), (draws, 6), jnp.float64) * std
    setup = SimpleNamespace(model=SimpleNamespace(tangents=tangents), perturbation_std=std, twist_unit=unit)
    config = SimpleNamespace(pose_reduction="min", temperature=0.01)
    step = (tangents[:, 0] > 0).astype(jnp.float64)
    shortfall = jnp.stack([0.1 * jnp.ones(draws), step], axis=1)  # (K, T): pose 1 is the worse, on average
    resisted = shortfall < 0.5

    def term(delta, resisted=resisted):
        return jump_gradient_term(delta, shortfall, jnp.mean(shortfall, axis=0), resisted, setup, config)

    delta = jnp.zeros(6, jnp.float64)
    assert float(jax.jit(term)(delta)) == 0.0
    gradient = np.asarray(jax.jit(jax.grad(term))(delta))
    expected = np.zeros(6)
    expected[0] = 1e-3 / (0.002 * np.sqrt(2 * np.pi))  # per scaled unit (1 mm): 0.1995
    np.testing.assert_allclose(gradient, expected, atol=3e-3)  # standard error ~6e-4 at 200k draws
    held = jnp.ones_like(resisted)
    np.testing.assert_array_equal(np.asarray(jax.grad(lambda d: term(d, held))(delta)), np.zeros(6))


@pytest.mark.slow
def test_refinement_improves_sampled_grasps_and_gives_no_nan_for_grasps_that_miss_or_start_inside(cup, sampled):
    grasps = _with_bad_grasps(sampled)
    result = jw.refine(cup, grasps, "lift", steps=STEPS, num_perturbations=K, progress=False)
    for name in ("objective", "trajectory", "widths", "resisted"):
        assert bool(jnp.all(jnp.isfinite(jnp.asarray(getattr(result, name))))), name
    assert bool(jnp.all(jnp.isfinite(result.after.q_w)))
    # Neither bad grasp may move (no step keeps them physical), so each returns its start.
    np.testing.assert_array_equal(np.asarray(result.trajectory)[:, -2:],
                                  np.broadcast_to(np.asarray(grasps.T_object_gripper.wxyz_xyz)[-2:],
                                                  (STEPS + 1, 2, 7)))
    assert float(result.after.q_w[-2]) == 0.0  # a grasp that misses holds nothing
    assert result.grasps.width.dtype == jnp.float32 and result.trajectory.dtype == jnp.float32  # dtype in = out

    # The sampled grasps move, and score better on fresh perturbations.
    trajectory = np.asarray(result.trajectory)[:, :-2]
    assert np.any(trajectory[1:] != trajectory[0], axis=(0, 2)).mean() > 0.5
    before, after = np.asarray(result.before.q_w)[:-2], np.asarray(result.after.q_w)[:-2]
    print(f"\nq_w {before.mean():.5f} -> {after.mean():.5f}, {np.sum(after > before)} of {before.size} better")
    assert after.mean() > before.mean()
    # Every grasp that moved passes the Dex-Net-style checks at its returned pose and opening (recomputed here).
    moved = np.asarray(result.chosen_step) > 0
    check = check_grasps(cup.mesh, jw.ParallelJawGripper(), np.asarray(result.grasps.T_object_gripper.as_matrix(),
                                                                       np.float64), np.asarray(result.grasps.width))
    assert check.passed[moved].all()
    # Proposals are checked on the host when proposed: every pose of a sampled grasp's trajectory passes.
    assert np.asarray(result.collision_free)[:, :-2].all()
    # Exploration is elitist: a proposal is accepted exactly when it beats the best pose so far.
    objective = np.asarray(result.objective)
    best_so_far = np.maximum.accumulate(objective, axis=0)[:-1]
    np.testing.assert_array_equal(np.asarray(result.accepted), objective[1:] > best_so_far)


def test_bad_arguments_raise_one_clear_error(cup, sampled):
    """Checked before anything compiles."""
    with pytest.raises(jw.JaxworkError, match="objective"):
        jw.refine(cup, sampled, objective="energy")
    with pytest.raises(jw.JaxworkError, match="objective"):
        jw.refinement_objective(cup, sampled, objective="energy")
    with pytest.raises(jw.JaxworkError, match="num_perturbations"):
        jw.refinement_problem(cup, "lift", num_perturbations=0)
    with pytest.raises(jw.JaxworkError, match="steps"):
        jw.refine(cup, sampled, steps=-1)
    with pytest.raises(jw.JaxworkError, match="pose_reduction"):
        jw.refine(cup, sampled, pose_reduction="max")
    with pytest.raises(jw.JaxworkError, match="exploration"):
        jw.refine(cup, sampled, exploration=-1.0)


@pytest.mark.slow
def test_command_line_refines_and_writes_a_table_that_reads_back(cup, tmp_path, capsys):
    mesh, stiffness = tmp_path / "cup.obj", tmp_path / "cup.json"
    cup.mesh.export(mesh)
    write_stiffness_json(cup.stiffness, stiffness)
    out, figure = tmp_path / "refined.csv", tmp_path / "refined.png"
    code = main(["refine", str(mesh), "--stiffness", str(stiffness), "--grasps", str(N), "--steps", str(STEPS),
                 "--perturbations", str(K), "--out", str(out), "--figure", str(figure)])
    assert code == 0
    assert "re-scored on fresh perturbations" in capsys.readouterr().out
    assert read_grasps(str(out)).width.shape == (N,)
    assert figure.stat().st_size > 10_000
    with pytest.raises(SystemExit) as exit_info:
        main(["refine", str(mesh), "--steps", "-1"])
    assert exit_info.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert main(["refine", str(tmp_path / "missing.obj")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_results_with_different_timings_combine_as_pytrees():
    """Wall-clock timings are leaves, not static metadata: two results of the same shape map together."""
    grasps = jw.Grasp(jaxlie.SE3.identity((2,)), jnp.ones(2))

    def result(step_s):
        arrays = dict(objective=np.zeros((2, 2)), trajectory=np.zeros((2, 2, 7)), widths=np.zeros((2, 2)),
                      accepted=np.zeros((1, 2), bool), resisted=np.zeros((2, 2)), collision_free=np.ones((2, 2), bool),
                      chosen_step=np.zeros(2, int))
        return RefineResult(grasps=grasps, initial=grasps, before=None, after=None, step_s=np.float64(step_s),
                            compile_s=np.float64(10 * step_s), task_name="lift", **arrays)

    mean = jax.tree.map(lambda a, b: (a + b) / 2, result(1.0), result(3.0))
    assert float(mean.step_s) == 2.0 and float(mean.compile_s) == 20.0 and mean.task_name == "lift"


@pytest.mark.slow
@pytest.mark.parametrize("objective", ["work", "exact_work"])
def test_flat_solve_keeps_each_grasp_perturbation_and_task_pose_apart(cup, sampled, objective):
    """The objective runs the pipeline's chain on (grasps × perturbations × task poses) as one flat batch: each
    result must be the one problem of its grasp, perturbation and pose, solved alone."""
    from jaxwork import pipeline
    from jaxwork.solver import grasp_problem, solve_flat, solve_min_force, solve_min_work

    grasps = jax.tree.map(lambda x: jnp.asarray(x[:2], jnp.float64), sampled)
    problem = jw.refinement_problem(cup, "lift-rotate", dtype=jnp.float64, num_perturbations=2, objective=objective,
                                    translation_std=4e-3, rotation_std=0.1, epsilon=1e-3, acquisition_force=5.0)
    model = problem.setup.model
    assert model.disturbances.shape[0] == 3  # distinct poses, so a mixed-up axis shows

    @jax.jit
    def chain(grasps):
        contacts = pipeline.contacts(model, pipeline.perturbed(grasps, model.tangents))
        compliance = pipeline.problem_compliance(model, contacts) if model.quality.exact else None
        result = solve_flat(pipeline.problems(model, contacts), compliance, model.epsilon, model.solver_options)
        return contacts, jax.tree.map(lambda x: x.reshape((2, 2, 3) + x.shape[1:]), result)

    contacts, result = chain(grasps)
    patches, surfaces, compliance = jax.tree.map(lambda x: x.reshape((2, 2) + x.shape[1:]),
                                                 (contacts.patches, contacts.surfaces, contacts.compliance))

    @jax.jit
    def alone(patch, surface, c, t):
        problem = grasp_problem(patch, surface, model.center_of_mass, t, model.max_force)
        if objective == "exact_work":
            return solve_min_work(problem, c, model.epsilon, model.solver_options)
        return solve_min_force(problem, model.solver_options)

    for i in range(2):
        for k in range(2):
            for t in range(3):
                pick = jax.tree.map(lambda x, i=i, k=k: x[i, k], (patches, surfaces, compliance))
                one = alone(*pick, model.disturbances[t])
                # A mixed-up axis shows as O(1) differences. A held wrench's answer is exact (the dual method's
                # polish); an unheld one's is the barrier's, centred to a decrement of 1e-3, where a batch and a
                # single call round differently.
                rtol = 1e-9 if bool(one.resisted) else 1e-5
                np.testing.assert_allclose(result.total_force[i, k, t], one.total_force, rtol=rtol, atol=1e-9)
                np.testing.assert_allclose(result.slack_fraction[i, k, t], one.slack_fraction, rtol=rtol,
                                           atol=1e-12)
                np.testing.assert_allclose(result.forces[i, k, t], one.forces, rtol=rtol, atol=1e-9)


@pytest.mark.slow
def test_applied_work_objective_counts_the_least_force(cup, sampled):
    """``objective="applied_work"``: every jaw presses with at least the gripper's 20 N, far above what lifting
    the cup needs, so the objective is below the paper's work objective on every grasp, by about the work of
    20 N on each jaw, and finite."""
    grasps = jax.tree.map(lambda x: jnp.asarray(x[:3], jnp.float64), sampled)
    deltas = jnp.zeros((3, 6), jnp.float64)
    values = {objective: np.asarray(jax.jit(jw.refinement_objective(
        cup, grasps, "lift", num_perturbations=2, dtype=jnp.float64, objective=objective))(deltas))
        for objective in ("work", "applied_work")}
    assert np.all(np.isfinite(values["applied_work"]))
    problem = jw.refinement_problem(cup, "lift", dtype=jnp.float64, num_perturbations=2)
    stiffness = np.asarray(cup.stiffness.stiffness)
    least = 2 * 20.0 * (20.0 / stiffness.max() + 1e-4) / float(problem.setup.model.norm.max_work)  # the stiffest spot's
    assert np.all(values["work"] - values["applied_work"] >= 0.9 * least)


@pytest.mark.slow  # compiles the float64 objective twice
def test_applied_work_gradient_without_the_solver_pass_is_exact_where_the_jaws_press_at_the_least_force(cup, sampled):
    """The applied-work objective skips the solver's reverse pass (``solver_gradient=False``, its default): where
    every draw holds and each jaw needs less than the gripper's 20 N (the cup weighs 0.1 kg), the forces it holds
    fixed are the least force itself, so finite differences of the whole objective must agree with its gradient."""
    from jaxwork.refinement import batch_shortfall

    grasps = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), sampled)
    problem = jw.refinement_problem(cup, "lift", dtype=jnp.float64, num_perturbations=2, max_approach_change=np.pi,
                                    likelihood_ratio=False)
    assert not problem.config.solver_gradient
    deltas = jnp.zeros((N, 6), jnp.float64)
    _, (values, aux) = jax.jit(lambda d: batch_shortfall(d, grasps, problem.setup, problem.config))(deltas)
    held = np.flatnonzero(np.asarray(aux["resisted"]) == 1.0)[:3]
    assert held.size >= 2
    some = jax.tree.map(lambda x: x[held], grasps)
    f = jw.refinement_objective(cup, some, "lift", num_perturbations=2, dtype=jnp.float64)
    start = deltas[:held.size]
    scale = 1.0 - jax.jit(f)(start)
    relative = jax.jit(lambda d: (1.0 - f(d)) / scale)
    check_grads(relative, (start,), order=1, modes=("rev",), eps=1e-5, atol=1e-3, rtol=1e-3)


@pytest.mark.slow  # compiles the float64 objective
def test_squeeze_work_objective_on_the_box_is_the_analytic_squeeze():
    """``objective="squeeze_work"`` with no perturbation spread: the box's pads sit on faces 41 mm apart and press
    with the gripper's 20 N each, so the objective is ``exp(−δ / δ_0)`` with ``δ = Σ_j (20 / s_j + ε) / 0.041``."""
    from jaxwork.metrics import SQUEEZE_SCALE

    box = jw.box()
    c = jnp.asarray(box.center_of_mass, jnp.float64)
    grasps = stack([jw.Grasp.from_axis(c, jnp.array([0.0, 1.0, 0.0], jnp.float64), a, 0.051) for a in (0.0, 0.7)])
    f = jw.refinement_objective(box, grasps, "lift", num_perturbations=2, dtype=jnp.float64,
                                objective="squeeze_work", translation_std=0.0, rotation_std=0.0, friction=0.5)
    value = np.asarray(jax.jit(f)(jnp.zeros((2, 6), jnp.float64)))
    s = np.asarray(jw.score(box, grasps, "lift", num_perturbations=0, progress=False).contact_stiffness, np.float64)
    delta = np.sum(20.0 / s + 1e-4, axis=1) / 0.041
    np.testing.assert_allclose(value, np.exp(-delta / SQUEEZE_SCALE), rtol=1e-4)
