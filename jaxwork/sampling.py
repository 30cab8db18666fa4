"""Host-side grasp candidates: antipodal sampling with Dex-Net-style collision checks of the pads and fingers
(`CollisionChecks`, `check_grasps`) and pose perturbations (numpy/trimesh).

Poses follow `gripper.Grasp.from_axis` exactly (checked by the tests): ``x`` the unit closing axis from
contact 1 to contact 2 (jaw 0 closes onto contact 1), ``z`` the approach direction turned by the approach
angle about ``x`` from the reference "down" (object ``−z``, or ``−y`` when the axis is within ~26° of
vertical), ``y = z × x``. Everything here is float64 numpy, whatever JAX's precision setting, except
`sample_grasps` (a JAX `Grasp` batch; `pipeline.sample_grasp_problems` turns such grasps into solver problems).
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from .chunking import bucket
from .contact import INSIDE_REACH
from .errors import JaxworkError
from .friction import DEFAULT_FRICTION
from .gripper import JAW_SIDES, ROTATION_STD, TRANSLATION_STD, Grasp, ParallelJawGripper

_INSET = 1e-5  # m; the exit ray starts this far inside the first contact
_OUTSIDE_TOLERANCE = 5e-4  # m; a contact counts as the first surface from outside within this distance


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    """A unit vector perpendicular to each row of ``v (N, 3)``."""
    helper = np.where(np.abs(v[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return _unit(np.cross(v, helper))


def _tilt_in_cone(axis: np.ndarray, half_angle: float, rng: np.random.Generator) -> np.ndarray:
    """Unit directions uniform (in solid angle) in the cones of ``half_angle`` about the rows of ``axis``."""
    cos_t = rng.uniform(np.cos(half_angle), 1.0, size=len(axis))
    sin_t = np.sqrt(np.maximum(1.0 - cos_t**2, 0.0))
    phi = rng.uniform(0.0, 2 * np.pi, size=len(axis))
    a = _perpendicular(axis)
    b = np.cross(axis, a)
    return (cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b))


def grasp_frames(axes: np.ndarray, approach_angles: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(N, 3, 3)`` (columns ``x, y, z``) of `Grasp.from_axis` for closing axes ``(N, 3)``
    and approach angles ``(N,)`` (rad)."""
    x = _unit(np.asarray(axes, dtype=np.float64))
    angles = np.asarray(approach_angles, dtype=np.float64)
    down = np.array([0.0, 0.0, -1.0])
    alt = np.array([0.0, -1.0, 0.0])
    ref = np.where(np.abs(x @ down)[:, None] > 0.9, alt, down)
    z0 = _unit(ref - np.sum(ref * x, axis=1, keepdims=True) * x)
    z = np.cos(angles)[:, None] * z0 + np.sin(angles)[:, None] * np.cross(x, z0)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def poses_from_contacts(p1: np.ndarray, p2: np.ndarray, approach_angles: np.ndarray,
                        clearance: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """`Grasp.from_contacts` on the host: poses ``(N, 4, 4)`` and widths ``(N,)`` for contacts ``(N, 3)``."""
    p1, p2 = np.asarray(p1, dtype=np.float64), np.asarray(p2, dtype=np.float64)
    poses = np.tile(np.eye(4), (len(p1), 1, 1))
    poses[:, :3, :3] = grasp_frames(p2 - p1, approach_angles)
    poses[:, :3, 3] = 0.5 * (p1 + p2)
    return poses, np.linalg.norm(p2 - p1, axis=1) + 2 * clearance


def _first_hits(mesh: trimesh.Trimesh, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance along each ray to its first hit ``(N,)``; inf where it misses."""
    return _first_hits_facing(mesh, origins, directions)[0]


def _first_hits_facing(mesh: trimesh.Trimesh, origins: np.ndarray,
                       directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along each unit ray ``(N,)`` to its first hit (inf where it misses), and the hit face's
    outward normal · direction ``(N,)`` (< 0: a front face, met from outside; 0 where it misses)."""
    t, facing = np.full(len(origins), np.inf), np.zeros(len(origins))
    if len(origins) == 0:
        return t, facing
    tri, ray, locations = mesh.ray.intersects_id(origins, directions, multiple_hits=False, return_locations=True)
    t[ray] = np.einsum("ij,ij->i", locations - origins[ray], directions[ray])
    facing[ray] = np.einsum("ij,ij->i", mesh.face_normals[tri], directions[ray])
    return t, facing


@dataclasses.dataclass(frozen=True)
class CollisionChecks:
    """Dex-Net-style checks that a parallel-jaw grasp can be reached and closed, at its open width.

    Dex-Net (Mahler et al., RSS 2017) keeps an antipodal grasp only if the open gripper, moved back along
    its approach axis, is collision free; here the gripper is its two pads and fingers, tested with Embree
    ray casts on the mesh (`check_grasps`):

    - *pads outside*: every pad sample of both jaws, at ``±width/2`` along ``x``, starts outside the object
      exactly as `contact.ContactPatch.too_wide` sees it: its first hit along the closing direction within
      the travel ``width/2`` is a front face (normal · direction < 0) or nothing, and its nearest hit behind
      it within `contact.INSIDE_REACH` is not a front face;
    - *both touch*: each jaw has a pad sample that meets the object within the travel or starts inside it
      (`ContactPatch.touches`);
    - *approach free*: the pad and its finger, a box ``pad_width`` wide (along ``y``) and ``finger_thickness``
      deep (outward from the pad face along the closing axis) that runs from the pad's leading edge
      ``z = pad_height/2`` back to ``finger_length`` behind its trailing edge, swept back along ``−z`` by
      ``approach_distance``, meets no surface. Rays along ``−z`` from a grid over the box's cross-section
      (the pad-sample columns and both pad edges across ``y``, the pad face to ``finger_thickness`` in steps
      of at most one pad-sample spacing) must not hit the mesh within ``pad_height + finger_length +
      approach_distance``.

    The palm between the fingers is not modelled.

    Attributes:
        approach_distance: how far back along ``−z`` the gripper comes from (m). Default 0.1.
        finger_length: finger behind the pad along ``−z`` (m). Default ``None``: the gripper's
            (`gripper.ParallelJawGripper.finger_length`).
        finger_thickness: pad plus finger depth behind the pad face along the closing axis (m); 0 checks
            the pad-face plane only. Default ``None``: the gripper's
            (`gripper.ParallelJawGripper.finger_thickness`).
    """

    approach_distance: float = 0.1
    finger_length: float | None = None
    finger_thickness: float | None = None

    def __post_init__(self):
        for name in ("approach_distance", "finger_length", "finger_thickness"):
            value = getattr(self, name)
            if value is None and name != "approach_distance":
                continue
            if not (np.isfinite(value) and value >= 0):
                raise JaxworkError(f"Collision check {name} must be a non-negative finite length, got {value}.")

    def resolved(self, gripper: ParallelJawGripper) -> CollisionChecks:
        """These checks with the finger's length and thickness the gripper's where they are ``None``."""
        return dataclasses.replace(
            self, finger_length=gripper.finger_length if self.finger_length is None else self.finger_length,
            finger_thickness=gripper.finger_thickness if self.finger_thickness is None else self.finger_thickness)


DEFAULT_CHECKS = CollisionChecks()


@dataclasses.dataclass(frozen=True)
class GraspCheck:
    """Outcome of `check_grasps` per grasp, each ``(N,)`` bool (see `CollisionChecks`).

    Attributes:
        pads_outside: no pad sample of either jaw starts inside the object (neither patch is too wide).
        both_touch: each jaw's pad meets the object within its travel.
        approach_free: the pads and fingers sweep in along the approach axis without hitting the mesh.
    """

    pads_outside: np.ndarray
    both_touch: np.ndarray
    approach_free: np.ndarray

    @property
    def passed(self) -> np.ndarray:
        """All three checks pass, ``(N,)``."""
        return self.pads_outside & self.both_touch & self.approach_free


def _jaw_frames(poses: np.ndarray, widths: np.ndarray):
    """Per grasp and jaw: pad centres ``(N, 2, 3)`` at ``±width/2`` along ``x``, outward axes ``side · x``
    ``(N, 2, 3)`` (closing directions are their negatives), and the gripper ``y``, ``z`` axes ``(N, 3)``."""
    x, y, z = poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2]
    sides = np.asarray(JAW_SIDES)[None, :, None]
    outward = sides * x[:, None]
    centres = poses[:, None, :3, 3] + 0.5 * widths[:, None, None] * outward
    return centres, outward, y, z


def check_grasps(mesh: trimesh.Trimesh, gripper: ParallelJawGripper, poses: np.ndarray, widths: np.ndarray,
                 checks: CollisionChecks = DEFAULT_CHECKS) -> GraspCheck:
    """`CollisionChecks` of grasps ``poses: (N, 4, 4)`` (``T_object_gripper``) with openings ``widths: (N,)``
    on ``mesh``, by batched Embree ray casts (host side, float64)."""
    poses, widths = np.asarray(poses, np.float64), np.asarray(widths, np.float64)
    return _check_grasps(mesh, gripper, poses, widths, checks, cascade=False)


def _check_grasps(mesh, gripper, poses, widths, checks, cascade):
    """`check_grasps`; with ``cascade`` each check runs only on grasps that passed the ones before (only
    ``passed`` is then exact), which saves the sampler ray casts."""
    n = len(poses)
    checks = checks.resolved(gripper)
    samples = np.asarray(gripper.pad_samples, dtype=np.float64)[gripper.pad_mask]  # (P', 2): (y, z) on the pad
    num_samples = len(samples)
    centres, outward, y, z = _jaw_frames(poses, widths)

    # Pad samples, both jaws, cast along the closing directions: (N, 2, P) rays.
    origins = (centres[:, :, None] + samples[None, None, :, :1] * y[:, None, None]
               + samples[None, None, :, 1:] * z[:, None, None])
    closing = np.broadcast_to(-outward[:, :, None], origins.shape)
    travel = np.broadcast_to(0.5 * widths[:, None, None], origins.shape[:3])
    t, facing = _first_hits_facing(mesh, origins.reshape(-1, 3), closing.reshape(-1, 3))
    t, facing = t.reshape(n, 2, num_samples), facing.reshape(n, 2, num_samples)
    ahead = t <= travel
    inside = ahead & (facing >= 0)  # a back face first: the sample starts inside the object
    front = ahead & (facing < 0)

    # Looking back up to INSIDE_REACH, the nearest surface must not be a front face (as contact.py).
    todo = np.flatnonzero(~inside.any(axis=(1, 2)) & front.any(axis=2).all(axis=1)) if cascade else np.arange(n)
    t_back, facing_back = _first_hits_facing(mesh, origins[todo].reshape(-1, 3), -closing[todo].reshape(-1, 3))
    # facing_back is normal · (−closing) > 0 for a face that looks back at the pad from behind it.
    inside[todo] |= ((t_back <= INSIDE_REACH) & (facing_back > 0)).reshape(len(todo), 2, num_samples)
    pads_outside = ~inside.any(axis=(1, 2))
    both_touch = np.all(np.any(front | inside, axis=2), axis=1)  # as ContactPatch.touches

    # Approach sweep: rays along −z from the pad's leading edge, over the pad-and-finger cross-section.
    approach_free = np.zeros(n, dtype=bool)
    todo = np.flatnonzero(pads_outside & both_touch) if cascade else np.arange(n)
    half_w = 0.5 * gripper.pad_width
    across = np.unique(np.concatenate([[-half_w, half_w], samples[:, 0]]))  # (A,)
    step = gripper.pad_width / gripper.grid[0]
    layers = int(np.ceil(checks.finger_thickness / step)) + 1 if checks.finger_thickness > 0 else 1
    depths = np.linspace(0.0, checks.finger_thickness, layers)  # (D,) behind the pad face
    sweep = (centres[todo, :, None, None] + depths[None, None, :, None, None] * outward[todo, :, None, None]
             + across[None, None, None, :, None] * y[todo, None, None, None]
             + 0.5 * gripper.pad_height * z[todo, None, None, None])  # (n', 2, D, A, 3)
    back = np.broadcast_to(-z[todo, None, None, None], sweep.shape)
    length = gripper.pad_height + checks.finger_length + checks.approach_distance
    t_sweep = _first_hits(mesh, sweep.reshape(-1, 3), back.reshape(-1, 3))
    approach_free[todo] = ~np.any((t_sweep <= length).reshape(len(todo), 2 * layers * len(across)), axis=1)
    return GraspCheck(pads_outside=pads_outside, both_touch=both_touch, approach_free=approach_free)


def palm_outside(mesh: trimesh.Trimesh, gripper: ParallelJawGripper, poses: np.ndarray, widths: np.ndarray,
                 finger_length: float) -> np.ndarray:
    """Per grasp ``(N,)``: both fingers' bases, ``finger_length`` behind the pads' trailing edges along ``−z``,
    lie outside the convex hull of ``mesh``, so a finger may reach into a container but the hand does not."""
    centres, _, _, z = _jaw_frames(np.asarray(poses, np.float64), np.asarray(widths, np.float64))
    bases = centres - (0.5 * gripper.pad_height + finger_length) * z[:, None]
    return ~mesh.convex_hull.contains(bases.reshape(-1, 3)).reshape(-1, 2).any(axis=1)


def sample_antipodal_grasps(mesh: trimesh.Trimesh, num: int, gripper: ParallelJawGripper | None = None,
                            friction: float = DEFAULT_FRICTION, seed: int = 0, max_attempts_factor: int = 20,
                            clearance: float = 0.005, checks: CollisionChecks | None = DEFAULT_CHECKS,
                            approach_tries: int = 4, pinches: bool = False
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to ``num`` antipodal parallel-jaw grasps on ``mesh`` (host side, deterministic in ``seed``).

    Each attempt samples a surface point ``p1`` (area-uniform) with outward normal ``n1``, a closing axis
    uniform (in solid angle) in the friction cone about ``−n1`` (half-angle ``atan(friction)``) and an
    approach angle uniform in ``[0, 2π)``. A ray from just inside ``p1`` along the axis gives the exit
    points, where it leaves the material (face normal · axis > 0): for a thin shell the first is the wall's
    inner side 0.5 mm away, the next the far wall's outer side; for a convex solid the far side. Candidate
    ``p2`` are the exits that

    - are antipodal: the axis lies in the friction cone at ``p2`` too (angle to ``n2`` ≤ ``atan(friction)``);
    - fit: ``|p2 − p1| + 2 · clearance ≤ gripper.max_opening``;
    - are, like ``p1``, the first surface a pad meets from outside: a ray cast toward the contact from
      ``max_opening`` away along the axis first hits the mesh within 0.5 mm of it (this rejects jaws inside
      a cup, and thin-wall pinches the other jaw cannot reach). With ``pinches`` the ray starts only where
      the jaw's pad does, ``clearance`` away, so a jaw may close from inside a container: a pinch of a thin
      wall with one finger in the cavity (a rim grasp, as ACRONYM's and a person's), which the collision
      checks then keep only where the fingers can come in (from above the rim, for an open cup) and where
      both fingers' bases (``finger_length`` behind the pads' trailing edges) lie outside the object's convex
      hull: the fingers reach in, the hand stays out (`palm_outside`).

    The pose of a candidate is that of `Grasp.from_contacts(p1, p2, angle, clearance)` (jaw 0 on ``p1``).
    With ``checks`` (default `DEFAULT_CHECKS`; None skips them), the whole pads must also start outside the
    object, both must touch it, and pads and fingers must approach without collision (`CollisionChecks`);
    as in Dex-Net, a candidate that fails is retried about its axis at ``approach_tries`` approach angles
    evenly spaced from the drawn one, and the first that passes is kept. Each attempt keeps its nearest
    passing candidate; attempts with none are dropped. Stops after ``num · max_attempts_factor`` attempts and
    warns if fewer than ``num`` were found.

    Returns:
        poses: ``T_object_gripper`` ``(n, 4, 4)``, ``n ≤ num``.
        widths: openings ``(n,)`` (m), contact distance plus twice ``clearance``.
        contacts: ``(n, 2, 3)``: ``p1`` (jaw 0) and ``p2`` (jaw 1) in the object frame.
    """
    gripper = gripper or ParallelJawGripper()
    if num < 0:
        raise JaxworkError(f"num must be non-negative, got {num}.")
    if not friction > 0:
        raise JaxworkError(f"friction must be positive, got {friction}.")
    if approach_tries < 1:
        raise JaxworkError(f"approach_tries must be at least 1, got {approach_tries}.")
    rng = np.random.default_rng(seed)
    half_angle = float(np.arctan(friction))
    cos_cone = np.cos(half_angle)
    # How far back along the axis a jaw's pad may start and still meet the contact first (see ``pinches``).
    reach = clearance + _OUTSIDE_TOLERANCE if pinches else gripper.max_opening
    max_attempts = int(num * max_attempts_factor)
    batch = max(256, 2 * num)
    found_p1, found_p2, found_angles = [], [], []
    attempts = found = 0
    while found < num and attempts < max_attempts:
        m = min(batch, max_attempts - attempts)
        attempts += m
        p1, faces = trimesh.sample.sample_surface(mesh, m, seed=rng)
        axis = _tilt_in_cone(-mesh.face_normals[faces], half_angle, rng)
        drawn_angles = rng.uniform(0.0, 2 * np.pi, size=m)

        # Every exit along each axis, nearest first, that is antipodal and fits the opening.
        start = p1 + _INSET * axis
        locations, ray, tri = mesh.ray.intersects_location(start, axis, multiple_hits=True)
        cos2 = np.einsum("ij,ij->i", mesh.face_normals[tri], axis[ray])
        dist = np.linalg.norm(locations - p1[ray], axis=1)
        ok = (cos2 >= cos_cone) & (dist + 2 * clearance <= gripper.max_opening)
        exits = np.flatnonzero(cos2 > 0)
        exits = exits[np.lexsort((dist[exits], ray[exits]))]
        exits = exits[ok[exits]]
        r = ray[exits]
        q = locations[exits]

        # First surface from outside, for p1 (per attempt) and each candidate p2.
        p1_clear = np.abs(_first_hits(mesh, p1 - reach * axis, axis) - reach) <= _OUTSIDE_TOLERANCE
        p2_clear = np.abs(_first_hits(mesh, q + reach * axis[r], -axis[r]) - reach) <= _OUTSIDE_TOLERANCE
        good = np.flatnonzero(p1_clear[r] & p2_clear)  # candidates, by attempt, nearest first
        r, q, angles = r[good], q[good], drawn_angles[r[good]]
        passed = np.ones(len(r), dtype=bool)
        if checks is not None:
            passed[:] = False
            done = np.zeros(m, dtype=bool)  # attempts that already have a passing candidate
            for k in range(approach_tries):
                todo = np.flatnonzero(~passed & ~done[r])
                if len(todo) == 0:
                    break
                tried = (drawn_angles[r[todo]] + 2 * np.pi * k / approach_tries) % (2 * np.pi)
                poses, widths = poses_from_contacts(p1[r[todo]], q[todo], tried, clearance)
                ok = _check_grasps(mesh, gripper, poses, widths, checks, cascade=True).passed
                if pinches:
                    ok &= palm_outside(mesh, gripper, poses, widths, checks.resolved(gripper).finger_length)
                passed[todo[ok]] = True
                angles[todo[ok]] = tried[ok]
                done[r[todo[ok]]] = True
        keep = np.flatnonzero(passed)
        rays, first = np.unique(r[keep], return_index=True)  # each attempt's nearest passing candidate
        chosen = keep[first]
        take = min(len(rays), num - found)
        found_p1.append(p1[rays[:take]])
        found_p2.append(q[chosen[:take]])
        found_angles.append(angles[chosen[:take]])
        found += take

    p1 = np.concatenate(found_p1) if found_p1 else np.zeros((0, 3))
    p2 = np.concatenate(found_p2) if found_p2 else np.zeros((0, 3))
    angles = np.concatenate(found_angles) if found_angles else np.zeros(0)
    if found < num:
        warnings.warn(f"Found {found} antipodal grasps of the {num} asked for in {attempts} attempts.",
                      stacklevel=2)
    poses, widths = poses_from_contacts(p1, p2, angles, clearance)
    return poses, widths, np.stack([p1, p2], axis=1)


def no_grasp_fits(name: str) -> JaxworkError:
    """The error (one sentence) when sampling finds no antipodal grasp that fits the gripper on the object
    ``name``: ``raise no_grasp_fits(obj.name)`` where an empty sample cannot go on."""
    return JaxworkError(f"No antipodal grasp fits the gripper on {name}.")


def sample_grasps(obj, num: int, seed: int = 0, gripper: ParallelJawGripper | None = None,
                  friction: float = DEFAULT_FRICTION, dtype=jnp.float32, pinches: bool = False) -> Grasp:
    """Up to ``num`` collision-checked antipodal grasps on ``obj`` (an `objects.ObjectModel`), as one batched
    `gripper.Grasp`: `sample_antipodal_grasps` on ``obj.mesh`` with the default `CollisionChecks` (``pinches``:
    also thin-wall pinches with one finger inside a container).

    Returns a `Grasp` with leading axis ``n ≤ num`` (it warns when short): ``T_object_gripper`` a
    ``jaxlie.SE3`` with parameters ``(n, 7)`` and ``width`` ``(n,)``, both in ``dtype`` (float64 needs
    ``jax_enable_x64``).
    """
    if num < 1:
        raise JaxworkError(f"num must be at least 1, got {num}.")
    if not friction > 0:
        raise JaxworkError(f"friction must be positive, got {friction}.")
    mesh = getattr(obj, "mesh", None)
    if not isinstance(mesh, trimesh.Trimesh):
        raise JaxworkError(f"obj must be an objects.ObjectModel with a trimesh mesh, got {type(obj).__name__}.")
    poses, widths, _ = sample_antipodal_grasps(mesh, num, gripper, friction, seed, pinches=pinches)
    # jaxlie's conversion runs op by op, each op compiled for its shape: the poses are padded to a few row
    # counts (`chunking.bucket`; rows are converted independently) so that samples of many sizes share them,
    # and cut back on the host. jaxlie may promote float32 to float64 under jax_enable_x64: cast back.
    n = len(poses)
    padded = np.concatenate([poses, np.repeat(poses[-1:], bucket(n) - n, axis=0)]) if n else poses
    pose = jaxlie.SE3.from_matrix(jnp.asarray(padded, dtype))
    params = np.asarray(pose.wxyz_xyz.astype(dtype))[:n]
    # Transfers (jnp.asarray of a numpy array compiles a small program per new shape in jax 0.10).
    return Grasp(jaxlie.SE3(jax.device_put(params)), jax.device_put(np.asarray(widths).astype(jnp.dtype(dtype))))


def se3_exp(tangents: np.ndarray) -> np.ndarray:
    """``exp`` of twists ``(N, 6)`` = (translation ρ, rotation ω), as ``jaxlie.SE3.exp``: ``(N, 4, 4)`` with
    rotation ``exp(ω)`` and translation ``V(ω) ρ`` (``V`` the left Jacobian of SO(3))."""
    tangents = np.asarray(tangents, dtype=np.float64)
    rho, omega = tangents[:, :3], tangents[:, 3:]
    theta2 = np.sum(omega**2, axis=1)
    theta = np.sqrt(theta2)
    small = theta2 < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe**3)
    wx = np.zeros((len(omega), 3, 3))
    wx[:, 0, 1], wx[:, 0, 2], wx[:, 1, 2] = -omega[:, 2], omega[:, 1], -omega[:, 0]
    wx = wx - wx.transpose(0, 2, 1)
    V = np.eye(3) + a[:, None, None] * wx + b[:, None, None] * (wx @ wx)
    out = np.tile(np.eye(4), (len(tangents), 1, 1))
    out[:, :3, :3] = Rotation.from_rotvec(omega).as_matrix()
    out[:, :3, 3] = np.einsum("nij,nj->ni", V, rho)
    return out


def perturbed_poses(poses: np.ndarray, num: int, translation_std: float = TRANSLATION_STD,
                    rotation_std: float = ROTATION_STD, seed: int = 0,
                    widths: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    """``num`` perturbations of each pose ``(n, 4, 4)``: ``T · exp(ξ_k)`` for gripper-frame twists ``ξ_k``
    (Gaussian, ``translation_std`` m and ``rotation_std`` rad per axis), as `Grasp.perturbed`.

    The same ``num`` twists (drawn from ``seed``) perturb every pose, so grasps are compared on common
    draws. Returns poses ``(n · num, 4, 4)``, grasp-major (row ``i · num + k`` is pose ``i``, twist ``k``),
    and the matching widths ``(n · num,)`` (``widths`` repeated; None if not given).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (n, 4, 4), got {poses.shape}.")
    rng = np.random.default_rng(seed)
    scale = np.array([translation_std] * 3 + [rotation_std] * 3)
    deltas = se3_exp(rng.normal(size=(num, 6)) * scale)
    out = np.einsum("nij,kjl->nkil", poses, deltas).reshape(-1, 4, 4)
    if widths is None:
        return out, None
    widths = np.asarray(widths, dtype=np.float64)
    if widths.shape != (len(poses),):
        raise ValueError(f"widths must be ({len(poses)},), got {widths.shape}.")
    return out, np.repeat(widths, num)
