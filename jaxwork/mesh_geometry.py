"""Meshes baked for pad ray casts (host side): `MeshGeometry`, `bake_mesh`, and Embree's first hits (`HostScene`).

All rays of a pad are parallel, so casting them is rasterising the mesh into the pad's grid (a z-buffer, in
`jaxwork.contact`). For that, `bake_mesh` (once per object and gripper) subdivides the mesh until every edge is
shorter than the pad-sample spacing, so a triangle covers at most one sample, and groups triangles into clusters
(``C`` triangles) and groups of clusters (``G``), each with a bounding sphere; how many groups and clusters a pad
gathers is calibrated on random pad placements by exact ray casts. `baked_geometry` keeps one bake per object and
gripper.

On CPU the discrete part of a patch (which triangle each pad sample hits first) is found on the host instead:
`HostScene.first_hits` makes the raster's decisions with Embree, for a whole batch of pads at once
(``backend="host"``: `MeshGeometry.backend`). numpy and Embree; JAX only holds `MeshGeometry`'s arrays.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import weakref
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from .errors import JaxworkError
from .gripper import ParallelJawGripper

INSIDE_REACH = 0.01
"""How far (m) behind each pad a surface is looked for: a pad sample that starts inside the object flags it as
wider than the opening there (`contact.ContactPatch.too_wide`), for objects up to 2 cm wider than the opening."""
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

        def cast(x):
            if isinstance(x, jax.core.Tracer) or jnp.dtype(x.dtype) == jnp.dtype(dtype):
                return jnp.asarray(x, dtype)
            return jax.device_put(np.asarray(x).astype(dtype))  # on the host: no program per mesh size

        return dataclasses.replace(self, **{f: cast(getattr(self, f)) for f in fields})

    def padded(self, num_groups: int, max_groups: int | None = None, max_clusters: int | None = None
               ) -> MeshGeometry:
        """The same geometry with ``num_groups ≥ N_g`` groups and, where given, larger gather budgets, so that
        meshes of different sizes share compiled shapes (`jaxwork.chunking.bucket`). Padding groups hold
        padding clusters (radius −1, no valid triangle) that never meet a pad and are never a host hit, so
        every patch is that of the geometry itself; larger budgets gather more of the clusters that meet a pad,
        which changes only a patch that set `ContactPatch.culling_overflow` under the smaller ones."""
        extra = num_groups - self.group_centers.shape[0]
        if extra < 0:
            raise JaxworkError(f"Cannot pad a geometry of {self.group_centers.shape[0]} groups to {num_groups}.")
        G = self.group_size

        def grow(x, rows, fill):
            x = np.asarray(x)
            return jax.device_put(np.concatenate([x, np.full((rows,) + x.shape[1:], fill, x.dtype)])) if rows else x

        return dataclasses.replace(
            self, triangles=grow(self.triangles, extra * G, 0), valid=grow(self.valid, extra * G, False),
            cluster_centers=grow(self.cluster_centers, extra * G, 0), cluster_radii=grow(self.cluster_radii,
                                                                                          extra * G, -1),
            group_centers=grow(self.group_centers, extra, 0), group_radii=grow(self.group_radii, extra, -1),
            max_groups=max(self.max_groups, min(max_groups or 0, num_groups)),
            max_clusters=max(self.max_clusters, min(max_clusters or 0, num_groups * G)))

    def with_backend(self, backend: str) -> MeshGeometry:
        """The same geometry with patches found by ``backend`` (one of `BACKENDS`)."""
        _check_backend(backend, has_host_scene=self.host_scene is not None)
        return dataclasses.replace(self, backend=backend)

    def require_host_scene(self) -> HostScene:
        """`host_scene`, or a one-sentence `JaxworkError` when there is none (no Embree, or not baked)."""
        if self.host_scene is None:
            raise JaxworkError(_NO_HOST_SCENE)
        return self.host_scene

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
        runs without the GIL, so the threads run at once)."""
        # What the threads save on two cores: benchmarks/results/contact-cpu-2core.json (the host backend).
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
        # Transfers, not jnp.asarray (which compiles a small program per new shape in jax 0.10).
        triangles=jax.device_put(triangles),
        valid=jax.device_put(valid),
        cluster_centers=jax.device_put(cluster_spheres[0]),
        cluster_radii=jax.device_put(cluster_spheres[1]),
        group_centers=jax.device_put(group_spheres[0]),
        group_radii=jax.device_put(group_spheres[1]),
        max_groups=max_groups,
        max_clusters=int(min(max_clusters, max_groups * group_size)),
        candidates=candidates,
        backend=backend,
        host_scene=HostScene(triangles, valid) if EMBREE_AVAILABLE else None,
    )


_BAKED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # object → {gripper: MeshGeometry}


def baked_geometry(obj, gripper: ParallelJawGripper | None = None, calibrate: bool = True) -> MeshGeometry:
    """`bake_mesh` of ``obj.mesh`` (an `objects.ObjectModel`) for ``gripper`` (default `ParallelJawGripper()`),
    baked once per object and gripper and kept as long as the object lives.

    ``calibrate=False`` skips the calibration of the raster's gather budgets (two thirds of the baking time)
    and gathers every group and cluster instead (exact, with no culling, but slow on the raster): for a geometry
    whose hits the host finds (`host_hits_by_default`), which never reads them. A calibrated geometry baked
    before serves it too."""
    gripper = gripper or ParallelJawGripper()
    per_gripper = _BAKED.setdefault(obj, {})
    found = per_gripper.get(gripper)
    if found is None or (calibrate and not found[1]):
        every = None if calibrate else 1 << 30
        found = per_gripper[gripper] = (bake_mesh(obj.mesh, gripper, max_groups=every, max_clusters=every),
                                        calibrate)
    return found[0]


def host_hits_by_default() -> bool:
    """Whether a geometry of the default ``"auto"`` backend finds its hits on the host here (Embree is installed
    and JAX's default backend is the CPU): then its raster budgets need no calibration."""
    return EMBREE_AVAILABLE and jax.default_backend() == "cpu"
