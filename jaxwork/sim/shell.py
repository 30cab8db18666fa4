"""Thin-walled cups for the simulator: geometry, material, and the matching jaxwork object.

A `CupShell` is the mid-surface of an open cup (a tapered side wall and a bottom disc, no lid) meshed as
triangles for a MuJoCo 2-D flex, plus the shell's material. `CupShell.object_model` builds the jaxwork
`ObjectModel` of the same cup (a watertight solid shell, the wall thickness about the mid-surface) so that
the simulated trials and `jaxwork.score` see one geometry.

Object frame: the cup's axis is ``z``, the outer bottom lies on ``z = 0`` (it stands on the table), the
rim is at ``z = height``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import JaxworkError
from ..friction import DEFAULT_FRICTION
from .material import PET_YOUNG, check_material


@dataclasses.dataclass(frozen=True)
class CupShell:
    """An open thin-walled cup for simulation (SI units).

    Attributes:
        name: object name used in datasets.
        radius_base, radius_rim: outer radius at the base and at the rim (m).
        height: base to rim (m).
        wall: wall thickness (m); also the flex's collision thickness.
        young: Young's modulus of the wall (Pa); default PET's.
        poisson: Poisson's ratio.
        mass: mass of the shell (kg), spread evenly over the wall's vertices (the stored dataset's cups also
            carry their filling this way: the paper's wet towels pressed against the wall).
        friction: Coulomb friction between pads and wall (also used by `jaxwork.score`).
        fill: mass resting on the bottom (kg; default 0): a load on the bottom disc, added evenly to the
            vertices of the bottom and the wall's foot (`bottom_indices`), not to the wall: the paper's fillings
            weighed 0.2–0.5 kg and sat in the bottom.
        fill_level: the content's volume as a fraction of the cup's (default 0.9; a spec drawn by `draw_spec`
            draws it in `FAMILIES`' range): a squeeze that takes more than ``1 - fill_level`` of the volume pushes
            content over the rim (`jaxwork.sim.trials`' ``spilled``).
        yield_strain: the wall's strain at yield (default 0.04, PET's 3-4 %), kept for the record: until issue 38 a
            trial whose peak wall strain exceeded it did not count as ``recovered``; that peak strain depends on the
            mesh, so the label no longer uses it.
        sections, rings: mesh resolution around and along the wall (the bottom disc adds one ring); on a
            coarser 16 x 8 wall a slipping cup dents around a pad and catches on its edge.
    """

    name: str = "sim_cup"
    radius_base: float = 0.027
    radius_rim: float = 0.037
    height: float = 0.11
    wall: float = 0.0005
    young: float = PET_YOUNG
    poisson: float = 0.35
    mass: float = 0.1
    friction: float = DEFAULT_FRICTION
    sections: int = 20
    rings: int = 12
    fill: float = 0.0
    fill_level: float = 0.9
    yield_strain: float = 0.04

    def __post_init__(self):
        check_material(self, "radius_base", "radius_rim", "height")
        if self.sections < 8 or self.rings < 3:
            raise JaxworkError(f"CupShell needs sections >= 8 and rings >= 3, got {self.sections}, {self.rings}.")

    def mid_radius(self, z) -> np.ndarray:
        """Radius of the wall's mid-surface at height ``z`` (m)."""
        z = np.asarray(z, dtype=float)
        return self.radius_base - self.wall / 2 + (self.radius_rim - self.radius_base) * z / self.height

    def outer_radius(self, z) -> np.ndarray:
        """Radius of the wall's outer surface at height ``z`` (m)."""
        return self.mid_radius(z) + self.wall / 2

    def outer_radius_along(self, z, angle: float) -> np.ndarray:
        """The outer radius at heights ``z`` ``(n,)`` in any direction ``angle`` (a cup is round) ``(n,)`` (m); NaN
        outside ``[0, height]``."""
        z = np.atleast_1d(np.asarray(z, dtype=float))
        return np.where((z >= 0) & (z <= self.height), self.outer_radius(z), np.nan)

    def mid_surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices ``(V, 3)`` and triangles ``(E, 3)`` of the mid-surface (bottom disc and side wall).

        Vertex 0 is the bottom's centre; then a half-radius bottom ring; then `rings` rings up the wall, the
        last one the rim. Triangles are wound with normals pointing out of the cup.
        """
        n = self.sections
        theta = np.arange(n) * 2 * np.pi / n
        ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        z_bottom = self.wall / 2
        zs = np.linspace(z_bottom, self.height - self.wall / 2, self.rings)
        rings = [np.column_stack([0.5 * self.mid_radius(z_bottom) * ring, np.full(n, z_bottom)])]
        rings += [np.column_stack([self.mid_radius(z) * ring, np.full(n, z)]) for z in zs]
        vertices = np.concatenate([[[0.0, 0.0, z_bottom]], *rings])
        nxt = (np.arange(n) + 1) % n
        # Bottom fan, wound to face -z (outwards).
        faces = [np.column_stack([np.zeros(n, int), 1 + nxt, 1 + np.arange(n)])]
        for k in range(len(rings) - 1):
            a, b = 1 + k * n + np.arange(n), 1 + k * n + nxt
            faces += [np.column_stack([a, b, b + n]), np.column_stack([a, b + n, a + n])]
        return vertices, np.concatenate(faces).astype(np.int64)

    def regions(self) -> tuple[tuple[str, float, float], ...]:
        """Named bands of height ``(name, z_low, z_high)`` (m) the grasp plan draws from: the paper's cup regions,
        ``bottom``, ``middle`` and ``rim``, thirds of the height."""
        h = self.height
        return (("bottom", 0.0, h / 3), ("middle", h / 3, 2 * h / 3), ("rim", 2 * h / 3, h))

    def bottom_indices(self) -> np.ndarray:
        """Indices of the vertices that carry the `fill`: the bottom's centre, its ring and the wall's foot."""
        return np.arange(1 + 2 * self.sections)

    @property
    def total_mass(self) -> float:
        """Shell and fill (kg)."""
        return self.mass + self.fill

    def center_of_mass(self) -> np.ndarray:
        """Centre of mass of shell and fill ``(3,)`` (m), as the simulator spreads them over the vertices."""
        vertices, _ = self.mid_surface()
        shell = self.mass * vertices.mean(axis=0)
        return (shell + self.fill * vertices[self.bottom_indices()].mean(axis=0)) / self.total_mass

    def rim_indices(self) -> np.ndarray:
        """Indices of the rim ring's vertices in `mid_surface`."""
        n = self.sections
        return 1 + self.rings * n + np.arange(n)  # after the centre, the bottom ring and rings - 1 wall rings

    def mesh(self):
        """The jaxwork solid: a watertight shell of revolution ``wall`` thick about the mid-surface."""
        from ..objects import thin_cup_mesh

        return thin_cup_mesh(0.0, self.height, self.radius_base, self.radius_rim, self.wall,
                             fillet=min(0.003, self.height / 20))

    def object_model(self, stiffness):
        """The jaxwork `ObjectModel` of this cup with ``stiffness`` (a map, or a path to its JSON file).

        The mass and centre of mass are the shell's and the fill's (`center_of_mass`), as the simulator
        spreads them.
        """
        from ..objects import load_object

        return load_object(self.mesh(), mass=self.total_mass, center_of_mass=self.center_of_mass(),
                           stiffness=stiffness, name=self.name)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(data: dict) -> CupShell:
        return shell_from_dict({**data, "kind": "cup"})


def _kinds() -> dict:
    from .surface import BottleShell, MeshShell

    return {"cup": CupShell, "bottle": BottleShell, "mesh": MeshShell}


OBJECT_KINDS = ("cup", "bottle", "mesh")
"""Kinds `parse_object_spec` builds: `CupShell`, `surface.BottleShell` (sealed) and `surface.MeshShell` (a file)."""


_MATERIAL_RANGES = {"wall": (0.0003, 0.001), "young": (1.5e9, 4e9), "mass": (0.03, 0.2), "fill": (0.0, 0.4),
                    "fill_level": (0.85, 0.98)}
# fill_level: a drink filled to between a few mm and about 1.5 cm below the rim of a 10 cm cup; the trials' spill
# (volume loss above the headroom 1 - fill_level, `trials`) then comes at 2-15 % loss, mostly before the 10 %
# `trials.MAX_VOLUME_LOSS` crush, so it tells another story than `intact` (issue 38).

FAMILIES = {
    "cup": {"radius_base": (0.022, 0.035), "radius_rim": (0.025, 0.04), "height": (0.07, 0.15), **_MATERIAL_RANGES},
    "bottle": {"radius": (0.022, 0.037), "height": (0.14, 0.22), "shoulder": (0.07, 0.095),
               "neck_radius": (0.01, 0.016), "neck": (0.02, 0.03), **_MATERIAL_RANGES},
    "mesh": {"remesh": (16, 32), **_MATERIAL_RANGES},
}
"""The procedural families the oracle supports: per kind of `OBJECT_KINDS`, each parameter's range ``(low, high)``
(SI units: m, Pa, kg; ``remesh`` in sections) within which the stiffness acquisition and the trial plan succeed
for any combination (`tests/test_sim.py` draws random specs to check it). Parameters not named keep their
defaults; a ``mesh`` needs a path to a container no wider than the gripper's stroke, star-shaped about its axis.
Outside these ranges a spec may still build; `outside_families` names what lies outside."""


def outside_families(kind: str, values: dict) -> list[str]:
    """The parameters of ``values`` (a spec's ``key: value``) outside `FAMILIES`' ranges for ``kind``, as
    ``"key=value (low to high)"``."""
    ranges = FAMILIES.get(kind, {})
    return [f"{key}={value:g} ({ranges[key][0]:g} to {ranges[key][1]:g})" for key, value in values.items()
            if key in ranges and not ranges[key][0] <= value <= ranges[key][1]]


def draw_spec(kind: str, rng: np.random.Generator, path: str | None = None) -> str:
    """A random spec of ``kind`` with every `FAMILIES` parameter drawn uniformly in its range (``remesh``, an
    integer); a ``mesh`` needs ``path``."""
    parts = [f"path={path}"] if kind == "mesh" else []
    for key, (low, high) in FAMILIES[kind].items():
        parts.append(f"{key}={int(rng.integers(low, high + 1))}" if key == "remesh"
                     else f"{key}={float(rng.uniform(low, high)):.6g}")
    return f"{kind}:{','.join(parts)}"


def family_help() -> str:
    """`FAMILIES` in a few lines, for ``--help`` and the docs."""
    return "\n".join(f"  {kind}: " + ", ".join(f"{key} {low:g}-{high:g}" for key, (low, high) in ranges.items())
                     for kind, ranges in FAMILIES.items())


def shell_from_dict(data: dict):
    """A shell from its ``to_dict()`` (a `CupShell` when the dict names no ``kind``, as the stored datasets')."""
    data = dict(data)
    kind = data.pop("kind", "cup")
    if kind not in OBJECT_KINDS:
        raise JaxworkError(f"Unknown shell kind {kind!r}; choose from {', '.join(OBJECT_KINDS)}.")
    cls = _kinds()[kind]
    unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise JaxworkError(f"Unknown {cls.__name__} fields {sorted(unknown)}.")
    return cls(**data)


def parse_object_spec(spec: str):
    """An object from a parameter string ``KIND:key=value,...``, e.g.
    ``"cup:radius_base=0.03,radius_rim=0.036,height=0.095,wall=0.0007,young=3e9,fill=0.25"``.

    Kinds (`OBJECT_KINDS`): ``cup``, any `CupShell` field; ``bottle``, any `surface.BottleShell` field (a sealed
    bottle with a shoulder and a neck); ``mesh``, ``path=FILE`` (the wall's mid-surface) and any
    `surface.MeshShell` field. Every field is optional with its default (SI units: m, Pa, kg) except a mesh's
    path; ``name`` defaults to the kind and a digest of the spec (a mesh: the file's name), so that two specs
    never share a name. A bad spec raises a `JaxworkError` in one sentence.
    """
    import hashlib

    kind, _, body = str(spec).strip().partition(":")
    if kind not in OBJECT_KINDS:
        raise JaxworkError(f"Unknown object kind {kind!r} in {spec!r}; this version builds {', '.join(OBJECT_KINDS)}.")
    cls = _kinds()[kind]
    fields = {f.name: f.type for f in dataclasses.fields(cls)}
    values: dict = {}
    for item in filter(None, (part.strip() for part in body.split(","))):
        key, equals, text = item.partition("=")
        key = key.strip()
        if not equals or key not in fields:
            raise JaxworkError(f"{item!r} in {spec!r} is not key=value with a key among {', '.join(fields)}.")
        if key in ("name", "path"):
            values[key] = text.strip()
            continue
        try:
            values[key] = int(text) if fields[key] in (int, "int") else float(text)
        except ValueError:
            raise JaxworkError(f"{key}={text!r} in {spec!r} is not a number.") from None
    if kind != "mesh":
        values.setdefault("name", f"{kind}_{hashlib.sha1(str(spec).encode()).hexdigest()[:8]}")
    return cls(**values)


def procedural_cups() -> dict[str, CupShell]:
    """The three procedural cups of the stored dataset (wall thickness, height and taper differ).

    - ``sim_cup``: the paper's plastic cup's size (76 mm rim, 111 mm tall, tapered), 0.5 mm wall;
    - ``sim_tumbler``: a straight 64 mm tumbler, 90 mm tall, 0.8 mm wall;
    - ``sim_tall_cup``: a tall narrow tapered cup, 130 mm, 0.6 mm wall.

    All PET (Young's modulus 2.5 GPa, the textbook value, not fitted): with a 0.5 mm wall the paper cup's
    size measures in the paper cup's range of stiffness (a few hundred to a few thousand N/m).
    """
    return {
        "sim_cup": CupShell("sim_cup", 0.027, 0.038, 0.111, 0.0005, PET_YOUNG, mass=0.1),
        "sim_tumbler": CupShell("sim_tumbler", 0.032, 0.032, 0.09, 0.0008, PET_YOUNG, mass=0.15),
        "sim_tall_cup": CupShell("sim_tall_cup", 0.024, 0.031, 0.13, 0.0006, PET_YOUNG, mass=0.12),
    }

