"""Batches of grasps and of minimal-force problems, shared by scoring, sampling and refinement.

A compiled program has one shape, so work on ``n`` rows runs in chunks of one size: the last chunk is padded
with copies of its last row (a valid input, so no NaN) and the padding is dropped from the results. The
minimal-force problems of many contact pairs and task poses are built and solved as one flat batch.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import partial

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from .errors import JaxworkError
from .gripper import Grasp
from .runtime import CPU_COMPILER_OPTIONS
from .solver import CONVERGED, UNCERTIFIED, SolverOptions, grasp_problem, solve_min_force, solve_min_work


def as_grasp_batch(grasps, dtype=None) -> Grasp:
    """``grasps`` checked to be a batched `Grasp` ``(n,)`` with ``n ≥ 1`` and finite poses and widths, in
    ``dtype`` (default the grasps' own floating dtype, else float32)."""
    if not isinstance(grasps, Grasp):
        raise JaxworkError(f"grasps must be a jaxwork Grasp (batched), got {type(grasps).__name__}.")
    width = jnp.asarray(grasps.width)
    params = jnp.asarray(grasps.T_object_gripper.wxyz_xyz)
    if width.ndim != 1 or params.shape != width.shape + (7,):
        raise JaxworkError(f"grasps must be a batch (n,) of grasps; got poses {params.shape} and widths {width.shape}.")
    if width.shape[0] == 0:
        raise JaxworkError("There are no grasps to score.")
    if not (np.all(np.isfinite(np.asarray(params))) and np.all(np.isfinite(np.asarray(width)))):  # on the host
        raise JaxworkError("The grasps hold NaN or inf in their poses or widths.")
    dtype = dtype or (params.dtype if jnp.issubdtype(params.dtype, jnp.floating) else jnp.float32)
    return Grasp(jaxlie.SE3(params.astype(dtype)), width.astype(dtype))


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


def flat_problems(patches, surfaces, disturbances, center_of_mass, max_force):
    """One `solver.grasp_problem` per contact pair ``(B,)`` (patches and limit surfaces ``(B, 2)``) and
    disturbance ``(T, 6)``, flat: ``(B·T,)``, the poses varying fastest. For use inside a ``jit``; compiled on
    its own, `problem_batch`."""
    def one(patch, surface, t):
        return grasp_problem(patch, surface, center_of_mass, t, max_force)

    problems = jax.vmap(lambda p, s: jax.vmap(lambda t: one(p, s, t))(disturbances))(patches, surfaces)
    return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), problems)


problem_batch = jax.jit(flat_problems)
"""`flat_problems`, compiled."""


def solve_flat(problems, compliance, epsilon, options: SolverOptions):
    """`solver.solve_min_force` per problem of a flat batch, or `solver.solve_min_work` where a compliance
    ``(B, N)`` (one row per problem) is given. For use inside a ``jit``; compiled on its own, `solve_batch`."""
    if compliance is None:
        return jax.vmap(lambda p: solve_min_force(p, options))(problems)
    return jax.vmap(lambda p, c: solve_min_work(p, c, epsilon, options))(problems, compliance)


solve_batch = jax.jit(solve_flat, static_argnames=("options",), compiler_options=CPU_COMPILER_OPTIONS)
"""`solve_flat`, compiled with `runtime.CPU_COMPILER_OPTIONS`."""


SECOND_TRY_BATCH = 64
"""Lanes per compiled second-try batch (`solve_with_second_tries`): one shape, however many need it."""


@partial(jax.jit, static_argnames=("options",), compiler_options=CPU_COMPILER_OPTIONS, donate_argnames=("result",))
def second_try_batch(problems, result, lanes, options: SolverOptions):
    """``result`` (of the flat batch ``problems``) with the lanes ``lanes`` ``(SECOND_TRY_BATCH,)`` solved
    again by `solver.solve_min_force` with ``second_try`` (dual method), each kept where it certified. One
    program per batch shape: gathering and merging inside it, rather than eagerly, compiles nothing new
    however many lanes certify (eager merges compiled a gather and a scatter per count, ~11 s per run)."""
    again = jax.vmap(lambda p: solve_min_force(p, options, second_try=True))(
        jax.tree.map(lambda x: x[lanes], problems))
    better = again.result == CONVERGED

    def merge(old, new):
        keep = better.reshape(better.shape + (1,) * (new.ndim - 1))
        return old.at[lanes].set(jnp.where(keep, new, old[lanes]))  # repeated lanes write the same value

    return jax.tree.map(merge, result, again)


def solve_with_second_tries(problems, options: SolverOptions):
    """`solve_batch` (minimal force), then, with the dual method, a second try (`second_try_batch`) for every
    lane left `solver.UNCERTIFIED`, in batches of `SECOND_TRY_BATCH` (a program of its own, compiled when
    first needed), kept where it certified the verdict. On 10,000 float32 `plastic_cup` problems 0.1 % of the
    lanes needed it, in float64 none. A host function (one look at the result codes per call), not for use
    inside a ``jit``; inside one, `solve_flat` gives first tries only."""
    result = solve_batch(problems, None, None, options)
    if options.resolved_method != "dual":
        return result
    redo = np.flatnonzero(np.asarray(result.result) == UNCERTIFIED).astype(np.int32)
    for start in range(0, redo.size, SECOND_TRY_BATCH):
        result = second_try_batch(problems, result, pad_rows(redo[start:start + SECOND_TRY_BATCH], SECOND_TRY_BATCH),
                                  options)
    return result
