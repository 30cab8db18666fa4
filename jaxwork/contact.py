"""REACH area contact patches for soft parallel-jaw pads (Danielczuk et al. 2019), in JAX.

Each jaw's pad is a rectangle sampled at ``P`` cell centres. Every sample casts a ray along the jaw's closing
direction; the first front-facing surface it meets (the outer wall of a hollow object) is its hit. The pad
first touches the object at the nearest hit, then presses in by ``contact_depth``: every sample whose hit
lies within that depth is in contact, with pad deformation ``δ_j = t_first + contact_depth − t_j`` and a
pressure weight proportional to ``δ_j`` (each sample stands for one equal pad cell); weights sum to 1.

Ray casting against a 30k-face mesh must be fast and batch with ``vmap``, so the mesh is baked once
(`bake_mesh`) into spatially coherent clusters of ``C`` triangles with bounding spheres. Per jaw, the
``K`` clusters that overlap the pad's swept prism and are nearest along the closing direction are gathered,
and every pad ray is tested against those ``K·C`` triangles at once: since all rays of a pad are parallel,
the test is a 2D barycentric map per triangle evaluated on the pad grid (a small matrix product). A patch
whose contact window reaches past the ``K``-th cluster sets ``culling_overflow`` (raise ``max_clusters``).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import trimesh

from ._numerics import big, safe_div, safe_normalize
from .gripper import JAW_SIDES, Grasp, ParallelJawGripper

_GRAZING_COS = 0.05  # cap on the surface-area stretch 1/|cos θ| of a grazing pad cell
TILE = 4  # pad rays per tile side


@partial(jax.tree_util.register_dataclass, meta_fields=("max_clusters", "tile_clusters"),
         data_fields=("v0", "e1", "e2", "normals", "valid", "cluster_centers", "cluster_radii", "face_index"))
@dataclasses.dataclass(frozen=True)
class MeshGeometry:
    """A triangle mesh baked for batched ray casts: ``N_c`` clusters of ``C`` triangles each.

    Attributes:
        v0, e1, e2: first vertex and the two edges ``v1 − v0``, ``v2 − v0`` of every triangle, ``(N_c, C, 3)``.
        normals: outward unit face normals, ``(N_c, C, 3)``.
        valid: ``(N_c, C)``; False for padding triangles.
        cluster_centers: bounding-sphere centres ``(N_c, 3)``; cluster_radii: their radii ``(N_c,)``.
        face_index: index of each triangle in the source mesh, ``(N_c, C)`` (−1 for padding).
        max_clusters: clusters gathered per pad, ``K`` (static).
        tile_clusters: clusters ray-tested per tile of pad rays, ``K_t`` (static).
    """

    v0: jax.Array
    e1: jax.Array
    e2: jax.Array
    normals: jax.Array
    valid: jax.Array
    cluster_centers: jax.Array
    cluster_radii: jax.Array
    face_index: jax.Array
    max_clusters: int
    tile_clusters: int

    def astype(self, dtype) -> MeshGeometry:
        """The same geometry with floating arrays in ``dtype``."""
        cast = lambda a: jnp.asarray(a, dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
        return dataclasses.replace(self, **{f: cast(getattr(self, f)) for f in
                                           ("v0", "e1", "e2", "normals", "cluster_centers", "cluster_radii")})


@dataclasses.dataclass(frozen=True)
class _Tiling:
    centers: np.ndarray  # (tiles, 2) tile centres on the pad (m)
    size: tuple[float, float]  # tile extent (m)
    rays: np.ndarray  # (tiles, R) pad-sample indices per tile
    inverse: np.ndarray  # (P,) position of each pad sample in the tile-major order


def _tiling(gripper: ParallelJawGripper, tile_clusters: int | None = None, max_tile: int = TILE) -> tuple[_Tiling, int]:
    """Split the pad grid into tiles of up to 4 × 4 rays, each tested against its own clusters."""
    n_y, n_z = gripper.grid
    t_y = max(d for d in range(1, max_tile + 1) if n_y % d == 0)
    t_z = max(d for d in range(1, max_tile + 1) if n_z % d == 0)
    index = np.arange(n_y * n_z).reshape(n_y, n_z)
    rays = index.reshape(n_y // t_y, t_y, n_z // t_z, t_z).transpose(0, 2, 1, 3).reshape(-1, t_y * t_z)
    samples = gripper.pad_samples
    centers = samples[rays].mean(axis=1)
    size = (gripper.pad_width / n_y * t_y, gripper.pad_height / n_z * t_z)
    inverse = np.argsort(rays.reshape(-1))
    return _Tiling(centers, size, rays, inverse), int(tile_clusters or 0)


def _spatial_order(points: np.ndarray, leaf: int) -> np.ndarray:
    """Order points ``(N, 3)`` so that consecutive runs of ``leaf`` are compact: recursive median splits
    along the longest axis, each cut at a multiple of ``leaf`` (a kd-tree's leaves)."""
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


def _calibrate_budgets(mesh, centers, radii, gripper, placements, seed) -> tuple[int, int]:
    """Clusters per pad and per tile that random pad placements need, from exact (Embree) first touches.

    Placements: a pad centred near a random surface point, closing along its inward normal tilted by up to
    25°, rolled at random, offset across the pad by up to half its size (so rims and edges are included).
    """
    rng = np.random.default_rng(seed)
    points, faces = trimesh.sample.sample_surface(mesh, placements, seed=seed)
    normals = mesh.face_normals[faces]
    tiles, _ = _tiling(gripper)
    samples = gripper.pad_samples
    travel = 0.5 * gripper.max_opening
    need_pad, need_tile = 1, 1
    for p, n in zip(points, normals, strict=True):
        d = -n + np.tan(np.deg2rad(25)) * rng.uniform(0, 1) * _unit_perpendicular(n, rng)
        d /= np.linalg.norm(d)
        a = _unit_perpendicular(d, rng)
        rows = np.stack([a, np.cross(d, a), d])
        shift = rng.uniform(-0.5, 0.5, size=2) * (gripper.pad_width, gripper.pad_height)
        origin = p - travel * 0.5 * d - shift @ rows[:2]
        ray_origins = origin + samples @ rows[:2]
        hits, ray_index, _ = mesh.ray.intersects_location(ray_origins, np.tile(d, (len(samples), 1)),
                                                           multiple_hits=False)
        t_hit = (hits - ray_origins[ray_index]) @ d
        t_hit = t_hit[(t_hit >= 0) & (t_hit <= travel)]
        if len(t_hit) == 0:
            continue
        window_end = t_hit.min() + gripper.contact_depth
        local = (centers - origin) @ rows.T
        half = 0.5 * np.array([gripper.pad_width, gripper.pad_height])
        lateral = np.all(np.abs(local[:, :2]) <= half + radii[:, None], axis=1)
        relevant = lateral & (local[:, 2] + radii >= 0) & (local[:, 2] - radii <= window_end)
        need_pad = max(need_pad, int(relevant.sum()))
        for c in tiles.centers:
            in_tile = np.all(np.abs(local[:, :2] - c) <= 0.5 * np.array(tiles.size) + radii[:, None], axis=1)
            need_tile = max(need_tile, int((relevant & in_tile).sum()))
    return need_pad, need_tile


def _unit_perpendicular(v, rng):
    w = rng.normal(size=3)
    w -= (w @ v) * v
    return w / np.linalg.norm(w)


def bake_mesh(mesh: trimesh.Trimesh, gripper: ParallelJawGripper | None = None, cluster_size: int = 16,
              max_clusters: int | None = None, tile_clusters: int | None = None,
              calibration_placements: int = 256, seed: int = 0) -> MeshGeometry:
    """Host side, once per object and gripper: cluster the mesh for `contact_patch` (float64 arrays).

    Args:
        mesh: a watertight triangle mesh in the object frame (m), outward normals.
        gripper: the pad the budgets are calibrated for (default `ParallelJawGripper()`).
        cluster_size: triangles per cluster, ``C``.
        max_clusters, tile_clusters: clusters gathered per pad (``K``) and ray-tested per tile of pad rays
            (``K_t``). By default 1.25 × the most that ``calibration_placements`` random pad placements need,
            found with exact Embree ray casts; `ContactPatch.culling_overflow` flags a patch that needed more.
    """
    gripper = gripper or ParallelJawGripper()
    triangles = np.asarray(mesh.triangles, dtype=np.float64)
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    order = _spatial_order(triangles.mean(axis=1), cluster_size)
    num_faces = len(order)
    num_clusters = -(-num_faces // cluster_size)
    index = np.full(num_clusters * cluster_size, -1, dtype=np.int64)
    index[:num_faces] = order
    valid = index >= 0
    # Padding repeats a real triangle of the same cluster (so spheres stay tight) but is masked out.
    safe_index = np.where(valid, index, order[-1])
    tri = triangles[safe_index].reshape(num_clusters, cluster_size, 3, 3)
    corners = tri.reshape(num_clusters, -1, 3)
    centers = 0.5 * (corners.min(axis=1) + corners.max(axis=1))
    radii = np.linalg.norm(corners - centers[:, None], axis=-1).max(axis=1) * (1 + 1e-9) + 1e-12
    if max_clusters is None or tile_clusters is None:
        need_pad, need_tile = _calibrate_budgets(mesh, centers, radii, gripper, calibration_placements, seed)
        max_clusters = max_clusters or int(np.ceil(1.25 * need_pad))
        tile_clusters = tile_clusters or int(np.ceil(1.25 * need_tile))
    max_clusters = int(min(max_clusters, num_clusters))
    return MeshGeometry(
        v0=jnp.asarray(tri[:, :, 0]),
        e1=jnp.asarray(tri[:, :, 1] - tri[:, :, 0]),
        e2=jnp.asarray(tri[:, :, 2] - tri[:, :, 0]),
        normals=jnp.asarray(normals[safe_index].reshape(num_clusters, cluster_size, 3)),
        valid=jnp.asarray(valid.reshape(num_clusters, cluster_size)),
        cluster_centers=jnp.asarray(centers),
        cluster_radii=jnp.asarray(radii),
        face_index=jnp.asarray(index.reshape(num_clusters, cluster_size).astype(np.int32)),
        max_clusters=max_clusters,
        tile_clusters=int(min(tile_clusters, max_clusters)),
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ContactPatch:
    """One jaw's contact patch: ``P`` pad samples (leading batch axes ``*`` allowed, e.g. ``(2,)`` jaws).

    Attributes:
        points: contact points on the object surface, ``(*, P, 3)`` (object frame, m). Samples out of contact
            hold their ray's point at full travel, so every entry is finite.
        normals: inward unit surface normals (into the object), ``(*, P, 3)``.
        areas: object-surface area each sample stands for, ``(*, P)`` (m²); 0 out of contact.
        weights: pressure weights, ``(*, P)``, proportional to pad deformation, summing to 1 (0 if no contact).
        deformation: pad deformation ``δ_j`` (m), ``(*, P)``.
        mask: samples in contact, ``(*, P)``.
        closing_direction: the jaw's closing direction, ``(*, 3)``.
        travel: pad travel from the open position to first touch (m), ``(*,)``.
        touches: the jaw touches the object within its travel, ``(*,)``.
        too_wide: some pad sample starts inside the object: it is wider than the opening there, ``(*,)``.
        culling_overflow: the contact window may reach clusters that were not gathered, ``(*,)``.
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
        """Pressure-weighted centre ``c = Σ w_j r_j``, ``(*, 3)``; the pad centre's ray point if empty."""
        empty = ~self.touches[..., None]
        cop = jnp.sum(self.weights[..., None] * self.points, axis=-2)
        return jnp.where(empty, jnp.mean(self.points, axis=-2), cop)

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


def _pad_frame(grasp: Grasp, jaw: int):
    """Pad origin ``(3,)`` and rotation rows ``(3, 3)`` = (gripper y, gripper z, closing direction)."""
    axes = grasp.axes
    x, y, z = axes[:, 0], axes[:, 1], axes[:, 2]
    side = JAW_SIDES[jaw]
    origin = grasp.center + side * 0.5 * grasp.width * x
    return origin, jnp.stack([y, z, -side * x])


def _prism_entry(centers, radii, half_w, half_h, travel_max, far):
    """Entry depth of bounding spheres into a pad prism (``far`` where they miss it); centres in pad frame."""
    overlaps = ((jnp.abs(centers[..., 0]) <= half_w + radii) & (jnp.abs(centers[..., 1]) <= half_h + radii)
                & (centers[..., 2] + radii >= 0) & (centers[..., 2] - radii <= travel_max))
    return jnp.where(overlaps, centers[..., 2] - radii, far)


def contact_patch(geometry: MeshGeometry, gripper: ParallelJawGripper, grasp: Grasp, jaw: int) -> ContactPatch:
    """REACH contact patch of jaw ``jaw`` (0 or 1) for one grasp. Differentiable in the grasp pose.

    ``jit``/``vmap`` over grasps at the call site; ``geometry`` should share the grasp's dtype
    (`MeshGeometry.astype`) and come from `bake_mesh` with the same gripper.
    """
    dtype = grasp.width.dtype
    far = big(dtype)
    origin, rows = _pad_frame(grasp, jaw)
    travel_max = 0.5 * grasp.width  # jaws close symmetrically and meet at the centre
    half_w, half_h = 0.5 * gripper.pad_width, 0.5 * gripper.pad_height
    num_clusters, cluster_size = geometry.valid.shape
    k = geometry.max_clusters
    tiles, tile_k = _tiling(gripper, geometry.tile_clusters)
    num_tiles = tiles.centers.shape[0]

    # 1. Clusters whose bounding sphere meets the pad's swept prism, nearest entry first (sorted by top_k).
    centers = jax.lax.stop_gradient((geometry.cluster_centers - origin) @ rows.T)
    radii = geometry.cluster_radii
    entry = _prism_entry(centers, radii, half_w, half_h, travel_max, far)
    neg_entry, chosen = jax.lax.top_k(-entry, min(k + 1, num_clusters))
    pad_next = -neg_entry[k] if num_clusters > k else jnp.asarray(far, dtype)
    chosen, chosen_entry = chosen[:k], -neg_entry[:k]

    # 2. Per tile of pad rays, the nearest chosen clusters that meet the tile's own prism (order kept).
    tile_centers = centers[chosen][None] - jnp.concatenate(
        [jnp.asarray(tiles.centers, dtype), jnp.zeros((num_tiles, 1), dtype)], axis=1)[:, None]
    tile_entry = _prism_entry(tile_centers, radii[chosen][None], 0.5 * tiles.size[0], 0.5 * tiles.size[1],
                              travel_max, far)
    tile_entry = jnp.where(chosen_entry[None] < far, tile_entry, far)
    meets = tile_entry < far
    picked = jax.vmap(lambda m: jnp.nonzero(m, size=tile_k + 1, fill_value=k)[0])(meets)  # (tiles, tile_k+1)
    padded_entry = jnp.concatenate([tile_entry, jnp.full((num_tiles, 1), far, dtype)], axis=1)
    tile_next = jnp.take_along_axis(padded_entry, picked[:, tile_k:], axis=1)[:, 0]
    picked = picked[:, :tile_k]
    tile_ok = jnp.take_along_axis(padded_entry, picked, axis=1) < far  # (tiles, tile_k)
    cluster_ids = jnp.concatenate([chosen, chosen[:1]])[picked]  # (tiles, tile_k)

    # 3. Gathered triangles in the pad frame: (a, b) across the pad, h along the closing direction.
    v0 = (geometry.v0[cluster_ids] - origin) @ rows.T  # (tiles, tile_k, C, 3)
    e1 = geometry.e1[cluster_ids] @ rows.T
    e2 = geometry.e2[cluster_ids] @ rows.T
    n_out = geometry.normals[cluster_ids]
    usable = geometry.valid[cluster_ids] & tile_ok[..., None]
    shape = (num_tiles, tile_k * cluster_size)
    v0, e1, e2, n_out = (a.reshape(*shape, 3) for a in (v0, e1, e2, n_out))
    usable = usable.reshape(shape)
    facing = n_out @ rows[2]  # < 0: the face looks back at the pad (front-facing)

    # Barycentric coordinates as affine maps of the ray position q = (a, b): λ = M⁻¹ (q − v0_ab).
    det = e1[..., 0] * e2[..., 1] - e2[..., 0] * e1[..., 1]
    scale = jnp.abs(e1[..., 0] * e2[..., 1]) + jnp.abs(e2[..., 0] * e1[..., 1])
    usable = usable & (jnp.abs(det) > 1e3 * jnp.finfo(dtype).eps * scale)
    inv = safe_div(1.0, jnp.where(usable, det, 1.0))
    l1_a, l1_b = e2[..., 1] * inv, -e2[..., 0] * inv
    l2_a, l2_b = -e1[..., 1] * inv, e1[..., 0] * inv
    l1_c = -(l1_a * v0[..., 0] + l1_b * v0[..., 1])
    l2_c = -(l2_a * v0[..., 0] + l2_b * v0[..., 1])
    samples = jnp.asarray(gripper.pad_samples, dtype)[tiles.rays]  # (tiles, R, 2)
    qa, qb = samples[..., 0, None], samples[..., 1, None]  # (tiles, R, 1): broadcast against (tiles, 1, T)
    affine = lambda ca, cb, cc: ca[:, None] * qa + cb[:, None] * qb + cc[:, None]  # noqa: E731
    lam1 = affine(l1_a, l1_b, l1_c)
    lam2 = affine(l2_a, l2_b, l2_c)
    h = affine(l1_a * e1[..., 2] + l2_a * e2[..., 2], l1_b * e1[..., 2] + l2_b * e2[..., 2],
               v0[..., 2] + l1_c * e1[..., 2] + l2_c * e2[..., 2])  # (tiles, R, T)
    hit = usable[:, None] & (lam1 >= 0) & (lam2 >= 0) & (lam1 + lam2 <= 1) & (h >= 0) & (h <= travel_max)

    t_any = jnp.min(jnp.where(hit, h, far), axis=-1)
    front = hit & (facing[:, None] < 0)
    t_front_all = jnp.where(front, h, far)
    best = jnp.argmin(t_front_all, axis=-1)  # (tiles, R)
    t_front = jnp.take_along_axis(t_front_all, best[..., None], axis=-1)[..., 0]
    n_in = -jnp.take_along_axis(n_out, best.reshape(num_tiles, -1)[..., None], axis=1)
    # Back to pad-sample order.
    inverse = jnp.asarray(tiles.inverse)
    t_any, t_front = t_any.reshape(-1)[inverse], t_front.reshape(-1)[inverse]
    n_in = n_in.reshape(-1, 3)[inverse]
    samples = jnp.asarray(gripper.pad_samples, dtype)
    inside = (t_any < far) & (t_any < t_front)  # first hit is a back face: the sample starts inside
    t = jnp.where(inside, jnp.zeros_like(t_front), t_front)
    has_hit = inside | (t_front < far)

    # 4. REACH window: first touch, then press in by contact_depth.
    t_first = jnp.min(jnp.where(has_hit, t, far))
    touches = jnp.any(has_hit)
    depth = gripper.contact_depth
    in_contact = has_hit & (t <= t_first + depth)
    deformation = jnp.where(in_contact, t_first + depth - t, 0.0)
    weights = safe_div(deformation, jnp.sum(deformation))
    # Any triangle that was not gathered lies deeper than the next unchosen entry; if that is still inside
    # the window, the patch may be incomplete.
    window_end = jnp.min(t_any) + depth
    overflow = touches & ((pad_next <= window_end) | jnp.any(tile_next <= window_end))

    cos = jnp.abs(n_in @ rows[2])
    areas = jnp.where(in_contact, gripper.cell_area / jnp.maximum(cos, _GRAZING_COS), 0.0)
    t_point = jnp.where(has_hit, t, travel_max)
    points = origin + samples @ rows[:2] + t_point[:, None] * rows[2]
    normals = jnp.where(in_contact[:, None], n_in, rows[2])
    return ContactPatch(
        points=points,
        normals=normals,
        areas=areas,
        weights=weights,
        deformation=deformation,
        mask=in_contact,
        closing_direction=rows[2],
        travel=jnp.where(touches, t_first, travel_max),
        touches=touches,
        too_wide=jnp.any(inside),
        culling_overflow=overflow,
    )


def grasp_patches(geometry: MeshGeometry, gripper: ParallelJawGripper, grasp: Grasp) -> ContactPatch:
    """Both jaws' patches for one grasp, stacked along a leading jaw axis: fields ``(2, ...)``."""
    patches = [contact_patch(geometry, gripper, grasp, jaw) for jaw in (0, 1)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *patches)
