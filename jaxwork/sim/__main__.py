"""``python -m jaxwork.sim``: build a labelled dataset of simulated grasp trials.

    python -m jaxwork.sim objects DIR     acquire stiffness maps of the procedural cups (the paper's protocol)
    python -m jaxwork.sim plan DIR        sample grasps over each object, both tasks, into DIR/plan.jsonl
    python -m jaxwork.sim run DIR         run the planned trials not yet done, one process per core
    python -m jaxwork.sim all DIR         the three in turn

Reruns skip finished trials. `python -m jaxwork.evaluate DIR` then prints the Table I analogue.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import JaxworkError


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m jaxwork.sim", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=["objects", "plan", "run", "all"])
    parser.add_argument("folder", help="dataset folder (created if absent)")
    parser.add_argument("--objects", nargs="+", default=None,
                        help="procedural cups to use (default: all of jaxwork.sim.procedural_cups())")
    parser.add_argument("--repeats", type=int, default=5, help="closings per stiffness location (median kept)")
    parser.add_argument("--grasps", type=int, default=40, help="grasps per object (each tried in both tasks)")
    parser.add_argument("--force", type=float, default=20.0, help="squeeze force per pad (N), default 20")
    parser.add_argument("--trial-repeats", type=int, default=2,
                        help="trials per grasp and task, each with its own execution pose error (default 2)")
    parser.add_argument("--execution-noise", type=float, nargs=2, default=None, metavar=("METRES", "RADIANS"),
                        help="std of the execution pose error per axis (default: the metrics' perturbations, "
                             "2 mm and 0.05 rad); 0 0 executes the planned poses")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--processes", type=int, default=None, help="worker processes (default: one per core)")
    parser.add_argument("--limit", type=int, default=None, help="run at most this many trials now")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        from . import runner
        from .shell import procedural_cups

        cups = procedural_cups()
        names = args.objects or list(cups)
        unknown = [n for n in names if n not in cups]
        if unknown:
            raise JaxworkError(f"Unknown objects {unknown}; choose from {', '.join(cups)}.")
        if args.command in ("objects", "all"):
            runner.build_objects(args.folder, {n: cups[n] for n in names}, repeats=args.repeats,
                                 processes=args.processes, progress=not args.no_progress)
        if args.command in ("plan", "all"):
            t_std, r_std = args.execution_noise or (None, None)
            n = runner.plan_trials(args.folder, names, grasps_per_object=args.grasps, squeeze_force=args.force,
                                   repeats=args.trial_repeats, translation_std=t_std, rotation_std=r_std,
                                   seed=args.seed)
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
