"""Build the oracle dataset's bottle and mesh objects (`jaxwork/data/oracle_trials`), as they were built.

    python scripts/oracle_objects.py DIR

writes ``DIR/vase.obj`` (the mid-surface of an open vase, in millimetres: a mesh the procedural kinds cannot make)
and runs ``python -m jaxwork.sim build DIR`` on it and on a shampoo-like bottle; their trials were then appended to
the stored dataset's ``trials.jsonl`` and their ``objects/`` files copied beside the others.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def revolution_mid_surface(radii: np.ndarray, heights: np.ndarray, sections: int = 20):
    """An open surface of revolution (mm): a bottom disc (centre and a half-radius ring), then one ring per
    ``(radius, height)``; returns ``(vertices, faces)``."""
    theta = np.arange(sections) * 2 * np.pi / sections
    ring = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    rings = [np.column_stack([0.5 * radii[0] * ring, np.zeros(sections)])]
    rings += [np.column_stack([r * ring, np.full(sections, z)]) for r, z in zip(radii, heights, strict=True)]
    vertices = np.concatenate([[[0.0, 0.0, 0.0]], *rings])
    nxt = (np.arange(sections) + 1) % sections
    faces = [np.column_stack([np.zeros(sections, int), 1 + nxt, 1 + np.arange(sections)])]
    for k in range(len(rings) - 1):
        a, b = 1 + k * sections + np.arange(sections), 1 + k * sections + nxt
        faces += [np.column_stack([a, b, b + sections]), np.column_stack([a, b + sections, a + sections])]
    return vertices, np.concatenate(faces)


def vase_mid_surface(height=100.0, sections=20, rings=14):
    """An open vase of revolution (mm): 26 mm radius at the foot, bulging to 36 mm at 5/8 of the height, 32 mm at
    the rim; a bottom disc (centre and a half-radius ring) and ``rings`` rings up the wall."""
    zs = np.linspace(0.0, height, rings)
    return revolution_mid_surface(26.0 + 10.0 * np.sin(0.8 * np.pi * zs / height), zs, sections)


OBJECTS = {
    "vase": "mesh:path={folder}/vase.obj,scale=0.001,name=vase,wall=0.0006,young=2.5e9,mass=0.08,fill=0.3,"
            "friction=0.45",
    "shampoo": "bottle:name=shampoo,radius=0.03,height=0.16,shoulder=0.1,neck_radius=0.012,wall=0.0005,young=1.2e9,"
               "mass=0.05,fill=0.3,friction=0.4,rings=10",
}
REPEATS = {"vase": 4, "shampoo": 3}  # noisy executions per grasp, task and arm (the bottle's trials cost twice)


def main(folder: str) -> None:
    import trimesh

    from jaxwork.sim.__main__ import main as sim

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(*vase_mid_surface(), process=False).export(out / "vase.obj")
    for name, spec in OBJECTS.items():
        sim(["build", str(out), "--object", spec.format(folder=out.resolve()), "--grasps", "15",
             "--repeats", str(REPEATS[name]), "--tasks", "lift,lift-rotate", "--arms", "floor,planned",
             "--seed", "1"])


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("folder", help="where to write vase.obj and build the two objects' trials")
    main(parser.parse_args().folder)
