"""ACRONYM's example mug: jaxwork's q_r and q_f against FleX's ``object_in_gripper``, read from its own file.

    python scripts/acronym_mug.py [--perturbations 10] [--out benchmarks/results/acronym-mug-cpu-2core.json]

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
import numpy as np  # noqa: E402

import jaxwork as jw  # noqa: E402
from jaxwork import pipeline  # noqa: E402
from jaxwork.evaluate import roc_auc  # noqa: E402
from jaxwork.grasp_formats import load_scaled_mesh, read_grasps  # noqa: E402
from jaxwork.reference import reference_min_force_cone  # noqa: E402

DATA = Path(os.environ.get("JAXWORK_ACRONYM") or Path(__file__).resolve().parents[2] / "shared/data/acronym-example")
GRASPS = DATA / "Mug_10f6e09036350e92b3f21f1137c3c347_0.0002682457830986903.h5"
MESH = DATA / "Mug_10f6e09036350e92b3f21f1137c3c347.obj"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--perturbations", type=int, default=10)
    parser.add_argument("--diagnose", type=int, default=64, help="rim grasps checked with Clarabel (64)")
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
    grasps = grasp_set.grasps()
    rim = obj.mesh.contains(grasp_set.T_object_gripper[:, :3, 3])
    scores = jw.score(obj, jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), grasps), "lift", gripper=gripper,
                      friction=friction, num_perturbations=args.perturbations, progress=False)
    record = {"grasps": int(label.size), "rim": int(rim.sum()), "flex_success": float(label.mean()),
              "flex_success_rim": float(label[rim].mean()), "flex_success_body": float(label[~rim].mean()),
              "gripper": gripper.describe() if hasattr(gripper, "describe") else str(gripper),
              "perturbations": args.perturbations, "friction": friction, "mass": mass}
    for metric in ("q_r", "q_f"):
        q = np.asarray(getattr(scores, metric), np.float64)
        record[metric] = {"auc": roc_auc(q, label), "auc_rim": roc_auc(q[rim], label[rim]),
                          "auc_body": roc_auc(q[~rim], label[~rim]), "mean_rim": float(q[rim].mean()),
                          "mean_body": float(q[~rim].mean())}
    # Why rim grasps fail: nominal problems that hold no wrench at all.
    index = np.flatnonzero(rim)[:args.diagnose]
    sub = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[index], jnp.float32), grasps)
    setup = pipeline.build_setup(obj, jw.Task.lift().disturbances(mass), jnp.zeros((1, 6)), gripper=gripper,
                                 friction=friction, dtype=jnp.float32, hits_as_data=False)
    problems = pipeline.problems(setup, jax.jit(pipeline.contacts)(setup, sub))
    none_held = 0
    for i in range(index.size):
        one = jax.tree.map(lambda x, i=i: x[i], problems)
        held = [reference_min_force_cone(dataclasses.replace(
            one, disturbance=jnp.asarray(np.eye(6)[k] * s * (1e-3 if k < 3 else 1e-5), jnp.float32))).feasible
            for k in range(6) for s in (1.0, -1.0)]
        none_held += not any(held)
    record["rim_nominal_holding_nothing"] = {"checked": int(index.size), "count": int(none_held)}
    record["flex_closing_motion_median"] = {
        group: {k: float(np.median(v[m])) for k, v in motion.items()} for group, m in (("rim", rim), ("body", ~rim))}
    record["seconds"] = time.perf_counter() - start
    text = json.dumps(record, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
