"""Errors raised for bad user input.

Every reader and validator raises :class:`FacespaceError` (or a subclass) with a one-line message
that names the file and the problem. The command-line interface prints that line and exits with
status 2, without a traceback; library users can catch the class.
"""
from __future__ import annotations

from os import PathLike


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
