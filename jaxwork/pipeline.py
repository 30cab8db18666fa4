"""The pipeline, once: a set-up built per object, gripper, task poses and quality, and the chain

    perturbed(grasps, tangents) → contacts(setup, grasps) → problems(setup, contacts) → [solver]
        → outcomes(setup, contacts, result) → qualities(setup, outcomes)

that scoring, refinement, search, batch and evaluation all run (MuJoCo MJX's ``forward(m, d)`` is the model:
the settings live on the set-up, the stages are a short chain). Every stage is batched, jittable and
differentiable; `scoring` loops it over chunks of grasps on the host, `refinement` differentiates it with
respect to a twist at each grasp.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from ._numerics import safe_norm
from .chunking import bucket, map_in_chunks
from .contact import ContactPatch, MeshGeometry, baked_geometry, grasp_patches
from .errors import JaxworkError
from .friction import DEFAULT_FRICTION, ScrewTwists, sample_screw_twists
from .gripper import ROTATION_STD, TRANSLATION_STD, Grasp, ParallelJawGripper, sample_perturbations
from .limit_surface import LimitSurface, batch_limit_surfaces, grasp_limit_surfaces
from .mesh_geometry import host_hits_by_default
from .metrics import (
    ACQUISITION_FORCE,
    DEFAULT_EPSILON,
    Normalization,
    Qualities,
    QualitySpec,
    grasp_qualities,
    squeeze_fraction,
    work,
)
from .runtime import CPU_COMPILER_OPTIONS
from .sampling import perturbed_poses, sample_antipodal_grasps
from .solver import GraspProblem, SolverOptions, SolverResult, grasp_problem, problem_batch
from .stiffness import StiffnessMap
from .tasks import GRAVITY


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Setup:
    """What every stage needs besides the grasps, for one object, gripper, set of task poses and quality (a
    pytree of arrays; the gripper, quality and solver options are static). Shapes for ``K`` perturbations and
    ``T`` task poses.

    Attributes:
        geometry: the object's baked `contact.MeshGeometry` (without its host scene: hits come as data).
        twists: the screw twists of the limit-surface fits, `friction.ScrewTwists`.
        stiffness_map: the object's `stiffness.StiffnessMap`.
        tangents: the gripper-frame perturbation twists, ``(K, 6)``.
        disturbances: the task poses' wrenches about the centre of mass, ``(T, 6)``.
        center_of_mass: ``(3,)``.
        friction: Coulomb ``μ``, ``()``.
        max_force: ``F_max`` per jaw (N), ``()``.
        least_force: the gripper's least force per jaw (N), ``()``, for the applied forces' work.
        epsilon: ``ε`` of the work (m), ``()``.
        norm: the `metrics.Normalization` (``F_max`` of all jaws, ``W_max``), as arrays.
        gripper: the `gripper.ParallelJawGripper` (static).
        quality: the `metrics.QualitySpec` of ``q_w`` (static).
        solver_options: the `solver.SolverOptions` (static).
    """

    geometry: MeshGeometry
    twists: ScrewTwists
    stiffness_map: StiffnessMap
    tangents: jax.Array
    disturbances: jax.Array
    center_of_mass: jax.Array
    friction: jax.Array
    max_force: jax.Array
    least_force: jax.Array
    epsilon: jax.Array
    norm: Normalization
    gripper: ParallelJawGripper = dataclasses.field(metadata=dict(static=True))
    quality: QualitySpec = dataclasses.field(default=QualitySpec(), metadata=dict(static=True))
    solver_options: SolverOptions = dataclasses.field(default=SolverOptions(), metadata=dict(static=True))

    @property
    def dtype(self):
        return self.tangents.dtype

    @property
    def num_poses(self) -> int:
        return self.disturbances.shape[0]


def check_friction(friction) -> float:
    """``friction`` as a float if it is a positive finite Coulomb coefficient, else a one-sentence error."""
    if not (np.isfinite(friction) and friction > 0):
        raise JaxworkError(f"The friction coefficient must be positive, got {friction}.")
    return float(friction)


def build_setup(obj, disturbances, tangents, *, gripper: ParallelJawGripper | None = None,
                friction: float = DEFAULT_FRICTION, num_twists: int = 128, quality: QualitySpec | None = None,
                solver_options: SolverOptions | None = None, epsilon: float = DEFAULT_EPSILON,
                acquisition_force: float = ACQUISITION_FORCE, dtype=jnp.float32, hits_as_data: bool = True,
                buckets: bool = False) -> Setup:
    """The `Setup` of ``obj`` (an `objects.ObjectModel`) for the task wrenches ``disturbances`` ``(T, 6)`` and the
    perturbation twists ``tangents`` ``(K, 6)``, in ``dtype`` (host side, once per object and settings).
    ``hits_as_data``: the caller computes the host's pad hits itself (`contact.grasp_hits`) and passes them to
    `contacts` (scoring); ``False`` keeps the host scene, whose hits the compiled stage then asks the host for
    (refinement, whose poses are only known inside its step). ``buckets``: the object's shapes (the baked
    mesh's groups, the stiffness map's locations, the raster's gather budgets) padded up to `bucket_shapes`'
    sizes, so that a run over many objects compiles a bounded number of programs; the values stay the
    object's own (`mesh_geometry.MeshGeometry.padded`, `stiffness.StiffnessMap.padded`)."""
    gripper = gripper or ParallelJawGripper()
    quality = quality or QualitySpec()
    if not isinstance(quality, QualitySpec):
        raise JaxworkError(f"quality must be a jaxwork QualitySpec, got {type(quality).__name__}.")
    friction = check_friction(friction)
    norm = Normalization.for_object(np.asarray(obj.stiffness.stiffness), gripper.max_force, 2, epsilon,
                                    acquisition_force)
    geometry = baked_geometry(obj, gripper, calibrate=not host_hits_by_default()).astype(dtype)
    # The compiled stages get the host's hits, not its Embree scene: a static field that compares by identity,
    # which made every new object (even of the same mesh) compile the contacts again.
    if hits_as_data and geometry.uses_host:
        # The compiled stages read only the triangles the host's hits name: the raster's budgets (static fields
        # that differ from mesh to mesh) are not used, and set alike so that they do not split the programs.
        geometry = dataclasses.replace(geometry, host_scene=None, max_groups=1, max_clusters=1, candidates=1)
    stiffness_map = obj.stiffness
    if buckets:
        geometry, stiffness_map = bucket_shapes(geometry, stiffness_map)

    def array(x):
        return jnp.asarray(x, dtype)

    return Setup(geometry=geometry, twists=sample_screw_twists(num_twists, dtype=dtype),
                 stiffness_map=jax.tree.map(array, stiffness_map), tangents=array(tangents),
                 disturbances=array(disturbances), center_of_mass=array(obj.center_of_mass), friction=array(friction),
                 max_force=array(gripper.max_force), least_force=array(gripper.min_force), epsilon=array(epsilon),
                 norm=norm.astype(dtype), gripper=gripper, quality=quality,
                 solver_options=solver_options or SolverOptions())


LEAST_STIFFNESS_POINTS = 8
"""The smallest stiffness-map size `bucket_shapes` pads to (a uniform map has one location)."""


def bucket_shapes(geometry: MeshGeometry, stiffness_map: StiffnessMap) -> tuple[MeshGeometry, StiffnessMap]:
    """``geometry`` and ``stiffness_map`` with every object-dependent size rounded up to `chunking.bucket`'s
    sizes (``2^k`` or ``3 · 2^k``): the baked mesh's groups (and so its clusters and triangles), the raster's
    gather budgets ``K_g`` and ``K``, and the map's locations (at least `LEAST_STIFFNESS_POINTS`). Padding
    changes no value (`MeshGeometry.padded`, `StiffnessMap.padded`)."""
    num_groups = geometry.group_centers.shape[0]
    geometry = geometry.padded(bucket(num_groups), max_groups=bucket(geometry.max_groups),
                               max_clusters=bucket(geometry.max_clusters))
    return geometry, stiffness_map.padded(bucket(len(stiffness_map), LEAST_STIFFNESS_POINTS))


def perturbation_tangents(key, num_perturbations: int, translation_std: float = TRANSLATION_STD,
                          rotation_std: float = ROTATION_STD, dtype=jnp.float32) -> jax.Array:
    """``K`` gripper-frame perturbation twists ``(K, 6)`` drawn from ``key`` (`gripper.sample_perturbations`), in
    float32 whatever the dtype so that float32 and float64 runs meet the same perturbations; ``K = 0`` gives
    the nominal pose alone, one zero twist."""
    if num_perturbations < 0:
        raise JaxworkError(f"num_perturbations must be non-negative, got {num_perturbations}.")
    if num_perturbations == 0:
        return jnp.zeros((1, 6), dtype)
    return sample_perturbations(key, num_perturbations, translation_std, rotation_std, jnp.float32).astype(dtype)


# ---------------------------------------------------------------------------------------------------------
# The chain


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Contacts:
    """Both jaws' contacts of ``B`` grasps (a pytree).

    Attributes:
        patches: REACH patches, `contact.ContactPatch` ``(B, 2)``.
        surfaces: their limit surfaces, `limit_surface.LimitSurface` ``(B, 2)``.
        compliance: ``1 / s`` at each centre of pressure (m/N), ``(B, 2)``.
        separation: distance between the two centres of pressure (m), ``(B,)``.
    """

    patches: ContactPatch
    surfaces: LimitSurface
    compliance: jax.Array
    separation: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Outcomes:
    """What the solver's answers mean for ``B`` contact pairs at ``T`` task poses (a pytree).

    Attributes:
        forces: minimal jaw forces (N), ``(B, T, 2)``.
        total_force: their sum (N), ``(B, T)``.
        work: ``W`` (J) of the forces ``setup.quality`` names, ``(B, T)``.
        squeeze: the squeeze fraction of that work (`metrics.squeeze_fraction`), ``(B, T)``.
        resisted: the disturbance is held, on a verdict the solver trusts (`solver.SolverResult`), ``(B, T)``.
        slack_fraction: the unbalanced part of the disturbance, ``(B, T)``.
        solver_result: the solver's result code, ``(B, T)``.
    """

    forces: jax.Array
    total_force: jax.Array
    work: jax.Array
    squeeze: jax.Array
    resisted: jax.Array
    slack_fraction: jax.Array
    solver_result: jax.Array

    def per_grasp(self, num_perturbations: int) -> Outcomes:
        """The same with the rows ``(G·K,)`` split into grasps and perturbations, ``(G, K, …)``."""
        return jax.tree.map(lambda x: x.reshape((-1, num_perturbations) + x.shape[1:]), self)


def perturbed(grasps: Grasp, tangents: jax.Array) -> Grasp:
    """Grasps ``(G,)`` under the gripper-frame twists ``tangents`` ``(K, 6)``, flat ``(G·K,)`` (grasp-major)."""
    G, K = grasps.width.shape[0], tangents.shape[0]
    moved = jax.vmap(lambda g: jax.vmap(g.perturbed)(tangents))(grasps)  # (G, K)
    return jax.tree.map(lambda x: x.reshape((G * K,) + x.shape[2:]), moved)


def contacts(setup: Setup, grasps: Grasp, hits=None) -> Contacts:
    """Patches, limit surfaces, compliance and separation of a flat batch of grasps ``(B,)``; ``hits`` from
    `contact.grasp_hits` where the host finds them. For a whole batch under ``jit`` (the friction stage groups
    the batch's patches by size, `limit_surface.batch_limit_surfaces`)."""
    return with_compliance(setup.stiffness_map, contact_geometry(setup, grasps, hits))


def contact_geometry(setup: Setup, grasps: Grasp, hits=None) -> Contacts:
    """`contacts` without the stiffness map: its ``compliance`` is a placeholder (zeros) that `with_compliance`
    fills in (scoring compiles the two apart, so that the contact program does not depend on the map's size)."""
    patches = jax.vmap(lambda g, h: grasp_patches(setup.geometry, setup.gripper, g, h))(grasps, hits)
    surfaces = batch_limit_surfaces(patches, setup.twists, setup.friction)
    centers = surfaces.center
    return Contacts(patches=patches, surfaces=surfaces, compliance=jnp.zeros(centers.shape[:2], centers.dtype),
                    separation=safe_norm(centers[:, 0] - centers[:, 1]))


def with_compliance(stiffness_map: StiffnessMap, contacts: Contacts) -> Contacts:
    """``contacts`` with the compliance ``1 / s`` of ``stiffness_map`` at each centre of pressure."""
    compliance = jax.vmap(jax.vmap(stiffness_map.compliance_at))(contacts.surfaces.center)
    return dataclasses.replace(contacts, compliance=compliance)


def problems(setup: Setup, contacts: Contacts):
    """One `solver.GraspProblem` per contact pair and task pose, flat ``(B·T,)``, the poses varying fastest."""
    def one(patch, surface, t):
        return grasp_problem(patch, surface, setup.center_of_mass, t, setup.max_force)

    batch = jax.vmap(lambda p, s: jax.vmap(lambda t: one(p, s, t))(setup.disturbances))(contacts.patches,
                                                                                         contacts.surfaces)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), batch)


def problem_compliance(setup: Setup, contacts: Contacts) -> jax.Array:
    """Each problem's compliance ``(B·T, 2)``, in `problems`' order (for `solver.solve_min_work`)."""
    return jnp.repeat(contacts.compliance, setup.num_poses, axis=0)


def outcomes(setup: Setup, contacts: Contacts, result: SolverResult, work_result: SolverResult | None = None
             ) -> Outcomes:
    """The `Outcomes` of the flat results ``(B·T,)`` of `problems`: the forces and verdicts of ``result`` (the
    minimal force), the work of ``work_result``'s forces where given (the exact minimal work), else of
    ``result``'s, raised to the gripper's least force where ``setup.quality`` asks for the applied forces."""
    def per_pair(tree):
        return jax.tree.map(lambda x: x.reshape((contacts.separation.shape[0], -1) + x.shape[1:]), tree)

    result = per_pair(result)
    forces = result.forces if work_result is None else per_pair(work_result).forces
    forces = setup.quality.work_forces(forces, setup.least_force)
    work_done = work(forces, contacts.compliance[:, None, :], setup.epsilon)
    return Outcomes(forces=result.forces, total_force=result.total_force, work=work_done,
                    squeeze=squeeze_fraction(work_done, forces, contacts.separation[:, None]),
                    resisted=result.held, slack_fraction=result.slack_fraction, solver_result=result.result)


def qualities(setup: Setup, outcomes: Outcomes, poses=None) -> Qualities:
    """`metrics.grasp_qualities` of every grasp from its outcomes ``(G, K, T)`` (``poses``: the task poses to
    take, an index array into ``T``, default all)."""
    pick = (lambda x: x) if poses is None else (lambda x: x[:, :, poses])
    return jax.vmap(lambda f, w, r, d: grasp_qualities(f, w, r, setup.norm, d, setup.quality))(
        pick(outcomes.total_force), pick(outcomes.work), pick(outcomes.resisted), pick(outcomes.squeeze))


# ---------------------------------------------------------------------------------------------------------
# Problems of sampled grasps, for the solver's tests and benchmarks


@partial(jax.jit, static_argnames=("gripper",), compiler_options=CPU_COMPILER_OPTIONS)
def _limit_surfaces(geometry, twists, grasps: Grasp, friction, *, gripper: ParallelJawGripper):
    """Both jaws' patches and limit surfaces of a batch of grasps; one compiled program per shape and gripper
    (geometry, twists and friction are arguments, not constants baked into it)."""
    return jax.vmap(lambda g: grasp_limit_surfaces(geometry, gripper, g, twists, friction))(grasps)


def sample_grasp_problems(obj, num_grasps: int, perturbations: int = 4, gravity_directions=((0.0, 0.0, -1.0),),
                          gripper: ParallelJawGripper | None = None, friction: float = DEFAULT_FRICTION,
                          num_twists: int = 128, seed: int = 0, dtype=jnp.float64, chunk: int = 1000) -> GraspProblem:
    """Minimal-force problems of perturbed antipodal grasps on ``obj`` (an `objects.ObjectModel`).

    `sample_antipodal_grasps` draws up to ``num_grasps`` grasps (``seed``); each gets ``perturbations``
    pose perturbations (`perturbed_poses`, seed ``seed + 1``); the JAX chain (`limit_surface.
    grasp_limit_surfaces` with ``num_twists`` screw twists) gives both jaws' patches and limit surfaces, in
    host-loop chunks of ``chunk`` poses (the last one padded, so one compiled shape); each pose then gets one
    problem per gravity direction, with disturbance ``(m g ĝ, 0, 0, 0)`` (``g`` = `tasks.GRAVITY`; gravity
    acts at the centre of mass, so no torque about it) and ``F_max = gripper.max_force``.

    Returns a `solver.GraspProblem` with leading axis ``n · perturbations · G`` (``G`` gravity directions),
    row ``(i · perturbations + k) · G + j`` for grasp ``i``, perturbation ``k``, direction ``j``; ``n ≤
    num_grasps`` is the number of grasps the sampler found (it warns when short). The default float64
    needs ``jax_enable_x64``.
    """
    if num_grasps < 1:
        raise JaxworkError(f"num_grasps must be at least 1, got {num_grasps}.")
    gravity = np.asarray(gravity_directions, dtype=np.float64).reshape(-1, 3)
    norms = np.linalg.norm(gravity, axis=1)
    if len(gravity) == 0 or np.any(norms == 0):
        raise JaxworkError(f"Gravity directions must be nonzero 3-vectors, got {gravity_directions!r}.")
    gripper = gripper or ParallelJawGripper()

    nominal, widths, _ = sample_antipodal_grasps(obj.mesh, num_grasps, gripper, friction, seed)
    poses, widths = perturbed_poses(nominal, perturbations, seed=seed + 1, widths=widths)
    grasps = Grasp(jaxlie.SE3.from_matrix(jnp.asarray(poses, dtype)), jnp.asarray(widths, dtype))
    geometry = baked_geometry(obj, gripper).astype(dtype)
    twists = sample_screw_twists(num_twists, dtype=dtype)
    mu = jnp.asarray(friction, dtype)
    patches, surfaces = map_in_chunks(lambda part: _limit_surfaces(geometry, twists, part, mu, gripper=gripper),
                                      grasps, len(poses), chunk, pad_single=True)

    weights = obj.mass * GRAVITY * gravity / norms[:, None]  # (G, 3)
    disturbances = jnp.asarray(np.concatenate([weights, np.zeros_like(weights)], axis=1), dtype)  # (G, 6)
    return problem_batch(patches, surfaces, disturbances, jnp.asarray(obj.center_of_mass, dtype),
                         jnp.asarray(gripper.max_force, dtype))
