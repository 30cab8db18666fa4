"""ACRONYM's example mug: jaxwork's q_r and q_f against FleX's ``object_in_gripper``, read from its own file.

    python scripts/acronym_mug.py [--perturbations 10] [--settle 0 3] \\
        [--out benchmarks/results/acronym-mug-cpu-2core.json]

The protocol is `docs/protocol-acronym-mug.md` (committed first): even grasps are the design half, odd grasps
the judging half; ROC AUC with 95 % bootstrap intervals (grasps resampled, seed 0) beside the trivial baseline
"is a rim grasp". ``--settle N`` scores each grasp after ``N`` settling rotations (`settle`: the grasp turned
about its centre until the closing axis bisects the two patches' mean normals, as a light object turns in the
hand while the pads close; FleX records that turn during closing), one variant per value.

The grasps come from the ACRONYM HDF5 through `jaxwork.grasp_formats.read_grasps` with the ``franka`` preset (the
Panda hand frame moved by its pad offset along the approach axis), the mesh at the file's ``object/scale``, the
file's mass and friction (1.0), the lifting task. ROC AUC overall and for the two groups apart: *rim* grasps,
whose point midway between the pads lies inside the mug's wall (one finger in the cavity), and *body* grasps.
Diagnostics for the rim grasps: how many nominal (unperturbed) problems an external conic solver (Clarabel,
`reference.reference_min_force_cone`) finds infeasible for a 1 mN disturbance in every one of the 12 axis
directions (no wrench at all can be held), and FleX's own object motion during closing. The data is test data
(`../shared/data/acronym-example/`, CC BY-NC 4.0), never copied into the repository.
"""

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("JAXWORK_CACHE", "off")
import h5py  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import jaxlie  # noqa: E402
import numpy as np  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork import contact, pipeline  # noqa: E402
from jaxwork.evaluate import roc_auc  # noqa: E402
from jaxwork.grasp_formats import load_scaled_mesh, read_grasps  # noqa: E402
from jaxwork.gripper import Grasp  # noqa: E402
from jaxwork.reference import reference_min_force_cone  # noqa: E402

DATA = Path(os.environ.get("JAXWORK_ACRONYM") or Path(__file__).resolve().parents[2] / "shared/data/acronym-example")
GRASPS = DATA / "Mug_10f6e09036350e92b3f21f1137c3c347_0.0002682457830986903.h5"
MESH = DATA / "Mug_10f6e09036350e92b3f21f1137c3c347.obj"


def settle(geometry, gripper, grasps: Grasp, iterations: int) -> tuple[Grasp, np.ndarray]:
    """``grasps`` after ``iterations`` settling rotations, and each grasp's total turn (rad). One rotation turns
    the gripper (equivalently, the object the other way) about the grasp centre by the least rotation taking its
    closing axis onto the bisector of the two patches' weighted mean normals, so that a wall pinched between
    parallel pads ends with its mid-plane facing both; a grasp with a jaw that does not touch is left alone."""

    @jax.jit
    def once(grasp):
        p = jax.vmap(lambda g: contact.grasp_patches(geometry, gripper, g))(grasp)
        x = grasp.axes[..., 0]
        mean = jnp.sum(p.weights[..., None] * p.normals, axis=-2)  # (B, 2, 3), inward normals
        bisector = mean[:, 0] - mean[:, 1]
        norm = jnp.linalg.norm(bisector, axis=-1, keepdims=True)
        a = bisector / jnp.maximum(norm, 1e-9)
        a = jnp.where(jnp.sum(a * x, -1, keepdims=True) < 0, -a, a)
        ok = p.touches.all(-1) & (norm[:, 0] > 1e-6)
        axis = jnp.cross(x, a)
        s, c = jnp.linalg.norm(axis, axis=-1), jnp.sum(x * a, -1)
        angle = jnp.where(ok, jnp.arctan2(s, c), 0.0)
        turn = jaxlie.SO3.exp(axis / jnp.maximum(s, 1e-12)[:, None] * angle[:, None])
        T = grasp.T_object_gripper
        pose = jaxlie.SE3.from_rotation_and_translation(turn @ T.rotation(), T.translation())
        return Grasp(pose, grasp.width), angle

    total = np.zeros(grasps.width.shape[0])
    for _ in range(iterations):
        grasps, angle = once(grasps)
        total += np.asarray(angle)
    return grasps, total


def auc_interval(q, label, resamples=2000, seed=0):
    """ROC AUC and its 95 % percentile bootstrap interval over grasps (resampled with replacement)."""
    rng = np.random.default_rng(seed)
    values = []
    for _ in range(resamples):
        i = rng.integers(0, len(q), len(q))
        if label[i].all() or not label[i].any():
            continue
        values.append(roc_auc(q[i], label[i]))
    return {"auc": round(float(roc_auc(q, label)), 3),
            "interval": [round(float(np.percentile(values, 2.5)), 3), round(float(np.percentile(values, 97.5)), 3)]}


def cop_offsets(setup, grasps):
    """Per grasp: the two centres of pressure's distance across the closing axis over their distance along it
    (a normal-force couple that friction ``μ`` balances only below about ``μ``)."""
    c = jax.jit(pipeline.contacts)(setup, grasps).patches
    cop = np.asarray(jnp.sum(c.weights[..., None] * c.points, axis=-2))  # (B, 2, 3)
    x = np.asarray(grasps.axes[..., 0])
    d = cop[:, 1] - cop[:, 0]
    along = np.abs(np.sum(d * x, -1))
    return np.linalg.norm(d - along[:, None] * x, axis=-1) / np.maximum(along, 1e-6)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--perturbations", type=int, default=10)
    parser.add_argument("--settle", type=int, nargs="+", default=[0, 3], help="settling rotations per variant (0 3)")
    parser.add_argument("--diagnose", type=int, default=64, help="design-half rim grasps checked with Clarabel (64)")
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    gripper = jw.gripper_preset("franka")
    grasp_set = read_grasps(GRASPS, gripper=gripper)
    with h5py.File(GRASPS) as f:
        mass, friction = float(f["object/mass"][()]), float(f["object/friction"][()])
        motion = {k: f[f"grasps/qualities/flex/object_motion_during_closing_{k}"][()] for k in ("linear", "angular")}
    label = grasp_set.labels["flex/object_in_gripper"].astype(bool)
    obj = jw.load_object(load_scaled_mesh(MESH, grasp_set.scale), mass=mass, name="mug")
    all_grasps = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), grasp_set.grasps())
    rim = obj.mesh.contains(grasp_set.T_object_gripper[:, :3, 3])
    halves = {"design": np.arange(label.size) % 2 == 0, "judging": np.arange(label.size) % 2 == 1}
    record = {"protocol": "docs/protocol-acronym-mug.md", "grasps": int(label.size), "rim": int(rim.sum()),
              "flex_success": float(label.mean()), "flex_success_rim": float(label[rim].mean()),
              "flex_success_body": float(label[~rim].mean()), "gripper": gripper.describe(),
              "perturbations": args.perturbations, "friction": friction, "mass": mass,
              "baseline_is_rim": {h: auc_interval(rim[m].astype(float), label[m]) for h, m in halves.items()},
              "flex_closing_motion_median": {group: {k: float(np.median(v[m])) for k, v in motion.items()}
                                             for group, m in (("rim", rim), ("body", ~rim))},
              "variants": {}}
    setup = pipeline.build_setup(obj, jw.Task.lift().disturbances(mass), jnp.zeros((1, 6)), gripper=gripper,
                                 friction=friction, dtype=jnp.float32, hits_as_data=False)
    geometry = contact.baked_geometry(obj, gripper).astype(jnp.float32)
    for iterations in args.settle:
        grasps, turn = settle(geometry, gripper, all_grasps, iterations)
        scores = jw.score(obj, grasps, "lift", gripper=gripper, friction=friction,
                          num_perturbations=args.perturbations, progress=False)
        nominal = jw.score(obj, grasps, "lift", gripper=gripper, friction=friction, num_perturbations=0,
                           progress=False)
        held = np.asarray(nominal.q_r, np.float64) > 0.5
        variant = {"settle_iterations": iterations,
                   "median_turn_deg": {g: float(np.degrees(np.median(turn[m])))
                                       for g, m in (("rim", rim), ("body", ~rim))},
                   "nominal_held": {"rim": float(held[rim].mean()), "body": float(held[~rim].mean())}}
        for metric in ("q_r", "q_f"):
            q = np.asarray(getattr(scores, metric), np.float64)
            variant[metric] = {h: {"overall": auc_interval(q[m], label[m]),
                                   "rim": auc_interval(q[m & rim], label[m & rim]),
                                   "body": auc_interval(q[m & ~rim], label[m & ~rim]),
                                   "mean_rim": round(float(q[m & rim].mean()), 3),
                                   "mean_body": round(float(q[m & ~rim].mean()), 3)} for h, m in halves.items()}
        # Why rim grasps fail (design half): the centres of pressure's couple, and Clarabel on nominal problems.
        design_rim = np.flatnonzero(halves["design"] & rim)
        ratio = cop_offsets(setup, jax.tree.map(lambda x, i=design_rim: x[i], grasps))
        kept = held[design_rim]
        variant["design_rim_cop_ratio"] = {
            "median_held": float(np.median(ratio[kept])) if kept.any() else None,
            "median_not_held": float(np.median(ratio[~kept])) if (~kept).any() else None,
            "not_held_above_friction": float(np.mean(ratio[~kept] > friction)) if (~kept).any() else None}
        index = design_rim[:args.diagnose]
        sub = jax.tree.map(lambda x, i=index: x[i], grasps)
        problems = pipeline.problems(setup, jax.jit(pipeline.contacts)(setup, sub))
        none_held = 0
        for i in range(index.size):
            one = jax.tree.map(lambda x, i=i: x[i], problems)
            held_any = [reference_min_force_cone(dataclasses.replace(
                one, disturbance=jnp.asarray(np.eye(6)[k] * s * (1e-3 if k < 3 else 1e-5), jnp.float32))).feasible
                for k in range(6) for s in (1.0, -1.0)]
            none_held += not any(held_any)
        variant["design_rim_nominal_holding_nothing"] = {"checked": int(index.size), "count": int(none_held)}
        record["variants"][str(iterations)] = variant
        print(json.dumps(variant), flush=True)
    record["seconds"] = time.perf_counter() - start
    text = json.dumps(record, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
