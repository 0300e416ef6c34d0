"""Scan preparation, done once per scan: validation (finite points, millimetres, degenerate
triangles), then the correspondence structure (kd-tree, normals, boundary) that every fit only
queries. :func:`prepare_scan` accepts every scan input of the public API."""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FacespaceError
from ..io.meshes import Mesh, check_millimetres, read_mesh
from ..io.validate import MAX_SCAN_POINTS, MIN_SCAN_POINTS
from .correspondences import ScanSurface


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


def prepare_surface(vertices: np.ndarray, triangles: np.ndarray | None,
                    surface: ScanSurface | None = None) -> tuple[ScanSurface, list[str]]:
    """The scan checked and prepared for correspondence search (or ``surface`` as given)."""
    if surface is not None:
        return surface, []
    v, tri, notes = validate_scan(vertices, triangles)
    return ScanSurface(v, tri), notes


@dataclass
class PreparedScan:
    """A scan checked and prepared for fitting (once; every fit only queries it).

    Attributes
    ----------
    surface : ScanSurface
        Vertices (m, 3) mm, triangles, normals and kd-tree.
    landmarks : dict
        Landmarks that came with the scan (e.g. a simulated scan), name -> (3,) mm.
    notes : list of str
        What the validation changed or noticed (dropped triangles, ...).
    name : str
        The file name, where the scan came from a file.
    read_seconds : float
        Time spent reading the file (s; 0 for a scan given as an object).
    """

    surface: ScanSurface
    landmarks: dict
    notes: list
    name: str = ""
    read_seconds: float = 0.0


def prepare_scan(scan: Any, triangles: np.ndarray | None = None) -> PreparedScan:
    """Read (if needed), validate and prepare a scan for fitting.

    Parameters
    ----------
    scan : path, Mesh, simulated scan, trimesh.Trimesh, (vertices, triangles), ndarray or
        PreparedScan
        A mesh or point cloud in millimetres, any pose. Objects with ``vertices`` (and
        optionally ``triangles`` or ``faces``) are accepted; a simulated scan brings its
        landmarks along.
    triangles : ndarray, shape (t, 3), optional
        With ``scan`` given as an (m, 3) array.

    Returns
    -------
    PreparedScan
    """
    if isinstance(scan, PreparedScan):
        return scan
    name, lms, read_seconds = "", {}, 0.0
    if isinstance(scan, ScanSurface):
        return PreparedScan(scan, {}, [], "")
    if isinstance(scan, (str, os.PathLike)):
        name = str(scan)
        t0 = time.perf_counter()
        scan = read_mesh(scan)
        read_seconds = time.perf_counter() - t0
    if isinstance(scan, tuple) and len(scan) == 2:
        v, t = scan
    elif isinstance(scan, np.ndarray):
        v, t = scan, triangles
    elif hasattr(scan, "vertices"):
        v = scan.vertices
        t = getattr(scan, "triangles", None)
        if t is None and not isinstance(scan, Mesh):
            t = getattr(scan, "faces", None)
        lms = dict(getattr(scan, "landmarks", None) or {})
    else:
        raise FacespaceError(f"cannot use a {type(scan).__name__} as a scan (give a path, a "
                             "Mesh, (vertices, triangles) or an (m, 3) array)")
    v, t, notes = validate_scan(v, t, name or None)
    try:
        surface = ScanSurface(v, t)
    except FacespaceError as e:
        raise FacespaceError(e.problem, name or None) from None
    return PreparedScan(surface, lms, list(notes), name, read_seconds)


