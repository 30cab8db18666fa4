"""Writing files whole or not at all (host side)."""

import contextlib
import os
import tempfile
from pathlib import Path

from .errors import JaxworkError


@contextlib.contextmanager
def atomic_open(path, binary: bool = False, what: str = "file"):
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path``, on any error it is
    removed, so a failure never leaves a half-written file. ``what`` names the file in the error message."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:
        raise JaxworkError(f"Cannot write {what} {path} ({type(e).__name__}).") from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", newline=None if binary else "") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
