"""The thesis author's ``.tps`` thin-plate-spline files, and ``CorrFileCollection.txt``.

``.tps`` (text): line 1 ``2 #source dimension``, line 2 ``3 #target dimension``, line 3
``<n> #number of source points``, then labelled blocks, a name followed by values in braces:
``c`` (3 values), ``A`` (3 rows × 2), ``W`` (n rows × 3), ``points #source data points``
(n rows × 2). The author writes 6 significant digits; :func:`write_tps` writes 17 (an exact
round trip) in the same layout.

``CorrFileCollection.txt``: whitespace tokens in triples ``<name in FileCollection> <corrupt scan>
<landmarks>``; the listed name must not exist as a file (it is a corrupt shape, replaced by the
scan, not a missing one).
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from ..errors import FacespaceError, excerpt
from ..geometry.tps import ThinPlateSpline
from .atomic import write_text
from .validate import read_text

_BLOCK = re.compile(r"([A-Za-z]+)[^{}]*\{([^{}]*)\}")


def read_tps(path: str | os.PathLike) -> ThinPlateSpline:
    """Read a ``.tps`` file (see the module docstring); errors name the file and the block."""
    path = Path(path)
    text = read_text(path, ".tps file")
    head = [ln.split("#", 1)[0].strip() for ln in text.split("{", 1)[0].splitlines()]
    head = [h for h in head if h]
    try:
        src, dst, n = (int(h) for h in head[:3])
    except ValueError:
        raise FacespaceError("the first three lines must be the source and target dimensions "
                             "and the number of points", path) from None
    if (src, dst) != (2, 3):
        raise FacespaceError(f"expected a 2 → 3 spline, the header says {src} → {dst}", path)
    if n < 1:
        raise FacespaceError(f"number of source points must be positive, got {n}", path)
    blocks = {}
    for name, body in _BLOCK.findall(text.split("\n", 3)[-1] if text.count("\n") >= 3 else ""):
        key = name if name in ("c", "A", "W") else name.lower()
        if key in blocks:
            raise FacespaceError(f"block {excerpt(name)} appears twice", path)
        try:
            blocks[key] = np.array([float(t) for t in body.split()], float)
        except ValueError:
            raise FacespaceError(f"block {excerpt(name)} holds non-numbers", path) from None
    want = {"c": 3, "A": 6, "W": 3 * n, "points": 2 * n}
    for key, size in want.items():
        if key not in blocks:
            raise FacespaceError(f"lacks the {key!r} block", path)
        if blocks[key].size != size:
            raise FacespaceError(f"block {key!r} holds {blocks[key].size} values, the header's "
                                 f"{n} points need {size}", path)
        if not np.isfinite(blocks[key]).all():
            raise FacespaceError(f"block {key!r} has NaN or infinite values", path)
    try:
        return ThinPlateSpline(blocks["c"], blocks["A"].reshape(3, 2),
                               blocks["W"].reshape(n, 3), blocks["points"].reshape(n, 2))
    except FacespaceError as e:
        raise FacespaceError(e.problem, path) from None


def write_tps(path: str | os.PathLike, tps: ThinPlateSpline) -> Path:
    """Write ``tps`` in the author's layout (17 significant digits), atomically."""
    def rows(a):
        return "\n".join(" ".join(f"{x:.17g}" for x in r) for r in np.atleast_2d(a))
    text = (f"2 #source dimension\n3 #target dimension\n{tps.n_points} #number of source "
            f"points\nc\n{{\n{rows(tps.c)}\n}}\nA\n{{\n{rows(tps.A)}\n}}\nW\n{{\n{rows(tps.W)}\n}}"
            f"\npoints #source data points\n{{\n{rows(tps.points)}\n}}\n")
    return write_text(path, text)


def read_corrupt_collection(path: str | os.PathLike) -> list[tuple[str, Path, Path]]:
    """Triples ``(name in the file collection, corrupt scan, landmarks)`` of a
    ``CorrFileCollection.txt`` (paths relative to it); a listed name that exists as a file is
    an error (a corrupt shape is one whose registration is absent)."""
    path = Path(path)
    toks = [t for ln in read_text(path, "corrupt file collection").splitlines()
            for t in ln.split("#", 1)[0].split()]
    if not toks:
        raise FacespaceError("lists no corrupt shapes", path)
    if len(toks) % 3:
        raise FacespaceError(f"{len(toks)} names: expected triples 'shape scan landmarks'",
                             path)
    out = []
    for k in range(0, len(toks), 3):
        name, scan, lmk = toks[k:k + 3]
        if (path.parent / name).exists():
            raise FacespaceError(f"{excerpt(name)} exists: a corrupt shape must not have a "
                                 "registration file", path)
        out.append((name, path.parent / scan, path.parent / lmk))
    if len({n for n, _, _ in out}) != len(out):
        raise FacespaceError("a shape is listed twice", path)
    return out


__all__ = ["read_corrupt_collection", "read_tps", "write_tps"]
