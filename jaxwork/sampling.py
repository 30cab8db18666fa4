"""Host-side grasp candidates: antipodal sampling (Dex-Net style) and pose perturbations (numpy/trimesh).

Poses follow `gripper.Grasp.from_axis` exactly (checked by the tests): ``x`` the unit closing axis from
contact 1 to contact 2 (jaw 0 closes onto contact 1), ``z`` the approach direction turned by the approach
angle about ``x`` from the reference "down" (object ``−z``, or ``−y`` when the axis is within ~26° of
vertical), ``y = z × x``. Everything here is float64 numpy, whatever JAX's precision setting, except
`sample_grasp_problems`, which runs the JAX contact chain on the sampled poses.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from .errors import JaxworkError
from .friction import sample_screw_twists
from .gripper import Grasp, ParallelJawGripper
from .limit_surface import grasp_limit_surfaces
from .solver import GraspProblem, grasp_problem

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
    t = np.full(len(origins), np.inf)
    if len(origins) == 0:
        return t
    locations, ray, _ = mesh.ray.intersects_location(origins, directions, multiple_hits=False)
    t[ray] = np.einsum("ij,ij->i", locations - origins[ray], directions[ray])
    return t


def sample_antipodal_grasps(mesh: trimesh.Trimesh, num: int, gripper: ParallelJawGripper | None = None,
                            friction: float = 0.5, seed: int = 0, max_attempts_factor: int = 20,
                            clearance: float = 0.005) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Up to ``num`` antipodal parallel-jaw grasps on ``mesh`` (host side, deterministic in ``seed``).

    Each attempt samples a surface point ``p1`` (area-uniform) with outward normal ``n1``, and a closing axis
    uniform (in solid angle) in the friction cone about ``−n1`` (half-angle ``atan(friction)``). A ray from
    just inside ``p1`` along the axis gives the exit points, where it leaves the material (face normal ·
    axis > 0): for a thin shell the first is the wall's inner side 0.5 mm away, the next the far wall's
    outer side; for a convex solid the far side. The grasp takes the first exit ``p2`` that

    - is antipodal: the axis lies in the friction cone at ``p2`` too (angle to ``n2`` ≤ ``atan(friction)``);
    - fits: ``|p2 − p1| + 2 · clearance ≤ gripper.max_opening``;
    - is, like ``p1``, the first surface a pad meets from outside: a ray cast toward the contact from
      ``max_opening`` away along the axis first hits the mesh within 0.5 mm of it (this rejects jaws inside
      a cup, and thin-wall pinches the other jaw cannot reach).

    Attempts whose exits all fail are dropped. The approach angle about the axis is uniform in
    ``[0, 2π)``; the pose is that of `Grasp.from_contacts(p1, p2, angle, clearance)` (jaw 0 on ``p1``).
    Stops after ``num · max_attempts_factor`` attempts and warns if fewer than ``num`` were found.

    Returns:
        poses: ``T_object_gripper`` ``(n, 4, 4)``, ``n ≤ num``.
        widths: openings ``(n,)`` (m), contact distance plus twice ``clearance``.
        contacts: ``(n, 2, 3)``: ``p1`` (jaw 0) and ``p2`` (jaw 1) in the object frame.
    """
    gripper = gripper or ParallelJawGripper()
    if num < 0:
        raise ValueError(f"num must be non-negative, got {num}.")
    if not friction > 0:
        raise ValueError(f"friction must be positive, got {friction}.")
    rng = np.random.default_rng(seed)
    half_angle = float(np.arctan(friction))
    cos_cone = np.cos(half_angle)
    reach = gripper.max_opening
    max_attempts = int(num * max_attempts_factor)
    batch = max(256, 2 * num)
    found_p1, found_p2 = [], []
    attempts = found = 0
    while found < num and attempts < max_attempts:
        m = min(batch, max_attempts - attempts)
        attempts += m
        p1, faces = trimesh.sample.sample_surface(mesh, m, seed=rng)
        axis = _tilt_in_cone(-mesh.face_normals[faces], half_angle, rng)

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
        good = np.flatnonzero(p1_clear[r] & p2_clear)
        rays, first = np.unique(r[good], return_index=True)  # each attempt's first good exit
        chosen = good[first]
        take = min(len(rays), num - found)
        found_p1.append(p1[rays[:take]])
        found_p2.append(q[chosen[:take]])
        found += take

    p1 = np.concatenate(found_p1) if found_p1 else np.zeros((0, 3))
    p2 = np.concatenate(found_p2) if found_p2 else np.zeros((0, 3))
    if found < num:
        warnings.warn(f"Found {found} antipodal grasps of the {num} asked for in {attempts} attempts.",
                      stacklevel=2)
    angles = rng.uniform(0.0, 2 * np.pi, size=len(p1))
    poses, widths = poses_from_contacts(p1, p2, angles, clearance)
    return poses, widths, np.stack([p1, p2], axis=1)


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


def perturbed_poses(poses: np.ndarray, num: int, translation_std: float = 0.002, rotation_std: float = 0.05,
                    seed: int = 0, widths: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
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


def sample_grasp_problems(obj, num_grasps: int, perturbations: int = 4, gravity_directions=((0.0, 0.0, -1.0),),
                          gripper: ParallelJawGripper | None = None, friction: float = 0.5, num_twists: int = 128,
                          seed: int = 0, dtype=jnp.float64, chunk: int = 1000) -> GraspProblem:
    """Minimal-force problems of perturbed antipodal grasps on ``obj`` (an `objects.ObjectModel`).

    `sample_antipodal_grasps` draws up to ``num_grasps`` grasps (``seed``); each gets ``perturbations``
    pose perturbations (`perturbed_poses`, seed ``seed + 1``); the JAX chain (`limit_surface.
    grasp_limit_surfaces` with ``num_twists`` screw twists) gives both jaws' patches and limit surfaces, in
    host-loop chunks of ``chunk`` poses (the last one padded, so one compiled shape); each pose then gets one
    problem per gravity direction, with disturbance ``(m · 9.81 · ĝ, 0, 0, 0)`` (gravity acts at the centre
    of mass, so no torque about it) and ``F_max = gripper.max_force``.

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
    geometry = obj.geometry_for(gripper).astype(dtype)
    twists = sample_screw_twists(num_twists, dtype=dtype)
    # Geometry and twists are arguments, not closed over, so they are not baked into the program as constants.
    chain = jax.jit(jax.vmap(lambda geo, tw, g: grasp_limit_surfaces(geo, gripper, g, tw, friction),
                             in_axes=(None, None, 0)))
    n = len(poses)
    outs = []
    for start in range(0, n, chunk):
        part = jax.tree.map(lambda x, s=start: x[s:s + chunk], grasps)
        short = chunk - part.width.shape[0]
        if short:  # repeat the last pose to the chunk size; the padding is sliced off below
            part = jax.tree.map(lambda x, k=short: jnp.concatenate([x, jnp.repeat(x[-1:], k, axis=0)]), part)
        outs.append(jax.tree.map(lambda x, k=chunk - short: x[:k], chain(geometry, twists, part)))
    patches, surfaces = jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)

    weights = obj.mass * 9.81 * gravity / norms[:, None]  # (G, 3)
    disturbances = jnp.asarray(np.concatenate([weights, np.zeros_like(weights)], axis=1), dtype)  # (G, 6)
    com = jnp.asarray(obj.center_of_mass, dtype)
    per_pose = jax.vmap(lambda p, s: jax.vmap(lambda t: grasp_problem(p, s, com, t, gripper.max_force))(disturbances))
    problems = jax.jit(per_pose)(patches, surfaces)  # leaves (n, G, ...)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), problems)
