"""Contact patches + friction wrenches + ellipsoid fits for both jaws: JAX (batched) against reference.py.

    python benchmarks/contact.py [--json] [--sizes 1000 10000] [--reference-grasps 200] [--backend host raster]

For each object (built-in cup, the paper's plastic_cup) and batch size, antipodal grasps are sampled and
perturbed into the batch; the JAX chain runs on all of them (compile time apart, median of repeats) in
float32 and float64, as `jaxwork.score` runs it (host hits per chunk, then `batch_limit_surfaces`), and
`reference.reference_grasp` (Embree ray casts, numpy friction and least squares)
runs one grasp at a time on the first ``--reference-grasps`` of the same grasps, in the same process.
Agreement is measured on those grasps. ``--backend`` picks how patches find their hits (`MeshGeometry.backend`;
several run one after the other on the same grasps); each record names its backend and what ``auto`` chose.
The last line with --json is one JSON object.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import add_device_argument, emit, environment, time_compiled, use_device  # noqa: E402

from jaxwork import objects, runtime  # noqa: E402
from jaxwork.chunking import per_device, row_mesh, shard_rows  # noqa: E402
from jaxwork.contact import BACKENDS, baked_geometry, grasp_hits, grasp_patches  # noqa: E402
from jaxwork.friction import sample_screw_twists  # noqa: E402
from jaxwork.gripper import Grasp, ParallelJawGripper  # noqa: E402
from jaxwork.limit_surface import batch_limit_surfaces  # noqa: E402
from jaxwork.reference import reference_grasp  # noqa: E402
from jaxwork.sampling import perturbed_poses, sample_antipodal_grasps  # noqa: E402

FRICTION = 0.5
NUM_TWISTS = 128
CHUNK = 1000  # grasps per vmapped chunk: bounds memory at 10,000 grasps


def jax_chain(geometry, gripper, twists):
    """The chain as `jaxwork.score` runs it: per chunk, the host backend's hits (`grasp_hits`, outside the
    compiled step), then the patches (vmapped) and the limit surfaces of the whole chunk (`batch_limit_surfaces`),
    compiled with the library's `runtime.CPU_COMPILER_OPTIONS`, each chunk's grasps split over every device (one
    per CPU core) as `score` splits them."""
    def local(grasps, hits):
        patches = jax.vmap(lambda g, h: grasp_patches(geometry, gripper, g, h))(grasps, hits)
        return patches, batch_limit_surfaces(patches, twists, FRICTION)

    batched = jax.jit(per_device(local, row_mesh(), split=(True, True)), compiler_options=runtime.CPU_COMPILER_OPTIONS)

    def run(grasps):  # a host loop over chunks bounds memory (one compiled chunk shape)
        n = grasps.width.shape[0]
        outs = []
        for start in range(0, n, CHUNK):
            part = jax.tree.map(lambda x, s=start: x[s:s + CHUNK], grasps)
            hits = grasp_hits(geometry, gripper, part) if geometry.uses_host else None
            outs.append(batched(*shard_rows((part, hits))))
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)

    return run


def agreement(patches, refs) -> dict:
    area_err, cop_err, normal_err, touch = [], [], [], []
    for i, ref in enumerate(refs):
        for jaw in (0, 1):
            r = ref.patches[jaw]
            touches = bool(patches.touches[i, jaw])
            touch.append(touches == bool(r.touches))
            if not (touches and r.touches):
                continue
            area_err.append(abs(float(patches.area[i, jaw]) - r.area) / r.area)
            cop_err.append(1e3 * np.linalg.norm(np.asarray(patches.center_of_pressure[i, jaw]) - r.center_of_pressure))
            cos = np.clip(np.dot(np.asarray(patches.mean_normal[i, jaw]), r.mean_normal), -1, 1)
            normal_err.append(np.degrees(np.arccos(cos)))
    p95 = lambda x: float(np.percentile(x, 95)) if x else float("nan")  # noqa: E731
    return {"area_rel_err_p95": p95(area_err), "cop_err_mm_p95": p95(cop_err),
            "normal_err_deg_p95": p95(normal_err), "touch_agreement": float(np.mean(touch))}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--reference-grasps", type=int, default=200)
    parser.add_argument("--objects", nargs="+", default=["cup", "plastic_cup"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--backend", nargs="+", choices=BACKENDS, default=["auto"])
    parser.add_argument("--dtypes", nargs="+", choices=["float32", "float64"], default=["float32", "float64"])
    add_device_argument(parser)
    args = parser.parse_args(argv)
    use_device(args.device)
    jax.config.update("jax_enable_x64", True)  # float64 available; each run casts to its own dtype

    gripper = ParallelJawGripper()
    twists_np = sample_screw_twists(NUM_TWISTS, dtype=jnp.float64)
    records = []
    for name in args.objects:
        obj = objects.cup() if name == "cup" else objects.paper_object(name)
        start = time.perf_counter()
        geometry64 = baked_geometry(obj, gripper)
        bake_s = time.perf_counter() - start
        nominal, widths, _ = sample_antipodal_grasps(obj.mesh, 100, gripper, friction=FRICTION, seed=1)
        for size in args.sizes:
            per = -(-size // len(nominal))
            poses, batch_widths = perturbed_poses(nominal, per, seed=2, widths=widths)
            poses, batch_widths = poses[:size], batch_widths[:size]
            n_ref = min(args.reference_grasps, size)
            start = time.perf_counter()
            refs = [reference_grasp(obj.mesh, gripper, poses[i], float(batch_widths[i]), twists_np, FRICTION)
                    for i in range(n_ref)]
            ref_s = time.perf_counter() - start
            for dtype, backend in itertools.product(args.dtypes, args.backend):
                grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, dtype)), jnp.asarray(batch_widths, dtype))
                geometry = geometry64.astype(dtype).with_backend(backend)
                fn = jax_chain(geometry, gripper, sample_screw_twists(NUM_TWISTS, dtype=dtype))
                compile_s, run_s, (patches, surfaces) = time_compiled(fn, grasps, repeats=args.repeats)
                sub = jax.tree.map(lambda x, n=n_ref: np.asarray(x[:n]), patches)
                record = {
                    "object": name, "task": "patches+friction+fit", "batch_size": size,
                    "dtype": jnp.dtype(dtype).name, "backend": backend,
                    "resolved_backend": "host" if geometry.uses_host else "raster",
                    "model": f"reach P={gripper.num_samples} T={NUM_TWISTS}",
                    "jax_grasps_per_s": size / run_s, "reference_grasps_per_s": n_ref / ref_s,
                    "speedup": (size / run_s) / (n_ref / ref_s), "compile_s": compile_s, "run_s": run_s,
                    **agreement(sub, refs),
                    "reference_grasps": n_ref, "culling_overflow_rate": float(np.mean(patches.culling_overflow)),
                    "fit_residual_median": float(np.median(surfaces.residual[patches.touches])),
                    "bake_s": bake_s, "triangles": geometry64.num_triangles,
                    "device": environment()["device"],
                }
                records.append(record)
    result = {"benchmark": "contact", "environment": environment(), "records": records}
    emit(result, args.json)
    return result


if __name__ == "__main__":
    main()
