"""``python -m jaxwork.sim``: build a labelled dataset of simulated grasp trials.

    python -m jaxwork.sim objects DIR     acquire stiffness maps of the procedural cups (the paper's protocol)
    python -m jaxwork.sim plan DIR        sample grasps over each object, both tasks, into DIR/plan.jsonl
    python -m jaxwork.sim run DIR         run the planned trials not yet done, one process per core
    python -m jaxwork.sim all DIR         the three in turn
    python -m jaxwork.sim refine-check DIR --source DATASET --objects NAME ...
                                          the physics check of refinement: starting grasps and their refinements
                                          on acquired objects, trials of both at 20 N, success rates
                                          (`jaxwork.sim.refinement_check`)
    python -m jaxwork.sim build DIR --object SPEC [--object SPEC ...]
                                          the three for new objects given as parameter strings, e.g.
        --object "cup:radius_base=0.03,radius_rim=0.036,height=0.095,wall=0.0007,young=3e9,fill=0.25"
        kinds cup, bottle (sealed) and mesh:path=FILE[,remesh=24] (`jaxwork.sim.parse_object_spec`; every
        parameter optional but a mesh's path, with the shell's defaults); after the acquisition it prints each
        object's stiffness range and predicted squeeze fraction at --force, before any trial runs

Supported ranges (`jaxwork.sim.shell.FAMILIES`; m, Pa, kg; the acquisition and the plan succeed within them):
{families}

A stiffness probe where the jaws meet no wall, or meet it at a grazing angle, moves up to 15 mm along the height
or is skipped, and is reported; the acquisition fails only when fewer than half the probes were measured.

Reruns skip finished trials (and ``build`` objects already acquired). `python -m jaxwork.evaluate DIR` then
prints the Table I analogue.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from ..errors import JaxworkError


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def _parser() -> argparse.ArgumentParser:
    from .shell import family_help

    parser = argparse.ArgumentParser(prog="python -m jaxwork.sim", description=__doc__.format(families=family_help()),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=["objects", "plan", "run", "all", "build", "refine-check"])
    parser.add_argument("folder", help="dataset folder (created if absent)")
    parser.add_argument("--objects", nargs="+", default=None,
                        help="procedural cups to use (default: all of jaxwork.sim.procedural_cups())")
    parser.add_argument("--object", action="append", default=None, metavar="SPEC",
                        help="build: a new object as KIND:key=value,... (repeat for several)")
    parser.add_argument("--repeats", type=int, default=None,
                        help="objects/all: closings per stiffness location (median kept; default 5); build: "
                             "noisy executions per grasp, task and arm (default 5)")
    parser.add_argument("--acquisition-repeats", type=int, default=3,
                        help="build: closings per stiffness location (default 3)")
    parser.add_argument("--grasps", type=int, default=None,
                        help="grasps per object, each tried in every task (default 40; build 15)")
    parser.add_argument("--tasks", default="lift,lift-rotate", help="comma-separated tasks (default both)")
    parser.add_argument("--arms", default=None,
                        help="comma-separated arms: floor (squeeze at --force) and planned (1.3x the grasp's "
                             "minimal force); default floor, build floor,planned")
    parser.add_argument("--force", type=float, default=20.0, help="the floor arm's squeeze per pad (N), default 20")
    parser.add_argument("--trial-repeats", type=int, default=2,
                        help="plan/all: trials per grasp and task, each with its own execution pose error (default 2)")
    parser.add_argument("--execution-noise", type=float, nargs=2, default=None, metavar=("METRES", "RADIANS"),
                        help="std of the execution pose error per axis (default: the metrics' perturbations, "
                             "2 mm and 0.05 rad); 0 0 executes the planned poses")
    parser.add_argument("--source", default=None,
                        help="refine-check: the dataset whose acquired objects to use (default: the stored oracle "
                             "dataset, jaxwork.evaluate.ORACLE_DATASET)")
    parser.add_argument("--steps", type=int, default=30, help="refine-check: refinement steps (default 30)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pinches", action="store_true",
                        help="plan/all/build: grasps may pinch a wall with one finger inside an open container")
    parser.add_argument("--processes", type=int, default=None, help="worker processes (default: one per core)")
    parser.add_argument("--limit", type=int, default=None, help="run at most this many trials now")
    parser.add_argument("--no-progress", action="store_true")
    return parser


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        from . import runner
        from .shell import outside_families, parse_object_spec, procedural_cups

        started = time.perf_counter()
        tasks = tuple(_names(args.tasks))
        t_std, r_std = args.execution_noise or (None, None)
        if args.command == "build":
            if not args.object:
                raise JaxworkError("build needs at least one --object SPEC.")
            shells = {shell.name: shell for shell in map(parse_object_spec, args.object)}
            arms = tuple(_names(args.arms or "floor,planned"))
            repeats = 5 if args.repeats is None else args.repeats
            for spec in args.object:
                kind, _, body = spec.partition(":")
                numbers = {}
                for item in body.split(","):
                    key, _, text = item.partition("=")
                    try:
                        numbers[key.strip()] = float(text)
                    except ValueError:
                        continue
                outside = outside_families(kind.strip(), numbers)
                if outside:
                    print(f"note: {spec} lies outside the supported ranges in {', '.join(outside)}")
            missing = {name: shell for name, shell in shells.items() if not runner.has_object(args.folder, name)}
            if missing:
                runner.build_objects(args.folder, missing, repeats=args.acquisition_repeats,
                                     processes=args.processes, progress=not args.no_progress)
            for name in shells:
                print(runner.squeeze_report(args.folder, name, args.force)["text"])
            n = runner.plan_trials(args.folder, list(shells), grasps_per_object=args.grasps or 15, tasks=tasks,
                                   squeeze_force=args.force, repeats=repeats, translation_std=t_std,
                                   rotation_std=r_std, seed=args.seed, arms=arms, append=True,
                                   redraw_overlaps=True, pinches=args.pinches)
            print(f"planned {n} trials in {args.folder}/plan.jsonl")
            n = runner.run_trials(args.folder, processes=args.processes, limit=args.limit,
                                  progress=not args.no_progress)
            print(f"ran {n} trials into {args.folder}/trials.jsonl in {time.perf_counter() - started:.0f} s")
            return 0
        if args.command == "refine-check":
            from ..evaluate import ORACLE_DATASET
            from . import refinement_check

            if not args.objects:
                raise JaxworkError("refine-check needs --objects NAME ... (acquired objects of --source).")
            n = refinement_check.plan_refinement_check(
                args.folder, args.source or ORACLE_DATASET, args.objects, grasps=args.grasps or 16,
                repeats=5 if args.repeats is None else args.repeats, tasks=tasks, steps=args.steps,
                squeeze_force=args.force, seed=args.seed, progress=not args.no_progress)
            print(f"planned {n} trials in {args.folder}/plan.jsonl")
            runner.run_trials(args.folder, processes=args.processes, limit=args.limit, progress=not args.no_progress)
            summary = refinement_check.summarize(args.folder)
            Path(args.folder, "summary.json").write_text(json.dumps(summary, indent=1))
            print(refinement_check.format_summary(summary))
            print(f"{time.perf_counter() - started:.0f} s; summary in {args.folder}/summary.json")
            return 0
        cups = procedural_cups()
        names = args.objects or list(cups)
        unknown = [n for n in names if n not in cups]
        if unknown:
            raise JaxworkError(f"Unknown objects {unknown}; choose from {', '.join(cups)}.")
        if args.command in ("objects", "all"):
            runner.build_objects(args.folder, {n: cups[n] for n in names},
                                 repeats=5 if args.repeats is None else args.repeats,
                                 processes=args.processes, progress=not args.no_progress)
        if args.command in ("plan", "all"):
            n = runner.plan_trials(args.folder, names, grasps_per_object=args.grasps or 40,
                                   squeeze_force=args.force, repeats=args.trial_repeats, translation_std=t_std,
                                   rotation_std=r_std, seed=args.seed, tasks=tasks,
                                   arms=tuple(_names(args.arms or "floor")), pinches=args.pinches)
            print(f"planned {n} trials in {args.folder}/plan.jsonl")
        if args.command in ("run", "all"):
            n = runner.run_trials(args.folder, processes=args.processes, limit=args.limit,
                                  progress=not args.no_progress)
            print(f"ran {n} trials into {args.folder}/trials.jsonl")
    except JaxworkError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
