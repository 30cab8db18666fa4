"""The oracle's shell checked against the thin-ring result (issue 38).

A `RingShell` is a short open thin-walled cylinder, its length ``b`` the pad's width, lying with its axis along
the pads' width (the gripper's ``y``), pinched across a diameter by the two pads over its whole length, in the
same MuJoCo scene as the oracle's cups (`scene.Scene`: the same flex, elasticity, contacts and gripper), gravity
off. In the linear range the diametral deflection of a thin ring under two opposite line loads ``F`` is

    δ = (π/4 − 2/π) F R³ / (E′ I),   I = b t³ / 12,   E′ = E / (1 − ν²)

(Roark's formulas, the ring under diametral compression; ``R`` the mid-surface radius, ``t`` the wall; ``E′``
because a ring as long as the pad bends as a plate strip). `measure_ring` squeezes the ring with ``F`` per pad and
reads the deflection from the wall's mid-surface vertices (the change of the diameter along the closing axis),
so the pads' contact penetration does not enter it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import JaxworkError
from ..friction import DEFAULT_FRICTION
from .material import PET_YOUNG, check_material

RING_HEIGHT = 0.2  # m: the ring's axis above the table (gravity is off; the table is out of reach)
RING_SETTLE = 0.002  # the ring has settled when its diameter moves less than this fraction of δ over 20 ms
RING_TIME = 3.0  # s: the longest a ring squeeze may take


def ring_deflection(force: float, radius: float, wall: float, length: float, young: float, poisson: float) -> float:
    """The thin-ring diametral deflection (m) under two opposite line loads ``force`` (N) over ``length`` (m)."""
    inertia = length * wall**3 / 12
    return (math.pi / 4 - 2 / math.pi) * force * radius**3 / (young / (1 - poisson**2) * inertia)


@dataclasses.dataclass(frozen=True)
class RingShell:
    """An open ring (a short cylinder), its axis along ``y`` at height `RING_HEIGHT`, for `scene.Scene`.

    Attributes:
        radius: mid-surface radius (m). length: along the axis (m). wall: thickness (m).
        sections: vertices around; rings: vertex rings along the length (at least 2).
    """

    name: str = "ring"
    radius: float = 0.03
    length: float = 0.022
    wall: float = 0.0005
    young: float = PET_YOUNG
    poisson: float = 0.35
    mass: float = 0.003
    friction: float = DEFAULT_FRICTION
    sections: int = 40
    rings: int = 5
    fill: float = 0.0
    fill_level: float = 1.0
    yield_strain: float = 0.04

    def __post_init__(self):
        check_material(self, "radius", "length")
        if self.sections < 8 or self.rings < 2:
            raise JaxworkError(f"RingShell needs sections >= 8 and rings >= 2, got {self.sections}, {self.rings}.")

    @staticmethod
    def meshed(radius: float, wall: float, length: float, edge: float, **fields) -> RingShell:
        """A ring with edges about ``edge`` (m) long around and along it."""
        sections = max(8, 2 * int(round(math.pi * radius / edge)))  # even: a vertex under each pad
        rings = max(2, int(round(length / edge)) + 1)
        return RingShell(radius=radius, wall=wall, length=length, sections=sections, rings=rings, **fields)

    @property
    def edge(self) -> float:
        """The edge length around (m)."""
        return 2 * math.pi * self.radius / self.sections

    def mid_surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Vertices ``(sections * rings, 3)`` and triangles, wound with normals pointing out of the ring."""
        n = self.sections
        theta = np.arange(n) * 2 * np.pi / n
        ys = np.linspace(-self.length / 2, self.length / 2, self.rings)
        vertices = np.concatenate([np.column_stack([self.radius * np.cos(theta), np.full(n, y),
                                                    RING_HEIGHT + self.radius * np.sin(theta)]) for y in ys])
        nxt = (np.arange(n) + 1) % n
        faces = []
        for k in range(self.rings - 1):
            a, b = k * n + np.arange(n), k * n + nxt
            faces += [np.column_stack([a, b + n, b]), np.column_stack([a, a + n, b + n])]
        return vertices, np.concatenate(faces).astype(np.int64)

    def rim_indices(self) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)  # no lid: `Scene.enclosed_volume` means nothing for a ring

    def bottom_indices(self) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)


def _pose() -> np.ndarray:
    """The hand closing along world ``x`` through the ring's centre, approaching from above (pads' width along
    the ring's axis, ``y``)."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    T[:3, 3] = [0, 0, RING_HEIGHT]
    return T


def measure_ring(ring: RingShell, forces, *, chunk: float = 0.005, timestep: float | None = None) -> list[dict]:
    """Squeeze ``ring`` with each of ``forces`` (N per pad) from rest; per force the measured and the analytic
    deflection (m), their ratio, whether it settled, the time it took and the pad forces read back."""
    from .scene import TIMESTEP, Scene

    scene = Scene(ring, timestep=timestep or TIMESTEP)
    scene.model.opt.gravity[:] = 0.0
    vertices = scene.rest_vertices
    # the wall's two generators under the pads (angle 0 and π), where the diameter is read
    sides = [np.flatnonzero(np.isclose(vertices[:, 0], s * ring.radius) & np.isclose(vertices[:, 2], RING_HEIGHT))
             for s in (1, -1)]
    out = []
    for force in forces:
        expected = ring_deflection(force, ring.radius, ring.wall, ring.length, ring.young, ring.poisson)
        scene.reset(_pose(), min(2 * ring.radius + ring.wall + 0.002, scene.gripper.max_opening))
        scene.set_grip(force, closing_speed=0.02)
        history, settled = [], False
        while scene.data.time < RING_TIME:
            scene.step(chunk)
            v = scene.vertices()
            history.append(2 * ring.radius - (v[sides[0], 0].mean() - v[sides[1], 0].mean()))
            pads = scene.pad_forces()
            window = int(round(0.02 / chunk))
            if (len(history) > window and pads.min() > 0 and abs(pads.mean() - force) < 0.02 * force
                    and abs(history[-1] - history[-1 - window]) < RING_SETTLE * expected):
                settled = True
                break
        delta = float(history[-1])
        out.append({"force": float(force), "delta": delta, "expected": expected, "ratio": delta / expected,
                    "settled": settled, "time": float(scene.data.time), "pad_forces": pads.tolist(),
                    "penetration": scene.penetration()})
    return out
