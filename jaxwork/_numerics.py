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


def small_cholesky(a: jax.Array) -> jax.Array:
    """Cholesky factor of a small SPD matrix ``(n, n)``, unrolled: under ``vmap`` XLA's CPU Cholesky of
    tiny matrices is slower than this elementwise form."""
    n = a.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        L[j][j] = jnp.sqrt(a[j, j] - sum(L[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, n):
            L[i][j] = (a[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    zero = jnp.zeros_like(a[0, 0])
    return jnp.stack([jnp.stack([L[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


def small_cho_solve(L: jax.Array, b: jax.Array) -> jax.Array:
    """``(L Lᵀ)⁻¹ b`` for a small factor ``L`` ``(n, n)`` and ``b`` ``(n,)``, by unrolled substitution."""
    n = L.shape[-1]
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i, k] * y[k] for k in range(i))) / L[i, i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k, i] * x[k] for k in range(i + 1, n))) / L[i, i]
    return jnp.stack(x)
