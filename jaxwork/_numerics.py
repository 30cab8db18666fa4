"""Dtype-aware epsilons and NaN-free primitives (the "safe where" pattern of jaxlie).

Every division or square root whose argument can reach zero goes through these, so that neither values nor
gradients ever see NaN or inf.
"""

import jax
import jax.numpy as jnp


def eps(dtype) -> float:
    """Machine epsilon of a floating dtype."""
    return float(jnp.finfo(dtype).eps)


def big(dtype) -> float:
    """A large finite number that stands for "no hit" / "infinite" in `dtype`, with headroom for sums."""
    return float(jnp.finfo(dtype).max) ** 0.25


def safe_norm(x: jax.Array, axis: int = -1, keepdims: bool = False) -> jax.Array:
    """Euclidean norm whose gradient at zero is zero instead of NaN."""
    sq = jnp.sum(x * x, axis=axis, keepdims=keepdims)
    tiny = jnp.finfo(x.dtype).tiny
    positive = sq > tiny
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def safe_normalize(x: jax.Array, axis: int = -1, min_norm: float | None = None) -> tuple[jax.Array, jax.Array]:
    """Unit vector along `x` and its norm; where the norm is below `min_norm` the unit vector is zero."""
    n = safe_norm(x, axis=axis, keepdims=True)
    floor = 10.0 * eps(x.dtype) if min_norm is None else min_norm
    ok = n > floor
    unit = jnp.where(ok, x / jnp.where(ok, n, 1.0), 0.0)
    return unit, jnp.squeeze(n, axis)


def safe_div(num: jax.Array, den: jax.Array, fallback: float = 0.0) -> jax.Array:
    """num / den, with `fallback` (and zero gradient) where |den| is tiny."""
    ok = jnp.abs(den) > jnp.finfo(jnp.result_type(den)).tiny * 1e4
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), fallback)
