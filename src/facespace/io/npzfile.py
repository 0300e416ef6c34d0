"""Versioned facespace files: one ``.npz`` of plain arrays (no pickle) with ``format`` and
``version`` entries. Every value type (databases, models, landmark models, registrations)
reads and writes through here: :func:`write_versioned`, :func:`read_versioned`,
:func:`file_format`, and :func:`require` to check a stored array's presence, dtype, shape and
finiteness with the key named in the error."""
from __future__ import annotations

import os
from pathlib import Path
from collections.abc import Callable, Mapping
from typing import TypeVar

import numpy as np

from ..errors import FacespaceError
from .atomic import save_npz

T = TypeVar("T")


def write_versioned(path: str | os.PathLike, fmt: str, version: int,
                    arrays: Mapping[str, np.ndarray], compress: bool = False) -> Path:
    """Write ``arrays`` with ``format = fmt`` and ``version`` atomically (objects refused)."""
    return save_npz(path, compress=compress, format=np.array(fmt), version=np.array(version),
                    **arrays)


def _open(path: Path):
    if not path.exists():
        raise FacespaceError("no such file", path)
    if path.is_dir():
        raise FacespaceError("is a folder, not a .npz file", path)
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # zipfile / value errors from numpy
        raise FacespaceError(f"not a readable .npz file ({type(e).__name__})", path) from None
    if not hasattr(z, "files"):
        raise FacespaceError("not a .npz archive (a single .npy array)", path)
    return z


def file_format(path: str | os.PathLike) -> str:
    """The ``format`` entry of a facespace file (an error if it has none)."""
    path = Path(path)
    with _open(path) as z:
        if "format" not in z.files:
            raise FacespaceError("not a facespace file (no 'format' entry)", path)
        try:
            fmt = z["format"]
        except ValueError:                           # an object array: refused, not unpickled
            raise FacespaceError("its 'format' entry is not a plain string", path) from None
        except Exception as e:  # noqa: BLE001  (zip, zlib, header errors of a damaged file)
            raise FacespaceError(f"damaged .npz file ({type(e).__name__})", path) from None
        if fmt.dtype.kind not in "US" or fmt.shape != ():
            raise FacespaceError("its 'format' entry is not a plain string", path)
        return str(fmt)


def read_versioned(path: str | os.PathLike, fmt: str, version: int,
                   legacy_unversioned: bool = False, nonfinite: tuple[str, ...] = ()
                   ) -> dict[str, np.ndarray]:
    """All arrays of a facespace file of format ``fmt``, checked: the format matches, the
    ``version`` is an integer no newer than ``version``, no array needs pickle, and every
    floating-point array is finite except those whose key starts with one of ``nonfinite``
    (e.g. a database's missing shapes, stored as NaN). ``legacy_unversioned`` accepts files
    written before the format had a version (as 0)."""
    path = Path(path)
    got = file_format(path)
    if got != fmt:
        raise FacespaceError(f"is a {got!r} file, expected {fmt!r}", path)
    with _open(path) as z:
        try:
            a = {k: z[k] for k in z.files}
        except ValueError:                            # object arrays: refused, not unpickled
            raise FacespaceError("holds an object array, which would need pickle (refused)",
                                 path) from None
        except Exception as e:
            raise FacespaceError(f"damaged .npz file ({type(e).__name__})", path) from None
    for k, v in a.items():
        if v.dtype.kind in "fc" and not k.startswith(nonfinite) \
                and not np.isfinite(v).all():
            raise FacespaceError(f"array {k!r} has NaN or infinite values", path)
        if v.dtype.kind not in "biufUS":
            raise FacespaceError(f"array {k!r} has unsupported dtype {v.dtype}", path)
    if "version" not in a:
        if legacy_unversioned:
            return a
        raise FacespaceError("no 'version' entry", path)
    v = a["version"]
    if v.shape != () or v.dtype.kind not in "iu":
        raise FacespaceError(f"'version' must be an integer, got {v.dtype} {v.shape}", path)
    if int(v) < 0:
        raise FacespaceError(f"file version {int(v)} is negative", path)
    if int(v) > version:
        raise FacespaceError(f"file version {int(v)} is newer than supported ({version})", path)
    return a


def load_value(path: str | os.PathLike, fmt: str, version: int,
               build: Callable[[dict[str, np.ndarray]], T], **read_options) -> T:
    """Read a versioned file and build its value with ``build(arrays)``, every failure a
    :class:`FacespaceError` naming the file: a missing array, a value's own consistency checks,
    and any error the arrays cause while building (wrong shapes or index ranges in a damaged
    file). Every value type's ``load`` goes through here."""
    a = read_versioned(path, fmt, version, **read_options)
    try:
        return build(a)
    except KeyError as e:
        raise FacespaceError(f"lacks array {e}", path) from None
    except FacespaceError as e:
        raise type(e)(e.problem, path) from None
    except (ValueError, TypeError, IndexError, AttributeError, OverflowError,
            np.linalg.LinAlgError) as e:
        raise FacespaceError(f"inconsistent arrays ({type(e).__name__}: "
                             f"{' '.join(str(e).split())[:120]})", path) from None


def require(arrays: Mapping[str, np.ndarray], key: str, path=None, *, kind: str = "f",
            shape: tuple | None = None, finite: bool = True) -> np.ndarray:
    """A stored array, checked: present, of dtype kind ``kind`` (``"f"`` numbers — ints
    accepted —, ``"i"`` integers, ``"b"`` booleans, ``"U"`` strings), of ``shape`` (None
    entries match any length) and finite; errors name the key and the file."""
    if key not in arrays:
        raise FacespaceError(f"lacks array {key!r}", path)
    a = np.asarray(arrays[key])
    ok = {"f": "fiu", "i": "iu", "b": "b", "U": "U"}[kind]
    if a.dtype.kind not in ok:
        raise FacespaceError(f"array {key!r} has dtype {a.dtype}, expected {kind}", path)
    if shape is not None and (a.ndim != len(shape) or any(
            s is not None and s != n for s, n in zip(shape, a.shape))):
        want = "(" + ", ".join("·" if s is None else str(s) for s in shape) + ")"
        raise FacespaceError(f"array {key!r} has shape {a.shape}, expected {want}", path)
    if finite and kind == "f" and not np.isfinite(a).all():
        raise FacespaceError(f"array {key!r} has NaN or infinite values", path)
    return a


__all__ = ["file_format", "load_value", "read_versioned", "require", "write_versioned"]
