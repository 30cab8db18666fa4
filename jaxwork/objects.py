"""The object model (mesh, mass, centre of mass, stiffness map), loading with validation, built-in objects.

Everything here is host side (numpy/trimesh) and runs once per object; the contact stage bakes the arrays
its JAX model needs (`contact.baked_geometry`).

Built-in procedural objects, at the scale of the paper's objects and centred on the origin:

- `cup`: a thin-walled open plastic cup (0.5 mm wall), softest at the rim, stiffest at the base;
- `bottle`: a capped bottle, soft body, stiffer shoulder, rigid cap;
- `box`: a box, soft at the face centres, stiffer towards the edges, rigid at the corners.

Their stiffness locations mimic the paper's measurements: vertical lines of points on the outer surface.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
import warnings
from pathlib import Path

import numpy as np
import trimesh

from .errors import JaxworkError
from .stiffness import StiffnessMap, read_measurements_csv, read_stiffness_json

DEFAULT_STIFFNESS = 2000.0
"""Stiffness (N/m) of the uniform map `load_object` uses when no stiffness is given."""

RIGID_MARKER = 8e10
"""The value the published data use for rigid locations (N/m)."""

PAPER_MASSES = {"plastic_cup": 0.1, "shampoo": 0.4, "box": 0.3}
"""Default masses (kg) of the paper's objects. The paper filled them with wet towels and does not publish
masses; these are plausible guesses."""

_SECTIONS = 96  # angular sections of the revolved objects; 45-degree measurement lines fall on sections


@dataclasses.dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object to grasp (host-side container, not a pytree).

    Attributes:
        name: a label.
        mesh: the surface in the object frame (m).
        mass: kg.
        center_of_mass: (3,) in the object frame (m).
        stiffness: the stiffness map on the surface.
    """

    name: str
    mesh: trimesh.Trimesh
    mass: float
    center_of_mass: np.ndarray
    stiffness: StiffnessMap


# ---------------------------------------------------------------------------------------------- loading


def load_object(
    source,
    *,
    mass: float | None = None,
    density: float | None = None,
    center_of_mass=None,
    stiffness=None,
    name: str | None = None,
    repair: bool = True,
    stiffness_tolerance: float = 0.003,
    timings: dict | None = None,
) -> ObjectModel:
    """Load, check and (if `repair`) fix a mesh, and attach mass, centre of mass and stiffness.

    Args:
        source: a mesh file (anything trimesh reads: OBJ, STL, PLY, GLB, ...; the geometries of a scene are
            concatenated) or a `trimesh.Trimesh` (copied, never modified).
        mass: kg, > 0. Give either `mass` or `density`.
        density: kg/m^3; the mass is `density * volume`, which needs a watertight mesh.
        center_of_mass: (3,) m; by default the volumetric centre of mass of a watertight mesh (a hollow
            object's shell, not its filling), else the area-weighted surface centroid.
        stiffness: a `StiffnessMap`, a path to a `.json` map or a `.csv` of raw measurements, or None for a
            uniform `DEFAULT_STIFFNESS` map (one location: the surface point nearest the bounding-box centre).
        name: defaults to the file's stem, or "object".
        repair: remove degenerate faces, fill small holes, fix winding and inverted normals, each with a
            warning; with `repair=False` degenerate faces, bad winding and inverted normals raise instead.
            A mesh that stays open is an error only when its volume is needed (mass from `density`), else
            a warning.
        stiffness_tolerance: largest distance (m) of a stiffness location from the surface.
        timings: a dict that receives the seconds spent on the stiffness map (``"stiffness"``: reading it and
            checking it against the mesh), for `jaxwork.batch`'s breakdown.

    Raises:
        JaxworkError: on any bad input, in one sentence naming the file (or "the mesh") and the problem.
    """
    if mass is not None and density is not None:
        raise JaxworkError("Give either the mass or the density of the object, not both.")
    if mass is None and density is None:
        raise JaxworkError("Give the mass (kg) or the density (kg/m^3) of the object.")
    mass = None if mass is None else _positive(mass, "The mass (kg)")
    density = None if density is None else _positive(density, "The density (kg/m^3)")

    mesh, label, default_name = _read_mesh(source)
    mesh = _checked_mesh(mesh, label, repair, need_volume=density is not None)
    watertight = mesh.is_watertight
    if mass is None:
        mass = density * float(mesh.volume)

    if center_of_mass is not None:
        try:
            com = np.asarray(center_of_mass, dtype=np.float64)
        except (TypeError, ValueError):
            raise JaxworkError("The centre of mass must be 3 finite numbers (m).") from None
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise JaxworkError(f"The centre of mass must be 3 finite numbers (m), got shape {com.shape}.")
    elif watertight:
        com = np.asarray(mesh.center_mass, dtype=np.float64)
    else:
        com = np.asarray(mesh.centroid, dtype=np.float64)  # area-weighted: the volume is undefined

    start = time.perf_counter()
    smap = _stiffness_map(stiffness, mesh)
    smap.validate_on_mesh(mesh, tolerance=stiffness_tolerance)
    if timings is not None:
        timings["stiffness"] = timings.get("stiffness", 0.0) + time.perf_counter() - start
    return ObjectModel(name=name or default_name, mesh=mesh, mass=mass, center_of_mass=com, stiffness=smap)


def _read_mesh(source) -> tuple[trimesh.Trimesh, str, str]:
    """A bare copy (positions and faces only) of the mesh, a label for messages and a default name."""
    if isinstance(source, trimesh.Trimesh):
        geometry, label, default_name = source, "the mesh", "object"
    elif isinstance(source, str | os.PathLike):
        path = Path(source)
        label, default_name = f"mesh file {path}", path.stem
        if not path.is_file():
            raise JaxworkError(f"Mesh file {path} does not exist.")
        try:
            # process=False: see the file as it is, so that its defects are reported rather than hidden.
            geometry = trimesh.load(path, process=False)
        except Exception as e:  # trimesh raises many types on unreadable files
            raise JaxworkError(f"Mesh file {path} could not be read as a mesh ({type(e).__name__}).") from e
        if isinstance(geometry, trimesh.Scene):
            if not any(isinstance(g, trimesh.Trimesh) for g in geometry.geometry.values()):
                raise JaxworkError(f"Mesh file {path} contains no triangle mesh.")
            geometry = geometry.to_mesh()
    else:
        raise JaxworkError(f"An object source must be a mesh path or a trimesh.Trimesh, got {type(source)}.")
    if not isinstance(geometry, trimesh.Trimesh):
        raise JaxworkError(f"{_capital(label)} is not a triangle mesh (got {type(geometry).__name__}).")
    vertices = np.array(geometry.vertices, dtype=np.float64)
    faces = np.array(geometry.faces, dtype=np.int64).reshape(-1, 3)
    return trimesh.Trimesh(vertices=vertices, faces=faces, process=False), label, default_name


def _checked_mesh(mesh: trimesh.Trimesh, label: str, repair: bool, need_volume: bool) -> trimesh.Trimesh:
    """Validate `mesh` in place and repair what `repair` allows; see `load_object`."""
    Label = _capital(label)
    if len(mesh.faces) == 0:
        raise JaxworkError(f"{Label} is empty (no faces).")
    if not np.all(np.isfinite(mesh.vertices)):
        raise JaxworkError(f"{Label} has non-finite (NaN or inf) vertex coordinates.")
    if mesh.faces.min() < 0 or mesh.faces.max() >= len(mesh.vertices):
        raise JaxworkError(f"{Label} has faces that refer to missing vertices.")
    # Merging coincident vertices is ordinary processing: formats such as OBJ and STL duplicate them.
    mesh.merge_vertices(merge_tex=True, merge_norm=True)

    degenerate = ~mesh.nondegenerate_faces()
    if np.any(degenerate):
        if not repair:
            raise JaxworkError(f"{Label} has {int(degenerate.sum())} degenerate (zero-area) faces.")
        mesh.update_faces(~degenerate)
        mesh.remove_unreferenced_vertices()
        if len(mesh.faces) == 0:
            raise JaxworkError(f"{Label} has only degenerate (zero-area) faces.")
        warnings.warn(f"Removed {int(degenerate.sum())} degenerate faces from {label}.", stacklevel=3)

    if not mesh.is_watertight and repair:
        mesh.update_faces(mesh.unique_faces())
        # Closes only holes of 3 or 4 edges: filling larger ones would invent surface (a lid on a cup).
        trimesh.repair.fill_holes(mesh)
        trimesh.repair.fix_winding(mesh)
        if mesh.is_watertight:
            warnings.warn(f"Repaired {label}: it was not watertight and its holes were filled.", stacklevel=3)
    if not mesh.is_watertight:
        if need_volume:
            raise JaxworkError(f"{Label} is not watertight, so its volume is undefined.")
        warnings.warn(f"{Label} is not watertight, so its centre of mass is approximate.", stacklevel=3)
        return mesh

    if not mesh.is_winding_consistent:
        if not repair:
            raise JaxworkError(f"{Label} has inconsistent face winding.")
        trimesh.repair.fix_winding(mesh)
        warnings.warn(f"Fixed the inconsistent face winding of {label}.", stacklevel=3)
    if mesh.volume < 0:
        if not repair:
            raise JaxworkError(f"{Label} has inverted normals (negative volume).")
        trimesh.repair.fix_inversion(mesh)
        warnings.warn(f"Fixed the inverted normals (negative volume) of {label}.", stacklevel=3)
    return mesh


def _capital(label: str) -> str:
    return label[0].upper() + label[1:]


def _positive(value, what: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise JaxworkError(f"{what} must be a number, got {value!r}.") from None
    if not (math.isfinite(value) and value > 0):
        raise JaxworkError(f"{what} must be positive and finite, got {value!r}.")
    return value


def _stiffness_map(stiffness, mesh: trimesh.Trimesh) -> StiffnessMap:
    if isinstance(stiffness, StiffnessMap):
        return stiffness
    if stiffness is None:
        # One location gives a constant map; it sits on the surface so that it passes `validate_on_mesh`.
        centre = mesh.bounds.mean(axis=0, keepdims=True)
        on_surface, _, _ = trimesh.proximity.closest_point(mesh, centre)
        return StiffnessMap.from_points(on_surface, [DEFAULT_STIFFNESS])
    if isinstance(stiffness, str | os.PathLike):
        path = Path(stiffness)
        if path.suffix.lower() == ".json":
            return read_stiffness_json(path)
        if path.suffix.lower() == ".csv":
            return read_measurements_csv(path)
        raise JaxworkError(f"Stiffness file {path} must be a .json map or a .csv of measurements.")
    raise JaxworkError(f"Stiffness must be a StiffnessMap, a .json/.csv path or None, got {type(stiffness)}.")


# ---------------------------------------------------------------------------------------------- paper objects


def paper_object(name: str, data_dir=None, mass: float | None = None) -> ObjectModel:
    """One of the paper's objects (`plastic_cup`, `shampoo`, `box`) from the shared data folder.

    The folder (holding `meshes/NAME.obj` and `stiffness_maps/NAME.json`) is `data_dir`, else the environment
    variable `JAXWORK_DATA`, else `../shared/data/paper-objects` next to the repository. `mass` defaults to
    `PAPER_MASSES[name]`; the centre of mass is the mesh's volumetric one (for the cup, that of its thin
    shell). The data are CC BY-NC 4.0 (Xu et al., ICRA 2020): test and benchmark use only.
    """
    if name not in PAPER_MASSES:
        raise JaxworkError(f"Unknown paper object {name!r}; choose one of {', '.join(PAPER_MASSES)}.")
    if data_dir is None:
        env = os.environ.get("JAXWORK_DATA")
        default = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "paper-objects"
        data_dir = Path(env) if env else default
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise JaxworkError(f"The paper-objects data folder {data_dir} does not exist (set JAXWORK_DATA).")
    return load_object(
        data_dir / "meshes" / f"{name}.obj",
        mass=PAPER_MASSES[name] if mass is None else mass,
        stiffness=data_dir / "stiffness_maps" / f"{name}.json",
        name=name,
    )


# ---------------------------------------------------------------------------------------------- built-ins


def _arc(center, radius: float, start: float, stop: float, n: int) -> np.ndarray:
    """(n, 2) points on a circle in the (r, z) plane, angles from `start` to `stop` inclusive."""
    t = np.linspace(start, stop, n)
    return np.asarray(center) + radius * np.stack([np.cos(t), np.sin(t)], axis=1)


def _line(a, b, n: int) -> np.ndarray:
    """(n, 2) evenly spaced points from `a` to `b` inclusive."""
    return np.linspace(a, b, n)


def _join(*pieces: np.ndarray) -> np.ndarray:
    """Concatenate polyline pieces, dropping each piece's first point where it repeats the previous end."""
    out = [pieces[0]]
    for p in pieces[1:]:
        out.append(p[1:] if np.allclose(p[0], out[-1][-1]) else p)
    return np.concatenate(out)


def _line_maps(angles, heights, radius_at, value_at) -> StiffnessMap:
    """A map on vertical measurement lines of a solid of revolution (`radius_at(z)` its outer radius)."""
    theta, z = (a.ravel() for a in np.meshgrid(angles, heights, indexing="ij"))
    r = radius_at(z)
    locations = np.stack([r * np.cos(theta), r * np.sin(theta), z], axis=1)
    return StiffnessMap.from_points(locations, value_at(theta, z))


def thin_cup_mesh(z0: float, z1: float, r_base: float, r_rim: float, wall: float, fillet: float = 0.003,
                  sections: int = _SECTIONS) -> trimesh.Trimesh:
    """A watertight thin-walled open cup: a solid shell of revolution about ``z``.

    Outer radius ``r_base`` at the base (``z = z0``, the outer bottom) widening linearly to ``r_rim`` at the
    rim (``z = z1``); ``wall`` thick (side and bottom, normal to the wall); a ``fillet`` at the base and a
    half-round rim; open top. Used by `cup` and by the simulator's shells (`jaxwork.sim`).
    """
    alpha = math.atan2(r_rim - r_base, z1 - z0)  # taper of the wall from the vertical
    sin_a, cos_a = math.sin(alpha), math.cos(alpha)
    outward = np.array([cos_a, -sin_a])  # outward normal of the side wall in (r, z)
    t = wall

    def outer_radius(z):
        return r_base + (np.asarray(z) - z0) * math.tan(alpha)

    # Outer surface: bottom, fillet (tangent to bottom and wall), side wall; then a half-circle rim of
    # diameter t; then the same path offset inwards by t. Counter-clockwise in (r, z): normals point out.
    c = np.array([r_base - fillet * (1 - sin_a) / cos_a, z0 + fillet])
    z_top = z1 - t / 2 * (1 + sin_a)  # where the rim's half-circle starts, so that its top is at z1
    wall_top = np.array([outer_radius(z_top), z_top])
    rim_center = wall_top - t / 2 * outward
    fillet_end = c + fillet * outward
    profile = _join(
        _line([0.0, z0], [c[0], z0], 5),
        _arc(c, fillet, -math.pi / 2, -alpha, 7),
        _line(fillet_end, wall_top, 23),
        _arc(rim_center, t / 2, -alpha, math.pi - alpha, 7),
        _line(wall_top - t * outward, fillet_end - t * outward, 23),
        _arc(c, fillet - t, -alpha, -math.pi / 2, 7),
        _line([c[0], z0 + t], [0.0, z0 + t], 5),
    )
    return trimesh.creation.revolve(profile, sections=sections)


def cup(mass: float = 0.1) -> ObjectModel:
    """A thin-walled open plastic cup, like the paper's plastic cup (0.076 x 0.076 x 0.111 m).

    A solid shell of revolution: outer radius 0.026 m at the base (z = -0.055) widening to 0.0375 m at the
    rim (z = +0.055), wall 0.5 mm thick (side and bottom, measured normal to the wall), a 3 mm fillet at
    the base and a rounded rim; open top.

    Stiffness: 8 vertical lines x 10 heights on the outer wall (z from -0.045 to 0.05). Log-linear in height
    through 2400 N/m near the base, 900 N/m mid-wall and 460 N/m at the rim, times `1 + 0.05 cos(2 theta)`
    (a slightly oval cup): within the paper cup's range 437-2,526 N/m.

    Centre of mass: the cup filled to 80 mm with `mass` of wet towels (the shell's few grams neglected):
    the centroid of that frustum, (0, 0, -0.011).
    """
    z0, z1, r_base, r_rim, t = -0.055, 0.055, 0.026, 0.0375, 0.0005
    mesh = thin_cup_mesh(z0, z1, r_base, r_rim, t, fillet=0.003)
    alpha = math.atan2(r_rim - r_base, z1 - z0)  # taper of the wall from the vertical

    def outer_radius(z):
        return r_base + (np.asarray(z) - z0) * math.tan(alpha)

    def stiffness(theta, z):
        h = (z - z0) / (z1 - z0)
        log_s = np.interp(h, [0.09, 0.5, 0.95], np.log([2400.0, 900.0, 460.0]))
        return np.exp(log_s) * (1 + 0.05 * np.cos(2 * theta))

    angles = np.arange(8) * np.pi / 4
    smap = _line_maps(angles, np.linspace(-0.045, 0.05, 10), outer_radius, stiffness)

    fill = 0.08  # m of towels above the base
    r_fill = float(outer_radius(z0 + fill))
    a2, ab, b2 = r_base**2, r_base * r_fill, r_fill**2
    com_z = z0 + fill * (a2 + 2 * ab + 3 * b2) / (4 * (a2 + ab + b2))  # centroid of a frustum
    return load_object(mesh, mass=mass, center_of_mass=[0.0, 0.0, com_z], stiffness=smap, name="cup")


def bottle(mass: float = 0.3) -> ObjectModel:
    """A capped bottle (a closed solid; only its outer surface matters), 0.066 m wide and 0.2 m tall.

    Profile from z = -0.1: body of radius 0.033 m (3 mm base fillet) up to z = 0.03, a smooth shoulder to a
    neck of radius 0.012 m at z = 0.06, a cap of radius 0.015 m from z = 0.07 to the top at z = 0.1.

    Stiffness on 8 vertical lines: body 5000 N/m near the base and near the shoulder, softest (1500 N/m) at
    mid-body (z = -0.035); shoulder 20,000-50,000 N/m; cap rigid (`RIGID_MARKER`); times
    `1 + 0.05 cos(2 theta)` off the cap. Centre of mass: the volume centroid (a uniformly filled bottle).
    """
    z0, z_body, z_neck, z_cap, z1 = -0.1, 0.03, 0.06, 0.07, 0.1
    r_body, r_neck, r_cap, fillet = 0.033, 0.012, 0.015, 0.003
    u = np.linspace(0.0, 1.0, 13)
    shoulder = np.stack(  # cosine blend: tangent to the body and to the neck
        [r_neck + (r_body - r_neck) * (1 + np.cos(np.pi * u)) / 2, z_body + (z_neck - z_body) * u], axis=1
    )
    cap_edge = 0.0015  # rounded top edge of the cap
    profile = _join(
        _line([0.0, z0], [r_body - fillet, z0], 6),
        _arc([r_body - fillet, z0 + fillet], fillet, -math.pi / 2, 0.0, 5),
        _line([r_body, z0 + fillet], [r_body, z_body], 20),
        shoulder,
        _line([r_neck, z_neck], [r_neck, z_cap], 3),
        _line([r_neck, z_cap], [r_cap, z_cap], 2),
        _line([r_cap, z_cap], [r_cap, z1 - cap_edge], 6),
        _arc([r_cap - cap_edge, z1 - cap_edge], cap_edge, 0.0, math.pi / 2, 4),
        _line([r_cap - cap_edge, z1], [0.0, z1], 4),
    )
    mesh = trimesh.creation.revolve(profile, sections=_SECTIONS)

    # The side from the base fillet to the cap's top edge, along which z never decreases.
    side = profile[(profile[:, 1] >= z0 + fillet) & (profile[:, 1] <= z1 - cap_edge)]

    def outer_radius(z):
        return np.interp(z, side[:, 1], side[:, 0])

    def stiffness(theta, z):
        body = np.exp(np.interp(z, [-0.09, -0.035, 0.02], np.log([5000.0, 1500.0, 5000.0])))
        shoulder = np.exp(np.interp(z, [0.035, 0.055], np.log([20000.0, 50000.0])))
        soft = np.where(z < z_body, body, shoulder) * (1 + 0.05 * np.cos(2 * theta))
        return np.where(z > z_cap, RIGID_MARKER, soft)

    heights = [-0.09, -0.0625, -0.035, -0.0075, 0.02, 0.035, 0.045, 0.055, 0.08, 0.09]
    smap = _line_maps(np.arange(8) * np.pi / 4, np.array(heights), outer_radius, stiffness)
    return load_object(mesh, mass=mass, stiffness=smap, name="bottle")


def box(extents=(0.066, 0.041, 0.08), mass: float = 0.2) -> ObjectModel:
    """A box centred on the origin, default the size of the paper's box; faces at most ~5 mm across.

    Stiffness on the four side faces (normals +-x, +-y), a 5 x 5 grid per face at normalised face
    coordinates (u, v) in {-0.9, -0.45, 0, 0.45, 0.9}^2: `s0 * exp(3 max(|u|, |v|)^2)` with `s0` 3000 N/m on
    the wider faces and 4000 N/m on the narrower ones (a narrow panel is stiffer), so 3000-6000 N/m around
    the face centres and ~45,000 N/m at the edge midpoints; rigid (`RIGID_MARKER`) at the 4 corner points of
    each face. Centre of mass: the box centre.
    """
    extents = np.asarray(extents, dtype=np.float64)
    if extents.shape != (3,) or not np.all(np.isfinite(extents)) or np.any(extents <= 0):
        raise JaxworkError(f"Box extents must be 3 positive finite lengths (m), got {extents.tolist()}.")
    mesh = trimesh.creation.box(extents=extents)
    # Uniform midpoint subdivision keeps the mesh watertight (no T-junctions), unlike per-face refinement;
    # it stops once the box edges are cut into pieces of at most 5 mm.
    for _ in range(max(0, math.ceil(math.log2(extents.max() / 0.005)))):
        mesh = mesh.subdivide()

    grid = np.array([-0.9, -0.45, 0.0, 0.45, 0.9])
    u, v = (a.ravel() for a in np.meshgrid(grid, grid, indexing="ij"))
    locations, values = [], []
    half = extents / 2
    for normal_axis, across in ((0, 1), (1, 0)):
        s0 = 3000.0 if extents[across] >= extents[normal_axis] else 4000.0
        rigid = (np.abs(u) == 0.9) & (np.abs(v) == 0.9)
        soft = s0 * np.exp(3 * np.maximum(np.abs(u), np.abs(v)) ** 2)
        for side in (-1.0, 1.0):
            p = np.zeros((len(u), 3))
            p[:, normal_axis] = side * half[normal_axis]
            p[:, across] = u * half[across]
            p[:, 2] = v * half[2]
            locations.append(p)
            values.append(np.where(rigid, RIGID_MARKER, soft))
    smap = StiffnessMap.from_points(np.concatenate(locations), np.concatenate(values))
    return load_object(mesh, mass=mass, center_of_mass=np.zeros(3), stiffness=smap, name="box")
