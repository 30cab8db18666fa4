"""The ``jaxwork`` command.

    jaxwork demo [--grasps N] [--figure FILE.png] [--seed S]
    jaxwork score [MESH] [--stiffness FILE] [--mass KG] [--task lift|lift-rotate] [--grasps N | --grasps-file FILE]
                  [--grasp-format FORMAT] [--mesh FILE] [--scale S] [--gripper NAME|FILE]
                  [--friction MU] [--perturbations K] [--seed S] [--work-forces minimal|applied]
                  [--work-normalization max_work|squeeze]
                  [--out FILE.json|.csv|.npz|.h5] [--figure FILE.png]
    jaxwork refine [MESH] [--stiffness FILE] [--mass KG] [--task lift|lift-rotate] [--grasps N | --grasps-file FILE]
                   [--steps S] [--learning-rate LR] [--objective work|force|exact_work|applied_work|squeeze_work]
                   [--friction MU]
                   [--perturbations K] [--seed S] [--out FILE.json|.csv|.npz] [--figure FILE.png]
    jaxwork patches [MESH] [--stiffness FILE] [--mass KG] [--grasps N] [--friction MU] [--seed S] [--out FILE]
                    [--gripper NAME|FILE]
    jaxwork stiffness MESH --wall T --young E [--poisson NU] [--points N | --at MAP.json] [--repeats R] --out MAP.json
    jaxwork batch MANIFEST --out DIR [--dtype float32|float64] [--ray ADDRESS|local] [--ray-workers N]
    jaxwork view MESH [--stiffness MAP] [--scores TABLE] [--refined TABLE] [--gripper NAME|FILE] [--top K]
                 [--host 127.0.0.1] [--port N] [--export FILE.html]

``demo`` is the main job: it samples antipodal grasps on the built-in cup, scores them for lifting and for
lifting with a 90° rotation under 20 pose perturbations, prints the ten best grasps under each metric and
writes the paper's Fig. 3 for them. ``score`` does the same for any mesh and writes a table. ``--gripper`` names a
preset (`gripper.PRESETS`) or a TOML/YAML gripper file (`gripper.load_gripper`); ``--grasps-file`` reads any
format of `grasp_formats` (ACRONYM/GraspGen HDF5 or JSON, isaac_grasp YAML, graspnetAPI .npy, DefGraspSim
HDF5, jaxwork's tables), says which it assumed, and takes the mesh the file names (``object/file``, times its
``object/scale``) when no mesh is given; ``score --out FILE.h5`` of an ACRONYM file writes a copy of it with
jaxwork's scores beside its labels. ``refine``
climbs the smoothed robust quality from sampled (or given) grasps by gradient steps and re-scores the result
on fresh perturbations. ``patches``
prints both jaws' REACH contact patches and fitted limit surfaces. ``stiffness`` simulates the paper's stiffness
acquisition on a mesh as a thin shell (the oracle's, `jaxwork.sim.acquisition`; MuJoCo) and writes the map in the
paper's JSON format for ``--stiffness``. ``batch`` scores every object of a manifest
into a resumable Parquet dataset (`jaxwork.batch`); its exit status is 1 when a row failed. ``view`` serves an
interactive 3D view of the object, its stiffness and a scores table's grasps in the browser (`jaxwork.view`), or
with ``--export`` writes it as one self-contained page. Bad input ends in
one sentence on stderr and exit status 2; an output file is written whole or not at all. Compiled programs are
kept in JAX's persistent compilation cache (`runtime.use_compilation_cache`: ``~/.cache/jaxwork/xla``; ``JAXWORK_CACHE``
names another folder, or ``off``), so a second run with the same shapes compiles nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from .arguments import OneLineParser, non_negative_int, output_path, positive
from .errors import JaxworkError
from .friction import DEFAULT_FRICTION
from .grasp_formats import GRASP_FORMATS, load_scaled_mesh, mesh_unit_warning, read_grasps, write_acronym_scores
from .gripper import PRESETS, ParallelJawGripper, load_gripper
from .io import GRASP_COLUMNS, atomic_open
from .metrics import WORK_FORCES, WORK_NORMALIZATIONS, QualitySpec
from .refinement import OBJECTIVES
from .runtime import synchronous_cpu_dispatch, use_compilation_cache, use_cpu_cores
from .tasks import TASK_NAMES


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="jaxwork", description="Minimal-work grasp quality in JAX.")
    commands = parser.add_commands(dest="command", required=True)
    patches = commands.add_parser("patches", help="contact patches and limit surfaces for sampled grasps")
    patches.add_argument("mesh", nargs="?", help="mesh file (OBJ, STL, PLY, GLB); default: the built-in cup")
    patches.add_argument("--stiffness", help="stiffness map (.json as in the paper's data, or measurement .csv)")
    patches.add_argument("--mass", type=positive(float), help="object mass in kg (default 0.2 for a mesh file)")
    patches.add_argument("--grasps", type=positive(int), default=5, help="antipodal grasps to sample (default 5)")
    patches.add_argument("--friction", type=positive(float), default=DEFAULT_FRICTION,
                         help=f"friction coefficient ({DEFAULT_FRICTION:g})")
    patches.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    patches.add_argument("--out", help="also write the results as JSON to this file")
    _add_gripper(patches)

    demo = commands.add_parser("demo", help="score grasps on the built-in cup for both tasks (the main job)")
    demo.add_argument("--grasps", type=positive(int), default=200, help="antipodal grasps to sample (200)")
    demo.add_argument("--perturbations", type=non_negative_int, default=20, help="pose perturbations K (20)")
    demo.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    demo.add_argument("--figure", default="jaxwork-demo.png", help="figure file (default jaxwork-demo.png)")
    _add_gripper(demo)

    score = commands.add_parser("score", help="score grasps on a mesh for a task")
    _add_object_and_grasps(score, default_grasps=100)
    score.add_argument("--friction", type=positive(float), default=DEFAULT_FRICTION,
                         help=f"friction coefficient ({DEFAULT_FRICTION:g})")
    score.add_argument("--perturbations", type=non_negative_int, default=20, help="pose perturbations K (20)")
    score.add_argument("--seed", type=int, default=0, help="sampling and perturbation seed (default 0)")
    score.add_argument("--work-forces", choices=WORK_FORCES, default="minimal",
                       help="whose work q_w measures: the minimal forces (the paper, default) or the forces the jaws "
                            "apply, each at least the gripper's least force (20 N)")
    score.add_argument("--work-normalization", choices=WORK_NORMALIZATIONS, default="max_work",
                       help="how q_w scales the work: 1 - W/W_max (the paper, default), exp(-squeeze/0.1) or "
                            "1/(1 + squeeze/0.1), with the squeeze the fraction of the object's width between the "
                            "jaws pressed away")
    score.add_argument("--out", help="write the per-grasp table (.json, .csv or .npz), or with an ACRONYM "
                                     "--grasps-file a copy of it (.h5) with the scores beside its labels")
    score.add_argument("--figure", help="write the figure (.png)")

    refine = commands.add_parser("refine", help="refine grasps on a mesh by gradient steps on the robust quality; "
                                                "with --pool, sample and score a pool and refine its best --top")
    which = _add_object_and_grasps(refine, default_grasps=64)
    which.add_argument("--pool", type=positive(int), help="sample and score this many grasps, then refine the best "
                                                          "--top of them (the sample-then-refine search)")
    refine.add_argument("--top", type=non_negative_int, default=8,
                        help="with --pool: how many of the pool's best to refine (default 8; ignored without "
                             "--pool)")
    refine.add_argument("--time-budget", type=positive(float), metavar="SECONDS",
                        help="stop refining once this many seconds have gone (with --pool: into sampling, scoring "
                             "and steps; without: into the steps)")
    refine.add_argument("--steps", type=non_negative_int, default=50, help="optimiser steps (default 50)")
    refine.add_argument("--learning-rate", type=positive(float), default=2.0,
                        help="step length in units of 1 mm and 0.02 rad (default 2)")
    refine.add_argument("--exploration", type=positive(float, zero_allowed=True), default=1.0,
                        help="exploration noise added to each step, in units of refine.EXPLORATION_STD (6 mm and "
                             "0.1 rad per axis; default 1; 0: plain gradient steps)")
    refine.add_argument("--objective", choices=OBJECTIVES, default="squeeze_work",
                        help="what to minimise under the slack penalty (default squeeze_work: the work of the forces "
                             "the jaws apply, at least the gripper's least force, over the squeeze fraction of the "
                             "width; applied_work: that work over W_max; work: the paper's q_w)")
    refine.add_argument("--friction", type=positive(float), default=DEFAULT_FRICTION,
                         help=f"friction coefficient ({DEFAULT_FRICTION:g})")
    refine.add_argument("--perturbations", type=positive(int), default=20, help="pose perturbations K (20)")
    refine.add_argument("--seed", type=int, default=0, help="sampling and perturbation seed (default 0)")
    refine.add_argument("--out", help="write the refined grasps' re-scored table (.json, .csv or .npz); it "
                                      "reads back with --grasps-file")
    refine.add_argument("--figure", help="write before/after figure with the trajectories (.png)")
    stiffness = commands.add_parser("stiffness", help="simulate the paper's stiffness acquisition on a mesh as a thin "
                                                      "shell (MuJoCo: pip install 'jaxwork[sim]')")
    stiffness.add_argument("mesh", help="mesh file trimesh reads (a scan, a solid or a surface; z up), remeshed as a "
                                        "shell: --sections around, a ring every 8 mm, at most 1,500 vertices")
    stiffness.add_argument("--wall", type=positive(float), required=True, help="wall thickness (m)")
    stiffness.add_argument("--young", type=positive(float), required=True, help="Young's modulus of the wall (Pa)")
    stiffness.add_argument("--poisson", type=positive(float, zero_allowed=True), default=0.35,
                           help="Poisson's ratio (default 0.35)")
    where = stiffness.add_mutually_exclusive_group()
    where.add_argument("--points", type=positive(int), default=24,
                       help="map points spread over the graspable surface (default 24: 12 closings, 2 points each)")
    where.add_argument("--at", metavar="MAP.json", help="probe at the points of this map instead: one closing "
                                                        "through each point, horizontally towards the mesh's axis")
    stiffness.add_argument("--repeats", type=positive(int), default=3,
                           help="closings per point, the median kept (default 3; the paper's 5)")
    stiffness.add_argument("--force", type=positive(float), default=20.0, help="closing force F_c per pad (N, 20)")
    stiffness.add_argument("--scale", type=positive(float), default=1.0,
                           help="metres per mesh unit (default 1; 0.001 for millimetres)")
    stiffness.add_argument("--sections", type=positive(int), default=24,
                           help="the remeshed shell's sections around (8 to 64, default 24)")
    stiffness.add_argument("--seed", type=int, default=0, help="placement jitter seed (default 0)")
    stiffness.add_argument("--out", required=True, help="the map to write (.json, the paper's format)")
    stiffness.add_argument("--no-progress", action="store_true", help="no progress bar")

    view = commands.add_parser("view", help="an interactive 3D view in the browser of an object, its stiffness and "
                                             "scored grasps (viser: pip install 'jaxwork[view]')")
    view.add_argument("mesh", help="mesh file (OBJ, STL, PLY, GLB)")
    view.add_argument("--stiffness", help="stiffness map (.json as in the paper's data, or measurement .csv); "
                                          "default: uniform")
    view.add_argument("--scale", type=positive(float), help="metres per mesh unit (default 1)")
    view.add_argument("--scores", metavar="TABLE", help="a scores table as score, refine and batch write it (.json, "
                                                        ".csv, .npz, .parquet) or any --grasps-file format")
    view.add_argument("--grasp-format", choices=GRASP_FORMATS, help="the format of --scores when it is a grasp file "
                                                                   "(default: detected)")
    view.add_argument("--refined", metavar="TABLE", help="a refine table (jaxwork refine --out): draw each grasp's "
                                                         "start -> end")
    _add_gripper(view)
    view.add_argument("--top", type=positive(int), default=200, help="grasps shown at first, best first (200)")
    view.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1)")
    view.add_argument("--port", type=positive(int), default=8080, help="port (default 8080)")
    view.add_argument("--export", metavar="FILE.html", help="write a self-contained page of the scene and exit "
                                                            "(no server kept)")

    batch = commands.add_parser("batch", help="score every object of a manifest into a Parquet dataset (resumable)")
    batch.add_argument("manifest", help="CSV or JSONL, one row per object: mesh (required), name, stiffness, mass, "
                                        "friction, tasks (e.g. lift;lift-rotate), grasps (a count or a grasps file), "
                                        "gripper (a preset or a gripper file), "
                                        "perturbations, seed")
    batch.add_argument("--out", required=True, help="output folder: objects/NAME.parquet, failed/, run.json")
    batch.add_argument("--dtype", choices=("float32", "float64"), default="float32", help="precision (float32)")
    batch.add_argument("--ray", metavar="ADDRESS", help="score objects as Ray tasks on the cluster at ADDRESS, or "
                                                        "'local' to start a local one (pip install -e '.[ray]')")
    batch.add_argument("--ray-workers", type=positive(int), help="CPUs of a local Ray cluster (default: all)")
    return parser


def _add_gripper(parser):
    parser.add_argument("--gripper", metavar="NAME|FILE",
                        help=f"the gripper: a preset ({', '.join(PRESETS)}) or a .toml/.yaml file of its fields "
                             "(default robotiq-2f85)")


def _add_object_and_grasps(parser, default_grasps: int):
    parser.add_argument("mesh", nargs="?", help="mesh file (OBJ, STL, PLY, GLB); default: the object a "
                                                "--grasps-file names")
    parser.add_argument("--mesh", dest="mesh_file", metavar="FILE", help="the mesh file, as MESH (wins over the "
                                                                         "object a grasp file names)")
    parser.add_argument("--scale", type=positive(float), help="multiply the mesh's coordinates by this to get metres "
                                                             "(default: a grasp file's object/scale, else 1)")
    _add_gripper(parser)
    parser.add_argument("--grasp-format", choices=GRASP_FORMATS,
                        help="the --grasps-file's format (default: from its suffix and contents)")
    parser.add_argument("--stiffness", help="stiffness map (.json as in the paper's data, or measurement .csv); "
                                            "default: uniform 2000 N/m")
    parser.add_argument("--mass", type=positive(float), default=0.2, help="object mass in kg (default 0.2)")
    parser.add_argument("--task", choices=TASK_NAMES, default="lift", help="task (default lift)")
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--grasps", type=positive(int), default=default_grasps,
                       help=f"antipodal grasps to sample ({default_grasps})")
    which.add_argument("--grasps-file", help="grasps instead of sampling: a table written by --out (.json, .csv, "
                                             ".npz), an ACRONYM/GraspGen .h5 or .json, an isaac_grasp .yaml, a "
                                             "graspnetAPI .npy or a DefGraspSim .h5")
    return which


def _write_atomically(path: str, text: str) -> None:
    with atomic_open(output_path(path), what="output file") as f:
        f.write(text)


def patches_command(args) -> int:
    import jax
    import jax.numpy as jnp
    import jaxlie

    from . import objects
    from .contact import baked_geometry
    from .friction import sample_screw_twists
    from .gripper import Grasp
    from .limit_surface import grasp_limit_surfaces
    from .sampling import no_grasp_fits, sample_antipodal_grasps

    if args.mesh is None:
        obj = objects.cup() if args.mass is None else objects.cup(mass=args.mass)
    else:
        obj = objects.load_object(args.mesh, mass=args.mass or 0.2, stiffness=args.stiffness)
    gripper = _gripper(args)
    start = time.perf_counter()
    geometry = baked_geometry(obj, gripper).astype(jnp.float32)
    bake_s = time.perf_counter() - start
    poses, widths, _ = sample_antipodal_grasps(obj.mesh, args.grasps, gripper, friction=args.friction,
                                               seed=args.seed)
    if len(poses) == 0:
        raise no_grasp_fits(obj.name)
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, jnp.float32)), jnp.asarray(widths, jnp.float32))
    twists = sample_screw_twists(128)
    chain = jax.jit(jax.vmap(lambda g: grasp_limit_surfaces(geometry, gripper, g, twists, args.friction)))
    patches, surfaces = jax.block_until_ready(chain(grasps))
    A = np.asarray(surfaces.A, np.float64)
    print(f"{obj.name}: {len(obj.mesh.faces)} faces, mass {obj.mass:g} kg, baked in {bake_s:.2f} s; "
          f"pad {gripper.pad_width * 1e3:g} x {gripper.pad_height * 1e3:g} mm, {gripper.num_samples} samples, "
          f"mu = {args.friction:g}")
    header = (f"{'grasp':>5} {'jaw':>3} {'touch':>5} {'area mm2':>9} {'centre of pressure (mm)':>26} "
              f"{'normal':>20} {'max F/N':>8} {'torsion mm':>10} {'fit rms':>8} {'stiffness N/m':>13}")
    print(header)
    rows = []
    for i in range(len(poses)):
        for jaw in (0, 1):
            cop = np.asarray(patches.center_of_pressure[i, jaw], np.float64)
            normal = np.asarray(patches.mean_normal[i, jaw], np.float64)
            touches = bool(patches.touches[i, jaw])
            # Largest friction force and torsion per unit normal force: the semi-axes along those directions.
            max_force = 1 / np.sqrt(max(np.linalg.eigvalsh(A[i, jaw][:3, :3])[0], 1e-30))
            torsion = 1 / np.sqrt(max(normal @ A[i, jaw][3:, 3:] @ normal, 1e-30))
            stiffness = float(obj.stiffness.stiffness_at(jnp.asarray(cop, jnp.float32)))
            row = {"grasp": i, "jaw": jaw, "touches": touches, "area_mm2": float(patches.area[i, jaw]) * 1e6,
                   "center_of_pressure_mm": (cop * 1e3).tolist(), "mean_normal": normal.tolist(),
                   "max_friction_per_newton": max_force if touches else 0.0,
                   "max_torsion_mm_per_newton": torsion * 1e3 if touches else 0.0,
                   "fit_residual": float(surfaces.residual[i, jaw]), "stiffness_n_per_m": stiffness,
                   "too_wide": bool(patches.too_wide[i, jaw])}
            rows.append(row)
            print(f"{i:>5} {jaw:>3} {str(touches):>5} {row['area_mm2']:9.1f} "
                  f"{'(' + ', '.join(f'{c:7.2f}' for c in row['center_of_pressure_mm']) + ')':>26} "
                  f"{'(' + ', '.join(f'{c:5.2f}' for c in normal) + ')':>20} {row['max_friction_per_newton']:8.3f} "
                  f"{row['max_torsion_mm_per_newton']:10.3f} {row['fit_residual']:8.3f} {stiffness:13.0f}")
    if args.out:
        _write_atomically(args.out, json.dumps({"object": obj.name, "friction": args.friction, "jaws": rows},
                                               indent=1))
        print(f"wrote {args.out}")
    return 0


# ---------------------------------------------------------------------------------------------------------
# demo and score


def _gripper(args) -> ParallelJawGripper:
    """The ``--gripper`` (a preset or a file), or the default."""
    return load_gripper(args.gripper) if getattr(args, "gripper", None) else ParallelJawGripper()


def _sampled(obj, num, friction, seed, gripper=None):
    from .sampling import no_grasp_fits, sample_grasps

    grasps = sample_grasps(obj, num, seed=seed, friction=friction, gripper=gripper)
    if grasps.width.shape[0] == 0:
        raise no_grasp_fits(obj.name)
    return grasps


def _print_best(scores, label: str, count: int = 10) -> None:
    print(f"\n{label}: {len(scores)} grasps, best {count} under each metric "
          f"(q_r reliability, q_f minimal force, q_w minimal work; stiffness at the two contacts)")
    q = {m: np.asarray(getattr(scores, m), np.float64) for m in ("q_r", "q_f", "q_w")}
    stiffness = np.asarray(scores.contact_stiffness, np.float64)
    force = np.asarray(scores.expected_force, np.float64)
    for metric in ("q_r", "q_f", "q_w"):
        best = scores.best(metric, count)
        print(f"  by {metric}:  {'rank':>4} {'grasp':>5} {'q_r':>6} {'q_f':>7} {'q_w':>8} {'E[F] N':>7} "
              f"{'stiffness N/m (jaw 0, jaw 1)':>29}")
        for rank, i in enumerate(best, 1):
            print(f"          {rank:>4} {i:>5} {q['q_r'][i]:6.3f} {q['q_f'][i]:7.4f} {q['q_w'][i]:8.5f} "
                  f"{force[i]:7.2f} {stiffness[i, 0]:14.0f} {stiffness[i, 1]:14.0f}")
    f_best, w_best = scores.best("q_f", count), scores.best("q_w", count)
    print(f"  mean stiffness at the contacts of the best {count}: minimal force {stiffness[f_best].mean():.0f} N/m,"
          f" minimal work {stiffness[w_best].mean():.0f} N/m")


def _figure(obj, results: dict, path) -> None:
    from .viz import plot_grasp_qualities

    first = next(iter(results.values()))
    qualities = {name: {m: np.asarray(getattr(s, m)) for m in ("q_r", "q_f", "q_w")} for name, s in results.items()}
    plot_grasp_qualities(obj, np.asarray(first.contact_points), qualities, path)


def demo_command(args) -> int:
    from . import objects
    from .scoring import score_tasks
    from .tasks import Task

    if args.figure is not None:
        output_path(args.figure, (".png",), "figure")
    start = time.perf_counter()
    gripper = _gripper(args)
    cup = objects.cup()
    grasps = _sampled(cup, args.grasps, DEFAULT_FRICTION, args.seed, gripper)
    print(f"{cup.name}: {len(cup.mesh.faces)} faces, mass {cup.mass:g} kg; {grasps.width.shape[0]} antipodal grasps "
          f"x {args.perturbations} perturbations, tasks lift and lift-rotate (3 poses)")
    results = score_tasks(cup, grasps, [Task.lift(), Task.lift_and_rotate()], num_perturbations=args.perturbations,
                          seed=args.seed, gripper=gripper)
    for name, scores in results.items():
        _print_best(scores, name)
    _figure(cup, results, args.figure)
    print(f"\nwrote {args.figure} ({time.perf_counter() - start:.0f} s in all)")
    return 0


def _load_object(args, grasp_set=None):
    """The object: MESH or ``--mesh`` (times ``--scale``), else the mesh the grasp file names (times its scale),
    with a one-line warning on stderr when its size suggests another unit than metres."""
    from pathlib import Path

    from . import objects

    path, scale = args.mesh_file or args.mesh, args.scale
    if path is None and grasp_set is not None and grasp_set.object_file is not None:
        path = grasp_set.object_file
        scale = grasp_set.scale if scale is None else scale
    if path is None:
        raise JaxworkError("Give a mesh (MESH or --mesh), or a --grasps-file that names its object.")
    mesh = load_scaled_mesh(path, scale, warn=False)
    warning = mesh_unit_warning(mesh, str(path))
    if warning:
        print(f"jaxwork: warning: {warning}", file=sys.stderr)
    return objects.load_object(mesh, mass=args.mass, stiffness=args.stiffness, name=Path(path).stem)


def _object_grasps_task(args, h5_out: bool = False):
    """``score`` and ``refine``'s common start: check the outputs, read the gripper, load the mesh, read or
    sample the grasps. Returns the object, the grasps, the task, the gripper and the grasp file read (or None)."""
    from . import objects
    from .tasks import Task

    gripper = _gripper(args)
    grasp_set = None
    if args.grasps_file:
        grasp_set = read_grasps(args.grasps_file, args.grasp_format, gripper if args.gripper else None)
        gripper = grasp_set.gripper
        print(grasp_set.note)
    suffixes = (".json", ".csv", ".npz")
    if h5_out and grasp_set is not None and grasp_set.format == "acronym":
        suffixes += (".h5", ".hdf5")
    for path, allowed, what in ((args.out, suffixes, "output file"), (args.figure, (".png",), "figure")):
        if path is not None:
            output_path(path, allowed, what)
    obj = _load_object(args, grasp_set)
    if args.stiffness is None:
        print(f"jaxwork: no --stiffness map: assuming a uniform stiffness ({objects.DEFAULT_STIFFNESS:g} N/m), under "
              "which q_w ranks grasps as q_f does.", file=sys.stderr)
    grasps = grasp_set.grasps() if grasp_set is not None else _sampled(obj, args.grasps, args.friction, args.seed,
                                                                         gripper)
    return obj, grasps, Task.named(args.task), gripper, grasp_set


def score_command(args) -> int:
    from .scoring import score

    obj, grasps, task, gripper, grasp_set = _object_grasps_task(args, h5_out=True)
    scores = score(obj, grasps, task, friction=args.friction, num_perturbations=args.perturbations, seed=args.seed,
                   quality=QualitySpec(forces=args.work_forces, normalization=args.work_normalization),
                   gripper=gripper)
    _print_best(scores, f"{obj.name}, {task.name}")
    if args.out and args.out.lower().endswith((".h5", ".hdf5")):
        from .version import __version__

        settings = {"task": task.name, "friction": args.friction, "perturbations": args.perturbations,
                    "seed": args.seed, "work_forces": args.work_forces, "work_normalization": args.work_normalization,
                    "object": obj.name, "mass": obj.mass, "gripper": gripper.describe(), "jaxwork": __version__}
        write_acronym_scores(grasp_set.path, args.out, scores, settings)
        print(f"wrote {args.out}")
    elif args.out:
        scores.save(args.out)
        print(f"wrote {args.out}")
    if args.figure:
        _figure(obj, {task.name: scores}, args.figure)
        print(f"wrote {args.figure}")
    return 0


def refine_command(args) -> int:
    from .refinement import refine

    if args.pool:
        return search_command(args)
    obj, grasps, task, gripper, _ = _object_grasps_task(args)
    n = grasps.width.shape[0]
    print(f"{obj.name}, {task.name}: refining {n} grasps for {args.steps} steps under {args.perturbations} "
          f"perturbations (objective {args.objective}, learning rate {args.learning_rate:g}, exploration "
          f"{args.exploration:g})")
    result = refine(obj, grasps, task, steps=args.steps, learning_rate=args.learning_rate,
                    exploration=args.exploration, objective=args.objective, friction=args.friction,
                    num_perturbations=args.perturbations, seed=args.seed, time_budget=args.time_budget,
                    gripper=gripper)
    before, after = (np.asarray(s.q_w, np.float64) for s in (result.before, result.after))
    moved = np.asarray(result.chosen_step) > 0
    print(f"re-scored on fresh perturbations: mean q_w {before.mean():.5f} -> {after.mean():.5f}, "
          f"best {before.max():.5f} -> {after.max():.5f}; {int(np.sum(after > before))} of {n} improved, "
          f"{int(np.sum(~moved))} kept their start; {result.step_s:.2f} s a step ({result.compile_s:.0f} s compile)")
    _print_best(result.after, f"refined, {task.name}")
    if args.out:
        # the start grasps beside the refined ones: `jaxwork view --refined` draws start -> end
        start = result.before.table()
        result.after.save(args.out, columns={f"start_{k}": start[k] for k in GRASP_COLUMNS})
        print(f"wrote {args.out}")
    if args.figure:
        from .viz import plot_refinement

        plot_refinement(obj, result, args.figure)
        print(f"wrote {args.figure}")
    return 0


def search_command(args) -> int:
    from .searching import search
    from .tasks import Task

    gripper = _gripper(args)
    for path, suffixes, what in ((args.out, (".json", ".csv", ".npz"), "output file"),
                                 (args.figure, (".png",), "figure")):
        if path is not None:
            output_path(path, suffixes, what)
    obj = _load_object(args)
    task = Task.named(args.task)
    budget = "" if args.time_budget is None else f", within {args.time_budget:g} s"
    print(f"{obj.name}, {task.name}: sampling and scoring {args.pool} grasps, then refining the best {args.top} for "
          f"up to {args.steps} steps{budget} (objective {args.objective})")
    result = search(obj, task, pool=args.pool, top=args.top, steps=args.steps, time_budget=args.time_budget,
                    objective=args.objective, num_perturbations=args.perturbations, friction=args.friction,
                    seed=args.seed, learning_rate=args.learning_rate, exploration=args.exploration, gripper=gripper)
    print(f"pool: sampled in {result.sample_s:.1f} s, scored in {result.score_s:.1f} s")
    if result.refinement is not None:
        before = np.asarray(result.refinement.before.q_w, np.float64)
        after = result.refined_quality
        print(f"refined the best {before.size} for {result.steps_taken} steps in {result.refine_s:.1f} s: "
              f"{int(np.sum(after > before))} improved, best {before.max():.5f} -> {after.max():.5f}")
    print(f"on {result.final_quality.size} finalists' fresh draws: the pool's best q_w {result.pool_best_quality:.5f}, "
          f"the best grasp ({result.best_from}) {result.best_quality:.5f}; {result.total_s:.1f} s in all")
    table = result.refinement.after if result.refinement is not None else result.pool
    label = "refined" if result.refinement is not None else "pool"
    _print_best(table, f"{label}, {task.name}", count=min(10, len(table)))
    if args.out:
        table.save(args.out)
        print(f"wrote {args.out}")
    if args.figure and result.refinement is not None:
        from .viz import plot_refinement

        plot_refinement(obj, result.refinement, args.figure)
        print(f"wrote {args.figure}")
    return 0


def stiffness_command(args) -> int:
    """The paper's acquisition simulated on a mesh (`jaxwork.sim.acquisition.acquire_stiffness`, the oracle's)."""
    import importlib.util

    from .stiffness import StiffnessMap, read_stiffness_json, write_stiffness_json

    output_path(args.out, (".json",), "stiffness file")
    if importlib.util.find_spec("mujoco") is None:
        raise JaxworkError("jaxwork stiffness needs MuJoCo (the sim extra): pip install 'jaxwork[sim]'.")
    from .sim.acquisition import acquire_stiffness, default_probes
    from .sim.surface import MeshShell

    if not 8 <= args.sections <= 64:
        raise JaxworkError(f"--sections must lie between 8 and 64, got {args.sections}.")
    start = time.perf_counter()
    shell = MeshShell(path=args.mesh, wall=args.wall, young=args.young, poisson=args.poisson, scale=args.scale,
                      remesh=args.sections)
    vertices, _ = shell.mid_surface()  # reads and remeshes the file: a bad mesh fails here, in one sentence
    offset = shell.frame_offset
    if args.at:
        asked = np.asarray(read_stiffness_json(args.at).locations, np.float64)
        acquisition = acquire_stiffness(shell, points=asked - offset, force=args.force, repeats=args.repeats,
                                        seed=args.seed, progress=not args.no_progress)
    else:
        closings = -(-args.points // 2)
        angles = np.array([0.0, np.pi / 2]) if closings >= 4 else np.array([0.0])
        heights = np.linspace(*default_probes(shell)[0][[0, -1]], -(-closings // len(angles)))
        acquisition = acquire_stiffness(shell, heights=heights, angles=angles, force=args.force,
                                        repeats=args.repeats, seed=args.seed, progress=not args.no_progress)
    smap = acquisition.stiffness_map
    out = StiffnessMap.from_points(np.asarray(smap.locations, np.float64) + offset, np.asarray(smap.stiffness))
    write_stiffness_json(out, output_path(args.out, (".json",), "stiffness file"))
    s = np.asarray(out.stiffness, np.float64)
    print(f"{shell.name}: shell of {len(vertices)} vertices, wall {args.wall:g} m, E {args.young:g} Pa")
    print(acquisition.summary(shell.name))
    print(f"wrote {len(s)} points, {s.min():,.0f} to {s.max():,.0f} N/m (median {np.median(s):,.0f}), to {args.out} "
          f"in {time.perf_counter() - start:.0f} s")
    return 0


def view_command(args) -> int:
    """The viewer (`jaxwork.view`): serve until Ctrl-C, or with ``--export`` write the page and stop."""
    from pathlib import Path

    from . import objects, view

    if args.export:
        output_path(args.export, (".html",), "export")
    gripper = _gripper(args)
    if args.export is None:
        view.check_port(args.host, args.port)  # before the slow part, so a port in use fails at once
    table = view.read_view_table(args.scores, gripper if args.gripper else None, args.grasp_format) \
        if args.scores else None
    refined = view.read_view_table(args.refined, gripper) if args.refined else None
    # (a file read by `objects.load_object` itself is named in its errors; mass plays no part in the view)
    mesh = args.mesh if args.scale in (None, 1.0) else load_scaled_mesh(args.mesh, args.scale, warn=False)
    obj = objects.load_object(mesh, mass=0.2, stiffness=args.stiffness, name=Path(args.mesh).stem)
    if args.export:
        viewer = view.view(obj, table, gripper=gripper, refined=refined, host=args.host, top_k=args.top,
                           verbose=False)
        try:
            viewer.export(args.export)
        finally:
            viewer.stop()
        print(f"wrote {args.export}")
        return 0
    viewer = view.view(obj, table, gripper=gripper, refined=refined, host=args.host, port=args.port, top_k=args.top)
    return view.serve_forever(viewer)


def batch_command(args) -> int:
    from .batch import run_batch

    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    record = run_batch(args.manifest, args.out, dtype=args.dtype, ray_address=args.ray, ray_workers=args.ray_workers)
    for entry in record["objects"]:
        if entry["status"] == "failed":
            print(f"failed  {entry['name']}: {entry['reason']}")
    done = [e for e in record["objects"] if e["status"] == "done"]
    evaluations = sum(e["evaluations"] for e in done)
    print(f"{record['done']} scored, {record['skipped']} already done, {record['failed']} failed, in "
          f"{record['seconds']:.0f} s ({evaluations / max(record['seconds'], 1e-9):.0f} evaluations/s); "
          f"wrote {args.out}")
    return 1 if record["failed"] else 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    # An application may set process-wide options (`runtime`): one CPU device per core (`score` spreads its
    # chunks over them), the CPU-dispatch workaround, and the persistent compilation cache, so that a second run
    # with the same shapes does not compile again.
    use_cpu_cores()
    synchronous_cpu_dispatch()
    use_compilation_cache()
    try:
        commands = {"patches": patches_command, "demo": demo_command, "score": score_command,
                    "refine": refine_command, "stiffness": stiffness_command, "batch": batch_command,
                    "view": view_command}
        return commands[args.command](args)
    except JaxworkError as error:
        print(f"jaxwork: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
