"""The validation layer every reader goes through: files, text, JSON, units, sizes, names.

Every check raises :class:`~facespace.errors.FacespaceError` with one line that names the file
(and the key, line or frame) and the problem. Readers of particular formats (meshes, landmarks,
``.npz`` value files, manifests, sequence folders) call these instead of repeating them, so that
metres are detected the same way everywhere and the limits below hold for every input.

Limits
------
MAX_TEXT_BYTES
    Text files (manifests, collections, landmark files, JSON): 64 MiB.
MAX_MESH_BYTES
    Mesh and point-cloud files: 2 GiB.
MAX_SCAN_POINTS
    Distinct points of a scan after exact duplicates are merged: 1 000 000 (a point cloud above
    it is subsampled with a warning, a mesh is refused: decimate it first).
MIN_SCAN_POINTS
    A scan needs at least 100 points (fewer means a truncated file or not a face scan).
"""
from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FacespaceError, MeshFormatError, excerpt

MAX_TEXT_BYTES = 64 * 2 ** 20
MAX_MESH_BYTES = 2 * 2 ** 30
MAX_SCAN_POINTS = 1_000_000
MIN_SCAN_POINTS = 100

#: A face scan is 100-300 mm across (a cropped one at least 40): extents below this are
#: metres or centimetres.
MIN_FACE_EXTENT_MM = 40.0
#: Faces in template topology (databases, models, fits, ground truth) span at least this.
MIN_FULL_FACE_EXTENT_MM = 80.0
#: Extents above this are micrometres or a scene far larger than a head.
MAX_FACE_EXTENT_MM = 2000.0


def existing_file(path: str | os.PathLike, what: str = "file", max_bytes: int | None = None,
                  error=FacespaceError) -> Path:
    """``path`` as a :class:`Path` if it is a readable regular file no larger than
    ``max_bytes``; a one-line error otherwise (missing, a folder, too large)."""
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise error("no such file", p) from None
    except OSError as e:
        raise error(f"cannot read {what} ({e.strerror})", p) from None
    if p.is_dir():
        raise error(f"is a folder, expected a {what}", p)
    if max_bytes is not None and st.st_size > max_bytes:
        raise error(f"{what} is {st.st_size / 2 ** 20:.0f} MiB, more than the limit of "
                             f"{max_bytes / 2 ** 20:.0f} MiB", p)
    return p


def read_text(path: str | os.PathLike, what: str = "text file", strict: bool = True,
              error=FacespaceError, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The text of a UTF-8 file, checked: exists, not a folder, at most ``max_bytes``
    (default :data:`MAX_TEXT_BYTES`), and (``strict``) really text: no NUL bytes, valid UTF-8.
    ``strict=False`` replaces undecodable bytes (legacy formats that only need ASCII numbers
    still refuse NUL bytes, the mark of a binary file)."""
    p = existing_file(path, what, max_bytes, error)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise error(f"cannot read {what} ({e.strerror})", p) from None
    if b"\0" in data:
        raise error(f"binary data in a {what} (expected text)", p)
    try:
        return data.decode("utf-8", errors="strict" if strict else "replace")
    except UnicodeDecodeError as e:
        raise error(f"not a UTF-8 {what} (undecodable byte at offset {e.start})", p) from None


def read_json(path: str | os.PathLike, what: str = "JSON file", expect: type = dict) -> Any:
    """A JSON document of type ``expect`` (a dict by default), checked like :func:`read_text`;
    NaN and infinities are refused (they are not JSON)."""
    text = read_text(path, what)

    def no_constants(name):
        raise ValueError(f"{name} is not valid JSON")

    try:
        doc = json.loads(text, parse_constant=no_constants)
    except (ValueError, RecursionError) as e:
        msg = f"line {e.lineno}: {e.msg}" if isinstance(e, json.JSONDecodeError) else str(e)
        raise FacespaceError(f"not valid JSON ({msg})", path) from None
    if expect is not None and not isinstance(doc, expect):
        raise FacespaceError(f"expected a JSON {expect.__name__}, got a "
                             f"{type(doc).__name__}", path)
    return doc


def unit_problem(extent: float, min_extent_mm: float = MIN_FACE_EXTENT_MM,
                 max_extent_mm: float = MAX_FACE_EXTENT_MM) -> str | None:
    """What is wrong with the units of a face-sized set spanning ``extent`` units, or None."""
    if not math.isfinite(extent):
        return "coordinates are not finite"
    if extent < min_extent_mm:
        unit, factor = ("metres", 1000) if extent < 2.0 else ("centimetres", 10)
        return (f"coordinates span only {extent:.3g} units: this looks like {unit}, "
                f"facespace works in millimetres (scale by {factor})")
    if extent > max_extent_mm:
        return (f"coordinates span {extent:.3g} units: too large for a face in millimetres "
                "(wrong units?)")
    return None


def check_millimetres(vertices: np.ndarray, path=None, min_extent_mm: float = MIN_FACE_EXTENT_MM,
                      max_extent_mm: float = MAX_FACE_EXTENT_MM, error=MeshFormatError) -> None:
    """Raise if a face-sized point set is clearly not in millimetres.

    A face is 100-300 mm across; an extent below ``min_extent_mm`` means metres (or
    centimetres, below 20 mm but above 2 mm), above ``max_extent_mm`` micrometres or a scene far
    larger than a head. An empty set passes (counts are checked elsewhere).
    """
    v = np.asarray(vertices, float).reshape(-1, 3)
    if len(v) == 0:
        return
    problem = unit_problem(float(np.ptp(v, axis=0).max()), min_extent_mm, max_extent_mm)
    if problem:
        raise error(problem, path)


def check_full_face(vertices: np.ndarray, path=None, error=FacespaceError) -> None:
    """:func:`check_millimetres` for a whole face in template topology (a database shape, a
    model's mean, a fit, ground truth): at least :data:`MIN_FULL_FACE_EXTENT_MM` across."""
    check_millimetres(vertices, path, MIN_FULL_FACE_EXTENT_MM, error=error)


def check_landmark_units(landmarks: dict, scan_vertices: np.ndarray | None = None, path=None,
                         reach_mm: float = 60.0, tree=None, surface_mm: float = 20.0,
                         scan_name: str | None = None) -> None:
    """Raise if landmarks are not millimetres in the scan's coordinates.

    Three or more landmarks spread over less than 2 units are metres (a face's landmarks span
    tens of mm). With the scan given, each landmark must lie within ``reach_mm`` of the scan's
    bounding box, and (with its kd-tree ``tree``) the landmarks' median distance to the scan's
    points must be below ``surface_mm`` (landmarks lie on the face; centimetres or another
    scan's landmarks do not). ``scan_name`` (the scan's file) is named in the message beside
    ``path`` (the landmark file): either may be the wrong one.
    """
    scan = f"the scan {os.path.basename(str(scan_name))}" if scan_name else "the scan"
    if not landmarks:
        return
    p = np.array([np.asarray(v, float).reshape(3) for v in landmarks.values()])
    if len(p) >= 3:
        spread = float(np.ptp(p, axis=0).max())
        if spread < 2.0:
            raise FacespaceError(f"landmarks span only {spread:.3g} units: this looks like "
                                 "metres, facespace works in millimetres (scale by 1000)", path)
    if scan_vertices is not None and len(scan_vertices):
        lo, hi = np.min(scan_vertices, 0) - reach_mm, np.max(scan_vertices, 0) + reach_mm
        out = ~((p >= lo) & (p <= hi)).all(1)
        if out.any():
            names = [n for n, o in zip(landmarks, out) if o]
            raise FacespaceError(f"landmark(s) {', '.join(names[:4])} lie more than {reach_mm:g} "
                                 f"mm outside {scan} (landmarks of another scan, a truncated "
                                 "scan, or not millimetres?)", path)
        if tree is not None and len(p) >= 3:
            off = float(np.median(tree.query(p)[0]))
            if off > surface_mm:
                raise FacespaceError(f"the landmarks lie a median {off:.3g} mm off the surface "
                                     f"of {scan} (not millimetres, or another scan's "
                                     "landmarks?)", path)


def safe_name(name: str, path=None) -> str:
    """``name`` if it is usable as one path component inside an output folder, else an error
    naming ``path`` (the file the name came from): no path separators, not ``.`` or ``..``, not
    absolute, no NUL or control characters, not starting with ``~``, at most 200 characters."""
    n = str(name)
    if (not n or n in (".", "..") or "/" in n or "\\" in n or n.startswith("~")
            or any(ord(c) < 32 or ord(c) == 127 for c in n) or os.path.isabs(n)
            or len(n) > 200):
        raise FacespaceError(f"id {excerpt(n, 40)} cannot name an output file (no path "
                             "separators, '..' or control characters)", path)
    return n


def validate_scan(vertices: np.ndarray, triangles: np.ndarray | None, path=None,
                  max_points: int = MAX_SCAN_POINTS, seed: int = 0
                  ) -> tuple[np.ndarray, np.ndarray | None, list[str]]:
    """Clean and check a scan: finite points, enough of them, millimetres, exact duplicate
    points merged, degenerate triangles dropped, and at most ``max_points`` distinct points
    (a larger point cloud is subsampled, seeded, with a warning; a larger mesh is refused).

    Returns ``(vertices (m, 3) mm, triangles (t, 3) or None, notes)``.
    """
    notes = []
    v = np.asarray(vertices, float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise FacespaceError(f"scan points must be (m, 3), got shape {v.shape}", path)
    if len(v) == 0:
        raise FacespaceError("scan has no points", path)
    if not np.isfinite(v).all():
        raise FacespaceError("scan has NaN or infinite coordinates", path)
    t = None if triangles is None or len(triangles) == 0 else np.asarray(triangles)
    if t is not None and (t.ndim != 2 or t.shape[1] != 3 or t.min() < 0 or t.max() >= len(v)):
        raise FacespaceError("scan triangles must be (t, 3) indices of its points", path)
    n_read = len(v)
    v, inverse = _merge_duplicates(v)
    if inverse is not None:
        notes.append(f"merged {n_read - len(v)} duplicate points")
        if t is not None:
            t = inverse[t]
    if len(v) < MIN_SCAN_POINTS:
        raise FacespaceError(f"scan has only {len(v)} distinct points, at least "
                             f"{MIN_SCAN_POINTS} needed (a truncated file, or not a face scan?)",
                             path)
    check_millimetres(v, path)
    if len(v) > max_points:
        if t is not None:
            raise FacespaceError(f"scan has {len(v)} distinct points, more than the limit of "
                                 f"{max_points} (decimate the mesh first)", path)
        msg = f"subsampled the point cloud from {len(v)} to {max_points} points (limit)"
        v = v[np.sort(np.random.default_rng(seed).choice(len(v), max_points, replace=False))]
        notes.append(msg)
        warnings.warn(f"{path}: {msg}" if path else msg, stacklevel=2)
    if t is not None:
        a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        bad = (area < 1e-10) | (t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2])
        if bad.any():
            notes.append(f"dropped {int(bad.sum())} degenerate triangles")
            t = t[~bad]
        if len(t) == 0:
            t = None
    return v, t, notes


def _merge_duplicates(v: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(distinct points in first-occurrence order, old -> new index map)``; the map is
    None (and ``v`` returned as is) when no point repeats."""
    n = len(v)
    order = np.lexsort(v.T[::-1])
    sv = v[order]
    new = np.r_[True, np.any(sv[1:] != sv[:-1], axis=1)]
    if new.all():
        return v, None
    group = np.empty(n, np.int64)
    group[order] = np.cumsum(new) - 1
    first = np.full(int(new.sum()), n, np.int64)
    np.minimum.at(first, group, np.arange(n))
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return v[np.sort(first)], rank[group]


def contained(root: str | os.PathLike, path: str | os.PathLike, source=None) -> Path:
    """``path`` made absolute, if it lies inside the folder ``root`` (lexically: after ``..``
    is resolved; symbolic links are the user's own choice); an error naming ``source`` (the
    file the name came from) otherwise. Used for every output path built from a name read from
    input data, and for the files a ``sequence.json`` lists."""
    r = Path(os.path.abspath(root))
    p = Path(os.path.abspath(path))            # lexical: '..' and absolute names, not links
    if p != r and r not in p.parents:
        raise FacespaceError(f"path {excerpt(str(path), 60)} would lie outside the folder {r}",
                             source)
    return p


__all__ = ["MAX_MESH_BYTES", "MAX_SCAN_POINTS", "MAX_TEXT_BYTES", "MIN_FULL_FACE_EXTENT_MM",
           "MIN_SCAN_POINTS", "check_full_face", "check_landmark_units", "check_millimetres",
           "contained", "existing_file", "read_json", "read_text", "safe_name",
           "unit_problem", "validate_scan"]
