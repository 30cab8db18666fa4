"""The MuJoCo oracle obeys Coulomb friction, and its stiffness acquisition finds the rim softer than the wall.

Trials, the dataset runner and the rim/wall acquisitions are the slow tier (``sim``); one squeeze, the shell's
geometry and the argument checks are fast."""

import math

import numpy as np
import pytest
import trimesh

pytest.importorskip("mujoco", reason="jaxwork.sim needs the optional MuJoCo extra")

from jaxwork.errors import JaxworkError  # noqa: E402
from jaxwork.sim import (  # noqa: E402
    CupShell,
    Scene,
    trials,  # noqa: E402
)
from jaxwork.sim.acquisition import measure, side_grasp_pose  # noqa: E402
from jaxwork.sim.trials import run_trial  # noqa: E402

G = 9.81


@pytest.fixture(scope="module")
def tumbler():
    # A straight wall, so the pads' normal forces are horizontal and friction alone carries the weight; a
    # finer wall mesh (20 x 12) than the dataset's 16 x 8, on which a slipping wall dents around a pad and
    # catches on its edge (measured: ~0.6 mm of slip, then held, below the Coulomb force).
    shell = CupShell("tumbler", 0.032, 0.032, 0.09, 0.0008, mass=0.1, friction=0.5, sections=20, rings=12)
    return Scene(shell)


def _lift(scene, force):
    height = 0.045
    width = 2 * float(scene.shell.outer_radius(height)) + 0.01
    return run_trial(scene, side_grasp_pose(height, 0.0), width, "lift", squeeze_force=force, lift_time=0.5,
                     hold_time=0.2)


@pytest.mark.sim
def test_lift_starts_to_hold_at_the_coulomb_force(tumbler):
    """Two pads of friction μ hold a cup of mass m from slipping once each presses with mg / (2μ): a trial
    25 % below slips, one 25 % above does not (bracketing the threshold within 25 %)."""
    coulomb = tumbler.shell.mass * G / (2 * tumbler.shell.friction)
    below, above = _lift(tumbler, 0.75 * coulomb), _lift(tumbler, 1.25 * coulomb)
    print(f"\nmg/(2μ) = {coulomb:.3f} N: slip {below['slip'] * 1e3:.2f} mm at 0.75x, "
          f"{above['slip'] * 1e3:.2f} mm at 1.25x")
    assert below["contact"] and above["contact"]
    assert below["slip"] > 1.5e-3, below  # it slid down the pads (measured: all the way, 50 mm)
    assert above["slip"] < 5e-4, above  # it rose with the hand (the wall shears elastically)
    assert above["lifted"] > 0.045


def test_pads_do_not_sink_into_the_wall(tumbler):  # fast: one 20 N squeeze, no trial
    """With the stiff contact parameters, the pads' overlap with the wall is a small fraction of how far
    the wall deflects (with MuJoCo's default softness the jaws sank 2 mm without deforming the wall)."""
    m = measure(tumbler, 0.06, 0.0, force=20.0)
    assert m.settled
    assert m.L_s - m.L_e > 1e-3
    assert m.penetration < 0.05 * (m.L_s - m.L_e)


@pytest.mark.sim
def test_open_rim_is_softer_than_mid_wall():
    shell = CupShell("cup", 0.027, 0.038, 0.111, 0.0006, mass=0.1)
    scene = Scene(shell)
    rim = measure(scene, shell.height - 0.01, 0.0, force=20.0)
    mid = measure(scene, shell.height / 2, 0.0, force=20.0)
    assert np.isfinite(rim.stiffness) and np.isfinite(mid.stiffness)
    assert rim.stiffness < 0.8 * mid.stiffness, (rim, mid)
    # The published maps' range for the paper's cup is 437-2,526 N/m; ours is of that order.
    assert 100 < rim.stiffness < mid.stiffness < 20_000


def test_mid_surface_is_a_closed_cup_with_outward_faces():
    shell = CupShell()
    vertices, faces = shell.mid_surface()
    assert faces.max() == len(vertices) - 1
    rim = vertices[shell.rim_indices()]
    assert np.allclose(rim[:, 2], shell.height - shell.wall / 2)
    # Signed volume of the surface closed by a lid over the rim: positive for outward faces, and close
    # to the frustum's volume.
    centre = rim.mean(axis=0)
    lid = np.stack([np.broadcast_to(centre, rim.shape), rim, np.roll(rim, -1, axis=0)], axis=1)
    tri = np.concatenate([vertices[faces], lid])
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    r0, r1, h = shell.mid_radius(shell.wall / 2), shell.mid_radius(shell.height - shell.wall / 2), shell.height
    frustum = math.pi * h / 3 * (r0**2 + r0 * r1 + r1**2)
    assert 0.9 * frustum < volume < frustum


def test_bad_inputs_are_named():
    with pytest.raises(JaxworkError, match="wall"):
        CupShell(wall=-1.0)
    with pytest.raises(JaxworkError, match="task"):
        run_trial(Scene(CupShell(sections=8, rings=3)), np.eye(4), 0.05, task="throw")


def test_object_specs_build_cups_and_a_bad_spec_is_one_sentence():
    from jaxwork.sim import parse_object_spec

    cup = parse_object_spec("cup:radius_base=0.03,radius_rim=0.036,height=0.095,wall=0.0007,young=3e9,fill=0.25")
    assert (cup.radius_base, cup.height, cup.young, cup.fill, cup.sections) == (0.03, 0.095, 3e9, 0.25, 20)
    assert cup.name.startswith("cup_") and cup.name != parse_object_spec("cup:fill=0.2").name
    assert parse_object_spec("cup:name=mine,rings=6") == CupShell(name="mine", rings=6)
    for spec, words in (("box:height=0.2", "kind"), ("cup:heigth=0.1", "key=value"),
                        ("cup:height=tall", "number"), ("cup:fill=-0.1", "fill"), ("mesh:wall=0.001", "path"),
                        ("bottle:neck_radius=0.05", "neck_radius")):
        with pytest.raises(JaxworkError, match=words) as error:
            parse_object_spec(spec)
        assert "\n" not in str(error.value)


def test_a_bottle_is_sealed_and_its_wall_a_watertight_solid():
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.shell import shell_from_dict

    bottle = parse_object_spec("bottle:fill=0.3,wall=0.0008")
    assert bottle.sealed and len(bottle.rim_indices()) == 0 and bottle.height == 0.16
    assert shell_from_dict(bottle.to_dict()).to_dict() == bottle.to_dict()
    solid = bottle.mesh()
    vertices, faces = bottle.mid_surface()
    area = trimesh.Trimesh(vertices, faces).area
    # A wall, not a solid (offsetting along vertex normals cuts the sharp bottom edge: 4 % less).
    assert solid.is_watertight and solid.volume == pytest.approx(area * bottle.wall, rel=0.05)
    scene = Scene(bottle)  # closed: no lid, and the volume of the mid-surface is the bottle's
    assert scene.rest_volume == pytest.approx(trimesh.Trimesh(vertices, faces).volume, rel=1e-9)
    assert bottle.center_of_mass()[2] < 0.5 * bottle.height / 2  # the fill drags it down


def test_a_cup_read_from_a_mesh_file_is_the_procedural_cup(tmp_path):
    """CupShell's mid-surface written to a file and read back as a mesh shell: the same rim, rest volume, outer
    radius and (within the fillet the procedural solid rounds) the same solid."""
    from jaxwork.sim import parse_object_spec

    cup = CupShell()
    vertices, faces = cup.mid_surface()
    trimesh.Trimesh(vertices * 1000, faces, process=False).export(tmp_path / "cup.obj")  # in millimetres
    from_file = parse_object_spec(f"mesh:path={tmp_path / 'cup.obj'},scale=0.001,wall={cup.wall}")
    assert from_file.name == "cup" and not from_file.sealed and len(from_file.rim_indices()) == cup.sections
    assert Scene(from_file).rest_volume == pytest.approx(Scene(cup).rest_volume, rel=1e-6)
    assert from_file.height == pytest.approx(cup.height) and from_file.outer_radius(0.06) == pytest.approx(
        cup.outer_radius(0.06), rel=1e-3)
    assert from_file.mesh().is_watertight
    assert from_file.mesh().volume == pytest.approx(cup.mesh().volume, rel=0.05)
    tube = trimesh.creation.cylinder(0.03, 0.1, sections=16)
    tube.update_faces(np.abs(tube.face_normals[:, 2]) < 0.5)  # open at both ends: two rims
    tube.export(tmp_path / "tube.obj")
    with pytest.raises(JaxworkError, match="one rim"):
        parse_object_spec(f"mesh:path={tmp_path / 'tube.obj'}").mid_surface()


def test_regions_cover_each_shell_and_the_plan_takes_them_in_turn():
    """A bottle's cap, neck, shoulder, body and base (a cup's bottom, middle and rim) tile its height; the plan draws
    grasps from each in turn, in sampled order, and a region with no grasps left gives way to the others."""
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.runner import grasp_region, select_by_region

    bottle = parse_object_spec("bottle:neck=0.03,cap=0.015")
    regions = bottle.regions()
    assert [r[0] for r in regions] == ["base", "body", "shoulder", "neck", "cap"]
    assert regions[0][1] == 0 and regions[-1][2] == bottle.height
    assert all(a[2] == pytest.approx(b[1]) for a, b in zip(regions, regions[1:], strict=False))
    assert regions[-1][1] == pytest.approx(bottle.height - 0.015)
    assert [r[0] for r in CupShell().regions()] == ["bottom", "middle", "rim"]

    def at(z):
        T = np.eye(4)
        T[2, 3] = z
        return T, 0.05

    grasps = [at(z) for z in (0.15, 0.06, 0.07, 0.155, 0.08, 0.115, 0.09)]
    assert [grasp_region(T, regions) for T, _ in grasps] == ["cap", "body", "body", "cap", "body", "shoulder", "body"]
    chosen = select_by_region(grasps, regions, 6)
    assert [c[2] for c in chosen] == ["body", "shoulder", "cap", "body", "cap", "body"]
    assert [c[0][2, 3] for c in chosen] == [0.06, 0.115, 0.15, 0.07, 0.155, 0.08]
    assert len(select_by_region(grasps, regions, 50)) == len(grasps)


def test_a_dataset_keeps_its_own_copy_of_a_mesh_shell(tmp_path):
    """An acquired mesh object's description names its mid-surface relative to ``objects/``, so the folder can move."""
    import json
    import shutil

    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.runner import load_shell

    vertices, faces = CupShell(sections=8, rings=3).mid_surface()
    trimesh.Trimesh(vertices, faces, process=False).export(tmp_path / "little.obj")
    shell = parse_object_spec(f"mesh:path={tmp_path / 'little.obj'},fill=0.1")
    expected = shell.mid_surface()[0]
    objects = tmp_path / "data" / "objects"
    objects.mkdir(parents=True)
    shutil.copyfile(tmp_path / "little.obj", objects / "little.surface.obj")
    (objects / "little.json").write_text(json.dumps({"shell": {**shell.to_dict(), "path": "little.surface.obj"}}))
    moved = tmp_path / "moved"
    shutil.move(tmp_path / "data", moved)
    (tmp_path / "little.obj").unlink()
    again = load_shell(moved, "little")
    assert again.path == str((moved / "objects" / "little.surface.obj").resolve()) and again.fill == 0.1
    assert np.allclose(again.mid_surface()[0], expected)


def test_a_fill_rests_on_the_bottom():
    """The fill's mass goes onto the bottom's vertex bodies, not the wall's: the model's mass rises by it and the
    centre of mass drops towards the bottom, and the jaxwork object carries both."""
    empty, full = CupShell(sections=8, rings=3), CupShell(sections=8, rings=3, fill=0.3)
    a, b = Scene(empty), Scene(full)
    assert b.model.body_mass.sum() == pytest.approx(a.model.body_mass.sum() + 0.3)
    bottom = b.model.flex_vertbodyid[full.bottom_indices()]
    wall = np.setdiff1d(b.model.flex_vertbodyid, bottom)
    np.testing.assert_allclose(b.model.body_mass[wall], a.model.body_mass[wall])
    assert full.center_of_mass()[2] < 0.5 * empty.center_of_mass()[2] and full.total_mass == pytest.approx(0.4)
    assert np.allclose(b.vertices()[full.bottom_indices(), 2], full.wall / 2)  # the vertices at the bottom


@pytest.mark.slow  # compiles jaxwork.score
def test_the_planned_arm_squeezes_above_what_friction_needs_and_the_floor_arm_at_its_force(tmp_path):
    """Two arms per grasp: ``floor`` at 20 N, ``planned`` at 1.3 times the grasp's minimal force. Lifting needs
    friction μ (F_0 + F_1) ≥ m g, so the larger jaw needs at least m g / 2μ: the planned squeeze is at least 1.3
    times that, and for this light cup far below 20 N."""
    import json

    from jaxwork.sim import runner
    from jaxwork.stiffness import StiffnessMap, write_stiffness_json

    shell = CupShell("coarse_cup", 0.03, 0.034, 0.08, 0.0008, mass=0.1, sections=12, rings=5, fill=0.2)
    objects = tmp_path / "objects"
    objects.mkdir()
    shell.mesh().export(objects / "coarse_cup.obj")
    r = float(shell.outer_radius(0.04))
    write_stiffness_json(StiffnessMap.from_points([[r, 0, 0.04], [-r, 0, 0.04]], [3000.0, 3000.0]),
                         objects / "coarse.json")
    (objects / "coarse_cup.json").write_text(json.dumps({
        "mesh": "coarse_cup.obj", "stiffness": "coarse.json", "mass": shell.total_mass, "center_of_mass": None,
        "friction": shell.friction, "shell": shell.to_dict()}))
    assert runner.has_object(tmp_path, "coarse_cup") and not runner.has_object(tmp_path, "other")
    n = runner.plan_trials(tmp_path, ["coarse_cup"], grasps_per_object=4, tasks=("lift",), repeats=1,
                           arms=("floor", "planned"), redraw_overlaps=True)
    plan = [json.loads(line) for line in (tmp_path / "plan.jsonl").read_text().splitlines()]
    assert n == len(plan) == 8 and [row["arm"] for row in plan[:2]] == ["floor", "planned"]
    scene = Scene(shell)  # no executed pose starts with a pad inside the wall
    assert not any(runner.starts_inside_wall(scene, runner.params_to_pose(row["executed_T_object_gripper"]),
                                             row["width"]) for row in plan)
    floor = [row["squeeze_force"] for row in plan if row["arm"] == "floor"]
    planned = np.array([row["squeeze_force"] for row in plan if row["arm"] == "planned"])
    assert floor == [20.0] * 4
    assert np.all(planned >= 1.3 * shell.total_mass * G / (2 * shell.friction) * 0.999) and np.all(planned < 20.0)
    with pytest.raises(JaxworkError, match="arms"):
        runner.plan_trials(tmp_path, ["coarse_cup"], grasps_per_object=1, arms=("gentle",))


@pytest.fixture(scope="module")
def rim_squeeze():
    """The soft dataset cup (0.5 mm wall) lifted by its rim at the 2F-85's least force."""
    scene = Scene(CupShell())
    return scene, run_trial(scene, side_grasp_pose(scene.shell.height - 0.008, 0.0), 0.085, "lift")


@pytest.mark.sim
def test_a_rim_squeeze_at_20_newtons_crushes_the_soft_cup(rim_squeeze):
    _, out = rim_squeeze
    assert out["held"] and not out["intact"] and not out["success"], out  # held, but squeezed past 10 %
    assert out["max_volume_loss"] > 0.2, out  # measured 38 %


@pytest.mark.sim
def test_a_released_crushed_wall_springs_back_and_counts_as_recovered(rim_squeeze):
    """MuJoCo's wall is elastic: released, it springs back within a millimetre, which is what ``recovered`` asks
    (issue 38); the peak strain, past PET's yield on this crush, is recorded but no longer part of the label (on
    centimetre edges it depends on the mesh)."""
    scene, out = rim_squeeze
    assert out["residual"] <= trials.MAX_RESIDUAL and out["recovered"], out
    assert out["peak_strain"] > scene.shell.yield_strain, out


@pytest.mark.sim
def test_a_squeeze_that_does_not_settle_is_not_lifted():
    """A trial lifts only from a settled squeeze; one that does not settle in time is recorded unlabelled."""
    scene = Scene(CupShell())
    out = run_trial(scene, side_grasp_pose(0.06, 0.0), 0.085, "lift", squeeze_time=0.02)
    assert out["settled"] is False and out["held"] is None and out["spilled"] is None and not out["success"], out
    assert out["sim_time"] < 0.05 and out["settle_time"] == pytest.approx(0.02, abs=0.003), out


@pytest.mark.sim
def test_an_off_centre_lift_of_a_full_cup_drops_and_a_centred_one_holds():
    """A full cup (0.5 kg on the bottom, μ 0.3) closed on a chord 20 mm off its axis turns out of the pads: the
    weight's moment about the grasp axis beats the patches' torsional friction. Through the axis it holds,
    intact and recovered."""
    scene = Scene(CupShell("full", 0.032, 0.034, 0.10, 0.001, mass=0.15, fill=0.5, friction=0.3))
    centred = side_grasp_pose(0.07, 0.0)
    off_centre = centred.copy()
    off_centre[1, 3] = 0.02  # the jaws close along x: a chord 20 mm off the axis
    held = run_trial(scene, centred, 0.08, "lift")
    dropped = run_trial(scene, off_centre, 0.08, "lift")
    assert held["success"] and held["recovered"] and not held["spilled"], held
    assert not dropped["held"] and dropped["intact"] and dropped["turn"] > 10, dropped


@pytest.mark.sim
def test_an_off_centre_lift_of_a_full_bottle_drops_and_a_centred_one_holds():
    """The same for a sealed bottle with 0.5 kg resting on its bottom, closed on its body. At μ 0.3 the bottle's
    line contacts (the pad's 36 mm along the body) resist about the weight's moment, 0.11 N m by a hand estimate,
    so it held off centre once friction no longer crept (`scene.IMPRATIO`, issue 38); at μ 0.2, two thirds of it."""
    from jaxwork.sim import parse_object_spec

    scene = Scene(parse_object_spec("bottle:name=full,wall=0.0008,mass=0.05,fill=0.5,friction=0.2,rings=10"))
    centred = side_grasp_pose(0.06, 0.0)
    off_centre = centred.copy()
    off_centre[1, 3] = 0.02
    held = run_trial(scene, centred, 0.075, "lift")
    dropped = run_trial(scene, off_centre, 0.075, "lift")
    assert held["success"] and held["recovered"] and not held["spilled"], held
    assert not dropped["held"] and dropped["intact"] and dropped["turn"] > 10, dropped


@pytest.mark.sim
def test_runner_plans_runs_and_resumes(tmp_path):
    """plan → run writes one row per planned trial (with the outcome and the executed pose); a rerun skips
    what is done, and the rows are what `jaxwork.evaluate.load_dataset` reads."""
    import json

    from jaxwork import evaluate
    from jaxwork.sim import runner
    from jaxwork.stiffness import StiffnessMap, write_stiffness_json

    shell = CupShell("coarse_cup", 0.03, 0.034, 0.08, 0.0008, mass=0.1, sections=12, rings=5)
    objects = tmp_path / "objects"
    objects.mkdir()
    shell.mesh().export(objects / "coarse_cup.obj")
    r = float(shell.outer_radius(0.04))
    smap = StiffnessMap.from_points([[r, 0, 0.04], [-r, 0, 0.04]], [3000.0, 3000.0])
    write_stiffness_json(smap, objects / "coarse.json")
    (objects / "coarse_cup.json").write_text(json.dumps({
        "mesh": "coarse_cup.obj", "stiffness": "coarse.json", "mass": shell.mass, "center_of_mass": None,
        "friction": shell.friction, "shell": shell.to_dict()}))
    assert runner.plan_trials(tmp_path, ["coarse_cup"], grasps_per_object=1, tasks=("lift",), repeats=2) == 2
    plan = [json.loads(line) for line in (tmp_path / "plan.jsonl").read_text().splitlines()]
    assert plan[0]["T_object_gripper"] == plan[1]["T_object_gripper"]
    assert plan[0]["executed_T_object_gripper"] != plan[1]["executed_T_object_gripper"]  # own pose errors
    assert runner.run_trials(tmp_path, processes=1, limit=1, progress=False) == 1
    assert runner.run_trials(tmp_path, processes=1, progress=False) == 1  # only the one not yet done
    assert runner.run_trials(tmp_path, processes=1, progress=False) == 0
    rows = [json.loads(line) for line in (tmp_path / "trials.jsonl").read_text().splitlines()]
    assert sorted(row["id"] for row in rows) == sorted(spec["id"] for spec in plan)
    assert all("error" not in row and isinstance(row["success"], bool) for row in rows), rows
    assert len(evaluate.load_dataset(tmp_path)) == 2


@pytest.mark.slow  # subprocesses
def test_command_line_help_documents_the_runner():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "jaxwork.sim", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    for word in ("objects", "plan", "run", "--force", "--trial-repeats", "skip"):
        assert word in out.stdout, word
    bad = subprocess.run([sys.executable, "-m", "jaxwork.sim", "run", "/nonexistent/folder"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr


@pytest.mark.slow  # compiles a refinement step and jaxwork.score
def test_the_refinement_check_plans_paired_trials_and_summarizes_them(tmp_path):
    """Each start and its refinement share their execution errors; the summary's rates and paired difference
    follow from the rows (a hand count)."""
    import json

    from jaxwork.evaluate import ORACLE_DATASET
    from jaxwork.sim import refinement_check

    n = refinement_check.plan_refinement_check(tmp_path, ORACLE_DATASET, ["spec_cup"], grasps=2, repeats=2,
                                               tasks=("lift",), steps=2, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "plan.jsonl").read_text().splitlines()]
    assert n == len(rows) == 8 and {r["variant"] for r in rows} == {"start", "refined"}
    pairs = {}
    for r in rows:
        pairs.setdefault((r["grasp"], r["repeat"]), []).append(r)
    for start, refined in pairs.values():
        assert start["execution_twist"] == refined["execution_twist"] and start["variant"] != refined["variant"]
    assert all(r["squeeze_force"] == 20.0 and r["arm"] == "floor" for r in rows)
    # Grasp 0 succeeds 1 of 2 as a start and 2 of 2 refined; grasp 1 fails both ways: 1/4 against 2/4.
    outcome = {(0, "start"): [True, False], (0, "refined"): [True, True], (1, "start"): [False, False],
               (1, "refined"): [False, False]}
    with (tmp_path / "trials.jsonl").open("w") as f:
        for r in rows:
            f.write(json.dumps({**r, "success": outcome[r["grasp"], r["variant"]][r["repeat"]]}) + "\n")
    summary = refinement_check.summarize(tmp_path)
    overall = summary[0]
    assert (overall["start"]["successes"], overall["start"]["trials"]) == (1, 4)
    assert (overall["refined"]["successes"], overall["refined"]["trials"]) == (2, 4)
    assert overall["difference"] == pytest.approx(0.25)
    low, high = overall["difference_interval"]
    assert low <= 0.25 <= high and overall["start"]["interval"][0] < 0.25 < overall["start"]["interval"][1]
    assert "spec_cup" in refinement_check.format_summary(summary)


# ------------------------------------------------------------------------------- the supported families

SHIPPED_MESHES = ("vase.obj", "shampoo.obj", "heavy_jar.obj")  # the stored oracle dataset's solids (metres)


def _random_specs(per_kind: int, seed: int):
    from pathlib import Path

    from jaxwork.evaluate import ORACLE_DATASET
    from jaxwork.sim.shell import draw_spec

    rng = np.random.default_rng(seed)
    specs = [draw_spec(kind, rng) for kind in ("cup", "bottle") for _ in range(per_kind)]
    objects = Path(ORACLE_DATASET) / "objects"
    specs += [draw_spec("mesh", rng, str(objects / name)) for name in SHIPPED_MESHES]
    return specs


def test_every_random_spec_in_the_families_plans_its_probes_and_grasps():
    """Over random specs of every kind across `FAMILIES`' ranges (seeded), the probe plan keeps enough probes
    (`acquisition.MIN_PROBE_FRACTION`) and the trial plan finds its grasps; the slow tier acquires some."""
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.acquisition import MIN_PROBE_FRACTION, default_probes, plan_probes
    from jaxwork.sim.runner import plan_grasps

    for spec in _random_specs(per_kind=10, seed=41):
        shell = parse_object_spec(spec)
        probes = plan_probes(shell, *default_probes(shell))
        kept = [p for p in probes if p.status != "skipped"]
        assert len(kept) >= MIN_PROBE_FRACTION * len(probes), spec
        assert all(len(p.points) == 2 and np.isfinite(p.opening) for p in kept), spec
        assert len(plan_grasps(shell, 6, seed=0)) == 6, spec


@pytest.mark.sim
def test_every_random_spec_in_the_families_acquires_a_map():
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.acquisition import acquire_stiffness

    for spec in _random_specs(per_kind=2, seed=7):
        acquisition = acquire_stiffness(parse_object_spec(spec), repeats=1)
        values = np.asarray(acquisition.stiffness_map.stiffness)
        assert np.all(np.isfinite(values)) and np.all(values > 0), spec


def test_a_probe_off_the_wall_moves_and_one_far_off_is_skipped_and_reported():
    from jaxwork.sim import parse_object_spec
    from jaxwork.sim.acquisition import MAX_PROBE_SHIFT, Acquisition, plan_probes

    bottle = parse_object_spec("bottle:radius=0.033,height=0.19")
    neck_foot = bottle.height - bottle.neck  # a pad centred 1 cm above it rests on the steep top of the shoulder
    probes = plan_probes(bottle, [neck_foot + 0.01, bottle.height + 0.05, 0.05], [0.0, 0.0, 0.0])
    moved, far, kept = probes
    assert moved.status == "moved" and moved.reason == "grazing"
    assert 0 < abs(moved.height - moved.planned_height) <= MAX_PROBE_SHIFT
    assert far.status == "skipped" and far.points == ()
    assert kept.status == "kept" and len(kept.points) == 2
    line = Acquisition(None, [], probes).summary("bottle")
    assert "\n" not in line and "2 of 3 measured" in line and "moved" in line and "skipped" in line
