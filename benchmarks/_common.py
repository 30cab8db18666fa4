"""Shared benchmark plumbing: timing with compile apart, medians, environment record, JSON output."""

from __future__ import annotations

import json
import platform
import statistics
import subprocess
import time
from pathlib import Path

import jax
import numpy as np

DEVICES = {"auto": None, "cpu": "cpu", "gpu": "cuda"}


def add_device_argument(parser) -> None:
    parser.add_argument("--device", choices=tuple(DEVICES), default="auto",
                        help="where JAX runs: auto (its default backend), cpu, or gpu (needs pip install -e '.[cuda]')")


def use_device(name: str) -> None:
    """Point JAX at ``name`` (`DEVICES`) before anything runs, with one CPU device per core
    (`jaxwork.runtime.use_cpu_cores`: batches are spread over every device); exit with one sentence if it is
    not there."""
    from jaxwork.runtime import use_cpu_cores

    use_cpu_cores()
    platform_name = DEVICES[name]
    if platform_name is None:
        return
    jax.config.update("jax_platforms", platform_name)
    try:
        jax.devices()
    except (RuntimeError, AssertionError) as exc:  # jaxlib 0.10 asserts when no plugin offers the platform
        reason = (str(exc).splitlines() or ["no such plugin installed"])[0]
        raise SystemExit(f"--device {name}: JAX has no {platform_name} backend here ({reason}).") from None


def environment() -> dict:
    import jaxlib
    import scipy
    import trimesh

    return {
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "num_devices": jax.device_count(),
        "cpu": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "trimesh": trimesh.__version__,
    }


def time_compiled(fn, *args, repeats: int = 3) -> tuple[float, float, object]:
    """(compile + first run seconds, median run seconds over ``repeats``, last output)."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - start
    runs = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        runs.append(time.perf_counter() - start)
    return compile_s, statistics.median(runs), out


def emit(result: dict, as_json: bool) -> None:
    """Print a human summary, then (with ``--json``) the whole result as one JSON object, last line."""
    for record in result["records"]:
        print("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
    if as_json:
        print(json.dumps(result, default=float))


def code_version() -> dict:
    """The commit the library was run at, and whether jaxwork/ had uncommitted changes."""
    root = Path(__file__).resolve().parents[1]
    def git(*args):
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, check=True).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"), "jaxwork_dirty": bool(git("status", "--porcelain", "jaxwork"))}
    except (OSError, subprocess.CalledProcessError) as exc:
        return {"commit": f"unknown: {exc}"}
