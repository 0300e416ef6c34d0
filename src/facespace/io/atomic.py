"""Atomic output: write to a temporary file beside the target, then rename over it; and
output groups, in which the files one command writes are kept together or not at all."""
from __future__ import annotations

import contextlib
import contextvars
import errno
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import FacespaceError

#: The open output group: (target, backup of the file it replaced or None) per written file.
_GROUP: contextvars.ContextVar[list | None] = contextvars.ContextVar("facespace_outputs",
                                                                     default=None)


def _write_error(path: Path, e: OSError) -> FacespaceError:
    why = e.strerror or errno.errorcode.get(e.errno or 0, type(e).__name__)
    return FacespaceError(f"cannot write ({why})", path)


@contextlib.contextmanager
def output_group() -> Iterator[None]:
    """Keep the files written (through :func:`atomic_path`) inside the block together.

    If the block raises (an error, a full disk, Ctrl-C), every file it wrote is removed again
    and every file it replaced is put back, so a command never leaves a ``fit.ply`` without
    its ``fit.json``, or a new report beside an old mesh. Files stay readable at their final
    paths inside the block. Groups nest: an inner group joins the outer one.
    """
    if _GROUP.get() is not None:
        yield
        return
    records: list[tuple[Path, Path | None]] = []
    token = _GROUP.set(records)
    try:
        yield
    except BaseException:
        for target, backup in reversed(records):
            with contextlib.suppress(OSError):
                if backup is not None:
                    os.replace(backup, target)
                else:
                    target.unlink(missing_ok=True)
        raise
    else:
        for _, backup in records:
            if backup is not None:
                with contextlib.suppress(OSError):
                    backup.unlink()
    finally:
        _GROUP.reset(token)


def _remember(path: Path) -> None:
    """Record ``path`` in the open output group (backing up the file it will replace)."""
    records = _GROUP.get()
    if records is None or any(t == path for t, _ in records):
        return
    backup = None
    if path.exists() and path.is_file():
        backup = path.with_name(f".{path.name}.{os.getpid()}.bak")
        try:
            os.link(path, backup)
        except OSError:
            shutil.copy2(path, backup)
    records.append((path, backup))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success rename it to ``path``.

    Missing parent folders are created. On an exception the temporary file is removed and the
    target is left as it was, so an interrupted job never leaves a half-written output.
    """
    path = Path(path)
    if path.is_dir():
        raise FacespaceError("is a folder, cannot write a file there", path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix,
                                   dir=path.parent)
    except FileExistsError:
        raise FacespaceError("cannot write: a parent of this path is a file, not a folder",
                             path) from None
    except OSError as e:
        raise _write_error(path, e) from None
    os.close(fd)
    tmp = Path(tmp)
    try:
        try:
            yield tmp
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the usual permissions
            _remember(path)
            os.replace(tmp, path)
        except OSError as e:              # full disk, quota, I/O errors while writing
            raise _write_error(path, e) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def save_npz(path: str | os.PathLike, compress: bool = False, **arrays) -> Path:
    """Write plain arrays to ``path`` (``.npz``) atomically; objects are refused (no pickle)."""
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype == object:
            raise TypeError(f"array {k!r} has dtype object; refusing to pickle")
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        (np.savez_compressed if compress else np.savez)(fh, **arrays)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write a text file atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def jsonable(o):
    """``o`` with numpy arrays and scalars as lists and floats, non-finite floats as None."""
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, os.PathLike):
        return str(o)
    return o


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Write JSON atomically (NaN becomes null), creating parent folders."""
    return write_text(path, json.dumps(jsonable(data), indent=2) + "\n")
