"""Dtype-aware epsilons and NaN-free primitives (the "safe where" pattern of jaxlie).

Every division or square root whose argument can reach zero goes through these, so that neither values nor
gradients ever see NaN or inf.
"""

import jax
import jax.numpy as jnp
import numpy as np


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


def small_lower_inverse(L: jax.Array) -> jax.Array:
    """``L⁻¹`` of a small lower-triangular ``L`` ``(n, n)`` with a nonzero diagonal, by unrolled forward
    substitution (lower triangular itself). Elementwise, like `small_cholesky`: no LAPACK call, which on CPU
    runs a batched kernel on the shared thread pool and can deadlock two devices' programs running at once
    (`jaxwork.runtime`)."""
    n = L.shape[-1]
    X = [[None] * n for _ in range(n)]
    zero = jnp.zeros_like(L[0, 0])
    for j in range(n):
        X[j][j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            X[i][j] = -sum(L[i, k] * X[k][j] for k in range(j, i)) / L[i, i]
    return jnp.stack([jnp.stack([X[i][j] if j <= i else zero for j in range(n)]) for i in range(n)])


def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a⁻¹ b`` for a symmetric positive definite ``a`` ``(n, n)`` and ``b`` ``(n,)``, by Gauss–Jordan
    elimination without pivoting (stable for SPD matrices: Higham, Accuracy and Stability of Numerical
    Algorithms, 2nd ed., §9.3 and §14.4), in a loop of ``n`` rank-one updates of elementwise arithmetic
    that vectorises across a ``vmap`` batch and calls no LAPACK kernel (see `small_lower_inverse`).
    Differentiated implicitly (``jax.lax.custom_linear_solve``): the loop itself is never traced for
    gradients. A zero pivot is replaced by the dtype's tiny, as in `small_lu_solve`."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    tiny = jnp.finfo(a.dtype).tiny

    def eliminate(matrix, rhs):
        def step(k, carry):
            m, r = carry
            pivot = m[k, k]
            pivot = jnp.where(pivot == 0, tiny, pivot)
            row, value = m[k] / pivot, r[k] / pivot
            column = jnp.where(rows == k, 0.0, m[:, k])  # every other row loses its multiple of row k
            m = (m - column[:, None] * row[None, :]).at[k].set(row)
            r = (r - column * value).at[k].set(value)
            return m, r

        return jax.lax.fori_loop(0, n, step, (matrix, rhs))[1]

    a_fixed = jax.lax.stop_gradient(a)
    return jax.lax.custom_linear_solve(lambda x: a @ x, b, lambda _, r: eliminate(a_fixed, r), symmetric=True)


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


def _round_robin(n: int) -> list[np.ndarray]:
    """Round-robin pairings of ``n`` (even) indices, each as an order whose pairs are its consecutive
    entries ``(0, 1), (2, 3), …``: all ``n (n − 1) / 2`` pairs, each once, over ``n − 1`` rounds."""
    others = list(range(1, n))
    rounds = []
    for _ in range(n - 1):
        ring = [0, *others]
        rounds.append(np.array([x for k in range(n // 2) for x in (ring[k], ring[n - 1 - k])]))
        others = others[-1:] + others[:-1]
    return rounds


def jacobi_eigh(a: jax.Array, sweeps: int) -> tuple[jax.Array, jax.Array]:
    """Eigenvalues ``(n,)`` and eigenvectors (columns of ``(n, n)``) of a small symmetric ``a`` ``(n, n)``
    (``n`` even), in no particular order, by ``sweeps`` Jacobi sweeps in parallel (round-robin) ordering:
    each round rotates ``n/2`` disjoint pairs at once (Golub & Van Loan, Matrix Computations, 4th ed.,
    §8.5.5; rotations by Alg. 8.5.1). Elementwise arithmetic that vectorises across a ``vmap`` batch
    (XLA's CPU ``eigh`` of tiny batched matrices is several times slower). Convergence is quadratic,
    repeated eigenvalues included. NaN-free for any finite ``a`` (a zero pivot gives the identity rotation).
    Not meant to be differentiated: callers hold the result constant or differentiate the matrix function
    they build from it.
    """
    n = a.shape[-1]
    rounds = _round_robin(n)
    # The matrix and the eigenvector columns are kept in the current round's order (its pairs adjacent) and
    # permuted to the next round's after each: eigenpairs only need to stay matched.
    to_next = [np.argsort(now)[after] for now, after in zip(rounds, rounds[1:] + rounds[:1], strict=True)]

    def rotate(m, c, s, axis):
        """``m`` with index pairs ``(2k, 2k+1)`` along ``axis`` rotated by ``(c_k, s_k)``."""
        m = jnp.moveaxis(m, axis, 0).reshape(n // 2, 2, -1)
        first, second = m[:, 0], m[:, 1]
        rotated = jnp.stack([c[:, None] * first - s[:, None] * second, s[:, None] * first + c[:, None] * second], 1)
        return jnp.moveaxis(rotated.reshape(n, -1), 0, axis)

    def sweep(_, carry):
        A, V = carry
        for perm in to_next:
            blocks = A.reshape(n // 2, 2, n // 2, 2)[np.arange(n // 2), :, np.arange(n // 2), :]  # (n/2, 2, 2)
            # tan θ = t, the smaller root of t² + 2τt − 1 = 0 with τ = (a_qq − a_pp) / (2 a_pq), written
            # without τ so that a_pq = 0 needs no division.
            d, e = blocks[:, 1, 1] - blocks[:, 0, 0], blocks[:, 0, 1]
            den = jnp.abs(d) + jnp.sqrt(d * d + 4.0 * e * e)
            t = jnp.where(den > 0, 2.0 * e * jnp.where(d >= 0, 1.0, -1.0) / jnp.where(den > 0, den, 1.0), 0.0)
            c = jax.lax.rsqrt(1.0 + t * t)
            s = t * c
            A = rotate(rotate(A, c, s, 0), c, s, 1)[perm][:, perm]
            V = rotate(V, c, s, 1)[:, perm]
        return A, V

    first = rounds[0]
    A, V = jax.lax.fori_loop(0, sweeps, sweep, (a[first][:, first], jnp.eye(n, dtype=a.dtype)[:, first]))
    return jnp.diagonal(A), V


def compact_positions(mask: jax.Array, size: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Positions of the first ``size`` True entries of ``mask: (N,)``, in order, ``(size,)`` int32 (slots past
    the last True entry hold ``N − 1``), which slots are filled ``(size,)``, and whether ``mask`` had more than
    ``size`` ``()``. A prefix sum and a binary search: no scatter (``jnp.nonzero(size=…)`` counts with one,
    which is slower)."""
    slots = jnp.arange(1, size + 1, dtype=jnp.int32)
    count = jnp.cumsum(mask.astype(jnp.int32))
    position = jnp.minimum(jnp.searchsorted(count, slots, method="scan_unrolled"), mask.shape[0] - 1)
    return position.astype(jnp.int32), slots <= count[-1], count[-1] > size


def small_lu_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """``a⁻¹ b`` for a small square ``a`` ``(n, n)`` and ``b`` ``(n,)`` by Gaussian elimination with partial
    pivoting, unrolled (Golub & Van Loan, Matrix Computations, 4th ed., Alg. 3.4.1): under ``vmap`` XLA's CPU
    LU of tiny matrices costs several times more. Row swaps are written as rank-one updates, so nothing is
    scattered. A zero pivot (a singular ``a``) is replaced by the dtype's tiny: the answer is then meaningless
    (possibly not finite), for the caller to reject; no NaN or inf arises otherwise."""
    n = a.shape[-1]
    m = jnp.concatenate([a, b[:, None]], axis=1)  # (n, n + 1)
    rows = jnp.arange(n)
    tiny = jnp.finfo(a.dtype).tiny
    for k in range(n - 1):
        pivot = k + jnp.argmax(jnp.abs(m[k:, k]))
        chosen = (rows == pivot).astype(a.dtype)
        current, wanted = m[k], chosen @ m
        m = m + jnp.outer(chosen, current - wanted) + jnp.outer((rows == k).astype(a.dtype), wanted - current)
        head = jnp.where(m[k, k] == 0, tiny, m[k, k])
        factors = m[k + 1:, k] / head
        m = m.at[k + 1:].add(-factors[:, None] * m[k])
    x = [None] * n
    for i in reversed(range(n)):
        head = jnp.where(m[i, i] == 0, tiny, m[i, i])
        x[i] = (m[i, n] - sum(m[i, j] * x[j] for j in range(i + 1, n))) / head
    return jnp.stack(x)
