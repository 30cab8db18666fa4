"""Where the time of the contact chain goes: host hits, patches, + friction wrenches, + ellipsoid fits.

    python benchmarks/contact_profile.py [--json] [--object plastic_cup] [--grasps 2000]
                                         [--backend host raster]

Same grasps for every stage, float32, compile time apart, median of repeats; every stage after ``hits``
includes the host hits (the host backend's), so each stage's own cost is its difference from the one before.
Also prints the work per grasp that bounds each stage (triangles tested, friction sample-twist pairs, small
dense solves).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlie

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, emit, environment, time_compiled, use_device  # noqa: E402

from jaxwork import objects, runtime  # noqa: E402
from jaxwork.contact import BACKENDS, baked_geometry, grasp_hits, grasp_patches  # noqa: E402
from jaxwork.friction import batch_friction_wrenches, sample_screw_twists  # noqa: E402
from jaxwork.gripper import Grasp, ParallelJawGripper  # noqa: E402
from jaxwork.limit_surface import batch_limit_surfaces  # noqa: E402
from jaxwork.sampling import perturbed_poses, sample_antipodal_grasps  # noqa: E402


def after_host_hits(step, geometry, gripper):
    """``grasps -> step(grasps, hits)`` with the host backend's hits found first (``None`` for the raster)."""
    return lambda grasps: step(grasps, grasp_hits(geometry, gripper, grasps) if geometry.uses_host else None)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--object", default="plastic_cup")
    parser.add_argument("--grasps", type=int, default=2000)
    parser.add_argument("--backend", nargs="+", choices=BACKENDS, default=["auto"],
                        help="how patches find their hits (MeshGeometry.backend); several run in turn")
    add_device_argument(parser)
    args = parser.parse_args(argv)
    use_device(args.device)
    obj = objects.cup() if args.object == "cup" else objects.paper_object(args.object)
    gripper = ParallelJawGripper()
    geometry32 = baked_geometry(obj, gripper).astype(jnp.float32)
    nominal, widths, _ = sample_antipodal_grasps(obj.mesh, 100, gripper, seed=1)
    poses, batch_widths = perturbed_poses(nominal, -(-args.grasps // len(nominal)), seed=2, widths=widths)
    n = min(args.grasps, len(poses))
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses[:n], jnp.float32)),
                   jnp.asarray(batch_widths[:n], jnp.float32))
    twists = sample_screw_twists(128)
    records = []
    for backend in args.backend:
        geometry = geometry32.with_backend(backend)

        def patches_of(g, hits, geometry=geometry):
            return jax.vmap(lambda one, h: grasp_patches(geometry, gripper, one, h))(g, hits)

        host = geometry.uses_host
        stages = {  # each on the whole batch, as `jaxwork.score` runs them, after the host's hits
            "patches": patches_of,
            "patches+friction": lambda g, h: batch_friction_wrenches(
                jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), patches_of(g, h)), twists, 0.5),
            "patches+friction+fit": lambda g, h: batch_limit_surfaces(patches_of(g, h), twists, 0.5),
        }
        timings = {}
        if host:  # the host's share alone: Embree's first hits (none for the raster)
            timings["hits"] = time_compiled(lambda g, geometry=geometry: grasp_hits(geometry, gripper, g), grasps)
        for name, fn in stages.items():
            compiled = jax.jit(fn, compiler_options=runtime.CPU_COMPILER_OPTIONS)  # as the scorer compiles them
            timings[name] = time_compiled(after_host_hits(compiled, geometry, gripper), grasps)
        for name, (compile_s, run_s, _) in timings.items():
            records.append({"object": args.object, "stage": name, "grasps": n, "dtype": "float32",
                            "backend": backend, "resolved_backend": "host" if host else "raster",
                            "grasps_per_s": n / run_s, "us_per_grasp": 1e6 * run_s / n, "compile_s": compile_s,
                            "device": environment()["device"]})
    triangles = geometry32.max_clusters * geometry32.triangles.shape[2]
    work = {"triangles_tested_per_pad": triangles,
            "candidate_pairs_per_pad": triangles * geometry32.candidates**2,
            "friction_pairs_per_pad": gripper.num_samples * twists.directions.shape[0],
            "fit": "21x21 solve + two 6x6 Jacobi eigendecompositions per pad"}
    emit({"benchmark": "contact_profile", "environment": environment(), "work": work, "records": records},
         args.json)


if __name__ == "__main__":
    main()
