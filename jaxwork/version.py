"""The library's version, in one place (`jaxwork.__version__` re-exports it; `batch` and `evaluate` record it),
and the commit of the source tree it runs from."""

from __future__ import annotations

import subprocess
from pathlib import Path

__version__ = "0.1.0"


def source_commit() -> str | None:
    """``git rev-parse HEAD`` of the checkout jaxwork runs from, or None where it is no git checkout (an
    installed wheel) or git is absent."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
                              text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None
