"""Errors raised for bad user input.

Every reader and validator raises :class:`FacespaceError` (or a subclass) with a one-line message
that names the file and the problem. The command-line interface prints that line and exits with
status 2, without a traceback; library users can catch the class.
"""
from __future__ import annotations

import contextlib
import math
from os import PathLike
from typing import Iterator


class FacespaceError(ValueError):
    """A user error: bad input file, bad parameter or inconsistent data.

    Parameters
    ----------
    message : str
        What is wrong, in one line.
    path : path-like, optional
        The file the problem is in; it is put in front of the message.
    """

    def __init__(self, message: str, path: str | PathLike | None = None):
        self.path = None if path is None else str(path)
        self.problem = message
        super().__init__(f"{self.path}: {message}" if self.path else message)


class MeshFormatError(FacespaceError):
    """A mesh, point-cloud or landmark file cannot be read."""


def excerpt(text: str | bytes, limit: int = 24) -> str:
    """A short, printable, quoted excerpt of text read from a file, for error messages.

    Control characters and non-ASCII bytes are escaped (``ascii()``), so garbage in a header
    never reaches the terminal raw, and long strings are cut to ``limit`` characters.
    """
    if isinstance(text, bytes):
        text = text.decode("latin-1")
    cut = text if len(text) <= limit else text[:limit] + "…"
    return ascii(cut)


@contextlib.contextmanager
def about(path: str | PathLike | None, what: str | None = None) -> Iterator[None]:
    """Attach ``path`` to :class:`FacespaceError` raised inside the block that name no file.

    The algorithms check arrays, not files; a caller that read those arrays from a file wraps
    the call so that the one-line message names it (``what`` adds e.g. ``frame 12``).

    Examples
    --------
    >>> try:
    ...     with about("scan.ply"):
    ...         raise FacespaceError("only 2 points")
    ... except FacespaceError as e:
    ...     print(e)
    scan.ply: only 2 points
    """
    try:
        yield
    except FacespaceError as e:
        if e.path is not None or path is None:
            raise
        msg = f"{what}: {e.problem}" if what else e.problem
        raise type(e)(msg, path) from None


def check_numbers(options, nonnegative: tuple[str, ...] = (), positive: tuple[str, ...] = ()
                  ) -> None:
    """Raise :class:`FacespaceError` naming the first field of an option object that is not a
    finite number >= 0 (``nonnegative``) or > 0 (``positive``); None values are skipped."""
    for names, ok, what in ((nonnegative, lambda x: x >= 0, ">= 0"),
                            (positive, lambda x: x > 0, "> 0")):
        for n in names:
            v = getattr(options, n)
            if v is None:
                continue
            try:
                good = math.isfinite(float(v)) and ok(float(v))
            except (TypeError, ValueError):
                good = False
            if not good:
                raise FacespaceError(f"{n} must be a finite number {what}, got {v!r}")
