"""The library's version, in one place (`jaxwork.__version__` re-exports it; `batch` records it)."""

__version__ = "0.1.0"
