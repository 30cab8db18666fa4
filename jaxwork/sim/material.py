"""The shells' material: its one check, and the default wall material.

Every shell (`shell.CupShell`, and `surface.MeshShell` and `surface.BottleShell`) carries the same material
fields; both modules check them here, so that neither imports the other for it.
"""

from __future__ import annotations

import numpy as np

from ..errors import JaxworkError

PET_YOUNG = 2.5e9
"""Young's modulus of PET (Pa), the usual material of clear plastic cups."""


def check_material(shell, *lengths: str) -> None:
    """Raise a one-sentence `JaxworkError` unless ``shell``'s material (``wall``, ``young``, ``poisson``, ``mass``,
    ``friction``, ``fill``, ``fill_level``, ``yield_strain``: the fields of `CupShell` and of every `surface` shell)
    and the fields ``lengths`` (each a positive length) are in range."""
    what = type(shell).__name__
    for field in (*lengths, "wall", "young", "mass", "friction", "yield_strain"):
        value = getattr(shell, field)
        if not (np.isfinite(value) and value > 0):
            raise JaxworkError(f"{what} {field} must be a positive finite number, got {value}.")
    if not (np.isfinite(shell.fill) and shell.fill >= 0):
        raise JaxworkError(f"{what} fill must be a non-negative mass (kg), got {shell.fill}.")
    if not 0 < shell.fill_level <= 1:
        raise JaxworkError(f"{what} fill_level must lie in (0, 1], got {shell.fill_level}.")
    if not 0 <= shell.poisson < 0.5:
        raise JaxworkError(f"{what} poisson must lie in [0, 0.5), got {shell.poisson}.")
