"""Batched scoring: N grasps × K pose perturbations × T task poses → q_r, q_f, q_w (the paper's "Simulation results").

One compiled step takes a chunk of grasps, perturbs each by the same ``K`` gripper-frame twists (fair
rankings: every grasp meets the same noise), computes both jaws' contact patches and limit surfaces once per
perturbed pose, solves the minimal-force problem for every task pose (the poses share that contact work),
and reduces to per-grasp qualities on the device. The host loops over chunks, so memory stays bounded
whatever ``N`` is, and shows a progress bar on runs longer than a couple of seconds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import threading
import time
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from . import pipeline
from .chunking import bucket, pad_rows, per_device, prefetched, row_devices, row_mesh, shard_rows
from .contact import baked_geometry, grasp_hits, grasp_patches
from .errors import JaxworkError
from .friction import DEFAULT_FRICTION
from .gripper import (
    DEFAULT_PERTURBATIONS,
    ROTATION_STD,
    TRANSLATION_STD,
    Grasp,
    ParallelJawGripper,
    as_grasp_batch,
)
from .io import write_table
from .mesh_geometry import host_hits_by_default
from .metrics import ACQUISITION_FORCE, DEFAULT_EPSILON, Normalization, Qualities, QualitySpec, grasp_qualities
from .runtime import CPU_COMPILER_OPTIONS
from .solver import SolverOptions, solve_problems
from .tasks import Task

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
        quality: the `metrics.QualitySpec` of ``q_w``.
        gripper: the `gripper.ParallelJawGripper` scored with (its fields go into `save`'s metadata).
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
    quality: QualitySpec = dataclasses.field(default=QualitySpec(), metadata=dict(static=True))
    gripper: ParallelJawGripper | None = dataclasses.field(default=None, metadata=dict(static=True))

    def __len__(self) -> int:
        return int(self.q_w.shape[0])

    def with_quality(self, spec: QualitySpec) -> Scores:
        """These scores with ``q_w`` (and its per-pose values) recomputed as ``spec`` says, from the stored
        outcomes: for a ``spec`` over the same forces (the work is that of ``self.quality.forces``), e.g. the
        squeeze normalisation of an applied-forces scoring."""
        if (spec.forces, spec.exact) != (self.quality.forces, self.quality.exact):
            raise JaxworkError(f"These scores hold the work of the {self.quality.forces} forces; score again for "
                               f"{spec.name}.")
        q = chunk_qualities(self.total_force, self.work, self.resisted, self.squeeze,
                            self.normalization.astype(self.work.dtype), spec=spec)
        return dataclasses.replace(self, q_w=q.q_w, pose_q_w=q.pose_q_w, quality=spec)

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

    def save(self, path, columns: dict | None = None) -> None:
        """Write the table to ``path`` (`io.write_table`): ``.json`` (records plus the task, normalisation,
        quality spec and gripper), ``.csv`` or ``.npz`` (also the per-perturbation arrays); whole or not at all.
        ``columns`` (each ``(n,)``) are added after the table's own (``refine --out``: the start poses)."""
        meta = {"task": self.task_name, **dataclasses.asdict(self.normalization or _no_norm()),
                "work_forces": self.quality.forces, "work_normalization": self.quality.normalization,
                "exact_work": self.quality.exact, "squeeze_scale": self.quality.squeeze_scale,
                "gripper": (self.gripper or ParallelJawGripper()).describe()}
        extra = {k: np.asarray(getattr(self, k)) for k in
                 ("forces", "total_force", "work", "squeeze", "resisted", "pose_q_r", "pose_q_f", "pose_q_w")}
        write_table(path, {**self.table(), **(columns or {})}, meta, extra)


def _no_norm() -> Normalization:
    return Normalization(float("nan"), float("nan"), float("nan"), float("nan"))


# ---------------------------------------------------------------------------------------------------------
# The compiled stages over a chunk: grasps × K perturbations × T poses (`pipeline`'s chain). Separate programs,
# so that changing the task (T), the solver options or the object's mass and stiffness recompiles only what
# depends on them.

_perturbed = jax.jit(pipeline.perturbed)


@partial(jax.jit, static_argnames=("mesh",), compiler_options=CPU_COMPILER_OPTIONS)
def _contacts(setup: pipeline.Setup, grasps: Grasp, flat: Grasp, hits=None, nominal_hits=None, *, mesh=None):
    """`pipeline.contact_geometry` of the perturbed grasps ``flat`` ``(G·K,)``, and the nominal grasps' ``(G,)``
    centres of pressure (`_stiffness` adds the stiffness map's values). With a ``mesh`` (`chunking.row_mesh`)
    each device computes its own rows' contacts on its own: the friction stage groups a batch's patches by
    size, which partitioned as one global program would exchange data between the devices."""
    local = per_device(_local_contacts, mesh, split=(False, True, True, True, True))
    return local(setup, grasps, flat, hits, nominal_hits)


def _local_contacts(setup, grasps, flat, hits, nominal_hits):
    # The nominal pose is not among the perturbations: its patches alone (no friction fit) give the contacts.
    nominal = jax.vmap(lambda g, h: grasp_patches(setup.geometry, setup.gripper, g, h).center_of_pressure)(
        grasps, nominal_hits)  # (G, 2, 3)
    return pipeline.contact_geometry(setup, flat, hits), nominal


@jax.jit
def _stiffness(stiffness_map, contacts: pipeline.Contacts, nominal):
    """The compliance at the contacts (`pipeline.with_compliance`) and the stiffness at the nominal grasps'
    centres ``(G, 2, 3)``: a program of its own, so that the contact program's code does not depend on the
    stiffness map's size (padded maps then give the same bits, `pipeline.bucket_shapes`)."""
    return pipeline.with_compliance(stiffness_map, contacts), dict(
        contact_points=nominal, contact_stiffness=jax.vmap(jax.vmap(stiffness_map.stiffness_at))(nominal))


_problems = jax.jit(pipeline.problems)
_outcomes = jax.jit(pipeline.outcomes)


@partial(jax.jit, static_argnames=("spec",))
def chunk_qualities(total_force, work_done, resisted, squeeze, norm: Normalization, *, spec: QualitySpec
                    ) -> Qualities:
    """`metrics.grasp_qualities` of every grasp of a batch from its ``(G, K, T)`` outcomes, ``q_w`` as ``spec``
    says (``squeeze``: the squeeze fractions of the work, for the squeeze normalisation)."""
    return jax.vmap(lambda f, w, r, d: grasp_qualities(f, w, r, norm, d, spec))(total_force, work_done, resisted,
                                                                                squeeze)


def _host_hits(geometry, gripper, flat: Grasp, nominal: Grasp):
    """`contact.grasp_hits` of the perturbed and the nominal grasps of a chunk, in one host call."""
    both = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), flat, nominal)
    hits = grasp_hits(geometry, gripper, both).with_front_triangles(geometry)
    split = flat.width.shape[0]
    return jax.tree.map(lambda x: x[:split], hits), jax.tree.map(lambda x: x[split:], hits)


# ---------------------------------------------------------------------------------------------------------
# Host side: validation, chunking, progress


def score_tasks(obj, grasps: Grasp, tasks: Sequence[Task], *, gripper: ParallelJawGripper | None = None,
                friction: float = DEFAULT_FRICTION, num_perturbations: int = DEFAULT_PERTURBATIONS,
                translation_std: float = TRANSLATION_STD, rotation_std: float = ROTATION_STD, seed: int = 0,
                num_twists: int = 128, solver_options: SolverOptions | None = None,
                quality: QualitySpec | None = None, epsilon: float = DEFAULT_EPSILON,
                acquisition_force: float = ACQUISITION_FORCE, dtype=None, chunk_size: int = 1024,
                progress: bool | None = None, devices=None, buckets: bool = False,
                timings: dict | None = None) -> dict[str, Scores]:
    """`score` for several tasks at once: the perturbed contacts are computed once and shared by all task
    poses (identical poses are solved once). Returns ``{task.name: Scores}`` in the order given (names must
    differ).

    ``buckets``: pad the object's shapes and the chunk's grasp count to a few sizes (`pipeline.bucket_shapes`,
    `chunking.bucket`), so that scoring many objects compiles a bounded number of programs; the scores are the
    same. ``timings``: a dict that receives the seconds spent on ``setup`` (the set-up and the baked mesh),
    ``hits`` (the host's pad hits, in a worker thread beside the device's work), ``device`` (the compiled
    steps; with asynchronous dispatch their wait shows under ``transfer``) and ``transfer`` (results back to
    the host), each added to what it holds."""
    clock = _Clock(timings)
    tasks = list(tasks)
    if not tasks or not all(isinstance(t, Task) for t in tasks):
        raise JaxworkError("Give at least one jaxwork Task to score.")
    names = [t.name for t in tasks]
    if len(set(names)) != len(names):
        raise JaxworkError(f"Task names must differ, got {names}.")
    if chunk_size < 1:
        raise JaxworkError(f"chunk_size must be positive, got {chunk_size}.")
    grasps = as_grasp_batch(grasps, dtype)
    dtype = grasps.width.dtype
    n = grasps.width.shape[0]
    tangents = pipeline.perturbation_tangents(jax.random.key(seed), num_perturbations, translation_std, rotation_std,
                                              dtype)
    K = tangents.shape[0]
    # Tasks often share poses (lifting is the first pose of lifting-and-rotating): solve each wrench once.
    wanted = np.concatenate([t.disturbances(obj.mass) for t in tasks])
    unique, pose_index = np.unique(wanted, axis=0, return_inverse=True)
    with clock("setup"):
        setup = pipeline.build_setup(obj, unique, tangents, gripper=gripper, friction=friction,
                                     num_twists=num_twists, quality=quality, solver_options=solver_options,
                                     epsilon=epsilon, acquisition_force=acquisition_force, dtype=dtype,
                                     buckets=buckets)
        gripper, quality = setup.gripper, setup.quality
        geometry = baked_geometry(obj, gripper, calibrate=not host_hits_by_default()).astype(dtype)  # with the
        # host scene, for the hits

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
    step = math.lcm(16, share)
    blocks = -(-per_chunk // step)
    per_chunk = min(most, (bucket(blocks) if buckets else blocks) * step)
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
        flat = _perturbed(part, setup.tangents)
        # The host's share (which triangles the pads meet) outside the compiled step, which the persistent
        # compilation cache can then keep; the next chunk's while this one's compiled steps run.
        with clock("hits"):
            hits, nominal_hits = _host_hits(geometry, gripper, flat, part) if geometry.uses_host else (None, None)
        hits, nominal_hits = shard_rows((hits, nominal_hits), devices)
        return start, part, flat, hits, nominal_hits

    # The stages after the contacts read neither the mesh nor the map: without them, their programs do not
    # depend on the object's shapes.
    rest = dataclasses.replace(setup, geometry=None, stiffness_map=None)
    # With the host's hits (and their triangles) as data the contact program reads no part of the mesh either.
    geometric = dataclasses.replace(setup, stiffness_map=None, geometry=None if geometry.uses_host else setup.geometry)
    for start, part, flat, hits, nominal_hits in prefetched(prepare, bar):
        keep = min(per_chunk, n - start)
        with clock("device"):
            contacts, nominal = _contacts(geometric, part, flat, hits, nominal_hits, mesh=mesh)
            contacts, nominal = _stiffness(setup.stiffness_map, contacts, nominal)
            problems = _problems(rest, contacts)
            work_result = None
            if quality.exact:  # the convex minimal-work problem itself, per contact pair and task pose
                work_result = solve_problems(problems, setup.solver_options,
                                             compliance=pipeline.problem_compliance(rest, contacts),
                                             epsilon=setup.epsilon)
            out = _outcomes(rest, contacts, solve_problems(problems, setup.solver_options), work_result)
            out = out.per_grasp(K)
            # Each task's qualities per chunk, in the chunk's compiled shape (not once over all n, which would
            # compile a program per batch size).
            qualities = {task.name: chunk_qualities(*(getattr(out, k)[:, :, poses] for k in OUTCOMES),
                                                    setup.norm, spec=quality)
                         for task, poses in zip(tasks, task_poses, strict=True)}
        with clock("transfer"):
            outs.append(jax.tree.map(lambda x, keep=keep: np.asarray(x)[:keep], (out, nominal, qualities)))
    bar.close()
    out, nominal, qualities = jax.tree.map(lambda *xs: np.concatenate(xs), *outs)

    norm = Normalization.for_object(np.asarray(obj.stiffness.stiffness), gripper.max_force, 2, epsilon,
                                    acquisition_force)
    # To the device by transfers (`jax.device_put`): jnp.asarray of a numpy array compiles a small program per
    # new shape (jax 0.10's `lax.stage`), one per result field for every grasp count.
    results = {}
    for task, poses in zip(tasks, task_poses, strict=True):
        def pick(x, poses=poses):
            return jax.device_put(x[:, :, poses])

        q: Qualities = jax.tree.map(jax.device_put, qualities[task.name])
        results[task.name] = Scores(
            grasps=grasps, q_r=q.q_r, q_f=q.q_f, q_w=q.q_w, pose_q_r=q.pose_q_r, pose_q_f=q.pose_q_f,
            pose_q_w=q.pose_q_w, resisted_fraction=q.resisted_fraction, expected_force=q.expected_force,
            expected_work=q.expected_work, contact_points=jax.device_put(nominal["contact_points"]),
            contact_stiffness=jax.device_put(nominal["contact_stiffness"]), forces=pick(out.forces),
            total_force=pick(out.total_force), work=pick(out.work), squeeze=pick(out.squeeze),
            resisted=pick(out.resisted), solver_result=pick(out.solver_result),
            task_name=task.name, normalization=norm, quality=quality, gripper=gripper)
    return results


class _Clock:
    """``with clock(stage):`` adds the block's seconds to ``timings[stage]`` (nothing when ``timings`` is None);
    safe to use from the prefetch thread."""

    def __init__(self, timings: dict | None):
        self.timings = timings

    @contextlib.contextmanager
    def __call__(self, stage: str):
        if self.timings is None:
            yield
            return
        start = time.perf_counter()
        try:
            yield
        finally:
            seconds = time.perf_counter() - start
            with _CLOCK_LOCK:
                self.timings[stage] = self.timings.get(stage, 0.0) + seconds


_CLOCK_LOCK = threading.Lock()


def score(obj, grasps: Grasp, task: Task | str = "lift", **kwargs) -> Scores:
    """Score ``grasps`` (a batched `Grasp`, ``(n,)``) on ``obj`` (an `objects.ObjectModel`) for ``task``.

    Each grasp is perturbed by the same ``num_perturbations`` gripper-frame twists (default 20, as in the
    paper; Gaussian, `TRANSLATION_STD` m and `ROTATION_STD` rad per axis, drawn from ``seed``);
    ``num_perturbations=0`` scores the nominal poses alone. Per perturbed pose the REACH patches and limit
    surfaces of both jaws (``num_twists`` screw twists, Coulomb ``friction``) feed one minimal-force problem
    per task pose (`solver.solve_min_force` with ``solver_options``, default exact ellipsoid), then the work
    and the qualities of `metrics` (``epsilon``, ``acquisition_force``). ``quality`` (a `metrics.QualitySpec`,
    default the paper's) says which work ``q_w`` measures and how it is normalised: ``QualitySpec(forces=
    "applied")`` the work of the forces the jaws apply (each at least ``gripper.min_force``; the paper's robot
    squeezed at 20 N whatever the plan), ``normalization="squeeze"`` ``q_w = mean_k r_k exp(−δ_k / δ_0)`` over
    the squeeze fraction ``δ`` (`metrics.squeeze_fraction`), ``exact=True`` the minimal work itself
    (`solver.solve_min_work`, a second convex solve per problem, never more work; ``q_f`` stays that of the
    minimal force). `metrics.QUALITY_VARIANTS` names the usual ones.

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
