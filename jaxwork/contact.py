"""REACH area contact patches for soft parallel-jaw pads (Danielczuk et al. 2019), in JAX.

Each jaw's pad is a rectangle or a disk (`gripper.PAD_SHAPES`) sampled at ``P`` cell centres of its bounding
rectangle (a disk's cells outside it are masked, `ParallelJawGripper.pad_mask`). Every sample casts a ray along
the jaw's closing direction; the first front-facing surface it meets (the outer wall of a hollow object) is its
hit. The pad first touches the object at the nearest hit, then presses in by ``contact_depth``: every sample whose hit
lies within that depth is in contact, with pad deformation ``δ_j = t_first + contact_depth − t_j`` and a
pressure weight proportional to ``δ_j`` (each sample stands for one equal pad cell); weights sum to 1.

Ray casting against a 30k-face mesh must be fast and batch with ``vmap``. All rays of a pad are parallel,
so casting them is rasterising the mesh into the pad's grid (a z-buffer), over a mesh baked for it once per
object and gripper (`bake_mesh`, in `jaxwork.mesh_geometry`: triangles in clusters of ``C`` and groups of ``G``
clusters, each with a bounding sphere):

* Per jaw, the ``K_g`` groups nearest along the closing direction that meet the pad's swept prism are
  chosen, then up to ``K`` of their clusters that meet it; each gathered triangle tests its one candidate
  sample, and a scatter-min over packed (depth, triangle) keys keeps each sample's first hit (only the pairs
  that hit enter it, compacted first). The winning triangle's depth is then recomputed exactly, so values and
  gradients are those of an exact ray cast.
* A patch whose contact window may reach past what was gathered sets ``culling_overflow``.

On CPU the discrete part (which triangle each sample hits first) is found on the host instead, by Embree, for a
whole batch of pads in one `jax.pure_callback` (``backend="host"``, the default there: `MeshGeometry.backend`,
`mesh_geometry.HostScene`); the exact, differentiable depth and the REACH window are then computed in JAX by the
same code as the raster's. The baked mesh's names (`MeshGeometry`, `bake_mesh`, `baked_geometry`, `BACKENDS`,
`INSIDE_REACH`, ...) are importable from here too.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._numerics import big, compact_positions, safe_div, safe_normalize
from .gripper import JAW_SIDES, Grasp, ParallelJawGripper
from .mesh_geometry import (  # re-exported: the baked mesh and its host ray casts are part of this module's API
    BACKENDS,
    EMBREE_AVAILABLE,
    INSIDE_REACH,
    MAX_CROSSINGS,
    MIN_RAYS_PER_THREAD,
    HostScene,
    MeshGeometry,
    bake_mesh,
    baked_geometry,
    host_threads,
    random_pad_placements,
)

GRAZING_COS = 0.05
"""Cap on ``|cos θ|`` below which a pad cell meeting the surface at a grazing angle ``θ`` stretches no further:
its surface area is at most ``1 / GRAZING_COS`` times the cell's."""

HITS_PER_SAMPLE = 8
"""Slots per pad sample for the ray–triangle pairs that hit (ahead within the travel, or within `INSIDE_REACH`
behind): a patch whose pairs that hit number more than ``HITS_PER_SAMPLE · P`` sets ``culling_overflow``.
A hollow wall is crossed twice and a ray through an edge hits both triangles, so a few patches need more than
``2 P`` slots; ``8 P`` leaves a wide margin."""


def _prism_entry(centers, radii, half_w, half_h, travel_max, far):
    """Entry depth of bounding spheres into a pad's swept prism, ``far`` where they miss it.

    ``centers`` are in the pad frame: (across the width, across the height, along the closing direction).
    The prism reaches `INSIDE_REACH` behind the pad too, so that a pad starting inside the object is seen.
    """
    overlaps = ((jnp.abs(centers[..., 0]) <= half_w + radii) & (jnp.abs(centers[..., 1]) <= half_h + radii)
                & (centers[..., 2] + radii >= -INSIDE_REACH) & (centers[..., 2] - radii <= travel_max) & (radii >= 0))
    return jnp.where(overlaps, centers[..., 2] - radii, far)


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
        front: the winning triangles' nine coordinate rows (`MeshGeometry.triangles`' ``v0``, ``e1``, ``e2``),
            gathered on the host (`with_front_triangles`), ``(*, P, 9)``; or None, and the patch gathers them from
            the geometry. With them a compiled patch reads no part of the mesh, so its program does not depend
            on the mesh's size.
    """

    winner: jax.Array
    has_front: jax.Array
    inside: jax.Array
    overflow: jax.Array
    front: jax.Array | None = None

    def with_front_triangles(self, geometry: MeshGeometry) -> PadHits:
        """Host side: these hits with `front` gathered from ``geometry``'s triangles (an exact copy)."""
        triangles, winner = np.asarray(geometry.triangles), np.asarray(self.winner)
        cluster_size = triangles.shape[2]
        front = triangles[winner // cluster_size, :, winner % cluster_size]  # (*, P, 9)
        return dataclasses.replace(self, front=jax.device_put(front))


def host_first_hits(geometry: MeshGeometry, gripper: ParallelJawGripper, origin: jax.Array, rows: jax.Array,
                    travel_max: jax.Array) -> PadHits:
    """Embree's first hits for pads with origins ``(*, 3)``, frame rows ``(*, 3, 3)`` (`pad_frame`) and travels
    ``(*,)``, found on the host by one `jax.pure_callback`: under ``vmap`` it runs once for the whole batch.
    Not differentiable (indices and flags); the inputs are taken under ``stop_gradient``."""
    scene, samples = geometry.require_host_scene(), np.asarray(gripper.pad_samples)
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
    if hits.front is not None:
        block = hits.front  # (P, 9)
    else:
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
    on_pad = jnp.asarray(gripper.pad_mask)  # a disk pad's corner cells never touch
    has_front, inside = has_front & on_pad, inside & on_pad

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
    areas = jnp.where(in_contact, gripper.cell_area / jnp.maximum(jnp.abs(n_in @ rows[2]), GRAZING_COS), 0.0)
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
    scene = geometry.require_host_scene()
    origins, rows, travel = (np.asarray(x) for x in _batched_pad_frames(grasps))
    return PadHits(*(jnp.asarray(x) for x in scene.first_hits(
        origins, rows, travel, np.asarray(gripper.pad_samples))))


def grasp_patches(geometry: MeshGeometry, gripper: ParallelJawGripper, grasp: Grasp,
                  hits: PadHits | None = None) -> ContactPatch:
    """Both jaws' patches for one grasp, stacked along a leading jaw axis: fields ``(2, ...)``. With the host
    backend both jaws' hits come from one host call, or from ``hits`` (fields ``(2, P)``, `grasp_hits`)."""
    if hits is not None or geometry.uses_host:
        origins, rows, travel_max = grasp_pad_frames(grasp)
        if hits is None:
            hits = host_first_hits(geometry, gripper, origins, rows, travel_max)
        patches = [_host_patch(geometry, gripper, jaw, origins[jaw], rows[jaw], travel_max[jaw],
                               jax.tree.map(lambda x, j=jaw: x[j], hits)) for jaw in (0, 1)]
    else:
        patches = [contact_patch(geometry, gripper, grasp, jaw) for jaw in (0, 1)]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *patches)


__all__ = [  # sorted; with the names of `mesh_geometry` this module re-exports
    "BACKENDS", "EMBREE_AVAILABLE", "GRAZING_COS", "HITS_PER_SAMPLE", "INSIDE_REACH", "MAX_CROSSINGS",
    "MIN_RAYS_PER_THREAD", "ContactPatch", "HostScene", "MeshGeometry", "PadHits", "bake_mesh", "baked_geometry",
    "contact_patch", "grasp_hits", "grasp_pad_frames", "grasp_patches", "host_first_hits", "host_threads",
    "pad_frame", "random_pad_placements",
]

