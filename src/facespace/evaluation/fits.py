"""Errors of one fit against its ground truth (thesis §4.5.2, Fig. 4.9): :func:`evaluate_fit`."""
from __future__ import annotations

import os
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..data.kit import default_template
from ..errors import FacespaceError
from ..fitting.evaluation import error_summary, oracle_projection, surface_errors, vertex_errors
from ..fitting.result import FitResult
from ..io.meshes import check_millimetres, read_mesh
from ..models.multilinear import MultilinearModel


def _points(x: Any, what: str) -> tuple[np.ndarray, np.ndarray | None, str | None]:
    """Vertices, triangles (if any) and file name of a fit / ground truth / scan argument."""
    name = None
    if isinstance(x, (str, os.PathLike)):
        name = str(x)
        x = read_mesh(x)
    if isinstance(x, FitResult):
        return np.asarray(x.vertices, float), None, name
    if hasattr(x, "ground_truth") and what == "ground truth":
        return np.asarray(x.ground_truth, float), None, name
    if hasattr(x, "vertices"):
        return np.asarray(x.vertices, float), getattr(x, "triangles", None), name
    v = np.asarray(x, float)
    if v.ndim != 2 or v.shape[1] != 3:
        raise FacespaceError(f"{what} must be (n, 3) points, got shape {v.shape}", name)
    return v, None, name


def evaluate_fit(fit: Any, ground_truth: Any, *, scan: Any = None,
                 model: MultilinearModel | None = None, triangles: np.ndarray | None = None,
                 near_mm: float = 10.0, return_errors: bool = False):
    """Vertex and surface errors of a fit against the ground truth in template topology.

    Parameters
    ----------
    fit : FitResult, path, Mesh or ndarray (n, 3)
        The fitted face in template topology (mm).
    ground_truth : path, Mesh, simulated scan or ndarray (n, 3)
        The true face in the same topology and frame (a simulated scan's ``ground_truth``).
    scan : path, Mesh or ndarray (m, 3), optional
        Adds ``scan_to_fit_mm``: scan points within ``near_mm`` of the fit to the fit surface.
    model : MultilinearModel, optional
        Adds the model oracle (least-squares projection of the ground truth after the best
        rigid alignment): ``oracle_vertex_error_mm`` and ``oracle_surface_error_mm``.
    triangles : ndarray (t, 3), optional
        The topology (default: the ground truth's triangles, else the embedded template's).
    near_mm : float
    return_errors : bool
        Also return the per-vertex error arrays (for plots).

    Returns
    -------
    dict
        The keys of ``facespace evaluate-fit --json``: ``fit``, ``ground_truth`` (file names or
        None), ``vertex_error_mm``, ``surface_error_mm`` (median, mean, p90,
        fraction_below_1mm), ``scan_to_fit_mm`` and ``oracle_*`` where asked, and ``plots``
        (empty: the command line draws them). With ``return_errors``: ``(report, errors)``
        with ``errors`` a dict of per-vertex arrays (mm).

    Examples
    --------
    >>> import numpy as np, facespace as fs
    >>> gt = fs.default_template().vertices
    >>> r = fs.evaluate_fit(gt + [0.5, 0.0, 0.0], gt)
    >>> round(r["vertex_error_mm"]["median"], 6)
    0.5
    """
    fv, _, fname = _points(fit, "fit")
    gv, gt_tri, gname = _points(ground_truth, "ground truth")
    if len(fv) != len(gv):
        raise FacespaceError(f"fit has {len(fv)} vertices, ground truth {len(gv)} (mismatched "
                             "topologies)", fname)
    for v, name, what in ((fv, fname, "fit"), (gv, gname, "ground truth")):
        if not np.isfinite(v).all():
            raise FacespaceError(f"{what} has NaN or infinite coordinates", name)
        check_millimetres(v, name)
    tri = triangles if triangles is not None else gt_tri
    if tri is None or len(tri) == 0:
        tpl = default_template()
        if tpl.n_vertices != len(gv):
            raise FacespaceError("ground truth has no triangles and is not in the embedded "
                                 "template's topology: pass triangles", gname)
        tri = tpl.triangles
    ve = vertex_errors(fv, gv)
    se = surface_errors(fv, gv, tri)
    report = {"fit": fname, "ground_truth": gname, "vertex_error_mm": error_summary(ve),
              "surface_error_mm": error_summary(se)}
    errors = {"vertex": ve, "surface": se}
    if scan is not None:
        sv, _, sname = _points(scan, "scan")
        if len(sv) < 3 or not np.isfinite(sv).all():
            raise FacespaceError("scan needs at least 3 finite points", sname)
        check_millimetres(sv, sname)
        d0, _ = cKDTree(fv).query(sv)
        near = sv[d0 < near_mm]
        sf = surface_errors(near, fv, tri) if len(near) else np.zeros(0)
        if not len(near):
            raise FacespaceError(f"no scan point within {near_mm:g} mm of the fit (wrong frame "
                                 "or units?)", sname)
        report["scan_to_fit_mm"] = error_summary(sf)
        errors["scan to fit"] = sf
    if model is not None:
        if not isinstance(model, MultilinearModel):
            raise FacespaceError("the oracle needs a global multilinear model")
        if model.template.n_vertices != len(gv):
            raise FacespaceError("model and ground truth have different vertex counts")
        orc, _ = oracle_projection(model, gv)
        oe = vertex_errors(orc, gv)
        report["oracle_vertex_error_mm"] = error_summary(oe)
        report["oracle_surface_error_mm"] = error_summary(surface_errors(orc, gv, tri))
        errors["oracle vertex"] = oe
    report["plots"] = []
    return (report, errors) if return_errors else report


__all__ = ["evaluate_fit"]
