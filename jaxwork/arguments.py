"""Checks of what users pass in, shared by the command lines (`cli`, `evaluate`) and the library.

argparse number types, a parser whose errors are one line, and the checks of an output file's path and of a
whole-number argument. Every failure is a `JaxworkError` (or, inside argparse, its one-line error).
"""

from __future__ import annotations

import argparse
import functools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .errors import JaxworkError


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (``jaxwork: error: … (see jaxwork score --help).``) and exit
    status 2, without the usage block. ``command`` names the program in that line (default ``prog``);
    `add_commands` gives sub-commands that say the same."""

    def __init__(self, *args, command: str | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.command = command or self.prog

    def error(self, message):
        self.exit(2, f"{self.command}: error: {message} (see {self.prog} --help).\n")

    def add_commands(self, **kwargs):
        """`add_subparsers` whose parsers are `OneLineParser`s naming this program."""
        return self.add_subparsers(parser_class=functools.partial(OneLineParser, command=self.command), **kwargs)


def positive(kind=float, *, zero_allowed: bool = False):
    """An argparse type: a number of ``kind`` above 0 (at least 0 with ``zero_allowed``)."""

    def parse(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (value >= 0 if zero_allowed else value > 0):
            raise argparse.ArgumentTypeError(f"must be {'non-negative' if zero_allowed else 'positive'}, got {text}")
        return value

    return parse


def int_at_least(minimum: int, complaint: str | None = None):
    """An argparse type: a whole number >= ``minimum`` (``complaint`` words the error, default "must be at
    least ...")."""
    complaint = complaint or f"must be at least {minimum}"

    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{complaint}, got {text}")
        return value

    return parse


non_negative_int = int_at_least(0, "must not be negative")
"""An argparse type: a whole number >= 0."""


def checked_int(value, name: str, minimum: int) -> int:
    """``value`` as an int if it is a whole number (not a bool) >= ``minimum``, else a `JaxworkError`."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise JaxworkError(f"{name} must be an integer >= {minimum}, got {value!r}.")
    return int(value)


def output_path(path, suffixes: Sequence[str] = (), what: str = "output file") -> Path:
    """``path`` as a `Path` that can be written: it ends in one of ``suffixes`` (any suffix when empty; case
    is ignored), is not a folder, and its folder exists. Checked before any work, so that a bad path fails
    at once and nothing is half-written; ``what`` names the file in the error."""
    try:
        path = Path(path)
    except TypeError:
        raise JaxworkError(f"The {what} must be a file path, got {type(path).__name__}.") from None
    if suffixes and path.suffix.lower() not in suffixes:
        listed = ", ".join(suffixes[:-1]) + " or " + suffixes[-1] if len(suffixes) > 1 else suffixes[0]
        raise JaxworkError(f"The {what} {path} must end in {listed}.")
    if path.is_dir():
        raise JaxworkError(f"Cannot write {what} {path}: it is a folder.")
    folder = path.absolute().parent
    if not folder.is_dir():
        raise JaxworkError(f"Cannot write {what} {path}: the folder {folder} does not exist.")
    return path
