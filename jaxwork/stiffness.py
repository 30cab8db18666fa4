"""Stiffness maps: the paper's measurement formula, file formats and differentiable interpolation.

A stiffness map is a set of measured locations on the object surface, each with a stiffness `s` (N/m). The
paper measures `s = F_c / (L_s - L_e)` by closing the gripper with force `F_c` on a location pair, where
`L_s` is the opening at first contact and `L_e` the opening when `F_c` is reached. Values at or above
`RIGID_THRESHOLD` mean "rigid" (the published data use 8e10).

Between locations the map is interpolated with inverse-distance weights in *compliance* `c = 1/s` (m/N), not
in stiffness:

- the work of a contact, `W = F^2 / s = F^2 c`, is linear in compliance, so interpolating compliance
  interpolates the deformation energy the metric is made of;
- rigid locations (8e10 N/m) have compliance 0, a harmless value, whereas averaging raw stiffness next to
  an 8e10 value gives >= 1e9 N/m almost everywhere around it and makes every nearby point rigid.

Host side (numpy, validated): `StiffnessMap.from_points` and the file readers `read_stiffness_json` and
`read_measurements_csv`, and the writer `write_stiffness_json`. Device side (JAX): `compliance_at`,
`stiffness_at`, `is_rigid_at`, which jit, vmap and differentiate in the query point in float32 and float64.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ._numerics import safe_div, safe_norm
from .errors import JaxworkError
from .io import atomic_open

RIGID_THRESHOLD = 1e9
"""Stiffness (N/m) at or above which a location counts as rigid."""

RIGID_STIFFNESS_VALUE = 1e12
"""Finite stiffness (N/m) that `StiffnessMap.stiffness_at` returns where the interpolated compliance is 0."""

REGULARISING_DISTANCE = 1e-4
"""`d0` (m) in the weights `1 / (d^p + d0^p)`: keeps the weight finite (and smooth) at a measurement point.

At a measurement point the map reproduces the measured compliance up to a relative error of about
`sum_j (d0 / d_j)^p` over the other locations `j`: 1e-6 per neighbour 1 cm away for `p = 3`.
"""

_CSV_COLUMNS = ("x", "y", "z", "F_c", "L_s", "L_e")
_LOCATION_ROUNDING = 1e-6  # m: repeats whose locations agree to this are one location


def stiffness_from_measurement(F_c, L_s, L_e) -> np.ndarray:
    """The paper's stiffness `s = F_c / (L_s - L_e)` (N/m), elementwise.

    Args:
        F_c: closing force (N), > 0.
        L_s: gripper opening at first contact (m).
        L_e: gripper opening when `F_c` is reached (m), < `L_s`.
    """
    F_c, L_s, L_e = (np.asarray(a, dtype=np.float64) for a in (F_c, L_s, L_e))
    if not (np.all(np.isfinite(F_c)) and np.all(np.isfinite(L_s)) and np.all(np.isfinite(L_e))):
        raise JaxworkError("Stiffness measurements must be finite numbers (got NaN or inf).")
    if np.any(F_c <= 0):
        raise JaxworkError("The closing force F_c must be positive.")
    if np.any(L_s <= L_e):
        raise JaxworkError("The opening at contact L_s must be larger than the opening at full force L_e.")
    return F_c / (L_s - L_e)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class StiffnessMap:
    """Measured stiffness on an object surface, interpolated by inverse-distance weighting of compliance.

    A JAX pytree: `locations` and `stiffness` are leaves, `power` is static.

    Attributes:
        locations: (S, 3) measured locations in the object frame (m).
        stiffness: (S,) stiffness at each location (N/m); values >= `RIGID_THRESHOLD` are rigid.
        power: exponent `p` of the inverse-distance weights `1 / (d^p + d0^p)`.
    """

    locations: jax.Array
    stiffness: jax.Array
    power: float = dataclasses.field(default=3.0, metadata=dict(static=True))

    # ------------------------------------------------------------------ host side: construction and checks

    @classmethod
    def from_points(cls, locations, values, power: float = 3.0) -> StiffnessMap:
        """Validated map from `locations: (S, 3)` (m) and `values: (S,)` or `(S, 1)` (N/m)."""
        return _validated(locations, values, power, "the stiffness map")

    def padded(self, size: int) -> StiffnessMap:
        """Host side: the same map with ``size ≥ S`` locations, so that maps of different sizes share compiled
        shapes (`jaxwork.chunking.bucket`). A padding row repeats the first location with stiffness 0, which no
        measured map holds (values are validated positive): it carries no weight, so the interpolation and its
        gradient are those of the map itself."""
        locations, stiffness = np.asarray(self.locations), np.asarray(self.stiffness)
        extra = size - len(stiffness)
        if extra < 0:
            raise JaxworkError(f"Cannot pad a stiffness map of {len(stiffness)} locations to {size}.")
        if extra == 0:
            return self
        return StiffnessMap(locations=np.concatenate([locations, np.repeat(locations[:1], extra, axis=0)]),
                            stiffness=np.concatenate([stiffness, np.zeros(extra, stiffness.dtype)]),
                            power=self.power)

    def validate_on_mesh(self, mesh, tolerance: float = 0.003) -> None:
        """Raise `JaxworkError` unless every location lies within `tolerance` (m) of `mesh`'s surface."""
        import trimesh

        _, distance, _ = trimesh.proximity.closest_point(mesh, np.asarray(self.locations, dtype=np.float64))
        far = distance > tolerance
        if np.any(far):
            raise JaxworkError(
                f"{int(far.sum())} of {len(self)} stiffness locations are farther than {tolerance * 1e3:g} "
                f"mm from the mesh surface (largest distance {distance.max() * 1e3:.2f} mm)."
            )

    # ------------------------------------------------------------------ device side: interpolation

    def compliance_at(self, point: jax.Array) -> jax.Array:
        """Interpolated compliance `1/s` (m/N) at `point: (3,)`; 0 where only rigid locations count.

        Weights are `1 / (d^p + d0^p)` with `d0 = REGULARISING_DISTANCE`, so the value and its gradient are
        finite everywhere, including exactly at a measurement point (where the gradient is ~0). The result
        has `point`'s floating dtype.
        """
        point = jnp.asarray(point)
        if point.shape != (3,):
            raise JaxworkError(f"compliance_at expects one point of shape (3,), got shape {point.shape}.")
        dtype = point.dtype if jnp.issubdtype(point.dtype, jnp.floating) else jnp.result_type(float)
        point = point.astype(dtype)
        locations = jnp.asarray(self.locations).astype(dtype)
        stiffness = jnp.asarray(self.stiffness).astype(dtype)

        rigid = stiffness >= RIGID_THRESHOLD
        padding = stiffness <= 0  # `padded`'s rows: no weight
        compliance = jnp.where(rigid | padding, 0.0, 1.0 / jnp.where(rigid | padding, 1.0, stiffness))
        d = safe_norm(point[None, :] - locations, axis=-1)  # (S,), gradient 0 (not NaN) at d = 0
        # d0^p * w = 1 / ((d/d0)^p + 1) lies in (0, 1]: the same normalised weights without 1/d0^p overflow.
        weights = jnp.where(padding, 0.0, 1.0 / ((d / REGULARISING_DISTANCE) ** self.power + 1.0))
        total = _padding_invariant_sum(jnp.stack([weights * compliance, weights]))
        return total[0] / total[1]

    def stiffness_at(self, point: jax.Array) -> jax.Array:
        """Interpolated stiffness `1 / compliance` (N/m) at `point: (3,)`, at most `RIGID_STIFFNESS_VALUE`."""
        c = self.compliance_at(point)
        cap = jnp.asarray(RIGID_STIFFNESS_VALUE, c.dtype)
        return jnp.where(c * cap > 1.0, safe_div(jnp.ones_like(c), c), cap)

    def is_rigid_at(self, point: jax.Array) -> jax.Array:
        """Whether the interpolated stiffness at `point: (3,)` is at least `RIGID_THRESHOLD`; bool, ()."""
        return self.compliance_at(point) * RIGID_THRESHOLD <= 1.0

    # ------------------------------------------------------------------ conveniences

    def __len__(self) -> int:
        return int(np.shape(self.stiffness)[0])

    def __repr__(self) -> str:
        try:
            s = np.asarray(self.stiffness)
        except jax.errors.TracerArrayConversionError:
            return f"StiffnessMap(S={len(self)}, traced, power={self.power:g})"
        rigid = s >= RIGID_THRESHOLD
        soft = f"{s[~rigid].min():.4g}-{s[~rigid].max():.4g} N/m" if np.any(~rigid) else "none"
        return f"StiffnessMap(S={len(s)}, soft={soft}, rigid={int(rigid.sum())}, power={self.power:g})"


def _padding_invariant_sum(x: jax.Array) -> jax.Array:
    """Sums over the last axis of ``x`` ``(…, S)``, the same to the bit for ``x`` with zeros appended: ``S`` is
    padded with zeros to a power of two and halved pairwise (elementwise adds, which no compiler reassociates
    across the axis). XLA's own reduction may group a longer row's terms differently under the fast-math
    options (`runtime.CPU_COMPILER_OPTIONS`), so a map padded by `StiffnessMap.padded` would interpolate to a
    last-bit different value."""
    size = x.shape[-1]
    width = 1 << max(0, size - 1).bit_length()
    if width > size:
        x = jnp.concatenate([x, jnp.zeros(x.shape[:-1] + (width - size,), x.dtype)], axis=-1)
    while width > 1:
        width //= 2
        x = x[..., :width] + x[..., width:]
    return x[..., 0]


# ---------------------------------------------------------------------------------------------------------
# Files


def read_stiffness_json(path, power: float = 3.0) -> StiffnessMap:
    """Read the published format: `{"stiffness_locations": S x 3, "stiffness_map": S x 1 (or S)}`."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise JaxworkError(f"Stiffness file {path} does not exist.") from None
    except (OSError, UnicodeDecodeError) as e:
        raise JaxworkError(f"Stiffness file {path} could not be read ({type(e).__name__}).") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise JaxworkError(f"Stiffness file {path} is not valid JSON (line {e.lineno}).") from None
    keys = ("stiffness_locations", "stiffness_map")
    missing = [k for k in keys if not isinstance(data, dict) or k not in data]
    if missing:
        raise JaxworkError(f"Stiffness file {path} lacks the key(s) {', '.join(missing)}.")
    return _validated(data["stiffness_locations"], data["stiffness_map"], power, f"Stiffness file {path}")


def read_measurements_csv(path, power: float = 3.0) -> StiffnessMap:
    """Read raw gripper measurements from a CSV file: one stiffness per location.

    The CSV has the header columns `x,y,z,F_c,L_s,L_e` (m, m, m, N, m, m; other columns are ignored) and
    one row per repeat. Rows whose locations agree to 1e-6 m are repeats of one location. As in the paper,
    the median over repeats of the opening `L_e` is used (and, should they vary, the medians of `F_c` and
    `L_s`): `s = median(F_c) / (median(L_s) - median(L_e))`. Locations keep their first-seen order.
    """
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise JaxworkError(f"Measurement file {path} does not exist.") from None
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise JaxworkError(f"Measurement file {path} is unreadable ({type(e).__name__}).") from None
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise JaxworkError(f"Measurement file {path} is empty.")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in _CSV_COLUMNS if c not in header]
    if missing:
        raise JaxworkError(f"Measurement file {path} lacks the header column(s) {', '.join(missing)}.")
    columns = [header.index(c) for c in _CSV_COLUMNS]
    if len(rows) == 1:
        raise JaxworkError(f"Measurement file {path} has a header but no measurements.")
    table = np.empty((len(rows) - 1, len(columns)))
    for i, row in enumerate(rows[1:]):
        try:
            table[i] = [float(row[c]) for c in columns]
        except (IndexError, ValueError):
            raise JaxworkError(f"Measurement file {path} has a malformed row {i + 2}.") from None
    if not np.all(np.isfinite(table)):
        raise JaxworkError(f"Measurement file {path} contains NaN or inf values.")
    if np.any(table[:, 3] <= 0):
        raise JaxworkError(f"Measurement file {path} has a closing force F_c <= 0.")

    keys = np.round(table[:, :3] / _LOCATION_ROUNDING).astype(np.int64)
    _, first, group = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(first)  # groups in the order their locations first appear
    locations, values = [], []
    for g in order:
        rep = table[group == g]
        F_c, L_s, L_e = np.median(rep[:, 3]), np.median(rep[:, 4]), np.median(rep[:, 5])
        if L_s <= L_e:
            where = rep[0, :3].tolist()
            raise JaxworkError(f"Measurement file {path} has L_s <= L_e (no deformation) at {where}.")
        locations.append(rep[0, :3])
        values.append(stiffness_from_measurement(F_c, L_s, L_e))
    return _validated(np.stack(locations), np.array(values), power, f"Measurement file {path}")


def write_stiffness_json(stiffness_map: StiffnessMap, path) -> None:
    """Write `stiffness_map` in the published JSON format, atomically (a temp file in the same folder, then
    `os.replace`).

    `power` is not part of the format and is not stored.
    """
    path = Path(path)
    data = {
        "stiffness_locations": np.asarray(stiffness_map.locations, dtype=np.float64).tolist(),
        "stiffness_map": np.asarray(stiffness_map.stiffness, dtype=np.float64).reshape(-1, 1).tolist(),
    }
    with atomic_open(path, what="stiffness file") as f:
        json.dump(data, f)


def _validated(locations, values, power, source: str) -> StiffnessMap:
    """Check and convert host-side inputs; `source` starts every error sentence."""
    try:
        locations = np.asarray(locations, dtype=np.float64)
        values = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise JaxworkError(f"{source} has locations or values that are not numeric arrays.") from None
    if values.ndim == 2 and values.shape[1] == 1:
        values = values[:, 0]
    if locations.ndim != 2 or locations.shape[1] != 3:
        raise JaxworkError(f"{source} needs locations of shape (S, 3), got {locations.shape}.")
    if values.ndim != 1:
        raise JaxworkError(f"{source} needs stiffness values of shape (S,) or (S, 1), got {values.shape}.")
    if len(locations) != len(values):
        raise JaxworkError(f"{source} has {len(locations)} locations but {len(values)} stiffness values.")
    if len(values) == 0:
        raise JaxworkError(f"{source} is empty (no stiffness locations).")
    if not np.all(np.isfinite(locations)):
        raise JaxworkError(f"{source} has NaN or inf stiffness locations.")
    if not np.all(np.isfinite(values)):
        raise JaxworkError(f"{source} has NaN or inf stiffness values.")
    if np.any(values <= 0):
        raise JaxworkError(f"{source} has stiffness values <= 0 N/m (smallest {values.min():g}).")
    if not (isinstance(power, int | float) and math.isfinite(power) and power > 0):
        raise JaxworkError(f"The interpolation power must be a positive finite number, got {power!r}.")
    return StiffnessMap(locations=locations, stiffness=values, power=float(power))
