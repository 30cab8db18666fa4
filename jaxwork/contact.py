"""REACH area contact patches for soft parallel-jaw pads (Danielczuk et al. 2019), in JAX.

Each jaw's pad is a rectangle sampled at ``P`` cell centres. Every sample casts a ray along the jaw's closing
direction; the first front-facing surface it meets (the outer wall of a hollow object) is its hit. The pad
first touches the object at the nearest hit, then presses in by ``contact_depth``: every sample whose hit
lies within that depth is in contact, with pad deformation ``δ_j = t_first + contact_depth − t_j`` and a
pressure weight proportional to ``δ_j`` (each sample stands for one equal pad cell); weights sum to 1.

Ray casting against a 30k-face mesh must be fast and batch with ``vmap``. All rays of a pad are parallel,
so casting them is rasterising the mesh into the pad's grid (a z-buffer):

* `bake_mesh` (host, once per object and gripper) subdivides the mesh until every edge is shorter than the
  pad-sample spacing, so a triangle covers at most one sample, and groups triangles into clusters (``C``
  triangles) and groups of clusters (``G``), each with a bounding sphere.
* Per jaw, the ``K_g`` groups nearest along the closing direction that meet the pad's swept prism are
  chosen, then up to ``K`` of their clusters that meet it; each gathered triangle tests its one candidate
  sample, and a scatter-min over packed (depth, triangle) keys keeps each sample's first hit (only the pairs
  that hit enter it, compacted first). The winning triangle's depth is then recomputed exactly, so values and
  gradients are those of an exact ray cast.
* A patch whose contact window may reach past what was gathered sets ``culling_overflow``.

On CPU the discrete part (which triangle each sample hits first) is found on the host instead, by Embree, for a
whole batch of pads in one `jax.pure_callback` (``backend="host"``, the default there: `MeshGeometry.backend`);
the exact, differentiable depth and the REACH window are then computed in JAX by the same code as the raster's.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import weakref
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from ._numerics import big, compact_positions, safe_div, safe_normalize
from .errors import JaxworkError
from .gripper import JAW_SIDES, Grasp, ParallelJawGripper

_GRAZING_COS = 0.05  # cap on the surface-area stretch 1/|cos θ| of a grazing pad cell
INSIDE_REACH = 0.01  # m looked behind each pad: flags objects up to 2 cm wider than the opening at the pads
HITS_PER_SAMPLE = 8
"""Slots per pad sample for the ray–triangle pairs that hit (ahead within the travel, or within `INSIDE_REACH`
behind): a patch whose pairs that hit number more than ``HITS_PER_SAMPLE · P`` sets ``culling_overflow``.
A hollow wall is crossed twice and a ray through an edge hits both triangles, so a few patches need more than
``2 P`` slots; ``8 P`` leaves a wide margin."""
BACKENDS = ("auto", "host", "raster")
"""How `contact_patch` finds each sample's hit: ``"raster"`` (in JAX, any device), ``"host"`` (Embree on the host
through `jax.pure_callback`), ``"auto"`` (host on CPU, raster elsewhere)."""
MAX_CROSSINGS = 8
"""Back faces a host ray may cross before its first front face; a ray still crossing sets ``culling_overflow``."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MeshGeometry:
    """A triangle mesh baked for batched pad ray casts: ``N_g`` groups of ``G`` clusters of ``C`` triangles.

    Attributes:
        triangles: per cluster, nine rows of ``C`` numbers, ``(N_c, 9, C)``: the first vertex ``v0`` and the
            edges ``v1 − v0``, ``v2 − v0``, x/y/z each, wound so that ``e1 × e2`` points out of the object (one
            contiguous block per cluster, so a gather reads it at once and the arithmetic runs on whole rows).
        valid: ``(N_c, C)``; False for padding triangles.
        cluster_centers, cluster_radii: bounding spheres of clusters, ``(N_c, 3)`` and ``(N_c,)``;
            ``N_c = N_g · G`` (padding clusters have radius −1 and never meet a pad).
        group_centers, group_radii: bounding spheres of groups, ``(N_g, 3)`` and ``(N_g,)``.
        max_groups: groups gathered per pad, ``K_g`` (static).
        max_clusters: clusters gathered per pad, ``K`` (static).
        candidates: pad samples per axis a triangle can hold, ``n`` (static): edges are below ``n · spacing``.
        backend: one of `BACKENDS` (static); `with_backend` changes it.
        host_scene: the Embree scene of these triangles for the host backend (static, built on first use;
            None for a geometry not made by `bake_mesh`).
    """

    triangles: jax.Array
    valid: jax.Array
    cluster_centers: jax.Array
    cluster_radii: jax.Array
    group_centers: jax.Array
    group_radii: jax.Array
    max_groups: int = dataclasses.field(metadata=dict(static=True))
    max_clusters: int = dataclasses.field(metadata=dict(static=True))
    candidates: int = dataclasses.field(default=1, metadata=dict(static=True))
    backend: str = dataclasses.field(default="auto", metadata=dict(static=True))
    host_scene: HostScene | None = dataclasses.field(default=None, metadata=dict(static=True))

    @property
    def group_size(self) -> int:
        """Clusters per group, ``G``."""
        return self.cluster_centers.shape[0] // self.group_centers.shape[0]

    @property
    def num_triangles(self) -> int:
        return int(np.asarray(self.valid).sum())

    def astype(self, dtype) -> MeshGeometry:
        """The same geometry with floating arrays in ``dtype``."""
        fields = ("triangles", "cluster_centers", "cluster_radii", "group_centers", "group_radii")
        return dataclasses.replace(self, **{f: jnp.asarray(getattr(self, f), dtype) for f in fields})

    def with_backend(self, backend: str) -> MeshGeometry:
        """The same geometry with patches found by ``backend`` (one of `BACKENDS`)."""
        _check_backend(backend, has_host_scene=self.host_scene is not None)
        return dataclasses.replace(self, backend=backend)

    @property
    def uses_host(self) -> bool:
        """Whether `contact_patch` finds hits on the host: ``backend`` resolved for `jax.default_backend`."""
        if self.backend == "auto":
            return self.host_scene is not None and jax.default_backend() == "cpu"
        return self.backend == "host"


def _check_backend(backend: str, has_host_scene: bool) -> None:
    if backend not in BACKENDS:
        raise JaxworkError(f"Contact backend must be one of {BACKENDS}, got {backend!r}.")
    if backend == "host" and not has_host_scene:
        raise JaxworkError(_NO_HOST_SCENE)


EMBREE_AVAILABLE = importlib.util.find_spec("embreex") is not None
"""Whether Embree (``embreex``, installed on x86-64) is there for the host backend; without it ``"auto"`` is the
raster."""

_NO_HOST_SCENE = "The host contact backend needs Embree (the embreex package) and a geometry made by bake_mesh."


MIN_RAYS_PER_THREAD = 20_000  # below this a second thread costs more than it saves


def host_threads() -> int:
    """Threads for the host backend's ray casts: the CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@lru_cache(maxsize=1)
def _thread_pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(host_threads(), thread_name_prefix="jaxwork-embree")


class HostScene:
    """Host side: an Embree scene of a baked geometry's valid triangles, and the first hits of pad rays in it.

    Compared (and hashed) by identity, so that it can be a static field of `MeshGeometry`: every copy of one
    baked geometry (e.g. `MeshGeometry.astype`) shares one scene, built on first use.
    """

    def __init__(self, triangles: np.ndarray, valid: np.ndarray):
        """``triangles: (N_c, 9, C)`` and ``valid: (N_c, C)`` as in `MeshGeometry`."""
        rows = np.asarray(triangles, np.float64).transpose(0, 2, 1).reshape(-1, 9)
        self.triangle_index = np.flatnonzero(np.asarray(valid).reshape(-1)).astype(np.int32)
        """Row of each scene triangle in the cluster-major triangle ordering ``(N_c · C)``, ``(T,)``."""
        v0, e1, e2 = (rows[self.triangle_index, 3 * i:3 * i + 3] for i in range(3))
        # Embree works in float32: coordinates relative to the centre keep its precision over the object. The
        # rays' arithmetic is too, in coordinate rows (3, R): numpy is slow over a trailing axis of length 3.
        self.center = 0.5 * (v0.min(axis=0) + v0.max(axis=0))
        outward = np.cross(e1, e2)  # (T, 3), unnormalised
        self.outward = np.ascontiguousarray(outward.T)  # (3, T)
        self.plane_offset = np.einsum("ij,ij->i", outward, v0 - self.center)  # outward · x on each plane, (T,)
        self._corners = np.stack([v0, v0 + e1, v0 + e2], axis=1) - self.center  # (T, 3, 3)
        # Embree's float32 distances are off by ~1e-9 m: casts start this far early, and step this far past a face.
        self.step = 1e-6 * max(1e-3, float(np.ptp(v0, axis=0).max()))
        self._scene = None

    def __repr__(self) -> str:
        return f"HostScene({len(self.triangle_index)} triangles)"

    def _embree(self):
        if self._scene is None:
            from embreex import mesh_construction, rtcore_scene

            # Shared corners as shared vertices, so that rays through edges find no cracks.
            vertices, corner_index = np.unique(self._corners.reshape(-1, 3).astype(np.float32), axis=0,
                                               return_inverse=True)
            scene = rtcore_scene.EmbreeScene()
            mesh_construction.TriangleMesh(scene, vertices, corner_index.reshape(-1, 3).astype(np.int32))
            self._scene = scene
        return self._scene

    def _cast(self, origins, directions, dists):
        """Embree's first-hit triangle per ray (−1: none), the rays split over `host_threads` threads (Embree
        runs without the GIL, so two threads nearly halve the time on two cores)."""
        scene, parts = self._embree(), min(host_threads(), -(-len(dists) // MIN_RAYS_PER_THREAD))
        if parts <= 1:
            return scene.run(origins, directions, dists=dists)
        bounds = np.linspace(0, len(dists), parts + 1).astype(int)
        pieces = [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        return np.concatenate(list(_thread_pool().map(
            lambda part: scene.run(origins[part], directions[part], dists=dists[part]), pieces)))

    def _next_hit(self, origins, directions, start, stop):
        """First hit of rays ``origins + h · directions`` (coordinate rows ``(3, R)`` each, relative to `center`)
        for depths ``h`` from ``start`` towards ``stop`` (``(R,)``, either order): scene triangle ``(R,)`` (−1:
        none), its exact depth ``h`` ``(R,)``, and whether it faces the ray (a front face) ``(R,)``."""
        forward = stop >= start
        cast_directions = directions if forward.all() else np.where(forward, directions, -directions)
        # Only the triangle: its depth is recomputed exactly, in float64. Embree takes (R, 3) views of the rows.
        triangle = self._cast((origins + start * directions).astype(np.float32).T,
                              cast_directions.astype(np.float32).T, np.abs(stop - start).astype(np.float32))
        found = triangle >= 0
        hit = np.where(found, triangle, 0)
        normal = self.outward.take(hit, axis=1)  # (3, R)
        along = np.einsum("ij,ij->j", normal, directions)
        offset = self.plane_offset.take(hit) - np.einsum("ij,ij->j", normal, origins)
        depth = np.where(found, offset / np.where(found, along, 1.0), 0.0)
        return triangle, depth, along < 0

    def first_hits(self, origins: np.ndarray, rows: np.ndarray, travel: np.ndarray, samples: np.ndarray):
        """The raster's discrete decisions for pads ``(*, 3)`` origins, ``(*, 3, 3)`` frame rows (`pad_frame`)
        and ``(*,)`` travels, with ``P`` samples ``(P, 2)`` each.

        Returns, each ``(*, P)`` unless said: the row of the first front-facing triangle within the travel in
        the cluster-major ordering of `MeshGeometry.triangles` (int32, 0 if none), whether there is one, whether
        the sample starts inside the object (the first surface ahead is a back face, or the nearest one behind,
        within `INSIDE_REACH`, a front face: closed surfaces alternate), and per pad ``(*,)`` whether some ray
        crossed more than `MAX_CROSSINGS` faces on its way.
        """
        batch, num_samples = travel.shape, samples.shape[0]
        origins = np.asarray(origins, np.float64).reshape(-1, 3)
        rows = np.asarray(rows, np.float64).reshape(-1, 3, 3)
        travel = np.asarray(travel, np.float64).reshape(-1)
        # A pad with a non-finite pose or travel casts nothing (its rays start at the centre, with no reach).
        finite_pad = np.isfinite(origins).all(-1) & np.isfinite(rows).all((-2, -1)) & np.isfinite(travel)
        if not finite_pad.all():
            origins = np.where(finite_pad[:, None], origins, self.center)
            rows = np.where(finite_pad[:, None, None], rows, np.eye(3)[[1, 2, 0]])
            travel = np.where(finite_pad, travel, -1.0)
        # Coordinate rows (3, R), relative to the centre; pad-major, as the samples of `pad_frame`'s rows.
        ray_origins = ((origins - self.center).T[:, :, None] + rows[:, 0].T[:, :, None] * samples[:, 0]
                       + rows[:, 1].T[:, :, None] * samples[:, 1]).reshape(3, -1)
        directions = np.repeat(rows[:, 2].T, num_samples, axis=1)
        reach = np.repeat(travel, num_samples)
        finite = np.repeat(finite_pad, num_samples)
        num_rays = len(reach)
        winner, front, inside = np.zeros(num_rays, np.int64), np.zeros(num_rays, bool), np.zeros(num_rays, bool)
        unfinished = np.zeros(num_rays, bool)

        def march(rays, start, stop, decide):
            """Hits of ``rays`` one by one from depth ``start`` towards ``stop``; ``decide(rays, triangle, depth,
            facing)`` says which rays go on past their hit."""
            jump = np.full(rays.size, self.step)
            for _ in range(MAX_CROSSINGS):
                every = rays.size == num_rays  # no copies for the first pass over every ray
                ray_stop = stop if every else stop[rays]
                triangle, depth, facing = self._next_hit(ray_origins if every else ray_origins[:, rays],
                                                         directions if every else directions[:, rays], start,
                                                         ray_stop)
                going_on = decide(rays, triangle, depth, facing)  # a face met again is decided again, the same way
                sign = np.where(ray_stop >= start, 1.0, -1.0)
                # At grazing angles Embree's float32 distance can be off by more than a step and meet the face
                # just passed: start further on, twice as far each time.
                again = (depth - start) * sign < 0
                jump = np.where(again, 2 * jump, self.step)
                start = np.where(again, start, depth) + sign * jump
                rays, start, jump = rays[going_on], start[going_on], jump[going_on]
                if rays.size == 0:
                    return
            unfinished[rays] = True

        def behind(rays, triangle, depth, facing):
            hit = (triangle >= 0) & (depth < 0) & (depth >= -INSIDE_REACH)
            inside[rays[hit]] |= facing[hit]
            return (triangle >= 0) & (depth >= 0)  # ahead of the pad after all: look further back

        def ahead(rays, triangle, depth, facing):
            hit = (triangle >= 0) & (depth >= 0) & (depth <= reach[rays])
            hit_ahead[rays[hit]] = True
            facing_pad = hit & facing
            winner[rays[facing_pad]], front[rays[facing_pad]] = triangle[facing_pad], True
            # The raster keeps the first front face, skipping back faces; a back face first: the ray starts inside.
            inside[rays[hit & ~facing_pad]] = True
            return (hit & ~facing_pad) | ((triangle >= 0) & (depth < 0))

        everywhere = np.flatnonzero(finite)
        hit_ahead = np.zeros(num_rays, bool)
        march(everywhere, np.full(everywhere.size, -self.step), reach, ahead)
        # A closed surface met first from outside (a front face) has a back face or nothing just behind: only rays
        # that meet nothing within the travel look behind.
        missed = np.flatnonzero(finite & ~hit_ahead)
        march(missed, np.full(missed.size, self.step), np.full(num_rays, -INSIDE_REACH), behind)
        shape = batch + (num_samples,)
        winner = np.where(front, self.triangle_index[winner], 0).astype(np.int32)
        return (winner.reshape(shape), front.reshape(shape), inside.reshape(shape),
                unfinished.reshape(shape).any(axis=-1))


def _spatial_order(points: np.ndarray, leaf: int) -> np.ndarray:
    """Order points ``(N, 3)`` so that every aligned run of ``leaf·2^k`` is compact: recursive median splits
    along the longest axis, cut at multiples of ``leaf`` (the leaves of a kd-tree, left to right)."""
    order = np.empty(len(points), dtype=np.int64)
    stack = [(np.arange(len(points)), 0)]
    while stack:
        index, start = stack.pop()
        if len(index) <= leaf:
            order[start:start + len(index)] = index
            continue
        p = points[index]
        axis = np.argmax(p.max(axis=0) - p.min(axis=0))
        cut = max(leaf, (len(index) // 2 // leaf) * leaf)
        part = np.argpartition(p[:, axis], cut - 1)
        stack.append((index[part[:cut]], start))
        stack.append((index[part[cut:]], start + cut))
    return order


def _bounding_spheres(points: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres around point sets ``(N, M, 3)`` (masked ``(N, M)``): AABB centre, farthest-point radius;
    an empty set gets radius −1."""
    empty = ~mask.any(axis=1, keepdims=True)
    lo = np.where(mask[..., None], points, np.inf).min(axis=1)
    hi = np.where(mask[..., None], points, -np.inf).max(axis=1)
    center = 0.5 * (np.where(empty, 0.0, lo) + np.where(empty, 0.0, hi))
    dist = np.where(mask, np.linalg.norm(points - center[:, None], axis=-1), 0.0).max(axis=1)
    radius = np.where(empty[:, 0], -1.0, dist * (1 + 1e-9) + 1e-12)
    return center, radius


def _prism_entry(centers, radii, half_w, half_h, travel_max, far):
    """Entry depth of bounding spheres into a pad's swept prism, ``far`` where they miss it.

    ``centers`` are in the pad frame: (across the width, across the height, along the closing direction).
    The prism reaches `INSIDE_REACH` behind the pad too, so that a pad starting inside the object is seen.
    """
    overlaps = ((jnp.abs(centers[..., 0]) <= half_w + radii) & (jnp.abs(centers[..., 1]) <= half_h + radii)
                & (centers[..., 2] + radii >= -INSIDE_REACH) & (centers[..., 2] - radii <= travel_max) & (radii >= 0))
    return jnp.where(overlaps, centers[..., 2] - radii, far)


def _unit_perpendicular(v, rng):
    w = rng.normal(size=3)
    w -= (w @ v) * v
    return w / np.linalg.norm(w)


def random_pad_placements(mesh, gripper, num, seed=0):
    """``num`` pad frames ``(origin (3,), rows (3, 3))`` near random surface points of ``mesh``: closing along
    the inward normal tilted by up to 25°, rolled at random, shifted across the pad by up to half its size
    (so rims and edges are included). Host side; used to calibrate culling budgets."""
    rng = np.random.default_rng(seed)
    points, faces = trimesh.sample.sample_surface(mesh, num, seed=seed)
    placements = []
    for p, n in zip(points, mesh.face_normals[faces], strict=True):
        d = -n + np.tan(np.deg2rad(25)) * rng.uniform() * _unit_perpendicular(n, rng)
        d /= np.linalg.norm(d)
        a = _unit_perpendicular(d, rng)
        rows = np.stack([a, np.cross(d, a), d])
        shift = rng.uniform(-0.5, 0.5, size=2) * (gripper.pad_width, gripper.pad_height)
        placements.append((p - 0.25 * gripper.max_opening * d - shift @ rows[:2], rows))
    return placements


def _calibrate_budgets(mesh, cluster_spheres, group_spheres, group_size, gripper, placements, seed):
    """Groups and clusters per pad that random placements need, from exact (Embree) first touches."""
    samples = gripper.pad_samples
    travel = 0.5 * gripper.max_opening
    half = 0.5 * np.array([gripper.pad_width, gripper.pad_height])
    need_groups, need_clusters = 1, 1
    for origin, rows in random_pad_placements(mesh, gripper, placements, seed):
        ray_origins = origin + samples @ rows[:2]
        hits, ray_index, _ = mesh.ray.intersects_location(
            ray_origins, np.tile(rows[2], (len(samples), 1)), multiple_hits=False)
        t_hit = (hits - ray_origins[ray_index]) @ rows[2]
        t_hit = t_hit[(t_hit >= 0) & (t_hit <= travel)]
        if len(t_hit) == 0:
            continue
        window_end = t_hit.min() + gripper.contact_depth

        def meets(spheres, origin=origin, rows=rows):
            local = (spheres[0] - origin) @ rows.T
            r = spheres[1]
            return (np.all(np.abs(local[:, :2]) <= half + r[:, None], axis=1) & (local[:, 2] + r >= -INSIDE_REACH)
                    & (local[:, 2] - r <= travel) & (r >= 0)), local[:, 2] - r

        group_meets, group_entry = meets(group_spheres)
        relevant = group_meets & (group_entry <= window_end)
        need_groups = max(need_groups, int(relevant.sum()))
        cluster_meets, _ = meets(cluster_spheres)
        need_clusters = max(need_clusters, int((cluster_meets.reshape(-1, group_size) & relevant[:, None]).sum()))
    return need_groups, need_clusters


def bake_mesh(mesh: trimesh.Trimesh, gripper: ParallelJawGripper | None = None, cluster_size: int = 16,
              group_size: int = 16, max_groups: int | None = None, max_clusters: int | None = None,
              calibration_placements: int = 256, seed: int = 0, backend: str = "auto") -> MeshGeometry:
    """Host side, once per object and gripper: subdivide and cluster the mesh for `contact_patch`.

    Args:
        mesh: a watertight triangle mesh in the object frame (m) with outward normals.
        gripper: the pad the geometry is baked for (default `ParallelJawGripper()`): edges are subdivided
            below 0.9 × its sample spacing, and the budgets are calibrated for its pad.
        cluster_size, group_size: triangles per cluster ``C``, clusters per group ``G``.
        max_groups, max_clusters: groups (``K_g``) and clusters (``K``) gathered per pad. By default
            1.25 × the most that ``calibration_placements`` random pad placements need, from exact Embree
            ray casts; `ContactPatch.culling_overflow` flags a patch that needed more.
        backend: how patches find their hits, one of `BACKENDS` (`MeshGeometry.backend`).
    """
    _check_backend(backend, has_host_scene=EMBREE_AVAILABLE)
    gripper = gripper or ParallelJawGripper()
    spacing = min(gripper.pad_width / gripper.grid[0], gripper.pad_height / gripper.grid[1])
    # A triangle whose edges are shorter than n·spacing holds at most n samples per pad axis and tests n²
    # candidates. Subdivide for n = 1 unless that multiplies the triangles by more than 2.5 (then n = 2).
    options = [trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, 0.95 * n * spacing) for n in (1, 2)]
    candidates = 1 if len(options[0][1]) <= 2.5 * len(options[1][1]) else 2
    vertices, faces = options[candidates - 1]
    fine = trimesh.Trimesh(vertices, faces, process=False)
    triangles = np.asarray(fine.triangles, dtype=np.float64)
    order = _spatial_order(triangles.mean(axis=1), cluster_size)
    block = cluster_size * group_size
    num_groups = -(-len(order) // block)
    num_clusters = num_groups * group_size
    index = np.full(num_clusters * cluster_size, -1, dtype=np.int64)
    index[:len(order)] = order
    valid = (index >= 0).reshape(num_clusters, cluster_size)
    tri = triangles[np.maximum(index, 0)].reshape(num_clusters, cluster_size, 3, 3)
    cluster_spheres = _bounding_spheres(tri.reshape(num_clusters, -1, 3), np.repeat(valid, 3, axis=1))
    group_spheres = _bounding_spheres(tri.reshape(num_groups, -1, 3),
                                      np.repeat(valid.reshape(num_groups, -1), 3, axis=1))
    if max_groups is None or max_clusters is None:
        need_groups, need_clusters = _calibrate_budgets(fine, cluster_spheres, group_spheres, group_size,
                                                        gripper, calibration_placements, seed)
        max_groups = max_groups or int(np.ceil(1.25 * need_groups))
        max_clusters = max_clusters or int(np.ceil(1.25 * need_clusters))
    max_groups = int(min(max_groups, num_groups))
    rows = np.concatenate([tri[:, :, 0], tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]], axis=-1)
    triangles = rows.transpose(0, 2, 1)
    return MeshGeometry(
        triangles=jnp.asarray(triangles),
        valid=jnp.asarray(valid),
        cluster_centers=jnp.asarray(cluster_spheres[0]),
        cluster_radii=jnp.asarray(cluster_spheres[1]),
        group_centers=jnp.asarray(group_spheres[0]),
        group_radii=jnp.asarray(group_spheres[1]),
        max_groups=max_groups,
        max_clusters=int(min(max_clusters, max_groups * group_size)),
        candidates=candidates,
        backend=backend,
        host_scene=HostScene(triangles, valid) if EMBREE_AVAILABLE else None,
    )


_BAKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # object → {gripper: MeshGeometry}


def baked_geometry(obj, gripper: ParallelJawGripper | None = None) -> MeshGeometry:
    """`bake_mesh` of ``obj.mesh`` (an `objects.ObjectModel`) for ``gripper`` (default `ParallelJawGripper()`),
    baked once per object and gripper and kept as long as the object lives."""
    gripper = gripper or ParallelJawGripper()
    per_gripper = _BAKED.setdefault(obj, {})
    if gripper not in per_gripper:
        per_gripper[gripper] = bake_mesh(obj.mesh, gripper)
    return per_gripper[gripper]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactPatch:
    """One jaw's contact patch: ``P`` pad samples (leading batch axes ``*`` allowed, e.g. ``(2,)`` jaws).

    Attributes:
        points: contact points on the object surface, ``(*, P, 3)`` (object frame, m). Samples out of contact
            hold their ray's point at full travel, so every entry is finite.
        normals: inward unit surface normals (into the object), ``(*, P, 3)``; the closing direction out of
            contact.
        areas: object-surface area each sample stands for, ``(*, P)`` (m²); 0 out of contact.
        weights: pressure weights, ``(*, P)``, proportional to pad deformation, summing to 1 (0 if no contact).
        deformation: pad deformation ``δ_j`` (m), ``(*, P)``.
        mask: samples in contact, ``(*, P)``.
        closing_direction: the jaw's closing direction, ``(*, 3)``.
        travel: pad travel from the open position to first touch (m), ``(*,)``.
        touches: the jaw touches the object within its travel, ``(*,)``.
        too_wide: some pad sample starts inside the object (seen up to `INSIDE_REACH` behind the pad): it is
            wider than the opening there, ``(*,)``.
        culling_overflow: the contact window may reach triangles that were not gathered, or more ray–triangle
            pairs hit than the ``HITS_PER_SAMPLE · P`` slots that are kept, ``(*,)``.
    """

    points: jax.Array
    normals: jax.Array
    areas: jax.Array
    weights: jax.Array
    deformation: jax.Array
    mask: jax.Array
    closing_direction: jax.Array
    travel: jax.Array
    touches: jax.Array
    too_wide: jax.Array
    culling_overflow: jax.Array

    @property
    def area(self) -> jax.Array:
        """Contact area (m²), ``(*,)``."""
        return jnp.sum(self.areas, axis=-1)

    @property
    def center_of_pressure(self) -> jax.Array:
        """Pressure-weighted centre ``c = Σ w_j r_j``, ``(*, 3)``; the mean ray point if empty."""
        cop = jnp.sum(self.weights[..., None] * self.points, axis=-2)
        return jnp.where(self.touches[..., None], cop, jnp.mean(self.points, axis=-2))

    @property
    def mean_normal(self) -> jax.Array:
        """Pressure-weighted mean inward normal, unit, ``(*, 3)`` (the closing direction if empty)."""
        n, _ = safe_normalize(jnp.sum(self.weights[..., None] * self.normals, axis=-2))
        return jnp.where(self.touches[..., None], n, self.closing_direction)

    def normal_wrench(self) -> jax.Array:
        """Wrench of unit total normal pressure, ``(*, 6)`` = (force, torque about `center_of_pressure`)."""
        force = jnp.sum(self.weights[..., None] * self.normals, axis=-2)
        arm = self.points - self.center_of_pressure[..., None, :]
        torque = jnp.sum(self.weights[..., None] * jnp.cross(arm, self.normals), axis=-2)
        return jnp.concatenate([force, torque], axis=-1)


def pad_frame(grasp: Grasp, jaw: int) -> tuple[jax.Array, jax.Array]:
    """Pad origin ``(3,)`` of jaw ``jaw`` before closing, and rotation rows ``(3, 3)``: gripper ``y``,
    gripper ``z`` and the closing direction, all in the object frame."""
    axes = grasp.axes
    side = JAW_SIDES[jaw]
    origin = grasp.center + side * 0.5 * grasp.width * axes[:, 0]
    return origin, jnp.stack([axes[:, 1], axes[:, 2], -side * axes[:, 0]])


def _sortable_keys(depth: jax.Array, index: jax.Array, index_bits: int) -> jax.Array:
    """Integer keys ordered like ``depth ≥ 0`` whose low ``index_bits`` bits carry ``index`` (float32 keeps
    ``23 − index_bits`` mantissa bits: ties closer than ~1e-3 relative resolve by index)."""
    int_dtype = jnp.int64 if depth.dtype == jnp.float64 else jnp.int32
    bits = jax.lax.bitcast_convert_type(depth, int_dtype)  # monotonic for non-negative floats
    return (bits >> index_bits << index_bits) | index.astype(int_dtype)


def contact_patch(geometry: MeshGeometry, gripper: ParallelJawGripper, grasp: Grasp, jaw: int) -> ContactPatch:
    """REACH contact patch of jaw ``jaw`` (0 or 1) for one grasp. Differentiable in the grasp pose.

    ``jit``/``vmap`` over grasps at the call site; ``geometry`` must come from `bake_mesh` with the same
    gripper and share the grasp's dtype (`MeshGeometry.astype`). Its `MeshGeometry.backend` picks how hits are
    found; both backends give the same patch.
    """
    origin, rows = pad_frame(grasp, jaw)
    travel_max = 0.5 * grasp.width  # jaws close symmetrically and meet at the centre
    if geometry.uses_host:
        hits = host_first_hits(geometry, gripper, origin, rows, travel_max)
        return _host_patch(geometry, gripper, jaw, origin, rows, travel_max, hits)
    return _raster_patch(geometry, gripper, jaw, origin, rows, travel_max)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PadHits:
    """The discrete part of pads' patches, from `host_first_hits` (leading batch axes ``*``, e.g. jaws).

    Attributes:
        winner: each sample's first front-facing triangle within the travel, as a row of the cluster-major
            ordering of `MeshGeometry.triangles` (``cluster · C + slot``), ``(*, P)`` int32; 0 if none.
        has_front: the sample has such a triangle, ``(*, P)``.
        inside: the sample starts inside the object, ``(*, P)``.
        overflow: some ray crossed more than `MAX_CROSSINGS` back faces, ``(*,)``.
    """

    winner: jax.Array
    has_front: jax.Array
    inside: jax.Array
    overflow: jax.Array


def host_first_hits(geometry: MeshGeometry, gripper: ParallelJawGripper, origin: jax.Array, rows: jax.Array,
                    travel_max: jax.Array) -> PadHits:
    """Embree's first hits for pads with origins ``(*, 3)``, frame rows ``(*, 3, 3)`` (`pad_frame`) and travels
    ``(*,)``, found on the host by one `jax.pure_callback`: under ``vmap`` it runs once for the whole batch.
    Not differentiable (indices and flags); the inputs are taken under ``stop_gradient``."""
    if geometry.host_scene is None:
        raise JaxworkError(_NO_HOST_SCENE)
    scene, samples = geometry.host_scene, np.asarray(gripper.pad_samples)
    batch, num_samples = travel_max.shape, gripper.num_samples
    shapes = PadHits(winner=jax.ShapeDtypeStruct(batch + (num_samples,), jnp.int32),
                     has_front=jax.ShapeDtypeStruct(batch + (num_samples,), jnp.bool_),
                     inside=jax.ShapeDtypeStruct(batch + (num_samples,), jnp.bool_),
                     overflow=jax.ShapeDtypeStruct(batch, jnp.bool_))

    def on_host(origin, rows, travel_max):
        return PadHits(*scene.first_hits(np.asarray(origin), np.asarray(rows), np.asarray(travel_max), samples))

    inputs = jax.lax.stop_gradient((origin, rows, travel_max))
    return jax.pure_callback(on_host, shapes, *inputs, vmap_method="broadcast_all")


def _host_patch(geometry, gripper, jaw, origin, rows, travel_max, hits: PadHits) -> ContactPatch:
    """One jaw's patch from its host hits ``hits`` (fields ``(P,)``, ``()``): the winning triangles' exact depth."""
    cluster_size = geometry.triangles.shape[2]
    block = geometry.triangles[hits.winner // cluster_size, :, hits.winner % cluster_size]  # (P, 9)
    front = _pad_triangles([block[:, i] for i in range(9)], origin, rows)
    return _reach_window(front, hits.has_front, hits.inside, origin, rows, travel_max, gripper, jaw,
                         culling_overflow=hits.overflow)


def _pad_triangles(coords, origin, rows) -> _PadTriangles:
    """Triangles given as the nine coordinate rows of `MeshGeometry.triangles` (``v0``, ``e1``, ``e2``, x/y/z
    each; every row ``(T,)``), in the pad frame with ``origin`` and ``rows``."""
    rotate = lambda i, r: coords[i] * rows[r, 0] + coords[i + 1] * rows[r, 1] + coords[i + 2] * rows[r, 2]  # noqa: E731
    shift = rows @ origin
    return _PadTriangles(*(rotate(0, r) - shift[r] for r in range(3)), *(rotate(3, r) for r in range(3)),
                         *(rotate(6, r) for r in range(3)))


def _raster_patch(geometry, gripper, jaw, origin, rows, travel_max) -> ContactPatch:
    """One jaw's patch with hits found by rasterising the gathered clusters into the pad grid."""
    dtype = travel_max.dtype
    far = big(dtype)
    half_w, half_h = 0.5 * gripper.pad_width, 0.5 * gripper.pad_height
    n_y, n_z = gripper.grid
    num_samples = n_y * n_z
    group_size = geometry.group_size
    to_pad = lambda p: (p - origin) @ rows.T  # noqa: E731

    # 1. Nearest groups along the closing direction that meet the pad's swept prism (top_k sorts them).
    num_groups = geometry.group_centers.shape[0]
    k_g = geometry.max_groups
    group_entry = _prism_entry(jax.lax.stop_gradient(to_pad(geometry.group_centers)), geometry.group_radii,
                               half_w, half_h, travel_max, far)
    neg_entry, groups = jax.lax.top_k(-group_entry, min(k_g + 1, num_groups))
    next_group_entry = -neg_entry[k_g] if num_groups > k_g else jnp.asarray(far, dtype)
    groups, group_entry = groups[:k_g], -neg_entry[:k_g]

    # 2. Their clusters that meet the prism, nearest groups first, up to K.
    candidates = (groups[:, None] * group_size + jnp.arange(group_size)).reshape(-1)
    cluster_entry = _prism_entry(jax.lax.stop_gradient(to_pad(geometry.cluster_centers[candidates])),
                                 geometry.cluster_radii[candidates], half_w, half_h, travel_max, far)
    candidate_group_entry = jnp.repeat(group_entry, group_size)
    meets = (cluster_entry < far) & (candidate_group_entry < far)
    k = geometry.max_clusters
    num_candidates = candidates.shape[0]
    picked = jnp.nonzero(meets, size=k + 1, fill_value=num_candidates)[0]
    first_dropped, picked = picked[k], picked[:k]
    picked_ok = picked < num_candidates
    clusters = candidates[jnp.minimum(picked, num_candidates - 1)]
    dropped_entry = jnp.where(first_dropped < num_candidates,
                              candidate_group_entry[jnp.minimum(first_dropped, num_candidates - 1)], far)

    # 3. Rasterise: each triangle tests the one pad sample its footprint can hold. Structure-of-arrays
    #    (every coordinate its own (K·C,) row, in the pad frame) keeps this one elementwise loop on CPU.
    block = geometry.triangles[clusters]  # (K, 9, C)
    tri = _pad_triangles([block[:, i].reshape(-1) for i in range(9)], origin, rows)
    # In the pad frame det = (e1 × e2)·(a × b) and a × b = ±closing direction (rows are left-handed for jaw 1),
    # so its sign tells whether the outward normal faces the pad.
    handedness = -JAW_SIDES[jaw]
    facing = handedness * tri.det()  # < 0: the face looks back at the pad
    usable = (geometry.valid[clusters] & picked_ok[:, None]).reshape(-1)
    step_a, step_b = gripper.pad_width / n_y, gripper.pad_height / n_z
    n_c = geometry.candidates
    offsets = jnp.arange(n_c, dtype=dtype)
    cell_a = (jnp.ceil((tri.min_a() + half_w) / step_a - 0.5)[:, None] + offsets).repeat(n_c, axis=1)
    cell_b = jnp.tile(jnp.ceil((tri.min_b() + half_h) / step_b - 0.5)[:, None] + offsets, (1, n_c))
    q_a = (cell_a + 0.5) * step_a - half_w  # (T, n_c²): the only samples this triangle can contain
    q_b = (cell_b + 0.5) * step_b - half_h
    ok = (usable[:, None] & (cell_a >= 0) & (cell_a < n_y) & (cell_b >= 0) & (cell_b < n_z)
          & (q_a <= tri.max_a()[:, None]) & (q_b <= tri.max_b()[:, None]))
    lam1, lam2, h = _PadTriangles(*(row[:, None] for row in tri)).barycentric_depth(q_a, q_b)
    inside_triangle = ok & (lam1 >= 0) & (lam2 >= 0) & (lam1 + lam2 <= 1)
    cell = cell_a.astype(jnp.int32) * n_z + cell_b.astype(jnp.int32)
    sample = jnp.where(inside_triangle & (h >= 0) & (h <= travel_max), cell, num_samples).reshape(-1)
    behind = jnp.where(inside_triangle & (h < 0) & (h >= -INSIDE_REACH), cell, num_samples).reshape(-1)

    num_tri = facing.shape[0]
    index_bits = max(1, int(np.ceil(np.log2(num_tri + 1))))
    # Only the (triangle, sample) pairs that hit go into the scatter-mins, compacted to a fixed number of slots:
    # XLA's CPU scatter is costly per entry, and of the K·C·n² pairs a few per sample hit (`HITS_PER_SAMPLE`).
    # The compaction is a prefix sum and a binary search (no scatter); a min is order-free, so the result is
    # exactly that of scattering every pair.
    hit = (sample < num_samples) | (behind < num_samples)
    pair, filled, too_many_hits = compact_positions(hit, min(hit.shape[0], HITS_PER_SAMPLE * num_samples))
    sample = jnp.where(filled, sample[pair], num_samples)
    behind = jnp.where(filled, behind[pair], num_samples)
    triangle = pair // (n_c * n_c)
    h_pair = jax.lax.stop_gradient(h.reshape(-1)[pair])
    keys = _sortable_keys(jnp.maximum(h_pair, 0.0), triangle, index_bits)
    none = jnp.iinfo(keys.dtype).max
    first_front = jnp.full(num_samples + 1, none, keys.dtype).at[sample].min(
        jnp.where(facing[triangle] < 0, keys, none))
    first_any = jnp.full(num_samples + 1, none, keys.dtype).at[sample].min(keys)
    behind_keys = _sortable_keys(jnp.maximum(-h_pair, 0.0), triangle, index_bits)
    last_behind = jnp.full(num_samples + 1, none, keys.dtype).at[behind].min(behind_keys)
    first_front, first_any, last_behind = first_front[:-1], first_any[:-1], last_behind[:-1]
    index_mask = (1 << index_bits) - 1
    has_front = first_front != none
    has_any = first_any != none
    winner = jnp.where(has_front, first_front & index_mask, 0).astype(jnp.int32)
    any_winner = jnp.where(has_any, first_any & index_mask, 0).astype(jnp.int32)
    behind_winner = jnp.where(last_behind != none, last_behind & index_mask, 0).astype(jnp.int32)
    # A sample starts inside the object if the first surface ahead is a back face, or the nearest one behind
    # is a front face (closed surfaces alternate).
    inside = ((has_any & (first_any < first_front) & (facing[any_winner] >= 0))
              | ((last_behind != none) & (facing[behind_winner] < 0)))

    # Triangles not gathered lie at least as deep as the first entry that was dropped.
    samples = jnp.asarray(gripper.pad_samples, dtype)
    _, _, t_any = tri.take(any_winner).barycentric_depth(samples[:, 0], samples[:, 1])
    window_end = jax.lax.stop_gradient(jnp.min(jnp.where(has_any, t_any, far))) + gripper.contact_depth
    touches = jnp.any(inside | has_front)
    overflow = (touches & ((next_group_entry <= window_end) | (dropped_entry <= window_end))) | too_many_hits
    return _reach_window(tri.take(winner), has_front, inside, origin, rows, travel_max, gripper, jaw,
                         culling_overflow=overflow)


def _reach_window(front: _PadTriangles, has_front, inside, origin, rows, travel_max, gripper, jaw,
                  culling_overflow) -> ContactPatch:
    """Steps 4–5, shared by both backends: the exact, differentiable depth of each sample's first front-facing
    triangle ``front`` (rows ``(P,)``, pad frame), then the REACH window. ``has_front``, ``inside``: ``(P,)``."""
    dtype = travel_max.dtype
    far = big(dtype)
    samples = jnp.asarray(gripper.pad_samples, dtype)

    # 4. Exact, differentiable depth of each sample's first front-facing hit.
    _, _, t_front = front.barycentric_depth(samples[:, 0], samples[:, 1])
    t = jnp.where(inside, 0.0, jnp.where(has_front, t_front, far))
    has_hit = inside | has_front

    # 5. REACH window: first touch, then press in by contact_depth.
    t_first = jnp.min(jnp.where(has_hit, t, far))
    touches = jnp.any(has_hit)
    depth = gripper.contact_depth
    in_contact = has_hit & (t <= t_first + depth)
    deformation = jnp.where(in_contact, t_first + depth - t, 0.0)
    weights = safe_div(deformation, jnp.sum(deformation))

    handedness = -JAW_SIDES[jaw]
    normals = handedness * front.unit_normals() @ rows  # pad frame -> object frame
    n_in = jnp.where(has_front[:, None], -normals, rows[2])
    areas = jnp.where(in_contact, gripper.cell_area / jnp.maximum(jnp.abs(n_in @ rows[2]), _GRAZING_COS), 0.0)
    t_point = jnp.where(has_hit, t, travel_max)
    return ContactPatch(
        points=origin + samples @ rows[:2] + t_point[:, None] * rows[2],
        normals=jnp.where(in_contact[:, None], n_in, rows[2]),
        areas=areas,
        weights=weights,
        deformation=deformation,
        mask=in_contact,
        closing_direction=rows[2],
        travel=jnp.where(touches, t_first, travel_max),
        touches=touches,
        too_wide=jnp.any(inside),
        culling_overflow=culling_overflow,
    )


class _PadTriangles(NamedTuple):
    """Triangles in a pad frame, one row per coordinate: ``a`` across the width, ``b`` across the height,
    ``h`` along the closing direction; ``v0`` a vertex, ``e1``, ``e2`` the edges from it. Each ``(T,)``."""

    v0_a: jax.Array
    v0_b: jax.Array
    v0_h: jax.Array
    e1_a: jax.Array
    e1_b: jax.Array
    e1_h: jax.Array
    e2_a: jax.Array
    e2_b: jax.Array
    e2_h: jax.Array

    def min_a(self):
        return self.v0_a + jnp.minimum(jnp.minimum(0.0, self.e1_a), self.e2_a)

    def max_a(self):
        return self.v0_a + jnp.maximum(jnp.maximum(0.0, self.e1_a), self.e2_a)

    def min_b(self):
        return self.v0_b + jnp.minimum(jnp.minimum(0.0, self.e1_b), self.e2_b)

    def max_b(self):
        return self.v0_b + jnp.maximum(jnp.maximum(0.0, self.e1_b), self.e2_b)

    def det(self):
        return self.e1_a * self.e2_b - self.e2_a * self.e1_b

    def unit_normals(self) -> jax.Array:
        """Unit ``e1 × e2`` in pad coordinates, ``(T, 3)``; sign flipped by the pad frame's handedness."""
        cross = jnp.stack([self.e1_b * self.e2_h - self.e1_h * self.e2_b,
                           self.e1_h * self.e2_a - self.e1_a * self.e2_h,
                           self.e1_a * self.e2_b - self.e1_b * self.e2_a], axis=-1)
        return safe_normalize(cross, min_norm=1e6 * jnp.finfo(cross.dtype).tiny)[0]  # |e1 × e2| ~ 1e-6 m²

    def take(self, index: jax.Array) -> _PadTriangles:
        return _PadTriangles(*(row[index] for row in self))

    def barycentric_depth(self, q_a, q_b):
        """Barycentric coordinates and depth where the ray through ``(q_a, q_b)`` along the closing direction
        meets each triangle: solve ``[e1 e2]_ab λ = q − v0_ab``, then ``h = v0_h + λ · (e1_h, e2_h)``.
        Edge-on triangles (no projected area) return λ = −1, a miss."""
        det = self.det()
        scale = jnp.abs(self.e1_a * self.e2_b) + jnp.abs(self.e2_a * self.e1_b)
        ok = jnp.abs(det) > 1e3 * jnp.finfo(det.dtype).eps * scale
        inv = safe_div(1.0, jnp.where(ok, det, 1.0))
        da, db = q_a - self.v0_a, q_b - self.v0_b
        lam1 = jnp.where(ok, (self.e2_b * da - self.e2_a * db) * inv, -1.0)
        lam2 = jnp.where(ok, (self.e1_a * db - self.e1_b * da) * inv, -1.0)
        return lam1, lam2, self.v0_h + lam1 * self.e1_h + lam2 * self.e2_h


def grasp_pad_frames(grasp: Grasp) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Both jaws' pad origins ``(2, 3)``, frame rows ``(2, 3, 3)`` (`pad_frame`) and travels ``(2,)``."""
    origins, rows = (jnp.stack(xs) for xs in zip(*(pad_frame(grasp, jaw) for jaw in (0, 1)), strict=True))
    return origins, rows, jnp.broadcast_to(0.5 * grasp.width, (2,))


_batched_pad_frames = jax.jit(jax.vmap(grasp_pad_frames))


def grasp_hits(geometry: MeshGeometry, gripper: ParallelJawGripper, grasps: Grasp) -> PadHits:
    """Host side: both jaws' `PadHits` for a batch of grasps ``(n,)`` (fields ``(n, 2, P)``, ``(n, 2)``), one
    Embree call for the batch. Passing them to `grasp_patches` keeps the host call out of a compiled program
    (a program with a host callback cannot be kept in JAX's persistent compilation cache)."""
    if geometry.host_scene is None:
        raise JaxworkError(_NO_HOST_SCENE)
    origins, rows, travel = (np.asarray(x) for x in _batched_pad_frames(grasps))
    return PadHits(*(jnp.asarray(x) for x in geometry.host_scene.first_hits(
        origins, rows, travel, np.asarray(gripper.pad_samples))))


def grasp_patches(geometry: MeshGeometry, gripper: ParallelJawGripper, grasp: Grasp,
                  hits: PadHits | None = None) -> ContactPatch:
    """Both jaws' patches for one grasp, stacked along a leading jaw axis: fields ``(2, ...)``. With the host
    backend both jaws' hits come from one host call, or from ``hits`` (fields ``(2, P)``, `grasp_hits`)."""
    if geometry.uses_host or hits is not None:
        origins, rows, travel_max = grasp_pad_frames(grasp)
        if hits is None:
            hits = host_first_hits(geometry, gripper, origins, rows, travel_max)
        patches = [_host_patch(geometry, gripper, jaw, origins[jaw], rows[jaw], travel_max[jaw],
                               jax.tree.map(lambda x, j=jaw: x[j], hits)) for jaw in (0, 1)]
    else:
        patches = [contact_patch(geometry, gripper, grasp, jaw) for jaw in (0, 1)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *patches)
