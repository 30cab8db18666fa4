"""Process-wide JAX settings that an application may opt into; the library itself sets none.

`synchronous_cpu_dispatch`: jaxlib 0.10.2 on CPU runs a batched LAPACK kernel (eigh, LU, Cholesky) by
splitting its batch over the intra-op thread pool that runs it and waiting, so two such kernels at once on a
2-thread pool can deadlock (gdb: both ``tf_XLAEigen`` threads in ``ParallelBatchMap``). The library keeps one
``eigh`` per limit-surface fit; synchronous CPU dispatch makes the hang rarer still. The command line, the
benchmarks, the tests and the notebooks call it once at start; a user's long CPU runs may too.

`CPU_COMPILER_OPTIONS`: per-program XLA options the library's hot programs compile with (not a global setting).

`use_cpu_cores`: one JAX CPU device per core. XLA:CPU runs one program on one core, so a batch spread over
the devices (`jaxwork.chunking.shard_rows`, which `score` uses on every chunk) uses every core. The command
line and the benchmarks turn it on; a user's script may, right after ``import jax``.

`use_compilation_cache`: JAX's persistent compilation cache, so that a second run with the same shapes loads
its programs from disk instead of compiling them again (tracing still happens). The command line turns it on;
``JAXWORK_CACHE`` moves it (a folder) or turns it off (``off``).

`compile_counts`: how many XLA programs this process has compiled, and how many of them came from the
persistent cache, from JAX's monitoring events (for the batch run's record and its benchmark).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import jax

CPU_COMPILER_OPTIONS = {
    "xla_cpu_enable_fast_math": True,
    "xla_cpu_fast_math_honor_nans": True,
    "xla_cpu_fast_math_honor_infs": True,
    "xla_cpu_fast_math_honor_division": True,
    "xla_cpu_fast_math_honor_functions": True,
    "xla_cpu_experimental_ynn_fusion_type": "LIBRARY_FUSION_TYPE_DOT",
}
"""Compiler options (``jax.jit(..., compiler_options=...)``) for the hot programs: contacts, solver, refinement.

* XLA CPU may reorder sums. Strict IEEE order forces every reduction into one scalar chain, so XLA CPU cannot
  vectorise a sum over samples: the friction loop ran at 5.5 ns per sample–twist pair, and at 0.75 ns with
  reassociation (measured, float32). Only the order of additions changes: NaN and inf, division and library
  functions stay exact (the ``honor`` flags), so results differ from strict order by rounding alone (3e-6
  relative on friction wrenches).
* Reductions stay with XLA's own loops rather than YNNPACK: the solver's sums run over two contacts, where a
  library call costs more than the sum (solver throughput +10–20 %, measured).

Per program, not process-wide (the library sets no global configuration); other backends ignore these CPU
options. Only a top-level ``jit`` takes them, so library functions meant to be called inside another ``jit``
come unjitted as well (`jaxwork.solver.flat_problems`, `jaxwork.solver.solve_flat`).
"""

CACHE_ENV = "JAXWORK_CACHE"
"""Environment variable: the compilation cache's folder, or ``off`` (also ``0``, ``false``, ``no``, empty) for none."""


def synchronous_cpu_dispatch() -> None:
    """Turn off JAX's asynchronous dispatch on CPU for this process (``jax_cpu_enable_async_dispatch``)."""
    jax.config.update("jax_cpu_enable_async_dispatch", False)


def use_cpu_cores(count: int | None = None) -> int:
    """Give JAX's CPU backend ``count`` devices (default: as many as the cores this process may run on), if
    JAX has not started its backends yet; returns how many CPU devices there are either way. The library's hot
    programs call no LAPACK kernel, so programs on several CPU devices run side by side without the hang
    `synchronous_cpu_dispatch` describes (jaxlib 0.10's batched kernels share one thread pool)."""
    wanted = count if count is not None else len(os.sched_getaffinity(0))
    try:
        jax.config.update("jax_num_cpu_devices", max(1, int(wanted)))
    except RuntimeError:  # backends already started: keep what they have
        pass
    try:
        return len(jax.devices("cpu"))
    except RuntimeError:
        return 0


def default_cache_dir() -> Path | None:
    """Where `use_compilation_cache` keeps programs: ``$JAXWORK_CACHE`` if set (``None`` when it says off), else
    ``$XDG_CACHE_HOME/jaxwork/xla`` (``~/.cache/jaxwork/xla``)."""
    chosen = os.environ.get(CACHE_ENV)
    if chosen is not None:
        return None if chosen.strip().lower() in ("", "0", "off", "false", "no") else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "jaxwork" / "xla"


def use_compilation_cache(path=None) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process, in ``path`` (default `default_cache_dir`),
    for every program however quick to compile. Returns the folder, or ``None`` when the cache is turned off
    or the folder cannot be made (the run then compiles as usual)."""
    folder = Path(path).expanduser() if path is not None else default_cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder


_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"  # every program XLA is asked for (cache hits too)
_CACHE_HIT = "/jax/compilation_cache/cache_hits"
_COUNTS = {"programs": 0, "cache_hits": 0, "compile_s": 0.0}
_COUNTS_LOCK = threading.Lock()
_LISTENING: list[bool] = []


def _on_duration(event: str, seconds: float, **_) -> None:
    if event == _BACKEND_COMPILE:
        with _COUNTS_LOCK:
            _COUNTS["programs"] += 1
            _COUNTS["compile_s"] += seconds


def _on_event(event: str, **_) -> None:
    if event == _CACHE_HIT:
        with _COUNTS_LOCK:
            _COUNTS["cache_hits"] += 1


def compile_counts() -> dict:
    """This process's compiled programs so far, counted from the first call on (it registers JAX monitoring
    listeners once): ``programs`` (every program JAX handed to XLA: each jit shape, and each small op run
    eagerly on a new shape), ``cache_hits`` (of those, loaded from the persistent compilation cache),
    ``compiled`` (the rest, compiled here) and ``compile_s`` (their seconds, loading included). Take the
    difference of two calls for what happened between them."""
    with _COUNTS_LOCK:
        if not _LISTENING:
            jax.monitoring.register_event_duration_secs_listener(_on_duration)
            jax.monitoring.register_event_listener(_on_event)
            _LISTENING.append(True)
        counts = dict(_COUNTS)
    counts["compiled"] = counts["programs"] - counts["cache_hits"]
    return counts
