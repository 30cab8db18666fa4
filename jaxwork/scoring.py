"""Batched scoring: N grasps × K pose perturbations × T task poses → q_r, q_f, q_w (the paper's "Simulation results").

One compiled step takes a chunk of grasps, perturbs each by the same ``K`` gripper-frame twists (fair
rankings: every grasp meets the same noise), computes both jaws' contact patches and limit surfaces once per
perturbed pose, solves the minimal-force problem for every task pose (the poses share that contact work),
and reduces to per-grasp qualities on the device. The host loops over chunks, so memory stays bounded
whatever ``N`` is, and shows a progress bar on runs longer than a couple of seconds.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ._io import atomic_open
from ._numerics import safe_norm
from .arguments import output_path
from .chunking import pad_rows, per_device, prefetched, row_devices, row_mesh, shard_rows
from .contact import baked_geometry, grasp_hits, grasp_patches
from .errors import JaxworkError
from .friction import sample_screw_twists
from .gripper import Grasp, ParallelJawGripper, as_grasp_batch, sample_perturbations
from .limit_surface import batch_limit_surfaces
from .metrics import (
    ACQUISITION_FORCE,
    DEFAULT_EPSILON,
    Normalization,
    Qualities,
    applied_forces,
    check_work_forces,
    check_work_normalization,
    grasp_qualities,
    squeeze_fraction,
    work,
)
from .runtime import CPU_COMPILER_OPTIONS
from .solver import SolverOptions, problem_batch, solve_problems
from .tasks import Task

DEFAULT_PERTURBATIONS = 20
"""``K``, as in the paper ("Simulation results": "20 perturbations of grasp poses for each object pose of the task")."""

TRANSLATION_STD = 0.002
"""Perturbation spread (m per gripper axis, Gaussian): 2 mm, about the repeatability of arm and camera."""

ROTATION_STD = 0.05
"""Perturbation spread (rad per gripper axis, Gaussian): ~3°."""

OUTCOMES = ("total_force", "work", "resisted", "squeeze")
"""The per-perturbation outcomes `chunk_qualities` takes, in its argument order."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Scores:
    """Scores of ``n`` grasps for one task, ``K`` perturbations, ``T`` task poses (a pytree of arrays).

    Attributes:
        grasps: the nominal grasps, a batched `Grasp` ``(n,)``.
        q_r, q_f, q_w: grasp reliability, minimal force, minimal work (`metrics`), ``(n,)``.
        pose_q_r, pose_q_f, pose_q_w: the same at each task pose, ``(n, T)``.
        resisted_fraction: fraction of perturbation–pose pairs resisted, ``(n,)``.
        expected_force, expected_work: mean total force (N) and work (J) over the resisted pairs, ``(n,)``.
        contact_points: centres of pressure of the nominal grasp's jaws (object frame, m), ``(n, 2, 3)``.
        contact_stiffness: interpolated stiffness there (N/m), ``(n, 2)``.
        forces: minimal jaw forces (N), ``(n, K, T, 2)``.
        total_force: their sum (N), ``(n, K, T)``.
        work: ``W`` of those forces (J), ``(n, K, T)``.
        squeeze: the squeeze fraction ``δ = W / (F̄ L)`` (`metrics.squeeze_fraction`), ``(n, K, T)``.
        resisted: the disturbance is held within the gripper's force, ``(n, K, T)``.
        solver_result: `solver` result code per problem, ``(n, K, T)``.
        task_name: the task's name.
        normalization: the `metrics.Normalization` (``F_max``, ``W_max``) used.
    """

    grasps: Grasp
    q_r: jax.Array
    q_f: jax.Array
    q_w: jax.Array
    pose_q_r: jax.Array
    pose_q_f: jax.Array
    pose_q_w: jax.Array
    resisted_fraction: jax.Array
    expected_force: jax.Array
    expected_work: jax.Array
    contact_points: jax.Array
    contact_stiffness: jax.Array
    forces: jax.Array
    total_force: jax.Array
    work: jax.Array
    squeeze: jax.Array
    resisted: jax.Array
    solver_result: jax.Array
    task_name: str = dataclasses.field(default="", metadata=dict(static=True))
    normalization: Normalization | None = dataclasses.field(default=None, metadata=dict(static=True))

    def __len__(self) -> int:
        return int(self.q_w.shape[0])

    def table(self) -> dict[str, np.ndarray]:
        """One row per grasp as columns of numpy arrays (``pandas.DataFrame(scores.table())`` makes a frame)."""
        pose = np.asarray(self.grasps.T_object_gripper.wxyz_xyz)
        p = np.asarray(self.contact_points)
        s = np.asarray(self.contact_stiffness)
        columns = {"grasp": np.arange(len(self))}
        for name in ("q_r", "q_f", "q_w", "resisted_fraction", "expected_force", "expected_work"):
            columns[name] = np.asarray(getattr(self, name))
        columns["stiffness_jaw0"], columns["stiffness_jaw1"] = s[:, 0], s[:, 1]
        for jaw in (0, 1):
            for axis, label in enumerate("xyz"):
                columns[f"contact{jaw}_{label}"] = p[:, jaw, axis]
        for i, label in enumerate(("qw", "qx", "qy", "qz", "x", "y", "z")):
            columns[f"pose_{label}"] = pose[:, i]
        columns["width"] = np.asarray(self.grasps.width)
        return columns

    def best(self, metric: str = "q_w", count: int = 10) -> np.ndarray:
        """Indices of the ``count`` best grasps under ``metric`` (``"q_r"``, ``"q_f"``, ``"q_w"``); ties in
        ``q_r`` are broken by ``q_w``."""
        if metric not in ("q_r", "q_f", "q_w"):
            raise JaxworkError(f"Unknown metric {metric!r}; choose q_r, q_f or q_w.")
        primary = np.asarray(getattr(self, metric), np.float64)
        return np.lexsort((-np.asarray(self.q_w, np.float64), -primary))[:count]

    def save(self, path) -> None:
        """Write the table to ``path``: ``.json`` (records plus the task and normalisation), ``.csv`` or
        ``.npz`` (also the per-perturbation arrays). Written to a temporary file first and moved into place,
        so a failure never leaves a half-written file."""
        path = output_path(path, (".json", ".csv", ".npz"))
        suffix = path.suffix.lower()
        table = self.table()
        with atomic_open(path, binary=suffix == ".npz", what="output file") as f:
            if suffix == ".json":
                rows = [{k: _plain(v[i]) for k, v in table.items()} for i in range(len(self))]
                meta = {"task": self.task_name, **dataclasses.asdict(self.normalization or _no_norm())}
                json.dump({"meta": meta, "grasps": rows}, f, indent=1)
            elif suffix == ".csv":
                writer = csv.writer(f)
                writer.writerow(table)
                writer.writerows(zip(*(v.tolist() for v in table.values()), strict=True))
            else:
                extra = {k: np.asarray(getattr(self, k)) for k in
                         ("forces", "total_force", "work", "squeeze", "resisted", "pose_q_r", "pose_q_f", "pose_q_w")}
                np.savez(f, **table, **extra)


def _plain(x):
    return x.item() if hasattr(x, "item") else x


def _no_norm() -> Normalization:
    return Normalization(float("nan"), float("nan"), float("nan"), float("nan"))


# ---------------------------------------------------------------------------------------------------------
# The compiled step: a chunk of grasps × K perturbations × T poses


def _compliance_at(stiffness_map, points: jax.Array) -> jax.Array:
    return jax.vmap(stiffness_map.compliance_at)(points.reshape(-1, 3)).reshape(points.shape[:-1])


# Two compiled stages, so that changing the task (T), the solver options or the object's mass and stiffness
# recompiles only what depends on them: contacts per perturbed pose, then one solve per pose and task pose.


@jax.jit
def _perturbed(grasps: Grasp, tangents) -> Grasp:
    """Grasps ``(G,)`` under tangents ``(K, 6)``, flattened to ``(G·K,)`` (grasp-major)."""
    G, K = grasps.width.shape[0], tangents.shape[0]
    perturbed = jax.vmap(lambda g: jax.vmap(g.perturbed)(tangents))(grasps)  # (G, K)
    return jax.tree.map(lambda x: x.reshape((G * K,) + x.shape[2:]), perturbed)


@partial(jax.jit, static_argnames=("gripper", "mesh"), compiler_options=CPU_COMPILER_OPTIONS)
def _contacts(geometry, twists, stiffness_map, grasps: Grasp, flat: Grasp, friction, hits=None, nominal_hits=None,
              *, gripper: ParallelJawGripper, mesh=None):
    """Patches and limit surfaces of the perturbed grasps ``flat`` ``(G·K,)`` (`_perturbed`), ``(G·K, 2)``, the
    compliance at their centres of pressure, and the nominal grasps' ``(G,)`` contacts and stiffness; ``hits``
    and ``nominal_hits`` from `contact.grasp_hits` where the host finds them (else ``None``). With a ``mesh``
    (`chunking.row_mesh`) each device computes its own rows' contacts on its own: the friction stage groups a
    batch's patches by size (`friction.batch_friction_wrenches`), which partitioned as one global program
    would exchange data between the devices."""
    local = per_device(partial(_local_contacts, gripper=gripper), mesh,
                       split=(False, False, False, True, True, False, True, True))
    return local(geometry, twists, stiffness_map, grasps, flat, friction, hits, nominal_hits)


def _local_contacts(geometry, twists, stiffness_map, grasps, flat, friction, hits, nominal_hits, *, gripper):
    patches = jax.vmap(lambda g, h: grasp_patches(geometry, gripper, g, h))(flat, hits)
    surfaces = batch_limit_surfaces(patches, twists, friction)
    # The nominal pose is not among the perturbations: its patches alone (no friction fit) give the contacts.
    nominal = jax.vmap(lambda g, h: grasp_patches(geometry, gripper, g, h).center_of_pressure)(
        grasps, nominal_hits)  # (G, 2, 3)
    return dict(patches=patches, surfaces=surfaces, compliance=_compliance_at(stiffness_map, surfaces.center),
                separation=safe_norm(surfaces.center[:, 0] - surfaces.center[:, 1]), contact_points=nominal,
                contact_stiffness=jax.vmap(jax.vmap(stiffness_map.stiffness_at))(nominal))


def _host_hits(geometry, gripper, flat: Grasp, nominal: Grasp):
    """`contact.grasp_hits` of the perturbed and the nominal grasps of a chunk, in one host call."""
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), flat, nominal)
    hits = grasp_hits(geometry, gripper, both)
    split = flat.width.shape[0]
    return jax.tree.map(lambda x: x[:split], hits), jax.tree.map(lambda x: x[split:], hits)


def _solve_in_two_passes(problems, options: SolverOptions, compliance=None, epsilon=None):
    """`solver.solve_problems`: the flat batch solved with its method's second pass or second tries."""
    return solve_problems(problems, options, compliance=compliance, epsilon=epsilon)


def _verdict(result):
    """`solver.SolverResult.held`: the trusted verdict."""
    return result.held


@jax.jit
def _outcomes(result, compliance, separation, epsilon, work_result=None, least_force=None):
    """Forces, work, squeeze fractions and verdicts ``(G·K, T, …)`` from the flat results, the compliance
    ``(G·K, 2)`` and the jaws' separation ``(G·K,)``; the work is that of the minimal forces (the paper), or of
    ``work_result`` (`solve_min_work`) when given, each jaw's force raised to ``least_force`` (N) where given
    (`metrics.applied_forces`)."""
    def per_pair(tree):
        return jax.tree.map(lambda x: x.reshape((compliance.shape[0], -1) + x.shape[1:]), tree)

    result = per_pair(result)
    work_forces = result.forces if work_result is None else per_pair(work_result).forces
    if least_force is not None:
        work_forces = applied_forces(work_forces, least_force)
    work_done = work(work_forces, compliance[:, None, :], epsilon)
    return dict(forces=result.forces, total_force=result.total_force, work=work_done,
                squeeze=squeeze_fraction(work_done, work_forces, separation[:, None]),
                resisted=_verdict(result), solver_result=result.result)


@partial(jax.jit, static_argnames=("norm",))
def chunk_qualities(total_force, work_done, resisted, squeeze, *, norm: Normalization) -> Qualities:
    """`metrics.grasp_qualities` of every grasp of a batch, from its ``(G, K, T)`` outcomes (``squeeze``: the
    squeeze fractions, used by ``norm.work_normalization == "squeeze"``)."""
    return jax.vmap(lambda f, w, r, d: grasp_qualities(f, w, r, norm, d))(total_force, work_done, resisted, squeeze)


# ---------------------------------------------------------------------------------------------------------
# Host side: validation, chunking, progress


def score_tasks(obj, grasps: Grasp, tasks: Sequence[Task], *, gripper: ParallelJawGripper | None = None,
                friction: float = 0.5, num_perturbations: int = DEFAULT_PERTURBATIONS,
                translation_std: float = TRANSLATION_STD, rotation_std: float = ROTATION_STD, seed: int = 0,
                num_twists: int = 128, solver_options: SolverOptions | None = None,
                epsilon: float = DEFAULT_EPSILON, acquisition_force: float = ACQUISITION_FORCE, dtype=None,
                chunk_size: int = 1024, progress: bool | None = None, exact_work: bool = False,
                work_forces: str = "minimal", work_normalization: str = "max_work",
                devices=None) -> dict[str, Scores]:
    """`score` for several tasks at once: the perturbed contacts are computed once and shared by all task
    poses (identical poses are solved once). Returns ``{task.name: Scores}`` in the order given (names must
    differ)."""
    tasks = list(tasks)
    if not tasks or not all(isinstance(t, Task) for t in tasks):
        raise JaxworkError("Give at least one jaxwork Task to score.")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise JaxworkError(f"Task names must differ, got {names}.")
    if not (np.isfinite(friction) and friction > 0):
        raise JaxworkError(f"The friction coefficient must be positive, got {friction}.")
    if num_perturbations < 0:
        raise JaxworkError(f"num_perturbations must be non-negative, got {num_perturbations}.")
    if chunk_size < 1:
        raise JaxworkError(f"chunk_size must be positive, got {chunk_size}.")
    applied = check_work_forces(work_forces) == "applied"
    gripper = gripper or ParallelJawGripper()
    options = solver_options or SolverOptions()
    grasps = as_grasp_batch(grasps, dtype)
    dtype = grasps.width.dtype
    n = grasps.width.shape[0]

    norm = Normalization.for_object(np.asarray(obj.stiffness.stiffness), gripper.max_force, 2, epsilon,
                                    acquisition_force)
    if check_work_normalization(work_normalization) == "squeeze":
        norm = norm.with_squeeze()
    if num_perturbations == 0:
        tangents = jnp.zeros((1, 6), dtype)
    else:
        # Drawn in float32 whatever the dtype, so float32 and float64 runs meet the same perturbations.
        tangents = sample_perturbations(jax.random.key(seed), num_perturbations, translation_std, rotation_std,
                                        jnp.float32).astype(dtype)
    K = tangents.shape[0]
    # Tasks often share poses (lifting is the first pose of lifting-and-rotating): solve each wrench once.
    wanted = np.concatenate([t.disturbances(obj.mass) for t in tasks])
    unique, pose_index = np.unique(wanted, axis=0, return_inverse=True)
    disturbances = jnp.asarray(unique, dtype)
    geometry = baked_geometry(obj, gripper).astype(dtype)
    # The compiled step gets the host's hits, not its Embree scene: a static field that compares by identity,
    # which made every new object (even of the same mesh) compile the contacts again (~9 s each, measured).
    device_geometry = dataclasses.replace(geometry, host_scene=None) if geometry.uses_host else geometry
    twists = sample_screw_twists(num_twists, dtype=dtype)
    stiffness_map = jax.tree.map(lambda x: jnp.asarray(x, dtype), obj.stiffness)
    com = jnp.asarray(obj.center_of_mass, dtype)
    mu = jnp.asarray(friction, dtype)
    max_force, epsilon_ = jnp.asarray(gripper.max_force, dtype), jnp.asarray(epsilon, dtype)
    least_force = jnp.asarray(gripper.min_force, dtype) if applied else None

    pose_index = np.ravel(pose_index)
    task_poses = np.split(pose_index, np.cumsum([t.num_poses for t in tasks])[:-1])  # each task's columns
    # Equal chunks of at most chunk_size grasp-perturbations, rounded up to a multiple of 16 grasps (so that
    # nearby batch sizes share a compiled shape) and of the device count (each device takes an equal block of a
    # chunk's grasps), without wasting most of a last, padded chunk.
    devices = row_devices(devices)
    mesh = row_mesh(devices)
    share = len(devices)
    most = max(share, chunk_size // K // share * share)
    per_chunk = -(-n // -(-n // most))
    per_chunk = min(most, -(-per_chunk // math.lcm(16, share)) * math.lcm(16, share))
    outs = []
    starts = range(0, n, per_chunk)
    bar = tqdm(starts, desc=f"scoring {n} grasps × {K} perturbations", unit="chunk", delay=2.0,
               disable=(progress is False) or (progress is None and len(starts) == 1 and n * K < 4096),
               leave=False)
    # Chunks are cut on the host: slicing a device array at each new offset dispatches (and first compiles) a
    # program of its own.
    host_grasps = jax.tree.map(np.asarray, grasps)

    def prepare(start):
        # Padded with copies of the last grasp, so that every chunk has one compiled shape.
        part = pad_rows(jax.tree.map(lambda x: x[start:start + per_chunk], host_grasps), per_chunk)
        part = shard_rows(part, devices)
        flat = _perturbed(part, tangents)
        # The host's share (which triangles the pads meet) outside the compiled step, which the persistent
        # compilation cache can then keep; the next chunk's while this one's compiled steps run.
        hits, nominal_hits = _host_hits(geometry, gripper, flat, part) if geometry.uses_host else (None, None)
        hits, nominal_hits = shard_rows((hits, nominal_hits), devices)
        return start, part, flat, hits, nominal_hits

    for start, part, flat, hits, nominal_hits in prefetched(prepare, bar):
        short = per_chunk - min(per_chunk, n - start)
        contacts = _contacts(device_geometry, twists, stiffness_map, part, flat, mu, hits, nominal_hits,
                             gripper=gripper, mesh=mesh)
        problems = problem_batch(contacts["patches"], contacts["surfaces"], disturbances, com, max_force)
        work_result = None
        if exact_work:  # the convex minimal-work problem itself, per contact pair and task pose
            flat_compliance = jnp.repeat(contacts["compliance"], disturbances.shape[0], axis=0)
            work_result = _solve_in_two_passes(problems, options, flat_compliance, epsilon_)
        out = _outcomes(_solve_in_two_passes(problems, options), contacts["compliance"], contacts["separation"],
                        epsilon_, work_result, least_force)
        keep = per_chunk - short
        out = {k: v.reshape((per_chunk, K) + v.shape[1:]) for k, v in out.items()}
        # Each task's qualities per chunk, in the chunk's compiled shape (not once over all n, which would
        # compile a program per batch size).
        qualities = {task.name: chunk_qualities(*(out[k][:, :, poses] for k in OUTCOMES), norm=norm)
                     for task, poses in zip(tasks, task_poses, strict=True)}
        out = {k: np.asarray(v)[:keep] for k, v in out.items()}
        out.update({k: np.asarray(contacts[k])[:keep] for k in ("contact_points", "contact_stiffness")})
        out["qualities"] = jax.tree.map(lambda x, keep=keep: np.asarray(x)[:keep], qualities)
        outs.append(out)
    bar.close()
    merged = jax.tree.map(lambda *xs: np.concatenate(xs), *outs)

    results = {}
    for task, poses in zip(tasks, task_poses, strict=True):
        def pick(x, poses=poses):
            return jnp.asarray(x[:, :, poses])

        total, work_done, resisted, squeeze = (pick(merged[k]) for k in OUTCOMES)
        q: Qualities = jax.tree.map(jnp.asarray, merged["qualities"][task.name])
        results[task.name] = Scores(
            grasps=grasps, q_r=q.q_r, q_f=q.q_f, q_w=q.q_w, pose_q_r=q.pose_q_r, pose_q_f=q.pose_q_f,
            pose_q_w=q.pose_q_w, resisted_fraction=q.resisted_fraction, expected_force=q.expected_force,
            expected_work=q.expected_work, contact_points=jnp.asarray(merged["contact_points"]),
            contact_stiffness=jnp.asarray(merged["contact_stiffness"]), forces=pick(merged["forces"]),
            total_force=total, work=work_done, squeeze=squeeze, resisted=resisted,
            solver_result=pick(merged["solver_result"]),
            task_name=task.name, normalization=norm)
    return results


def score(obj, grasps: Grasp, task: Task | str = "lift", **kwargs) -> Scores:
    """Score ``grasps`` (a batched `Grasp`, ``(n,)``) on ``obj`` (an `objects.ObjectModel`) for ``task``.

    Each grasp is perturbed by the same ``num_perturbations`` gripper-frame twists (default 20, as in the
    paper; Gaussian, `TRANSLATION_STD` m and `ROTATION_STD` rad per axis, drawn from ``seed``);
    ``num_perturbations=0`` scores the nominal poses alone. Per perturbed pose the REACH patches and limit
    surfaces of both jaws (``num_twists`` screw twists, Coulomb ``friction``) feed one minimal-force problem
    per task pose (`solver.solve_min_force` with ``solver_options``, default exact ellipsoid), then the work
    and the qualities of `metrics` (``epsilon``, ``acquisition_force``). The work is that of the minimal-force
    solution, as in the paper; ``exact_work=True`` instead minimises the work itself (`solver.solve_min_work`,
    a second convex solve per problem, never more work), while ``q_f`` stays that of the minimal force.
    ``work_forces="applied"`` takes the work of the forces the jaws apply, each at least the gripper's least
    force ``gripper.min_force`` (`metrics.applied_forces`; the paper's robot squeezed at 20 N whatever the plan),
    for ``work``, ``expected_work`` and ``q_w``; the default ``"minimal"`` is the paper's.
    ``work_normalization="squeeze"`` takes ``q_w = mean_k r_k exp(−δ_k / δ_0)`` over the squeeze fraction ``δ``
    of that work (`metrics.squeeze_fraction`, `metrics.SQUEEZE_SCALE`) instead of the paper's ``1 − W / W_max``
    (the default ``"max_work"``).

    Runs in chunks of about ``chunk_size`` grasp-perturbations (memory is bounded by the chunk, not by
    ``n``), in the grasps' dtype unless ``dtype`` is given (float32 is the fast choice; float64 needs
    ``jax_enable_x64``), with a progress bar when it takes longer than two seconds (``progress=False``
    silences it). ``gripper`` defaults to `ParallelJawGripper()`. Each chunk's grasps are split evenly over
    ``devices`` (default: every local device, `chunking.row_devices`; on CPU one per core after
    `runtime.use_cpu_cores`), with the same per-grasp results as on one device.

    Returns:
        `Scores`: per grasp ``q_r``, ``q_f``, ``q_w``, the stiffness at the nominal contacts, and per
        perturbation the forces, work and resisted flags. ``scores.table()`` gives columns for a table.
    """
    task = Task.named(task) if isinstance(task, str) else task
    return score_tasks(obj, grasps, [task], **kwargs)[task.name]
