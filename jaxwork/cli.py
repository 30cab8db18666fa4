"""The ``jaxwork`` command.

    jaxwork patches [MESH] [--stiffness FILE] [--mass KG] [--grasps N] [--friction MU] [--seed S] [--out FILE]

``patches`` samples antipodal grasps on an object (the built-in cup by default), computes both jaws' REACH
contact patches and fitted 6D limit surfaces in JAX, and prints them as a table. Bad input ends in one
sentence on stderr and exit status 2; an output file is written whole or not at all.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

from .errors import JaxworkError


def _positive(kind):
    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"must be positive, got {text}")
        return value

    return parse


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxwork", description="Minimal-work grasp quality in JAX.")
    commands = parser.add_subparsers(dest="command", required=True)
    patches = commands.add_parser("patches", help="contact patches and limit surfaces for sampled grasps")
    patches.add_argument("mesh", nargs="?", help="mesh file (OBJ, STL, PLY, GLB); default: the built-in cup")
    patches.add_argument("--stiffness", help="stiffness map (.json as in the paper's data, or measurement .csv)")
    patches.add_argument("--mass", type=_positive(float), help="object mass in kg (default 0.2 for a mesh file)")
    patches.add_argument("--grasps", type=_positive(int), default=5, help="antipodal grasps to sample (default 5)")
    patches.add_argument("--friction", type=_positive(float), default=0.5, help="friction coefficient (0.5)")
    patches.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    patches.add_argument("--out", help="also write the results as JSON to this file")
    return parser


def _write_atomically(path: str, text: str) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise JaxworkError(f"Cannot write {path}: the folder {directory} does not exist.")
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".jaxwork-", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def patches_command(args) -> int:
    import jax
    import jax.numpy as jnp
    import jaxlie

    from . import objects
    from .friction import sample_screw_twists
    from .gripper import Grasp, ParallelJawGripper
    from .limit_surface import grasp_limit_surfaces
    from .sampling import sample_antipodal_grasps

    if args.mesh is None:
        obj = objects.cup() if args.mass is None else objects.cup(mass=args.mass)
    else:
        obj = objects.load_object(args.mesh, mass=args.mass or 0.2, stiffness=args.stiffness)
    gripper = ParallelJawGripper()
    start = time.perf_counter()
    geometry = obj.geometry_for(gripper).astype(jnp.float32)
    bake_s = time.perf_counter() - start
    poses, widths, _ = sample_antipodal_grasps(obj.mesh, args.grasps, gripper, friction=args.friction,
                                               seed=args.seed)
    if len(poses) == 0:
        raise JaxworkError(f"No antipodal grasp fits the gripper on {obj.name}.")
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


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        return {"patches": patches_command}[args.command](args)
    except JaxworkError as error:
        print(f"jaxwork: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
