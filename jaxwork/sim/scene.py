"""The MuJoCo scene: a `CupShell` as a 2-D flex standing on a table, and a parallel-jaw gripper with pads.

Modelling choices (facts from the feasibility trial quoted in issue 6, and ours):

- The wall is a 2-D flex with membrane *and* bending elasticity (``elastic2d="both"``; bending alone blew
  up), the discrete integrator and the Newton solver at a 1 ms step (`TIMESTEP`).
- Every vertex moves freely (``dof="full"``, 261 vertices, 783 degrees of freedom for the default mesh).
  The interpolated alternatives (``dof="quadratic"``/``"trilinear"``, faster) cannot represent a
  ring ovalising (a cubic field) and gave erratic stiffness, snapping flat or barely moving.
- Contacts are stiff (``solref="0.001 1"``, ``solimp="0.95 0.99 0.0001"`` on pads and flex): with the
  default softness the jaws sank into the light wall without deforming it. `Scene.penetration` reports the
  deepest pad-wall overlap so tests can compare it with the wall's deflection.
- Elliptic friction cones with ``impratio=100`` (`IMPRATIO`) make Coulomb friction close to exact (the Coulomb
  test). MuJoCo's friction is a soft constraint: a contact holding a tangential load slips at a speed in
  proportion to it, and with ``impratio=10`` (until issue 38) a squeezed cup slid down through the pads under its
  own weight at about 1 mm/s, so that soft squeezes never came to rest (`acquisition.squeeze`).
- The cup is free, standing on the table (the paper's objects stood on a table), not pinned.
- The gripper's hand is a body welded (a stiff constraint) to a mocap target moved every step, so it
  moves smoothly, with velocities the contacts see (a teleported mocap hand slipped out of its grasps);
  gravity-compensated like a robot arm's flange. Each jaw slides on the closing axis, coupled to
  the other (the 2F-85's linkage keeps them symmetric), driven by one force actuator: the grip force is
  what each pad presses with. Joint damping sets the closing speed (`Scene.set_grip`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..errors import JaxworkError
from ..gripper import ParallelJawGripper
from .shell import CupShell  # or any `surface.SurfaceShell`

TIMESTEP = 1e-3  # s; 0.5 ms (the feasibility trial's) gave the same settled openings at twice the steps
IMPRATIO = 100
"""Friction's impedance over the normal's (MuJoCo ``impratio``). Measured (issue 38) on the default cup squeezed by
its rim at 20 N: the opening crept 1e-5 m per 20 ms after 3 s at 10, 6e-6 at 100 after 1.2 s (it settles), and the
cup stopped sliding through the pads; 100 also ran no slower there."""
SOLREF = "0.001 1"
SOLIMP = "0.95 0.99 0.0001"
PAD_THICKNESS = 0.004  # m; the pads' extent along the closing axis
JAW_MASS = 0.05  # kg per jaw
TABLE_FRICTION = 0.5
TABLE_CLEARANCE = 0.003  # m: a planned grasp's (and a stiffness probe's) pads stay this far above the table


WARNINGS: list[str] = []
"""MuJoCo's warnings in this process (e.g. an ill-conditioned flex solve on a crushed cup), collected here
instead of printed; trials report how many they raised."""


def _mujoco():
    try:
        import mujoco
    except ImportError as error:  # the core package does not need MuJoCo
        raise JaxworkError("jaxwork.sim needs MuJoCo >= 4: pip install 'jaxwork[sim]'.") from error
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(lambda message: WARNINGS.append(str(message)))
    return mujoco


def _numbers(values) -> str:
    return " ".join(f"{x:.9g}" for x in np.ravel(values))


def scene_xml(shell: CupShell, gripper: ParallelJawGripper | None = None, *, dof: str = "full",
              timestep: float = TIMESTEP) -> str:
    """MJCF text of the scene (table, cup, gripper)."""
    gripper = gripper or ParallelJawGripper()
    vertices, faces = shell.mid_surface()
    half = gripper.max_opening / 2
    pad = _numbers([PAD_THICKNESS / 2, gripper.pad_width / 2, gripper.pad_height / 2])
    contact = f'solref="{SOLREF}" solimp="{SOLIMP}" friction="{shell.friction} 0.005 0.0001"'
    dof_attr = "" if dof == "full" else f'dof="{dof}"'
    return f"""
<mujoco model="jaxwork-{shell.name}">
  <option timestep="{timestep}" integrator="discrete" solver="Newton" cone="elliptic" impratio="{IMPRATIO:g}"/>
  <size memory="64M"/>
  <worldbody>
    <geom name="table" type="plane" size="0.5 0.5 0.01" friction="{TABLE_FRICTION}"/>
    <flexcomp name="cup" type="direct" dim="2" radius="{shell.wall / 2:.9g}" mass="{shell.mass:.9g}" {dof_attr}
              point="{_numbers(vertices)}" element="{_numbers(faces)}">
      <elasticity young="{shell.young:.9g}" poisson="{shell.poisson:.9g}" thickness="{shell.wall:.9g}"
                  elastic2d="both"/>
      <contact {contact} condim="3" selfcollide="none"/>
    </flexcomp>
    <body name="target" mocap="true" pos="0 0 0.5"/>
    <body name="hand" pos="0 0 0.5" gravcomp="1">
      <freejoint name="hand"/>
      <geom name="palm" type="sphere" size="0.005" mass="0.5" contype="0" conaffinity="0"/>
      <body name="jaw0" pos="{-half:.9g} 0 0">
        <joint name="jaw0" type="slide" axis="1 0 0" range="0 {half:.9g}" damping="100"/>
        <geom name="pad0" type="box" size="{pad}" pos="{-PAD_THICKNESS / 2:.9g} 0 0" mass="{JAW_MASS}"
              {contact} condim="3"/>
      </body>
      <body name="jaw1" pos="{half:.9g} 0 0">
        <joint name="jaw1" type="slide" axis="-1 0 0" range="0 {half:.9g}" damping="100"/>
        <geom name="pad1" type="box" size="{pad}" pos="{PAD_THICKNESS / 2:.9g} 0 0" mass="{JAW_MASS}"
              {contact} condim="3"/>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="jaw0" joint2="jaw1"/>
    <weld body1="target" body2="hand" solref="0.005 1"/>
  </equality>
  <tendon><fixed name="grip"><joint joint="jaw0" coef="1"/><joint joint="jaw1" coef="1"/></fixed></tendon>
  <actuator><motor name="grip" tendon="grip" ctrllimited="false"/></actuator>
</mujoco>
"""


class Scene:
    """A compiled scene with helpers to place the gripper and read what the trials measure.

    One `Scene` per process and object; `reset` starts a new trial without recompiling.
    """

    def __init__(self, shell: CupShell, gripper: ParallelJawGripper | None = None, *, dof: str = "full",
                 timestep: float = TIMESTEP):
        mujoco = _mujoco()
        self.mujoco = mujoco
        self.shell = shell
        self.gripper = gripper or ParallelJawGripper()
        self.model = mujoco.MjModel.from_xml_string(scene_xml(shell, self.gripper, dof=dof, timestep=timestep))
        if shell.fill > 0:  # a flexcomp spreads its mass evenly: the fill goes onto the bottom's vertex bodies
            if dof != "full":
                raise JaxworkError("A fill needs the flex's vertices as bodies of their own (dof='full').")
            bodies = self.model.flex_vertbodyid[shell.bottom_indices()]
            share = shell.fill / len(bodies)
            self.model.body_inertia[bodies] *= (self.model.body_mass[bodies, None] + share) / self.model.body_mass[
                bodies, None]
            self.model.body_mass[bodies] += share
        self.data = mujoco.MjData(self.model)
        if shell.fill > 0:
            mujoco.mj_setConst(self.model, self.data)
        self._jaws = [self.model.joint(f"jaw{j}") for j in (0, 1)]
        self._qpos = [int(j.qposadr[0]) for j in self._jaws]
        self._dofs = [int(j.dofadr[0]) for j in self._jaws]
        self._pads = {self.model.geom(f"pad{j}").id for j in (0, 1)}
        self._faces = shell.mid_surface()[1]
        self._rim = shell.rim_indices()
        self._force = np.zeros(6)
        mujoco.mj_forward(self.model, self.data)
        self.rest_vertices = self.vertices()
        self.rest_volume = self.enclosed_volume()
        self._hinges = _Hinges.of(self._faces, self.rest_vertices)

    # ------------------------------------------------------------------------------------------- setup

    def reset(self, T_world_gripper: np.ndarray, width: float) -> None:
        """Start a trial: the cup at rest, the hand at ``T_world_gripper`` (4x4), the jaws ``width`` apart."""
        if not 0 < width <= self.gripper.max_opening:
            raise JaxworkError(f"Opening {width:.4f} m is outside the gripper's stroke (0, "
                               f"{self.gripper.max_opening}] m.")
        self.mujoco.mj_resetData(self.model, self.data)
        self.set_hand(T_world_gripper)
        adr = int(self.model.joint("hand").qposadr[0])
        self.data.qpos[adr:adr + 3] = self.data.mocap_pos[0]
        self.data.qpos[adr + 3:adr + 7] = self.data.mocap_quat[0]
        for adr in self._qpos:
            self.data.qpos[adr] = (self.gripper.max_opening - width) / 2
        self.data.ctrl[:] = 0.0
        self.mujoco.mj_forward(self.model, self.data)

    def set_hand(self, T_world_gripper: np.ndarray) -> None:
        """Move the hand (mocap) to a 4x4 pose."""
        T = np.asarray(T_world_gripper, dtype=float)
        quat = np.empty(4)
        self.mujoco.mju_mat2Quat(quat, T[:3, :3].ravel())
        self.data.mocap_pos[0] = T[:3, 3]
        self.data.mocap_quat[0] = quat

    def set_grip(self, force: float, closing_speed: float = 0.05) -> None:
        """Each pad presses with ``force`` (N); free jaws close at about ``closing_speed`` (m/s)."""
        self.data.ctrl[0] = force
        self.model.dof_damping[self._dofs] = max(force, 1e-3) / closing_speed / 2  # the pair shares the force

    def step(self, seconds: float) -> None:
        steps = max(1, int(round(seconds / self.model.opt.timestep)))
        self.mujoco.mj_step(self.model, self.data, nstep=steps)

    # ------------------------------------------------------------------------------------------- readings

    def opening(self) -> float:
        """Distance between the pads' faces (m)."""
        return self.gripper.max_opening - sum(float(self.data.qpos[a]) for a in self._qpos)

    def _pad_contacts(self):
        contact = self.data.contact
        for i in range(self.data.ncon):
            geoms = contact.geom[i]
            flexes = contact.flex[i]
            if (geoms[0] in self._pads or geoms[1] in self._pads) and (flexes[0] >= 0 or flexes[1] >= 0):
                yield i

    def pad_forces(self) -> np.ndarray:
        """Normal force each pad presses on the wall ``(2,)`` (N)."""
        totals = np.zeros(2)
        pad1 = self.model.geom("pad1").id
        for i in self._pad_contacts():
            self.mujoco.mj_contactForce(self.model, self.data, i, self._force)
            totals[int(pad1 in self.data.contact.geom[i])] += self._force[0]
        return totals

    def grip_forces(self) -> np.ndarray:
        """The force each pad presses on the wall along the closing axis ``(2,)`` (N): the whole contact force,
        normal and friction, on the hand's ``x``. This is what the jaw's actuator balances once the jaws are still;
        the normal force alone falls short of it where the wall meets the pad at a slant or at its edge."""
        totals = np.zeros(2)
        pad1 = self.model.geom("pad1").id
        axis = self.data.body("hand").xmat.reshape(3, 3)[:, 0]
        for i in self._pad_contacts():
            self.mujoco.mj_contactForce(self.model, self.data, i, self._force)
            frame = self.data.contact.frame[i].reshape(3, 3)  # rows: the normal and two tangents, in the world
            totals[int(pad1 in self.data.contact.geom[i])] += abs(float(axis @ (frame.T @ self._force[:3])))
        return totals

    def penetration(self) -> float:
        """Deepest overlap of a pad and the wall (m, >= 0)."""
        depths = [-float(self.data.contact.dist[i]) for i in self._pad_contacts()]
        return max([0.0, *depths])

    def vertices(self) -> np.ndarray:
        """The wall's mid-surface vertices in the world ``(V, 3)``."""
        return np.array(self.data.flexvert_xpos, dtype=float)

    def enclosed_volume(self) -> float:
        """Volume inside the mid-surface closed by a lid across the rim (m³; a sealed shell needs no lid)."""
        v = self.vertices()
        tri = v[self._faces]
        if len(self._rim):
            centre = v[self._rim].mean(axis=0)
            rim = v[self._rim]
            lid = np.stack([np.broadcast_to(centre, rim.shape), rim, np.roll(rim, -1, axis=0)], axis=1)
            tri = np.concatenate([tri, lid])
        return abs(float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6)

    def wall_strain(self) -> float:
        """The wall's largest strain now: over the mesh's inner edges, the stretch ``|l / l0 - 1|`` plus the
        bending strain ``wall / 2 * |dθ| * l0 / A`` (the change of the dihedral angle over the hinge's height,
        ``A`` a third of its two triangles' area, the discrete-shell curvature of Grinspun et al. 2003).

        On a mesh this coarse (about 1 cm edges) it is the strain averaged over a centimetre: a sharper crease
        strains more than it says."""
        hinges, v = self._hinges, self.vertices()
        stretch = np.abs(np.linalg.norm(v[hinges.ends[:, 1]] - v[hinges.ends[:, 0]], axis=1) / hinges.length - 1)
        bend = np.abs(_dihedral(v, hinges) - hinges.angle) * hinges.length / hinges.area
        return float(np.max(stretch + self.shell.wall / 2 * bend))

    def object_pose(self) -> np.ndarray:
        """The cup's best-fit rigid pose (4x4) relative to its rest pose (Kabsch on the vertices)."""
        v, v0 = self.vertices(), self.rest_vertices
        c, c0 = v.mean(axis=0), v0.mean(axis=0)
        u, _, vt = np.linalg.svd((v0 - c0).T @ (v - c))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        R = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c - R @ c0
        return T

    def hand_pose(self) -> np.ndarray:
        """The hand's pose (4x4)."""
        body = self.data.body("hand")
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = body.xmat.reshape(3, 3), body.xpos
        return T

    def healthy(self) -> bool:
        """No NaN and no runaway velocity (MuJoCo's warnings are counted apart, in `WARNINGS`)."""
        finite = np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.data.qvel))
        return bool(finite and np.abs(self.data.qvel).max() < 1e3)


class _Hinges(NamedTuple):
    """The mesh's inner edges with their two triangles' far vertices, at rest (``H`` hinges)."""

    ends: np.ndarray  # (H, 2) vertex indices, in the first triangle's winding
    wings: np.ndarray  # (H, 2) the far vertex of the first and of the second triangle
    length: np.ndarray  # (H,) rest length (m)
    area: np.ndarray  # (H,) a third of the two triangles' rest area (m²)
    angle: np.ndarray  # (H,) rest dihedral angle (rad)

    @staticmethod
    def of(faces: np.ndarray, vertices: np.ndarray) -> _Hinges:
        first: dict[tuple[int, int], int] = {}
        ends, wings = [], []
        for face in faces:
            for k in range(3):
                a, b, far = int(face[k]), int(face[(k + 1) % 3]), int(face[(k + 2) % 3])
                if (b, a) in first:  # consistent winding: the neighbour runs the edge the other way
                    ends.append((b, a))
                    wings.append((first.pop((b, a)), far))
                else:
                    first[a, b] = far
        ends, wings = np.array(ends), np.array(wings)
        length = np.linalg.norm(vertices[ends[:, 1]] - vertices[ends[:, 0]], axis=1)
        areas = [0.5 * np.linalg.norm(np.cross(vertices[ends[:, 1]] - vertices[ends[:, 0]],
                                               vertices[wings[:, j]] - vertices[ends[:, 0]]), axis=1) for j in (0, 1)]
        hinges = _Hinges(ends, wings, length, (areas[0] + areas[1]) / 3, np.zeros(len(ends)))
        return hinges._replace(angle=_dihedral(vertices, hinges))


def _dihedral(v: np.ndarray, hinges: _Hinges) -> np.ndarray:
    """Signed angle between the two triangles' normals at each hinge ``(H,)`` (rad)."""
    a, b = v[hinges.ends[:, 0]], v[hinges.ends[:, 1]]
    axis = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
    n0 = np.cross(b - a, v[hinges.wings[:, 0]] - a)  # the first triangle (a, b, wing0)
    n1 = np.cross(v[hinges.wings[:, 1]] - a, b - a)  # the second (b, a, wing1), wound the other way round
    return np.arctan2(np.einsum("ij,ij->i", np.cross(n0, n1), axis), np.einsum("ij,ij->i", n0, n1))
