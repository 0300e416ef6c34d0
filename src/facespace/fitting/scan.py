"""Scan preparation, done once per scan: validation (finite points, millimetres, degenerate
triangles), then the correspondence structure (kd-tree, normals, boundary) that every fit only
queries. :func:`prepare_scan` accepts every scan input of the public API."""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import FacespaceError
from ..io.meshes import Mesh, read_mesh
from ..io.validate import validate_scan
from .correspondences import ScanSurface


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


