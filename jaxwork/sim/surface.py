"""Shells from any mid-surface: a mesh file (an open container or a sealed one) and a procedural sealed bottle.

`CupShell` builds its mid-surface from a few numbers. A `SurfaceShell` takes the mid-surface as triangles, so the
simulator can test objects the project has never seen: `MeshShell` reads a file (``mesh:path=FILE,...``), and
`BottleShell` makes a shampoo-like bottle of revolution, with a shoulder and a neck, sealed at the top by a flat
cap (``bottle:...``). Each offers what `Scene`, the trials and the acquisition read from a `CupShell`: the
mid-surface, the rim (none when sealed: `Scene.enclosed_volume` then closes nothing), the vertices that carry the
fill, the outer radius at a height, and the jaxwork solid (the mid-surface thickened by the wall, both ways).

The object frame is the simulator's: the axis is ``z`` and the outer bottom lies on ``z = 0``. A mesh file is
moved there: its lowest point onto the table, the centre of its bounding box onto the axis.

Each also names its regions (`SurfaceShell.regions`: bands of height such as the paper's cap, neck, shoulder, body
and base), which the trial plan draws its grasps from in turn.

Not modelled: a cap of another material (the flex has one: a bottle's cap is its narrow neck's top, in the wall's
material, stiffer than the body for its small radius); pinning the cap's vertices to a rigid parent body, or stiff
``connect`` ties to a light body, did not serve (see below). Nor threads and labels.
"""

# The cap, as measured when it was tried: at a 12 mm radius the neck's top measures about 7 times the body's
# stiffness. Pinning the cap's vertices to a rigid parent body made it rigid but every step 2.7 times slower (all
# vertices become that body's children), and stiff ``connect`` ties to a light body stayed as soft as the wall
# (their stiffness scales with the bodies' mass).

from __future__ import annotations

import abc
import dataclasses
import functools
import math
from pathlib import Path

import numpy as np

from ..errors import JaxworkError
from ..friction import DEFAULT_FRICTION
from .material import PET_YOUNG, check_material

MAX_VERTICES = 1500
"""The most mid-surface vertices a shell may have: each is a MuJoCo body with 3 degrees of freedom, and a trial's
cost grows faster than their number (the procedural cups have about 260)."""

FILL_BAND = 0.06
"""The fill rests on the vertices within this fraction of the height above the lowest point."""


@dataclasses.dataclass(frozen=True)
class _Material:
    """The material fields every surface shell shares with `CupShell` (SI units; see `CupShell` for each)."""

    wall: float = 0.0007
    young: float = PET_YOUNG
    poisson: float = 0.35
    mass: float = 0.1
    friction: float = DEFAULT_FRICTION
    fill: float = 0.0
    fill_level: float = 0.9
    yield_strain: float = 0.04


class SurfaceShell(abc.ABC):
    """What a shell given by its mid-surface offers the simulator; subclasses give `_surface` (raw triangles)."""

    kind = ""

    @abc.abstractmethod
    def _surface(self) -> tuple[np.ndarray, np.ndarray]:
        """The mid-surface as read or made, before it is placed: vertices ``(V, 3)`` (m) and triangles ``(E, 3)``."""

    @functools.cached_property
    def _placed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vertices ``(V, 3)`` in the object frame, faces ``(E, 3)`` wound outwards, and the rim loop ``(R,)``
        against the direction its triangles run along it (so that `Scene.enclosed_volume`'s lid closes them)."""
        import trimesh

        vertices, faces = self._surface()
        mesh = trimesh.Trimesh(vertices, faces, process=True)
        mesh.remove_unreferenced_vertices()
        if len(mesh.vertices) > MAX_VERTICES:
            raise JaxworkError(f"The mid-surface of {self.name} has {len(mesh.vertices)} vertices; simplify it to at "
                               f"most {MAX_VERTICES} (each is a body in the simulator).")
        if not mesh.is_winding_consistent:
            raise JaxworkError(f"The mid-surface of {self.name} is not one consistently wound surface.")
        v = np.array(mesh.vertices, dtype=float)
        low, high = v.min(axis=0), v.max(axis=0)
        v -= [(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2] - self.wall / 2]
        f = np.array(mesh.faces, dtype=np.int64)
        rim = _boundary_loop(f, self.name)[::-1]
        if _signed_volume(v, f, rim) < 0:  # wound inwards: turn every triangle
            f = f[:, ::-1].copy()
            rim = rim[::-1].copy()
        return v, f, rim

    @functools.cached_property
    def frame_offset(self) -> np.ndarray:
        """What is subtracted from the surface as read or made (its own frame, e.g. a mesh file's) to place it in the
        object frame ``(3,)`` (m): object point = own point − offset."""
        vertices, faces = self._surface()
        used = np.asarray(vertices, float)[np.unique(faces)]
        low, high = used.min(axis=0), used.max(axis=0)
        return np.array([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, low[2] - self.wall / 2])

    def mid_surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices ``(V, 3)`` and triangles ``(E, 3)`` of the mid-surface, wound with normals pointing out."""
        v, f, _ = self._placed
        return v.copy(), f.copy()

    def rim_indices(self) -> np.ndarray:
        """The open rim's vertices in order ``(R,)``; empty for a sealed shell."""
        return self._placed[2].copy()

    @property
    def sealed(self) -> bool:
        return len(self._placed[2]) == 0

    @property
    def height(self) -> float:
        """Outer bottom to the top (m)."""
        return float(self._placed[0][:, 2].max() + self.wall / 2)

    def regions(self) -> tuple[tuple[str, float, float], ...]:
        """Named bands of height ``(name, z_low, z_high)`` (m), bottom up, that the grasp plan draws from: by default
        thirds of the height, ``bottom``, ``middle`` and ``rim`` (``top`` when sealed)."""
        h = self.height
        return (("bottom", 0.0, h / 3), ("middle", h / 3, 2 * h / 3), ("top" if self.sealed else "rim", 2 * h / 3, h))

    def bottom_indices(self) -> np.ndarray:
        """The vertices that carry the fill: those within `FILL_BAND` of the height above the lowest point."""
        z = self._placed[0][:, 2]
        return np.flatnonzero(z <= z.min() + FILL_BAND * self.height)

    @property
    def total_mass(self) -> float:
        return self.mass + self.fill

    def center_of_mass(self) -> np.ndarray:
        """Centre of mass of shell and fill ``(3,)`` (m), as the simulator spreads them over the vertices."""
        v = self._placed[0]
        return (self.mass * v.mean(axis=0) + self.fill * v[self.bottom_indices()].mean(axis=0)) / self.total_mass

    def outer_radius(self, z) -> np.ndarray:
        """The largest distance from the axis of the mid-surface at height ``z`` over 16 directions (rays cast
        from the axis), plus half the wall (m); where no ray meets it, the farthest vertex near that height."""
        import trimesh

        v, f, _ = self._placed
        surface = trimesh.Trimesh(v, f, process=False)
        angles = np.arange(16) * 2 * np.pi / 16
        directions = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(16)])
        radius = np.hypot(v[:, 0], v[:, 1])

        def at(height):
            origins = np.tile([0.0, 0.0, height], (16, 1))
            hits, _, _ = surface.ray.intersects_location(origins, directions)
            if len(hits):
                return float(np.hypot(hits[:, 0], hits[:, 1]).max()) + self.wall / 2
            near = np.abs(v[:, 2] - height) <= max(0.004, 0.05 * self.height)
            return float((radius[near].max() if near.any() else radius.max()) + self.wall / 2)

        return np.vectorize(at, otypes=[float])(np.asarray(z, dtype=float))

    @functools.cached_property
    def _ray_surface(self):
        import trimesh

        v, f, _ = self._placed
        return trimesh.Trimesh(v, f, process=False)

    def outer_radius_along(self, z, angle: float) -> np.ndarray:
        """The outer wall's distance from the axis at heights ``z`` ``(n,)`` in the horizontal direction ``angle``
        (rad) ``(n,)`` (m): the farthest mid-surface hit of a ray from the axis, plus half the wall; NaN where the
        ray meets no wall."""
        z = np.atleast_1d(np.asarray(z, dtype=float))
        origins = np.column_stack([np.zeros((len(z), 2)), z])
        directions = np.tile([math.cos(angle), math.sin(angle), 0.0], (len(z), 1))
        hits, rays, _ = self._ray_surface.ray.intersects_location(origins, directions)
        radius = np.full(len(z), np.nan)
        if len(hits):
            np.fmax.at(radius, rays, np.hypot(hits[:, 0], hits[:, 1]) + self.wall / 2)
        return radius

    def mesh(self):
        """The jaxwork solid: the mid-surface offset by half the wall to each side along its vertex normals, the
        two sides joined around the rim (a sealed shell gives two nested closed surfaces, a hollow solid)."""
        import trimesh

        v, f, rim = self._placed
        normals = np.array(trimesh.Trimesh(v, f, process=False).vertex_normals)
        outer, inner = v + normals * self.wall / 2, v - normals * self.wall / 2
        n = len(v)
        faces = [f, f[:, ::-1] + n]
        if len(rim):
            a = rim[::-1]
            b = np.roll(a, -1)  # the outer surface's triangles run a -> b along the rim: the strip runs b -> a
            faces += [np.column_stack([b, a, a + n]), np.column_stack([b, a + n, b + n])]
        solid = trimesh.Trimesh(np.concatenate([outer, inner]), np.concatenate(faces), process=True)
        if not solid.is_watertight:
            raise JaxworkError(f"The thickened wall of {self.name} is not watertight (is the mid-surface one "
                               "surface with at most one open rim?).")
        return solid

    def object_model(self, stiffness):
        """The jaxwork `ObjectModel` with ``stiffness`` (a map, or a path to its JSON file)."""
        from ..objects import load_object

        return load_object(self.mesh(), mass=self.total_mass, center_of_mass=self.center_of_mass(),
                           stiffness=stiffness, name=self.name)

    def to_dict(self) -> dict:
        return {"kind": self.kind, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)}}


@dataclasses.dataclass(frozen=True, eq=False)
class MeshShell(_Material, SurfaceShell):
    """A container whose wall's mid-surface is a mesh file (anything trimesh reads), ``scale`` times its units
    (e.g. 0.001 for millimetres); the material fields as `CupShell`'s. Open (one rim) or sealed (closed).

    With ``remesh`` (a number of sections, e.g. 24) the file may be any surface of the object, a scan or a solid
    with thickness: its outer envelope about the vertical axis is remeshed as the shell (`radial_surface`: ``remesh``
    sections around, a ring every `REMESH_RING_SPACING`), open at the top when the axis meets no top."""

    path: str = ""
    name: str = ""
    scale: float = 1.0
    remesh: int = 0
    kind = "mesh"

    def __post_init__(self):
        check_material(self)
        if not self.path or not Path(self.path).is_file():
            raise JaxworkError(f"MeshShell needs path=FILE of an existing mesh file, got {self.path!r}.")
        if self.remesh and not 8 <= self.remesh <= 64:
            raise JaxworkError(f"MeshShell remesh must be 0 (the file is the mid-surface) or 8 to 64 sections, "
                               f"got {self.remesh}.")
        if not (np.isfinite(self.scale) and self.scale > 0):
            raise JaxworkError(f"MeshShell scale must be a positive number, got {self.scale}.")
        object.__setattr__(self, "path", str(Path(self.path).resolve()))  # datasets name it from anywhere
        if not self.name:
            object.__setattr__(self, "name", Path(self.path).stem)

    def _surface(self):
        import trimesh

        try:
            mesh = trimesh.load(self.path, force="mesh")
        except Exception as error:  # trimesh raises many kinds on a file that is not a mesh
            raise JaxworkError(f"{self.path} is not a mesh trimesh can read ({type(error).__name__}).") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise JaxworkError(f"{self.path} holds no triangles.")
        vertices, faces = np.asarray(mesh.vertices, float) * self.scale, np.asarray(mesh.faces, np.int64)
        if self.remesh:
            return radial_surface(trimesh.Trimesh(vertices, faces, process=False), self.remesh, self.wall, self.name)
        return vertices, faces


@dataclasses.dataclass(frozen=True, eq=False)
class BottleShell(_Material, SurfaceShell):
    """A sealed shampoo-like bottle of revolution: a ``radius`` body up to ``shoulder`` (m above the base), a
    rounded shoulder narrowing to a straight ``neck_radius`` neck ``neck`` long, sealed at ``height`` (m) by a flat
    top; the top ``cap`` metres are the cap (a region of grasps; the wall's material, see the module's note).
    ``sections`` around, ``rings`` up the body. The material fields as `CupShell`'s (default: a 0.7 mm PET wall).

    Regions (`regions`): ``base`` (the lowest fifth of the body), ``body``, ``shoulder``, ``neck`` and ``cap``."""

    name: str = "bottle"
    radius: float = 0.03
    height: float = 0.16
    shoulder: float = 0.1
    neck_radius: float = 0.012
    neck: float = 0.03
    cap: float = 0.015
    sections: int = 20
    rings: int = 12
    kind = "bottle"

    def __post_init__(self):
        check_material(self)
        if not 0 < self.neck_radius < self.radius:
            raise JaxworkError(f"BottleShell needs 0 < neck_radius < radius, got {self.neck_radius}, {self.radius}.")
        if not 0.005 <= self.neck <= 0.5 * self.height:
            raise JaxworkError(f"BottleShell neck must lie between 5 mm and half the height, got {self.neck}.")
        if not 0.3 * self.height < self.shoulder < self.height - self.neck - 0.01:
            raise JaxworkError(f"BottleShell shoulder must lie between 30 % of the height and 1 cm below the neck, "
                               f"got {self.shoulder} for height {self.height} and neck {self.neck}.")
        if not 0 <= self.cap < self.neck:
            raise JaxworkError(f"BottleShell cap must lie in [0, neck), got {self.cap} for neck {self.neck}.")
        if self.sections < 8 or self.rings < 3:
            raise JaxworkError(f"BottleShell needs sections >= 8 and rings >= 3, got {self.sections}, {self.rings}.")

    def _profile(self) -> np.ndarray:
        """(r, z) of the mid-surface's rings from the bottom's edge to the cap's edge."""
        r, w = self.radius - self.wall / 2, self.wall / 2
        body = [(r, z) for z in np.linspace(w, self.shoulder, self.rings)]
        neck_top, neck_foot = self.height - w, self.height - self.neck
        turn = [(self.neck_radius + (r - self.neck_radius) * math.cos(a),
                 self.shoulder + (neck_foot - self.shoulder) * math.sin(a))
                for a in np.linspace(0, math.pi / 2, 7)[1:]]
        steps = max(2, math.ceil((neck_top - neck_foot) / 0.008))  # about the body's ring spacing
        neck = list(np.linspace(neck_foot, neck_top, steps + 1)[1:])
        cut = self.height - self.cap  # a ring where the cap begins
        if 0 < self.cap and cut < neck_top - 0.002:  # the top ring always stays
            neck = sorted([z for z in neck[:-1] if abs(z - cut) > 0.002] + [cut, neck[-1]])
        return np.array(body + turn + [(self.neck_radius, z) for z in neck])

    def regions(self):
        foot = 0.2 * self.shoulder
        return (("base", 0.0, foot), ("body", foot, self.shoulder),
                ("shoulder", self.shoulder, self.height - self.neck),
                ("neck", self.height - self.neck, self.height - self.cap), ("cap", self.height - self.cap, self.height))


    def _surface(self):
        n = self.sections
        theta = np.arange(n) * 2 * np.pi / n
        ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        profile = self._profile()
        w = self.wall / 2
        rings = [np.column_stack([0.5 * profile[0, 0] * ring, np.full(n, w)])]  # the bottom's half-radius ring
        rings += [np.column_stack([rr * ring, np.full(n, zz)]) for rr, zz in profile]
        rings.append(np.column_stack([0.5 * profile[-1, 0] * ring, np.full(n, profile[-1, 1])]))  # the cap's
        vertices = np.concatenate([[[0.0, 0.0, w]], *rings, [[0.0, 0.0, profile[-1, 1]]]])
        top = len(vertices) - 1
        nxt = (np.arange(n) + 1) % n
        faces = [np.column_stack([np.zeros(n, int), 1 + nxt, 1 + np.arange(n)])]  # bottom fan, facing -z
        for k in range(len(rings) - 1):
            a, b = 1 + k * n + np.arange(n), 1 + k * n + nxt
            faces += [np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])]
        last = 1 + (len(rings) - 1) * n
        faces.append(np.column_stack([np.full(n, top), last + np.arange(n), last + nxt]))  # cap fan, facing +z
        return vertices, np.concatenate(faces).astype(np.int64)


REMESH_RING_SPACING = 0.008
"""A remeshed shell's ring spacing along the height (m), about the procedural shells'."""


def radial_surface(mesh, sections: int, wall: float, name: str = "the mesh") -> tuple[np.ndarray, np.ndarray]:
    """A shell's mid-surface from any surface of an object (its own frame, ``z`` up): the outer envelope about the
    vertical axis through the bounding box's centre, ``sections`` rays around at rings `REMESH_RING_SPACING` apart
    (the farthest hit of each, less half the ``wall``), with a bottom and, unless the axis seen from above meets the
    object no higher than the top tenth (an open container), a top. ``sections × (rings + 2) + 2`` vertices at most:
    vertices ``(V, 3)`` and triangles ``(E, 3)``. The object must be star-shaped about its axis (cups, bottles,
    boxes); a ring the rays miss takes its neighbour's radii."""
    low, high = mesh.bounds
    centre = (low[:2] + high[:2]) / 2
    tall = high[2] - low[2]
    if tall <= 4 * wall:
        raise JaxworkError(f"{name} is {tall * 1e3:.1f} mm tall, too flat to remesh as a shell.")
    rings = max(4, math.ceil(tall / REMESH_RING_SPACING)) + 1
    zs = np.linspace(low[2] + wall / 2, high[2] - wall / 2, rings)
    theta = np.arange(sections) * 2 * np.pi / sections
    directions = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(sections)])
    origins = np.column_stack([np.tile(centre, (rings * sections, 1)), np.repeat(zs, sections)])
    hits, rays, _ = mesh.ray.intersects_location(origins, np.tile(directions, (rings, 1)))
    radius = np.full(rings * sections, np.nan)
    if len(hits):
        np.fmax.at(radius, rays, np.linalg.norm(hits[:, :2] - centre, axis=1))
    radius = radius.reshape(rings, sections)
    found = np.flatnonzero(np.isfinite(radius).all(axis=1))
    if len(found) < 2:
        raise JaxworkError(f"{name} is not star-shaped about its vertical axis; it cannot be remeshed as a shell.")
    radius = radius[found[np.argmin(np.abs(np.arange(rings)[:, None] - found[None]), axis=1)]]
    radius = np.maximum(radius - wall / 2, wall)
    top_hits, _, _ = mesh.ray.intersects_location([[*centre, high[2] + tall]], [[0.0, 0.0, -1.0]])
    sealed = len(top_hits) > 0 and top_hits[:, 2].max() > high[2] - 0.1 * tall
    n = sections
    wall_rings = [np.column_stack([radius[k, :, None] * directions[:, :2], np.full(n, zs[k])]) for k in range(rings)]
    ring_list = [np.column_stack([0.5 * radius[0, :, None] * directions[:, :2], np.full(n, zs[0])]), *wall_rings]
    if sealed:
        ring_list.append(np.column_stack([0.5 * radius[-1, :, None] * directions[:, :2], np.full(n, zs[-1])]))
    vertices = np.concatenate([[[0.0, 0.0, zs[0]]], *ring_list] + ([[[0.0, 0.0, zs[-1]]]] if sealed else []))
    vertices[:, :2] += centre
    nxt = (np.arange(n) + 1) % n
    faces = [np.column_stack([np.zeros(n, int), 1 + nxt, 1 + np.arange(n)])]
    for k in range(len(ring_list) - 1):
        a, b = 1 + k * n + np.arange(n), 1 + k * n + nxt
        faces += [np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])]
    if sealed:
        last = 1 + (len(ring_list) - 1) * n
        faces.append(np.column_stack([np.full(n, len(vertices) - 1), last + np.arange(n), last + nxt]))
    return vertices, np.concatenate(faces).astype(np.int64)


def _boundary_loop(faces: np.ndarray, name: str) -> np.ndarray:
    """The vertices of the surface's one boundary loop in the direction its triangles run (empty when closed)."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    undirected = np.sort(edges, axis=1)
    _, index, counts = np.unique(undirected, axis=0, return_index=True, return_counts=True)
    boundary = edges[index[counts == 1]]
    if len(boundary) == 0:
        return np.zeros(0, np.int64)
    following = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist(), strict=True))
    loop = [int(boundary[0, 0])]
    while following[loop[-1]] != loop[0] and len(loop) <= len(boundary):
        loop.append(following[loop[-1]])
    if len(loop) != len(boundary):
        raise JaxworkError(f"The mid-surface of {name} has {len(boundary)} boundary edges that are not one rim loop; "
                           "an open container needs exactly one rim.")
    return np.array(loop, dtype=np.int64)


def _signed_volume(v: np.ndarray, f: np.ndarray, rim: np.ndarray) -> float:
    """Signed volume inside the surface closed by a fan across the rim as `Scene.enclosed_volume` closes it
    (positive when wound outwards)."""
    tri = v[f]
    if len(rim):
        centre = v[rim].mean(axis=0)
        lid = np.stack([np.broadcast_to(centre, (len(rim), 3)), v[rim], v[np.roll(rim, -1)]], axis=1)
        tri = np.concatenate([tri, lid])
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6)
