"""The validity dataset's twelve objects (issue 38, `docs/protocol.md`), drawn from the procedural families by a
fixed seed, and the command that builds their trials.

    python scripts/validity_objects.py DIR            write DIR/vase.obj, DIR/jar.obj and print the twelve specs
    python scripts/validity_objects.py DIR --build    and build the dataset in DIR (resumable: reruns skip
                                                      finished objects and trials)

Kinds, in this order: 3 cups, 2 tall cups, 2 tubs (within the cup family's ranges: tall is height 0.12-0.15 m
and a narrow base, a tub 0.07-0.085 m high and wide), 3 sealed bottles with caps, and 2 meshes from files (an
open vase and an open jar, mid-surfaces written here in millimetres). Every parameter is drawn uniformly in its
range (`jaxwork.sim.shell.FAMILIES`, narrowed as said) by ``numpy.random.default_rng(SEED)``, one object after
another; nothing is redrawn or dropped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from oracle_objects import revolution_mid_surface  # noqa: E402  (the oracle's vase uses it too)

SEED = 20261222
"""The seed of the draw, stated in the protocol before any trial."""

KINDS = ("cup", "cup", "cup", "tall_cup", "tall_cup", "tub", "tub", "bottle", "bottle", "bottle", "vase", "jar")

NARROWED = {  # sub-families within `FAMILIES["cup"]`
    "tall_cup": {"height": (0.12, 0.15), "radius_base": (0.022, 0.03), "radius_rim": (0.025, 0.035)},
    "tub": {"height": (0.07, 0.085), "radius_base": (0.03, 0.035), "radius_rim": (0.034, 0.04)},
}

BUILD = ["--grasps", "15", "--repeats", "5", "--tasks", "lift,lift-rotate", "--arms", "floor", "--force", "20",
         "--seed", "38", "--pinches"]
"""Per object: 15 planned grasps by region (rim pinches allowed), 5 noisy executions each, both tasks, the 20 N
arm: 150 trials an object, 1,800 in all."""


def profile(kind: str, rng: np.random.Generator):
    """The drawn profile of a ``vase`` (foot, bulge, rim) or a ``jar`` (straight body, rounded shoulder, wide
    mouth): radii and heights (mm), 14 rings."""
    z = np.linspace(0.0, 1.0, 14)
    if kind == "vase":
        height, foot, bulge = rng.uniform(85, 120), rng.uniform(22, 28), rng.uniform(6, 10)
        radius = foot + bulge * np.sin(0.8 * np.pi * z)
    else:
        height, body, mouth = rng.uniform(70, 100), rng.uniform(28, 34), rng.uniform(0.75, 0.9)
        radius = body * np.where(z < 0.7, 1.0, 1.0 - (1.0 - mouth) * np.sin(0.5 * np.pi * (z - 0.7) / 0.3))
    return radius, z * height


def specs(folder: Path) -> list[str]:
    """The twelve object specs (``KIND:key=value,...``), writing the two mesh files into ``folder``."""
    import trimesh

    from jaxwork.sim.shell import FAMILIES

    rng = np.random.default_rng(SEED)
    out, counts = [], {}
    for kind in KINDS:
        index = counts[kind] = counts.get(kind, -1) + 1
        name = f"{kind}_{index}"
        family = "mesh" if kind in ("vase", "jar") else ("cup" if kind in NARROWED else kind)
        ranges = {**FAMILIES[family], **NARROWED.get(kind, {})}
        parts = [f"name={name}"]
        if family == "mesh":
            path = folder / f"{name}.obj"
            trimesh.Trimesh(*revolution_mid_surface(*profile(kind, rng)), process=False).export(path)
            parts = [f"path={path.resolve()}", "scale=0.001", *parts]
        for key, (low, high) in ranges.items():
            parts.append(f"{key}={int(rng.integers(low, high + 1))}" if key == "remesh"
                         else f"{key}={float(rng.uniform(low, high)):.6g}")
        out.append(f"{family}:{','.join(parts)}")
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder")
    parser.add_argument("--build", action="store_true", help="build the dataset's trials in the folder")
    args = parser.parse_args(argv)
    folder = Path(args.folder)
    folder.mkdir(parents=True, exist_ok=True)
    drawn = specs(folder)
    print("\n".join(drawn))
    if args.build:
        from jaxwork.sim.__main__ import main as sim

        command = ["build", str(folder)]
        for spec in drawn:
            command += ["--object", spec]
        return sim(command + BUILD) or 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
