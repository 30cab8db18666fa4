"""Device placement and chunking of row batches, shared by scoring, sampling, refinement and the solver.

A batch's rows are spread over the local devices (`row_devices`, `row_mesh`, `shard_rows`, `per_device`). A
compiled program has one shape, so work on ``n`` rows runs in chunks of one size (`map_in_chunks`): the last
chunk is padded with copies of its last row (`pad_rows`; a valid input, so no NaN) and the padding is dropped
from the results. `prefetched` overlaps host work with the device's. `bucket` rounds an object-dependent size
(triangle clusters, stiffness points, grasps per chunk) up to one of a few sizes, so that many objects share
few compiled shapes.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import jax
import jax.numpy as jnp
import numpy as np


def row_devices(devices=None) -> tuple:
    """The devices a batch's rows are spread over: ``devices`` as given, else every local device of JAX's
    default backend (one per CPU core after `runtime.use_cpu_cores`)."""
    return tuple(devices) if devices is not None else tuple(jax.local_devices())


ROWS = jax.sharding.PartitionSpec("rows")
"""A batch's leading (row) axis split over the ``"rows"`` axis of `row_mesh`."""


def row_mesh(devices=None) -> jax.sharding.Mesh | None:
    """A one-axis (``"rows"``) device mesh over `row_devices`, or ``None`` for a single device."""
    devices = row_devices(devices)
    return jax.sharding.Mesh(np.asarray(devices), ("rows",)) if len(devices) > 1 else None


def shard_rows(tree, devices=None):
    """``tree``'s leaves (numpy or JAX arrays with one leading row axis, its length a multiple of the device
    count) placed with their rows split evenly over `row_devices`, each device holding a contiguous block;
    jitted programs then run on every device at once, each on its rows (the per-row work is independent, so
    no device waits on another). With one device the leaves are returned as they are."""
    mesh = row_mesh(devices)
    return tree if mesh is None else jax.device_put(tree, jax.sharding.NamedSharding(mesh, ROWS))


def per_device(fn, mesh: jax.sharding.Mesh | None, split: tuple[bool, ...]):
    """``fn`` run by each device of ``mesh`` (`row_mesh`) on its own block of rows (``jax.shard_map``), for use
    inside a ``jit``: the positional arguments flagged in ``split`` come split by rows (`ROWS`), the others
    whole; every output is split by rows. For work whose rows are independent but which groups a batch's rows
    (a sort, buckets), so that no device waits on another's data. With no mesh, ``fn`` itself."""
    if mesh is None:
        return fn
    whole = jax.sharding.PartitionSpec()
    return jax.shard_map(fn, mesh=mesh, in_specs=tuple(ROWS if rows else whole for rows in split), out_specs=ROWS,
                         check_vma=False)


def bucket(n: int, least: int = 1) -> int:
    """The smallest size ``≥ max(n, least)`` of the form ``2^k`` or ``3 · 2^k`` (1, 2, 3, 4, 6, 8, 12, 16, 24, …):
    steps of at most 1.5×, so a padded array is at most 50 % (on average about 20 %) larger than its contents,
    and the sizes up to ``N`` number about ``2 log2 N``."""
    n = max(int(n), int(least), 1)
    power = 1 << (n - 1).bit_length()  # the smallest power of two >= n
    return 3 * power // 4 if power >= 4 and 3 * power // 4 >= n else power


def pad_rows(tree, size: int):
    """``tree`` with every leaf's leading axis (all of the same length ``≤ size``) padded to ``size`` with
    copies of its last row (numpy leaves padded by numpy)."""
    def pad(x):
        short = size - x.shape[0]
        xp = np if isinstance(x, np.ndarray) else jnp  # host rows stay on the host (no program per length)
        return xp.concatenate([x, xp.repeat(x[-1:], short, axis=0)]) if short else x

    return jax.tree.map(pad, tree)


def map_in_chunks(fn, tree, n: int, size: int, *, pad_single: bool = False):
    """``fn`` over chunks of ``size`` rows of ``tree``'s ``(n, …)`` leaves, each chunk padded to ``size``
    (`pad_rows`), outputs joined back to ``n`` rows; leaves without that leading axis (a step count) go to
    every chunk whole, and outputs without it are taken from the first chunk. Memory is that of one chunk.
    With ``n ≤ size``, ``fn(tree)`` runs on the rows as they are, unless ``pad_single`` (then the one chunk
    is padded too, so that every call compiles one shape)."""
    if n <= size and not pad_single:
        return fn(tree)

    def batched(x):
        return jnp.ndim(x) >= 1 and x.shape[0] == n

    def chunk(start):
        rows = jax.tree.map(lambda x: pad_rows(x[start:start + size], size) if batched(x) else x, tree)
        return fn(rows)

    outs = [chunk(start) for start in range(0, n, size)]
    return jax.tree.map(lambda *xs: jnp.concatenate(xs)[:n] if jnp.ndim(xs[0]) >= 1 else xs[0], *outs)


def prefetched(fn, items):
    """``fn(item)`` for each of ``items`` in order, each computed in a worker thread while the caller works on
    the one before: host work (Embree's ray casts, numpy) then overlaps the device's compiled steps, which
    release the GIL. At most one result waits ahead, so memory stays that of two items."""
    items = iter(items)
    with ThreadPoolExecutor(max_workers=1) as pool:
        ahead = next((pool.submit(fn, item) for item in items), None)
        while ahead is not None:
            current = ahead.result()
            ahead = next((pool.submit(fn, item) for item in items), None)
            yield current
