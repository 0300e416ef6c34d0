"""Landmark files: ``name x y z`` lines, 68-line Multi-PIE files, the author's ``.tlmk``.

Landmarks are returned as an ordered ``dict`` name -> (3,) array in mm. Names follow the
template's vocabulary (subject's left/right, e.g. ``left_eye_outer``) plus ``mp68_00`` ..
``mp68_67`` for Multi-PIE points. Formats:

* **named**: one landmark per line, ``name x y z`` (``#`` comments allowed);
* **Multi-PIE**: 68 lines (or 204 values) of ``x y z`` in Multi-PIE order;
* **author's .txt**: 39 values (13 × xyz) in the fixed order of the author's tools;
* **.tlmk**: line 1 a comment, line 2 ``<N> landmarks:``, then ``N`` pairs of a label line
  (one of the author's 13 names) and an ``x y z`` line. Missing names = occluded landmarks.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np

from ..errors import MeshFormatError, excerpt
from .atomic import write_text
from .validate import read_text

#: The author's 13 landmarks (fixed order) and their names in facespace's vocabulary.
#: "left"/"right" are taken as the subject's sides.
TLMK_NAMES = {
    "Outer left eye corner": "left_eye_outer",
    "Inner left eye corner": "left_eye_inner",
    "Inner right eye corner": "right_eye_inner",
    "Outer right eye corner": "right_eye_outer",
    "Nose tip": "nose_tip",
    "Left nose peak": "left_alar",
    "Right nose peak": "right_alar",
    "Subnasal point": "subnasale",
    "Left mouth corner": "left_mouth_corner",
    "Right mouth corner": "right_mouth_corner",
    "Upper lip outer middle": "upper_lip_center",
    "Lower lip outer middle": "lower_lip_center",
    "Chin middle": "chin",
}
THESIS_ORDER = tuple(TLMK_NAMES.values())


def _float(tok: str) -> float:
    v = float(tok.rstrip(","))
    return v


def _finish(path, out: dict[str, np.ndarray], known: Iterable[str] | None):
    if not out:
        raise MeshFormatError("no landmarks in file", path)
    for k, v in out.items():
        if not np.isfinite(v).all():
            raise MeshFormatError(f"landmark {k!r} has NaN or infinite coordinates", path)
    if known is not None:
        known = set(known)
        bad = [k for k in out if k not in known]
        if bad:
            raise MeshFormatError("unknown landmark name(s): "
                                  f"{', '.join(excerpt(b) for b in bad[:5])}", path)
    return out


def read_landmarks(path: str | os.PathLike, known: Iterable[str] | None = None
                   ) -> dict[str, np.ndarray]:
    """Read a landmark file in any supported format (see module docstring).

    Parameters
    ----------
    path : path
        ``name x y z`` lines, the author's 13 × 3 coordinate file or ``.tlmk``; millimetres.
    known : iterable of str, optional
        Allowed names (e.g. ``template.landmark_names``); others raise an error.

    Returns
    -------
    dict
        Name -> ndarray (3,), mm.

    Examples
    --------
    >>> import numpy as np, facespace as fs, tempfile, os
    >>> p = fs.write_landmarks(os.path.join(tempfile.mkdtemp(), "a.lmk.txt"),
    ...                        {"nose_tip": np.array([0.0, 1.5, 90.0])})
    >>> fs.read_landmarks(p)["nose_tip"].tolist()
    [0.0, 1.5, 90.0]
    """
    path = Path(path)
    text = read_text(path, "landmark file", strict=False, error=MeshFormatError)
    if path.suffix.lower() == ".tlmk":
        return _finish(path, _read_tlmk(path, text), known)
    rows = [ln.split("#", 1)[0].replace(",", " ").split() for ln in text.splitlines()]
    rows = [r for r in rows if r]
    if not rows:
        raise MeshFormatError("empty landmark file", path)
    try:
        float(rows[0][0])
        numeric = True
    except ValueError:
        numeric = False
    out: dict[str, np.ndarray] = {}
    if numeric:
        try:
            vals = np.array([float(t) for r in rows for t in r])
        except ValueError:
            raise MeshFormatError("malformed landmark file (mixed names and numbers)",
                                  path) from None
        if vals.size == 68 * 3:
            names = [f"mp68_{i:02d}" for i in range(68)]
        elif vals.size == 13 * 3:
            names = list(THESIS_ORDER)
        else:
            raise MeshFormatError(f"{vals.size} numbers: expected 68 × 3 (Multi-PIE) or 13 × 3 "
                                  "(author's order), or 'name x y z' lines", path)
        for k, p in zip(names, vals.reshape(-1, 3)):
            out[k] = p
        return _finish(path, out, known)
    for i, r in enumerate(rows, 1):
        if len(r) != 4:
            raise MeshFormatError(f"line {i}: expected 'name x y z', got {len(r)} fields", path)
        try:
            p = np.array([float(t) for t in r[1:]])
        except ValueError:
            raise MeshFormatError(f"line {i}: coordinates are not numbers", path) from None
        if r[0] in out:
            raise MeshFormatError(f"landmark {excerpt(r[0])} appears twice", path)
        out[r[0]] = p
    return _finish(path, out, known)


def read_landmark_indices(path: str | os.PathLike, n_vertices: int,
                          known: Iterable[str] | None = None) -> dict[str, int]:
    """Read landmark *vertex indices*: one ``name index`` per line (``#`` comments allowed).

    Parameters
    ----------
    path : path
    n_vertices : int
        Indices must lie in ``0 .. n_vertices - 1``.
    known : iterable of str, optional
        Allowed names.

    Returns
    -------
    dict
        Name -> vertex index.
    """
    path = Path(path)
    text = read_text(path, "landmark index file", error=MeshFormatError)
    out: dict[str, int] = {}
    for i, ln in enumerate(text.splitlines(), 1):
        r = ln.split("#", 1)[0].split()
        if not r:
            continue
        if len(r) != 2:
            raise MeshFormatError(f"line {i}: expected 'name index', got {len(r)} fields", path)
        try:
            k = int(r[1])
        except ValueError:
            raise MeshFormatError(f"line {i}: index {excerpt(r[1])} is not an integer",
                                  path) from None
        if not 0 <= k < n_vertices:
            raise MeshFormatError(f"line {i}: index {k} out of range (0..{n_vertices - 1})",
                                  path)
        if r[0] in out:
            raise MeshFormatError(f"landmark {excerpt(r[0])} appears twice", path)
        out[r[0]] = k
    if not out:
        raise MeshFormatError("no landmarks in file", path)
    if known is not None:
        bad = [k for k in out if k not in set(known)]
        if bad:
            raise MeshFormatError("unknown landmark name(s): "
                                  f"{', '.join(excerpt(b) for b in bad[:5])}", path)
    return out


def is_index_file(path: str | os.PathLike) -> bool:
    """Whether a landmark file holds ``name index`` lines (else coordinates)."""
    try:
        text = read_text(path, "landmark file", strict=False, error=MeshFormatError)
    except MeshFormatError:
        return False
    rows = [ln.split("#", 1)[0].split() for ln in text.splitlines()]
    rows = [r for r in rows if r]
    return bool(rows) and all(len(r) == 2 and r[1].lstrip("-").isdigit() for r in rows)


def _read_tlmk(path, text) -> dict[str, np.ndarray]:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if lines and lines[0].startswith("#"):
        lines = lines[1:]
    if not lines or not lines[0].lower().endswith("landmarks:"):
        raise MeshFormatError("not a .tlmk file (expected '<N> landmarks:')", path)
    try:
        n = int(lines[0].split()[0])
    except ValueError:
        raise MeshFormatError("malformed landmark count line", path) from None
    body = lines[1:]
    if len(body) > 2 * n:
        raise MeshFormatError(f"{n} landmarks promised, but the file holds "
                              f"{len(body) // 2} (a wrong count line?)", path)
    if len(body) < 2 * n:
        raise MeshFormatError(f"truncated file: {n} landmarks promised, "
                              f"{len(body) // 2} found", path)
    out = {}
    for k in range(n):
        label, xyz = body[2 * k], body[2 * k + 1].split()
        if label not in TLMK_NAMES:
            raise MeshFormatError(f"unknown landmark name {excerpt(label)}", path)
        try:
            out[TLMK_NAMES[label]] = np.array([float(t) for t in xyz[:3]], dtype=np.float32
                                              ).astype(np.float64)
        except ValueError:
            raise MeshFormatError(f"coordinates of {excerpt(label)} are not numbers",
                                  path) from None
        if len(xyz) < 3:
            raise MeshFormatError(f"coordinates of {excerpt(label)} have fewer than 3 values",
                                  path)
    return out


def write_landmarks(path: str | os.PathLike, landmarks: Mapping[str, np.ndarray]) -> Path:
    """Write ``name x y z`` lines (or the author's ``.tlmk`` if the suffix says so), atomically.

    Parameters
    ----------
    path : path
    landmarks : dict
        Name -> (3,) mm.

    Returns
    -------
    Path

    Examples
    --------
    >>> import numpy as np, facespace as fs, tempfile, os
    >>> p = fs.write_landmarks(os.path.join(tempfile.mkdtemp(), "b.lmk.txt"),
    ...                        {"chin": np.array([0.0, -60.0, 80.0])})
    >>> open(p).read().strip()
    'chin 0 -60 80'
    """
    path = Path(path)
    if path.suffix.lower() == ".tlmk":
        inv = {v: k for k, v in TLMK_NAMES.items()}
        items = [(inv[k], v) for k, v in landmarks.items() if k in inv]
        lines = ["# Specified 3D Landmark File", f"{len(items)} landmarks:"]
        for label, p in items:
            lines += [label, " ".join(f"{x:.7g}" for x in p)]
        return write_text(path, "\n".join(lines) + "\n")
    lines = [f"{k} " + " ".join(f"{x:.10g}" for x in np.asarray(p)) for k, p in landmarks.items()]
    return write_text(path, "\n".join(lines) + "\n")
