"""Errors of one fit against its ground truth (thesis §4.5.2, Fig. 4.9): :func:`evaluate_fit`."""
from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from ..data.kit import default_template
from ..errors import FacespaceError
from ..fitting.engine import fit_options as engine_fit_options
from ..fitting.evaluation import (
    box_oracle_projection,
    check_oracle_model,
    error_summary,
    oracle_projection,
    surface_errors,
    surface_oracle_projection,
    vertex_errors,
)
from ..fitting.result import FitResult
from ..fitting.scan import validate_scan
from ..io.meshes import read_mesh
from ..io.validate import check_full_face, read_json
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


def read_fit_report_options(path: str | os.PathLike) -> dict | None:
    """The ``options`` of a ``facespace fit --json`` report (None where it has none), checked:
    an object whose ``box_identity`` / ``box_expression`` are numbers >= 0."""
    opts = read_json(path, "fit report").get("options")
    if opts is None:
        return None
    if not isinstance(opts, dict):
        raise FacespaceError("'options' of a fit report must be an object", path)
    for k in ("box_identity", "box_expression"):
        v = opts.get(k)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or not np.isfinite(v) or v < 0):
            raise FacespaceError(f"options.{k} must be a number >= 0, got {v!r:.40}", path)
    return opts


def oracle_box(model: MultilinearModel, fit: Any = None, *, box: tuple[float, float] | None = None,
               options: Mapping[str, Any] | None = None, preset: str = "default"
               ) -> tuple[float, float]:
    """The box ``(c2, c3)`` a fit of ``model`` used (:meth:`MultilinearModel.box_bounds`).

    In this order: ``box`` if given; the options recorded in a global ``FitResult``
    (``fit.options``) or given as ``options`` (e.g. the ``options`` of ``facespace fit
    --json``); else the preset's (:func:`facespace.fitting.engine.fit_options`), overridden by
    whichever of ``box_identity``/``box_expression`` ``options`` holds.
    """
    if box is not None:
        c2, c3 = (float(c) for c in box)
        if not (np.isfinite([c2, c3]).all() and c2 >= 0 and c3 >= 0):
            raise FacespaceError(f"the oracle box must be two non-negative numbers, got {box}")
        return c2, c3
    rec = dict(options or {})
    if not rec and isinstance(fit, FitResult) and fit.kind == "multilinear":
        rec = dict(fit.options)
    base = engine_fit_options(model, preset)
    return (float(rec.get("box_identity", base.box_identity)),
            float(rec.get("box_expression", base.box_expression)))


def evaluate_fit(fit: Any, ground_truth: Any, *, scan: Any = None,
                 model: MultilinearModel | None = None, triangles: np.ndarray | None = None,
                 near_mm: float = 10.0, return_errors: bool = False,
                 box: tuple[float, float] | None = None,
                 fit_options: Mapping[str, Any] | None = None, preset: str = "default"):
    """Vertex and surface errors of a fit against the ground truth in template topology.

    Parameters
    ----------
    fit : FitResult, path, Mesh or ndarray (n, 3)
        The fitted face in template topology (mm).
    ground_truth : path, Mesh, simulated scan or ndarray (n, 3)
        The true face in the same topology and frame (a simulated scan's ``ground_truth``).
    scan : path, Mesh or ndarray (m, 3), optional
        Adds ``scan_to_fit_mm``: scan points within ``near_mm`` of the fit to the fit surface.
    model : MultilinearModel or PCAModel, optional
        Adds the model's oracles, the floors of any fit's error with that model, each after the
        best rigid alignment of the ground truth (:mod:`facespace.fitting.evaluation`):

        - ``oracle_vertex_error_mm``: vertex errors of the least-squares projection of the
          ground truth (the vertex oracle);
        - ``oracle_box_vertex_error_mm``: vertex errors of the same projection with the
          coefficients inside the fit's box ``w̄ ± c/√d`` (multilinear models only; the box of
          :func:`oracle_box`, reported as ``oracle_box`` ``{box_identity, box_expression}``);
        - ``oracle_surface_error_mm``: vertex-to-surface distances of the model shape closest
          to the true *surface* (the surface oracle). Earlier versions reported under this
          key the surface error of the vertex oracle, now ``oracle_vertex_surface_error_mm``.
    triangles : ndarray (t, 3), optional
        The topology (default: the ground truth's triangles, else the embedded template's).
    near_mm : float
    return_errors : bool
        Also return the per-vertex error arrays (for plots).
    box : (float, float), optional
        ``(c2, c3)`` of the box oracle (default: the fit's, see :func:`oracle_box`).
    fit_options : mapping, optional
        The options the fit ran with (``facespace fit --json``'s ``options``), for the box.
    preset : {"default", "thesis"}
        The fit's preset, for the box where neither ``box`` nor recorded options give it.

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
    fit_obj = fit
    fv, _, fname = _points(fit, "fit")
    gv, gt_tri, gname = _points(ground_truth, "ground truth")
    if len(fv) != len(gv):
        n_tpl = (model.template.n_vertices if model is not None and hasattr(model, "template")
                 else default_template().n_vertices)
        wrong = gname if len(fv) == n_tpl else fname   # the one not in template topology
        raise FacespaceError(f"fit has {len(fv)} vertices, ground truth {len(gv)} (mismatched "
                             f"topologies; the template has {n_tpl})", wrong)
    for v, name, what in ((fv, fname, "fit"), (gv, gname, "ground truth")):
        if not np.isfinite(v).all():
            raise FacespaceError(f"{what} has NaN or infinite coordinates", name)
        check_full_face(v, name)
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
        sv, st, sname = _points(scan, "scan")
        sv, _, _ = validate_scan(sv, st, sname)
        d0, _ = cKDTree(fv).query(sv)
        near = sv[d0 < near_mm]
        sf = surface_errors(near, fv, tri) if len(near) else np.zeros(0)
        if not len(near):
            raise FacespaceError(f"no scan point within {near_mm:g} mm of the fit (wrong frame "
                                 "or units?)", sname)
        report["scan_to_fit_mm"] = error_summary(sf)
        errors["scan to fit"] = sf
    if model is not None:
        check_oracle_model(model, len(gv))
        orc, pose = oracle_projection(model, gv)
        oe = vertex_errors(orc, gv)
        report["oracle_vertex_error_mm"] = error_summary(oe)
        errors["oracle vertex"] = oe
        own = (isinstance(fit_obj, FitResult) and fit_obj.kind == "multilinear"
               and isinstance(model, MultilinearModel)
               and np.shape(fit_obj.identity) == (model.n_identity_components,)
               and np.shape(fit_obj.expression) == (model.n_expression_components,))
        if isinstance(model, MultilinearModel):
            c2, c3 = oracle_box(model, fit_obj, box=box, options=fit_options, preset=preset)
            starts = [(fit_obj.identity, fit_obj.expression)] if own else []
            bx, _, _ = box_oracle_projection(model, gv, c2, c3, starts=starts,
                                            vertex_oracle=(orc, pose))
            be = vertex_errors(bx, gv)
            report["oracle_box_vertex_error_mm"] = error_summary(be)
            report["oracle_box"] = {"box_identity": c2, "box_expression": c3}
            errors["oracle box vertex"] = be
        # the fit of this model is a model shape too (in the frame of the ground truth)
        starts = [(orc, pose)] + ([(fv, fit_obj.scan_to_model)] if own else [])
        sx, _ = surface_oracle_projection(model, gv, tri, starts=starts)
        se_orc = surface_errors(sx, gv, tri)
        report["oracle_surface_error_mm"] = error_summary(se_orc)
        report["oracle_vertex_surface_error_mm"] = error_summary(surface_errors(orc, gv, tri))
        errors["oracle surface"] = se_orc
    report["plots"] = []
    return (report, errors) if return_errors else report


__all__ = ["evaluate_fit", "oracle_box"]
