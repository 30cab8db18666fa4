"""Slow, simple numpy/scipy/trimesh versions of the JAX pipeline, one grasp at a time, to check it.

This module computes independently of `contact`, `friction`, `limit_surface`, `solver` and the stiffness
interpolation: it shares only the gripper's parameters (`gripper.ParallelJawGripper`, its `pad_samples`,
`JAW_SIDES`), the model's constants (`contact.INSIDE_REACH`, `contact.GRAZING_COS`, `friction.MIN_PATCH_LENGTH`,
`friction.DEFAULT_FRICTION`, `limit_surface.NULL_SEMI_AXIS`, the stiffness map's), `sampling.se3_exp` and the
written conventions (`reference_score` takes its default twists and linearisation directions, inputs, from
`friction` and `limit_surface`).

- `reference_patch`: REACH contact patch of one jaw from exact Embree ray casts on the original mesh
  (``mesh.ray.intersects_location`` with every hit along each pad ray).
- `reference_friction_wrenches`: friction wrenches of a patch for screw twists, in numpy over all twists at
  once (or by plain loops over twists and samples).
- `reference_limit_surface`: least-squares ellipsoid ``fᵀ A f = 1`` with `numpy.linalg.lstsq`.
- `reference_grasp`: both jaws of one grasp, end to end; also the per-grasp host baseline for benchmarks
  (vectorised numpy where natural, nothing cached across grasps).
- `reference_min_force_lp`: the paper's linearised minimal-force LP of one problem, by scipy HiGHS.
- `reference_disk_limit_surface`: the analytic limit surface of a uniformly pressed flat disk.
- `reference_stiffness_at`: the stiffness map's inverse-distance interpolation, in numpy.
- `reference_score`: the whole scoring pipeline (perturbations × task poses → ``q_r, q_f, q_w``), built
  from the functions above and HiGHS.

Everything is host side and float64.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import trimesh
from scipy.optimize import linprog

from .contact import GRAZING_COS, INSIDE_REACH
from .friction import DEFAULT_FRICTION, MIN_PATCH_LENGTH
from .gripper import JAW_SIDES, ParallelJawGripper
from .limit_surface import NULL_SEMI_AXIS

_MIN_TANGENTIAL = 1e-12  # a sample whose tangential velocity is below this gets no friction


@dataclasses.dataclass
class ReferencePatch:
    """One jaw's contact patch, numpy arrays over the ``P`` pad samples (object frame, SI units).

    Attributes:
        points: contact points ``(P, 3)``; a sample with no hit holds its ray's point at full travel.
        normals: inward unit normals ``(P, 3)`` (into the object) for samples in contact; the closing
            direction elsewhere.
        areas: object-surface area per sample ``(P,)`` (m²), 0 out of contact.
        weights: pressure weights ``(P,)``, proportional to `deformation`, summing to 1 (all 0 without touch).
        deformation: pad deformation ``δ_j`` ``(P,)`` (m).
        mask: samples in contact ``(P,)``.
        touches: some sample meets the object within the travel.
        too_wide: some sample starts inside the object.
        travel: pad travel to first touch (m); half the width without touch.
        closing_direction: the jaw's closing direction ``(3,)``.
    """

    points: np.ndarray
    normals: np.ndarray
    areas: np.ndarray
    weights: np.ndarray
    deformation: np.ndarray
    mask: np.ndarray
    touches: bool
    too_wide: bool
    travel: float
    closing_direction: np.ndarray

    @property
    def area(self) -> float:
        """Contact area (m²)."""
        return float(np.sum(self.areas))

    @property
    def center_of_pressure(self) -> np.ndarray:
        """``Σ w_j r_j`` ``(3,)``; the mean of the points without touch."""
        if not self.touches:
            return self.points.mean(axis=0)
        return self.weights @ self.points

    @property
    def mean_normal(self) -> np.ndarray:
        """Normalised ``Σ w_j n_j`` ``(3,)``; the closing direction without touch."""
        if not self.touches:
            return self.closing_direction.copy()
        n = self.weights @ self.normals
        norm = np.linalg.norm(n)
        return n / norm if norm > 0 else self.closing_direction.copy()

    def normal_wrench(self) -> np.ndarray:
        """Wrench of unit normal pressure ``(6,)``: force ``Σ w n``, torque ``Σ w (r − c) × n`` about the
        centre of pressure ``c``."""
        force = self.weights @ self.normals
        torque = self.weights @ np.cross(self.points - self.center_of_pressure, self.normals)
        return np.concatenate([force, torque])


def reference_patch(mesh: trimesh.Trimesh, gripper: ParallelJawGripper, T_object_gripper: np.ndarray,
                    width: float, jaw: int) -> ReferencePatch:
    """REACH patch of jaw ``jaw`` (0 or 1) for the gripper pose ``T_object_gripper: (4, 4)`` and opening
    ``width`` (m), from Embree ray casts.

    Sample ``j`` at pad position ``(y_j, z_j)`` casts a ray from ``o_j = centre + side·(width/2)·x + y_j·y +
    z_j·z`` along the closing direction ``d = −side·x`` (``side = JAW_SIDES[jaw]``); hits at distances
    ``0 ≤ t ≤ width/2`` count. A ray whose first hit is a back face (normal · d ≥ 0), or whose nearest hit
    behind it within ``INSIDE_REACH`` is a front face, starts inside the object (``t_j = 0``); otherwise
    ``t_j`` is its first hit. The inward normal is minus the normal of the first front-facing hit (``d``
    if none). With ``t_first`` the least ``t_j`` of samples that hit, samples
    with ``t_j ≤ t_first + δ_max`` are in contact with deformation ``t_first + δ_max − t_j``.
    """
    T = np.asarray(T_object_gripper, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T_object_gripper must be (4, 4), got {T.shape}.")
    x, y, z = T[:3, 0], T[:3, 1], T[:3, 2]
    side = JAW_SIDES[jaw]
    d = -side * x
    half = 0.5 * float(width)
    samples = np.asarray(gripper.pad_samples, dtype=np.float64)
    num = len(samples)
    origins = T[:3, 3] + side * half * x + samples[:, :1] * y + samples[:, 1:] * z
    directions = np.tile(d, (num, 1))

    locations, ray, tri = mesh.ray.intersects_location(origins, directions, multiple_hits=True)
    t = np.einsum("ij,j->i", locations - origins[ray], d)
    keep = (t >= 0) & (t <= half)
    t, ray, tri = t[keep], ray[keep], tri[keep]
    front = mesh.face_normals[tri] @ d < 0

    order = np.lexsort((t, ray))  # by ray, then by distance
    t, ray, tri, front = t[order], ray[order], tri[order], front[order]
    first_any = np.full(num, -1)  # index of each ray's earliest hit, -1 (the sentinel below) if none
    first_front = np.full(num, -1)
    rays, first = np.unique(ray, return_index=True)
    first_any[rays] = first
    front_hits = np.flatnonzero(front)
    rays, first = np.unique(ray[front_hits], return_index=True)
    first_front[rays] = front_hits[first]
    t, tri, front = np.append(t, np.inf), np.append(tri, 0), np.append(front, True)  # sentinel "no hit"
    has_front = first_front >= 0
    inside = (first_any >= 0) & ~front[first_any]  # the first hit is a back face
    # ... or, looking back up to INSIDE_REACH, the nearest surface behind the pad faces it from behind.
    back_loc, back_ray, back_tri = mesh.ray.intersects_location(origins, -directions, multiple_hits=True)
    back_t = np.einsum("ij,j->i", back_loc - origins[back_ray], -d)
    for r in range(num):
        hits = np.flatnonzero((back_ray == r) & (back_t > 0) & (back_t <= INSIDE_REACH))
        if len(hits) and mesh.face_normals[back_tri[hits[np.argmin(back_t[hits])]]] @ d < 0:
            inside[r] = True
    on_pad = np.asarray(gripper.pad_mask)  # a disk pad's corner cells never touch
    has_front, inside = has_front & on_pad, inside & on_pad
    has_hit = inside | has_front
    t_j = np.where(inside, 0.0, t[first_front])
    n_in = np.where(has_front[:, None], -mesh.face_normals[tri[first_front]], d)

    touches = bool(has_hit.any())
    depth = gripper.contact_depth
    t_first = float(t_j[has_hit].min()) if touches else half
    mask = has_hit & (t_j <= t_first + depth)
    deformation = np.where(mask, t_first + depth - t_j, 0.0)
    total = deformation.sum()
    weights = deformation / total if total > 0 else np.zeros(num)
    areas = np.where(mask, gripper.cell_area / np.maximum(np.abs(n_in @ d), GRAZING_COS), 0.0)
    reach = np.where(has_hit, t_j, half)
    return ReferencePatch(
        points=origins + reach[:, None] * d,
        normals=np.where(mask[:, None], n_in, d),
        areas=areas,
        weights=weights,
        deformation=deformation,
        mask=mask,
        touches=touches,
        too_wide=bool(inside.any()),
        travel=t_first,
        closing_direction=d,
    )


def reference_patch_length(points: np.ndarray, weights: np.ndarray) -> float:
    """``L = sqrt(Σ w_j |r_j − c|² + L_min²)`` (m) with ``c = Σ w_j r_j``."""
    c = weights @ points
    return float(np.sqrt(weights @ np.sum((points - c) ** 2, axis=1) + MIN_PATCH_LENGTH**2))


def reference_friction_wrenches(points, normals, weights, directions, offsets, pitch_angles, mu=DEFAULT_FRICTION,
                                loop_points: bool = False) -> tuple[np.ndarray, float]:
    """Friction wrenches of one patch for ``T`` screw twists, unit normal force, scaled torques.

    For twist ``(ŝ, q̃, φ)`` sample ``j`` moves with ``u_j = sin φ ŝ + cos φ ŝ × ((r_j − c)/L − q̃)``;
    its friction is ``f_j = −μ w_j û_t`` (``u_t = u − (u·n) n``; none where ``|u_t| < 1e-12``). Returns
    ``(wrenches (T, 6), L)``: rows ``(Σ f_j, Σ (r_j − c)/L × f_j)``.

    Args:
        points, normals: ``(P, 3)``; weights: ``(P,)`` summing to 1 (or all 0).
        directions, offsets: ``(T, 3)``; pitch_angles: ``(T,)``.
        loop_points: loop over twists and samples instead (much slower, for the doubtful).
    """
    points, normals = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    weights = np.asarray(weights, np.float64)
    directions, offsets = np.asarray(directions, np.float64), np.asarray(offsets, np.float64)
    pitch_angles = np.asarray(pitch_angles, np.float64)
    c = weights @ points
    length = reference_patch_length(points, weights)
    arm = (points - c) / length
    if not len(directions) == len(offsets) == len(pitch_angles):
        raise ValueError(f"directions, offsets and pitch_angles must have one row per twist, got "
                         f"{len(directions)}, {len(offsets)} and {len(pitch_angles)}.")
    if not loop_points:  # all twists at once: (T, P, 3) arrays, the same formula as the loop below
        phi = pitch_angles[:, None, None]
        s = directions[:, None, :]
        u = np.sin(phi) * s + np.cos(phi) * np.cross(s, arm[None] - offsets[:, None, :])
        u_t = u - np.sum(u * normals[None], axis=2, keepdims=True) * normals[None]
        norm = np.linalg.norm(u_t, axis=2, keepdims=True)
        ok = norm >= _MIN_TANGENTIAL
        f = np.where(ok, -mu * weights[None, :, None] * u_t / np.where(ok, norm, 1.0), 0.0)
        return np.concatenate([f.sum(axis=1), np.cross(arm[None], f).sum(axis=1)], axis=1), length
    out = np.zeros((len(directions), 6))
    for i, (s, q, phi) in enumerate(zip(directions, offsets, pitch_angles, strict=True)):
        for j in range(len(points)):
            u = np.sin(phi) * s + np.cos(phi) * np.cross(s, arm[j] - q)
            u_t = u - (u @ normals[j]) * normals[j]
            norm = np.linalg.norm(u_t)
            if norm < _MIN_TANGENTIAL:
                continue
            f = -mu * weights[j] * u_t / norm
            out[i, :3] += f
            out[i, 3:] += np.cross(arm[j], f)
    return out, length


def reference_limit_surface(wrenches_scaled: np.ndarray, return_shift: bool = False,
                            null_semi_axis=NULL_SEMI_AXIS["float64"]):
    """Least-squares ellipsoid ``A_scaled (6, 6)`` with ``fᵀ A f ≈ 1`` on the wrench rows ``(T, 6)`` (float64).

    In the eigenbasis of ``M = WᵀW / T``, directions with eigenvalue ``≤ ν² · max`` are null (``ν`` =
    ``null_semi_axis``); the spanned block is fitted by `numpy.linalg.lstsq` over its symmetric entries;
    null diagonal entries are ``1 / (6 ν² · max)``, null off-diagonals 0. Eigenvalues of the result below
    ``max(10 eps · max(largest, 1), 1 / (4 r²))`` are raised to it, ``r`` the longest wrench row. Without
    data (all-zero wrenches) ``max`` is taken as 1.
    With ``return_shift`` returns ``(A, largest raise)``.
    """
    W = np.asarray(wrenches_scaled, dtype=np.float64)
    eps = np.finfo(np.float64).eps
    evals, basis = np.linalg.eigh(W.T @ W / len(W))
    top = evals[-1] if evals[-1] > 0 else 1.0
    spanned = evals > null_semi_axis**2 * top
    A_basis = np.diag(np.where(spanned, 0.0, 1.0 / (6 * null_semi_axis**2 * top)))
    idx = np.flatnonzero(spanned)
    if len(idx):
        g = (W @ basis)[:, idx]
        rows, cols = np.triu_indices(len(idx))
        features = np.where(rows == cols, 1.0, 2.0) * g[:, rows] * g[:, cols]
        theta = np.linalg.lstsq(features, np.ones(len(W)), rcond=None)[0]
        block = np.zeros((len(idx), len(idx)))
        block[rows, cols] = theta
        block[cols, rows] = theta
        A_basis[np.ix_(idx, idx)] = block
    A = basis @ A_basis @ basis.T
    A = 0.5 * (A + A.T)
    a_evals, a_vecs = np.linalg.eigh(A)
    reach = float(np.max(np.sum(W**2, axis=1)))
    floor = max(10 * eps * max(a_evals[-1], 1.0), 0.25 / reach if reach > 0 else 0.0)
    raise_by = np.maximum(floor - a_evals, 0.0)
    A = A + (a_vecs * raise_by) @ a_vecs.T
    return (A, float(raise_by.max())) if return_shift else A


def reference_fit_residual(A: np.ndarray, wrenches: np.ndarray) -> float:
    """RMS of ``wᵀ A w − 1`` over the rows of ``wrenches (T, 6)`` with nonzero norm (0 if none)."""
    W = np.asarray(wrenches, dtype=np.float64)
    rows = W[np.linalg.norm(W, axis=1) > 0]
    if len(rows) == 0:
        return 0.0
    quad = np.einsum("ti,ij,tj->t", rows, A, rows)
    return float(np.sqrt(np.mean((quad - 1) ** 2)))


@dataclasses.dataclass
class ReferenceGrasp:
    """Both jaws of one grasp (index 0, 1 = jaw).

    Attributes:
        patches: the two `ReferencePatch` es.
        wrenches_scaled: friction wrenches ``(2, T, 6)`` (force, torque / L) about each centre of pressure.
        length_scales: ``L`` per jaw ``(2,)`` (m).
        A_scaled: fitted limit surfaces ``(2, 6, 6)`` (identity-like pins for a jaw without touch).
        residuals: fit residuals ``(2,)``.
    """

    patches: tuple[ReferencePatch, ReferencePatch]
    wrenches_scaled: np.ndarray
    length_scales: np.ndarray
    A_scaled: np.ndarray
    residuals: np.ndarray


def _twist_arrays(twists):
    if hasattr(twists, "directions"):
        return (np.asarray(twists.directions), np.asarray(twists.offsets), np.asarray(twists.pitch_angles))
    directions, offsets, pitch_angles = twists
    return np.asarray(directions), np.asarray(offsets), np.asarray(pitch_angles)


def reference_grasp(mesh: trimesh.Trimesh, gripper: ParallelJawGripper, T_object_gripper: np.ndarray,
                    width: float, twists, mu: float = DEFAULT_FRICTION) -> ReferenceGrasp:
    """Patches, friction wrenches and limit surfaces of both jaws of one grasp.

    ``twists``: ``(directions (T, 3), offsets (T, 3), pitch_angles (T,))`` as numpy arrays, or anything with
    those attributes (a `friction.ScrewTwists`, converted with `numpy.asarray`).
    """
    directions, offsets, pitch_angles = _twist_arrays(twists)
    patches, wrenches, lengths, fits, residuals = [], [], [], [], []
    for jaw in (0, 1):
        patch = reference_patch(mesh, gripper, T_object_gripper, width, jaw)
        w, length = reference_friction_wrenches(patch.points, patch.normals, patch.weights, directions,
                                                offsets, pitch_angles, mu)
        A = reference_limit_surface(w)
        patches.append(patch)
        wrenches.append(w)
        lengths.append(length)
        fits.append(A)
        residuals.append(reference_fit_residual(A, w))
    return ReferenceGrasp(tuple(patches), np.stack(wrenches), np.array(lengths), np.stack(fits),
                          np.array(residuals))


# ---------------------------------------------------------------------------------------------------------
# Minimal force (Xu et al. 2020, Eq. 1): the paper's linearised LP by scipy HiGHS, the exact cone by Clarabel


@dataclasses.dataclass(frozen=True)
class ReferenceMinForce:
    """HiGHS solution of one linearised minimal-force problem.

    Attributes:
        total_force: ``Σ F_i`` (N); ``inf`` when the LP is infeasible (or HiGHS fails).
        forces: normal forces ``F_i`` ``(N,)`` (N), 0 for invalid contacts and when infeasible.
        friction_wrenches: SI friction wrenches ``(N, 6)`` (force, torque about ``c_i``), 0 likewise.
        feasible: HiGHS found an optimum (status 0).
        status: `scipy.optimize.linprog` status (0 optimal, 2 infeasible, ...).
        message: its message.
    """

    total_force: float
    forces: np.ndarray
    friction_wrenches: np.ndarray
    feasible: bool
    status: int
    message: str


def _skew3(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _host_problem(problem) -> SimpleNamespace:
    """A `solver.GraspProblem`'s fields as float64 numpy arrays (``valid`` as bool, ``max_force`` a float)."""
    fields = ("A_scaled", "length_scale", "centers", "normal_wrenches", "center_of_mass", "disturbance")
    host = SimpleNamespace(**{name: np.asarray(getattr(problem, name), np.float64) for name in fields})
    host.valid = np.asarray(problem.valid, bool)
    host.max_force = float(np.asarray(problem.max_force, np.float64))
    return host


def _contact_frames(host: SimpleNamespace, i: int) -> tuple[np.ndarray, np.ndarray]:
    """``S_i = diag(1, 1, 1, L_i, L_i, L_i)`` (scaled friction wrench to SI) and ``G_i = [[I, 0], [skew(c_i −
    com), I]]`` (wrench about ``c_i`` to about the centre of mass)."""
    length = host.length_scale[i]
    S = np.diag([1.0, 1.0, 1.0, length, length, length])
    G = np.eye(6)
    G[3:, :3] = _skew3(host.centers[i] - host.center_of_mass)
    return S, G


def _no_contacts(disturbance: np.ndarray, n: int) -> ReferenceMinForce:
    """Nothing to solve: held only if there is nothing to hold."""
    held = not np.any(disturbance)
    return ReferenceMinForce(0.0 if held else np.inf, np.zeros(n), np.zeros((n, 6)), held, 0 if held else 2,
                             "no valid contacts")


def reference_min_force_lp(problem, directions) -> ReferenceMinForce:
    """The paper's linearised minimal-force LP of one `solver.GraspProblem`, by `scipy.optimize.linprog`
    (HiGHS), written out plainly.

    Per valid contact ``i`` the variables are the scaled friction wrench ``f_i (6,)`` (free) and the normal
    force ``0 ≤ F_i ≤ F_max``. With ``A_i = R Rᵀ`` (numpy Cholesky), points ``p_m = R⁻ᵀ u_m`` and normals
    ``n_m = R u_m`` for the unit ``directions (M, 6)``, friction obeys ``n_m · f_i − F_i (n_m · p_m) ≤ 0``.
    Equilibrium: ``Σ_i G_i (S_i f_i + F_i ŵ⊥_i) + t = 0``, ``S_i = diag(1, 1, 1, L_i, L_i, L_i)``,
    ``G_i = [[I, 0], [skew(c_i − com), I]]``. Minimises ``Σ F_i``. Invalid contacts are left out.
    """
    host = _host_problem(problem)
    A_all, lengths, t, max_force = host.A_scaled, host.length_scale, host.disturbance, host.max_force
    U = np.asarray(directions, np.float64)
    n, m = len(A_all), len(U)
    contacts = np.flatnonzero(host.valid)
    forces, friction = np.zeros(n), np.zeros((n, 6))
    if len(contacts) == 0:
        return _no_contacts(t, n)

    k = len(contacts)
    num_vars = 7 * k  # per contact: f_i (6), then F_i
    c = np.zeros(num_vars)
    A_ub = np.zeros((m * k, num_vars))
    A_eq = np.zeros((6, num_vars))
    bounds = []
    for j, i in enumerate(contacts):
        R = np.linalg.cholesky(A_all[i])  # lower, A = R Rᵀ
        points = np.linalg.solve(R.T, U.T).T  # p_m = R⁻ᵀ u_m
        normals = U @ R.T  # n_m = R u_m
        rows = slice(m * j, m * (j + 1))
        A_ub[rows, 7 * j:7 * j + 6] = normals
        A_ub[rows, 7 * j + 6] = -np.sum(normals * points, axis=1)
        S, G = _contact_frames(host, i)
        A_eq[:, 7 * j:7 * j + 6] = G @ S
        A_eq[:, 7 * j + 6] = G @ host.normal_wrenches[i]
        c[7 * j + 6] = 1.0
        bounds += [(None, None)] * 6 + [(0.0, max_force)]

    res = linprog(c, A_ub=A_ub, b_ub=np.zeros(m * k), A_eq=A_eq, b_eq=-t, bounds=bounds, method="highs",
                  options={"primal_feasibility_tolerance": 1e-9, "dual_feasibility_tolerance": 1e-9})
    if res.status != 0:
        return ReferenceMinForce(np.inf, forces, friction, False, int(res.status), str(res.message))
    x = res.x.reshape(k, 7)
    forces[contacts] = x[:, 6]
    friction[contacts] = x[:, :6] * np.concatenate([np.ones((k, 3)), np.repeat(lengths[contacts, None], 3, 1)], 1)
    return ReferenceMinForce(float(forces.sum()), forces, friction, True, 0, str(res.message))


def reference_min_force_cone(problem) -> ReferenceMinForce:
    """The exact-ellipsoid minimal-force problem of one `solver.GraspProblem` (Xu et al. 2020, Eq. 1 with the
    6D ellipsoidal limit surface), by Clarabel, a conic interior-point solver, written out plainly.

    Per valid contact ``i``, with ``A_i = R Rᵀ`` (numpy Cholesky), the variables are the normal force ``F_i``
    and ``g_i = Rᵀ f_i (6,)``, so that ``f_iᵀ A_i f_i ≤ F_i²`` is the second-order cone ``|g_i| ≤ F_i``; also
    ``F_i ≤ F_max``. Equilibrium ``Σ_i G_i (S_i R⁻ᵀ g_i + F_i ŵ⊥_i) + t = 0`` as in `reference_min_force_lp`.
    Minimises ``Σ F_i``; no elastic slack, so a wrench the grasp cannot hold is infeasible (``feasible`` false,
    ``total_force`` inf). Invalid contacts are left out. ``status`` is 0 when Clarabel solved it, 2 when it
    proved it infeasible, 1 otherwise.
    """
    import clarabel
    from scipy import sparse

    host = _host_problem(problem)
    A_all, lengths, t, max_force = host.A_scaled, host.length_scale, host.disturbance, host.max_force
    n = len(A_all)
    contacts = np.flatnonzero(host.valid)
    forces, friction = np.zeros(n), np.zeros((n, 6))
    if len(contacts) == 0:
        return _no_contacts(t, n)

    k = len(contacts)
    c = np.zeros(7 * k)  # per contact: F_i, then g_i (6)
    equilibrium = np.zeros((6, 7 * k))
    to_friction = []  # f_i = R⁻ᵀ g_i (scaled)
    for j, i in enumerate(contacts):
        R = np.linalg.cholesky(A_all[i])
        R_inv_T = np.linalg.inv(R.T)
        S, G = _contact_frames(host, i)
        equilibrium[:, 7 * j] = G @ host.normal_wrenches[i]
        equilibrium[:, 7 * j + 1:7 * j + 7] = G @ S @ R_inv_T
        c[7 * j] = 1.0
        to_friction.append(R_inv_T)
    # Clarabel's form: A x + s = b with s in the cones: zero (equilibrium), non-negative (F_max − F_i), and
    # one second-order cone s = (F_i, g_i) per contact.
    upper = np.zeros((k, 7 * k))
    upper[np.arange(k), 7 * np.arange(k)] = 1.0
    A = sparse.csc_matrix(np.vstack([equilibrium, upper, -np.eye(7 * k)]))
    b = np.concatenate([-t, np.full(k, max_force), np.zeros(7 * k)])
    cones = [clarabel.ZeroConeT(6), clarabel.NonnegativeConeT(k)] + [clarabel.SecondOrderConeT(7)] * k
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solution = clarabel.DefaultSolver(sparse.csc_matrix((7 * k, 7 * k)), c, A, b, cones, settings).solve()
    status = str(solution.status)
    if status not in ("Solved", "AlmostSolved"):
        code = 2 if "Infeasible" in status else 1
        return ReferenceMinForce(np.inf, forces, friction, False, code, status)
    x = np.asarray(solution.x).reshape(k, 7)
    forces[contacts] = x[:, 0]
    for j, i in enumerate(contacts):
        scaled = to_friction[j] @ x[j, 1:]
        friction[i] = scaled * np.array([1.0, 1.0, 1.0, lengths[i], lengths[i], lengths[i]])
    return ReferenceMinForce(float(forces.sum()), forces, friction, True, 0, status)


def reference_disk_limit_surface(friction: float, radius: float) -> tuple[np.ndarray, float]:
    """Analytic limit surface of a flat disk of ``radius`` (m) under uniform pressure, normal ``+z``.

    Such a disk carries at most ``μN`` of force and ``(2/3)μNR`` of torsion (Coulomb friction). In scaled
    coordinates ``(force, torque / L)`` with ``L = R / √2`` (`friction.patch_length` of a uniform disk),
    ``A_scaled`` is diagonal: ``1/μ²`` for the tangential forces, ``1 / ((2/3) μ R / L)²`` for torsion about
    ``z``, and ``10⁶`` times the largest of those for what friction cannot produce (normal force, tipping
    torques). Returns ``(A_scaled (6, 6), L)``.
    """
    length = radius / np.sqrt(2.0)
    tangential = 1.0 / friction**2
    torsion = 1.0 / ((2.0 / 3.0) * friction * radius / length) ** 2
    stiff = 1e6 * max(tangential, torsion)
    return np.diag([tangential, tangential, stiff, stiff, stiff, torsion]), float(length)


# ---------------------------------------------------------------------------------------------------------
# Stiffness and the whole scoring pipeline (Xu et al. 2020, Eq. 2–3), one perturbation and one task pose at a time


def reference_stiffness_at(stiffness_map, points) -> np.ndarray:
    """Interpolated stiffness (N/m) of ``stiffness_map`` (a `stiffness.StiffnessMap`) at ``points (Q, 3)``:
    ``(Q,)``, float64.

    The definition of `stiffness.StiffnessMap.stiffness_at`, written out in numpy: compliance ``c_l = 1/s_l``
    per location (0 where ``s_l ≥ RIGID_THRESHOLD``), weights ``w_l = 1 / (d_l^p + d0^p)`` with ``d_l`` the
    distance to location ``l`` and ``d0 = REGULARISING_DISTANCE``, ``c = Σ w_l c_l / Σ w_l``; the stiffness
    is ``1/c``, or ``RIGID_STIFFNESS_VALUE`` where ``c · RIGID_STIFFNESS_VALUE ≤ 1``.
    """
    from .stiffness import REGULARISING_DISTANCE, RIGID_STIFFNESS_VALUE, RIGID_THRESHOLD

    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (Q, 3), got {points.shape}.")
    locations = np.asarray(stiffness_map.locations, np.float64)
    stiffness = np.asarray(stiffness_map.stiffness, np.float64)
    power = float(stiffness_map.power)
    soft = stiffness < RIGID_THRESHOLD
    compliance = np.zeros(len(stiffness))
    compliance[soft] = 1.0 / stiffness[soft]
    distance = np.linalg.norm(points[:, None, :] - locations[None, :, :], axis=2)  # (Q, S)
    weights = 1.0 / (distance**power + REGULARISING_DISTANCE**power)  # at most d0^-p = 1e12 for p = 3
    c = (weights @ compliance) / weights.sum(axis=1)
    out = np.full(len(points), RIGID_STIFFNESS_VALUE)
    finite = c * RIGID_STIFFNESS_VALUE > 1.0
    out[finite] = 1.0 / c[finite]
    return out


@dataclasses.dataclass(frozen=True)
class ReferenceScores:
    """`reference_score` of ``n`` grasps, ``K`` perturbations each, ``T`` task poses (disturbances).

    Attributes:
        q_r, q_f, q_w: grasp reliability, minimal-force and minimal-work qualities per grasp ``(n,)``: the
            mean over perturbations, then the minimum over task poses.
        total_force: ``F = Σ_j F_j`` (N) ``(n, K, T)``; 0 where not resisted.
        forces: per-jaw normal forces ``F_j`` (N) ``(n, K, T, 2)``; 0 where not resisted or not in contact.
        work: ``W = Σ_j F_j (F_j / s_j + ε)`` (J) ``(n, K, T)``; 0 where not resisted.
        resisted: the LP was feasible (HiGHS optimal) ``(n, K, T)``.
        contact_stiffness: ``s_j`` (N/m) at each jaw's centre of pressure of the perturbed pose ``(n, K, 2)``
            (at the patch's reported centre, the mean ray point, for a jaw without touch).
        W_max: ``F_total_max · (acquisition_force / min(map stiffness) + ε)`` (J).
        F_total_max: ``2 · gripper.max_force`` (N).
    """

    q_r: np.ndarray
    q_f: np.ndarray
    q_w: np.ndarray
    total_force: np.ndarray
    forces: np.ndarray
    work: np.ndarray
    resisted: np.ndarray
    contact_stiffness: np.ndarray
    W_max: float
    F_total_max: float


def reference_score(obj, poses, widths, tangents, disturbances, gripper: ParallelJawGripper,
                    friction: float = DEFAULT_FRICTION, twists=None, directions=None, epsilon: float = 1e-4,
                    acquisition_force: float = 20.0, progress: bool = False) -> ReferenceScores:
    """The whole scoring pipeline by the slow exact references, one perturbed grasp and one task pose at a time.

    For grasp ``i`` and perturbation ``k`` the gripper pose is ``poses[i] @ exp(tangents[k])`` (a
    gripper-frame twist, as `gripper.Grasp.perturbed`), with opening ``widths[i]``. `reference_grasp` gives
    both jaws' patches and limit surfaces; the minimal-force problem is that of `solver.grasp_problem`
    (contacts valid where the jaw touches, centres and normal wrenches from the patches' centres of
    pressure, ``F_max = gripper.max_force``), solved for each disturbance ``t`` by `reference_min_force_lp`
    (HiGHS, the paper's linearised friction with ``directions``). Then (paper §Metrics, Eq. 2–3), with
    ``s_j`` the map's stiffness at jaw ``j``'s centre of pressure and ``r`` the LP's feasibility:
    ``W = Σ_j F_j (F_j / s_j + ε)``, ``q_f = r (1 − F / F_total_max)``, ``q_w = r max(0, 1 − W / W_max)``;
    each quality is averaged over ``k`` and minimised over ``t``.

    Args:
        obj: a `objects.ObjectModel` (mesh, mass, center_of_mass, stiffness).
        poses: gripper poses ``(n, 4, 4)`` in the object frame; widths: openings ``(n,)`` (m).
        tangents: perturbation twists ``(K, 6)`` (translation m, rotation rad); ``zeros((1, 6))`` for none.
        disturbances: wrenches ``(T, 6)`` (N, N·m about the centre of mass, object frame) to balance.
        gripper: the gripper; friction: ``μ``.
        twists: screw twists for the friction wrenches (default `friction.sample_screw_twists(128)`), as
            `reference_grasp` takes them.
        directions: unit directions ``(M, 6)`` of the linearisation (default
            `limit_surface.ellipsoid_directions(256)`).
        epsilon: ``ε`` (m) of the work; acquisition_force: the force (N) the map was measured with.
        progress: show a tqdm bar over the ``n · K`` perturbed grasps.
    """
    poses = np.asarray(poses, np.float64)
    widths = np.asarray(widths, np.float64)
    tangents = np.asarray(tangents, np.float64)
    disturbances = np.asarray(disturbances, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"poses must be (n, 4, 4), got {poses.shape}.")
    if widths.shape != (len(poses),):
        raise ValueError(f"widths must be ({len(poses)},), got {widths.shape}.")
    if tangents.ndim != 2 or tangents.shape[1] != 6 or len(tangents) == 0:
        raise ValueError(f"tangents must be (K, 6) with K ≥ 1, got {tangents.shape}.")
    if disturbances.ndim != 2 or disturbances.shape[1] != 6 or len(disturbances) == 0:
        raise ValueError(f"disturbances must be (T, 6) with T ≥ 1, got {disturbances.shape}.")
    if not (epsilon >= 0 and acquisition_force > 0):
        raise ValueError(f"epsilon must be ≥ 0 and acquisition_force > 0, got {epsilon} and {acquisition_force}.")
    if twists is None or directions is None:
        import jax
        import jax.numpy as jnp

        dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
        if twists is None:
            from .friction import sample_screw_twists

            twists = sample_screw_twists(128, dtype=dtype)
        if directions is None:
            from .limit_surface import ellipsoid_directions

            directions = ellipsoid_directions(256, dtype=dtype)
    twists = tuple(np.asarray(a, np.float64) for a in _twist_arrays(twists))
    directions = np.asarray(directions, np.float64)
    from .sampling import se3_exp

    deltas = se3_exp(tangents)  # (K, 4, 4)
    com = np.asarray(obj.center_of_mass, np.float64)
    max_force = float(gripper.max_force)
    F_total_max = 2 * max_force
    d_max = acquisition_force / float(np.min(np.asarray(obj.stiffness.stiffness, np.float64)))
    W_max = F_total_max * (d_max + epsilon)

    n, K, T = len(poses), len(tangents), len(disturbances)
    forces = np.zeros((n, K, T, 2))
    resisted = np.zeros((n, K, T), bool)
    stiffness = np.zeros((n, K, 2))
    cells = [(i, k) for i in range(n) for k in range(K)]
    if progress:
        from tqdm import tqdm

        cells = tqdm(cells, desc="reference_score", unit="pose")
    for i, k in cells:
        grasp = reference_grasp(obj.mesh, gripper, poses[i] @ deltas[k], widths[i], twists, friction)
        centers = np.stack([p.center_of_pressure for p in grasp.patches])  # = the fitted surfaces' centres
        stiffness[i, k] = reference_stiffness_at(obj.stiffness, centers)
        problem = SimpleNamespace(
            A_scaled=grasp.A_scaled,
            length_scale=grasp.length_scales,
            centers=centers,
            normal_wrenches=np.stack([p.normal_wrench() for p in grasp.patches]),
            valid=np.array([p.touches for p in grasp.patches]),  # surfaces.valid & patches.touches
            center_of_mass=com,
            disturbance=None,
            max_force=max_force,
        )
        for t in range(T):
            problem.disturbance = disturbances[t]
            result = reference_min_force_lp(problem, directions)
            resisted[i, k, t] = result.feasible
            forces[i, k, t] = result.forces if result.feasible else 0.0

    total_force = forces.sum(axis=3)
    work = np.sum(forces * (forces / stiffness[:, :, None, :] + epsilon), axis=3)
    r = resisted.astype(np.float64)
    q_f = r * (1.0 - total_force / F_total_max)
    q_w = r * np.maximum(0.0, 1.0 - work / W_max)
    return ReferenceScores(
        q_r=r.mean(axis=1).min(axis=1),
        q_f=q_f.mean(axis=1).min(axis=1),
        q_w=q_w.mean(axis=1).min(axis=1),
        total_force=total_force,
        forces=forces,
        work=work,
        resisted=resisted,
        contact_stiffness=stiffness,
        W_max=float(W_max),
        F_total_max=float(F_total_max),
    )
