"""``facespace align``, ``fit`` and ``evaluate-fit``: scans -> fits -> errors."""
from __future__ import annotations

import argparse
import warnings

import numpy as np

from ._common import console, out, write_json


def add_parser(sub) -> None:
    al = sub.add_parser("align", help="rigidly align a scan to a model's mean face",
                        description="Rigid (or similarity) Procrustes from named landmarks "
                        "(default: the rigid set), then trimmed point-to-plane ICP against the "
                        "model's mean face. Writes the scan in model coordinates.")
    al.add_argument("scan")
    al.add_argument("--landmarks", required=True)
    al.add_argument("--model", default="default", help="model file or 'default'")
    al.add_argument("--names", help="comma-separated landmark names (default: rigid set)")
    al.add_argument("--scale", action="store_true", help="estimate a scale too (similarity)")
    al.add_argument("--reference", help="align to this mesh in template topology instead of "
                    "the model's mean face (e.g. an earlier registration of the same person)")
    al.add_argument("--icp-iterations", type=int, default=None,
                    help="trimmed point-to-plane ICP iterations after Procrustes (default 30 "
                    "with --reference, 0 against a model's mean face, whose shape differs)")
    al.add_argument("--trim", type=float, default=0.9, help="ICP inlier fraction (default 0.9)")
    al.add_argument("--out", required=True, help="aligned scan (mesh file)")
    al.add_argument("--json", help="pose report")
    al.set_defaults(func=run_align)

    f = sub.add_parser("fit", help="fit a (global or wavelet) face model to a scan",
                       description="Fit identity and expression coefficients to a scan "
                       "(thesis §4.2.1, §4.3.1 with F = 1): landmark alignment, then "
                       "correspondence updates, rigid refinement and L-BFGS-B inside the box "
                       "prior, coarse to fine. Wavelet model files (thesis §5.2) are fitted "
                       "coefficient by coefficient, coarse to fine over the wavelet levels. The "
                       "fitted mesh is written in the scan's frame.")
    f.add_argument("model", help="model file or 'default' (shipped 30 × 7 model)")
    f.add_argument("scan")
    f.add_argument("--landmarks", required=True)
    f.add_argument("--out", required=True, help="fitted mesh (template topology)")
    f.add_argument("--json", help="report: coefficients, pose, iterations, seconds, distances")
    f.add_argument("--box-identity", type=float, default=1.0, help="c2 (default 1)")
    f.add_argument("--box-expression", type=float, default=1.0, help="c3 (default 1)")
    f.add_argument("--landmark-weight", type=float, default=2.0,
                   help="w_L in the first iteration (default 2, as the author's tool)")
    f.add_argument("--landmark-weight-later", type=float, default=0.05,
                   help="w_L in later iterations (default 0.05; thesis 0)")
    f.add_argument("--tangential-weight", type=float, default=0.03,
                   help="pull towards the projected targets beside point-to-plane (default 0.03)")
    f.add_argument("--prior-identity", type=float, default=0.0,
                   help="weight of a Gaussian prior on identity coefficients (default 0: box only)")
    f.add_argument("--prior-expression", type=float, default=0.0,
                   help="weight of a Gaussian prior on expression coefficients (default 0)")
    f.add_argument("--coarse-iterations", type=int, default=4)
    f.add_argument("--fine-iterations", type=int, default=3)
    f.add_argument("--max-distance", type=float, default=10.0, help="mm (default 10)")
    f.add_argument("--max-angle", type=float, default=45.0, help="degrees (default 45)")
    f.add_argument("--point-to-point", action="store_true",
                   help="the author's projected-target data term instead of point-to-plane")
    w = f.add_argument_group("wavelet models (thesis §5.2)")
    w.add_argument("--regularization-weight", type=float, default=100.0,
                   help="w_R of the bi-Laplacian term (default 100; thesis 100 or 0)")
    w.add_argument("--wavelet-box", type=float, default=0.5,
                   help="c2 = c3 of the refinement (default 0.5, thesis)")
    w.add_argument("--wavelet-init", choices=["global", "landmarks"], default="global",
                   help="global: fit the embedded global model and project it onto the local "
                   "models (facespace, default); landmarks: the thesis's landmark-only stage")
    w.add_argument("--expression-group",
                   help="local multiple PCA: the expression model to use (e.g. happiness)")
    f.set_defaults(func=run_fit)

    e = sub.add_parser("evaluate-fit", help="errors of a fit against ground truth",
                       description="Vertex and surface errors of a fit against the ground "
                       "truth in template topology (and scan-to-fit distances, and the model "
                       "oracle); cumulative error curves and a per-vertex error heatmap.")
    e.add_argument("fit")
    e.add_argument("--ground-truth", required=True)
    e.add_argument("--scan")
    e.add_argument("--model", help="model file (or 'default') for the oracle")
    e.add_argument("--json", required=True)
    e.add_argument("--plots", help="folder for PNGs (default: next to the JSON)")
    e.set_defaults(func=run_evaluate)


def _load_scan(path):
    from ..fitting.static import validate_scan
    from ..io import read_mesh

    m = read_mesh(path)
    v, t, notes = validate_scan(m.vertices, m.triangles, path)
    for n in notes:
        console.print(f"[yellow]warning[/yellow]: {path}: {n}")
    return v, t


def _load_landmarks(path, template):
    from ..io import read_landmarks
    return read_landmarks(path, template.landmark_names)


def run_align(a: argparse.Namespace) -> int:
    from ..fitting.correspondences import ScanSurface
    from ..fitting.static import align_scan_to_model
    from ..geometry.rigid import icp_point_to_plane
    from ..io import write_mesh
    from ..models import load_model

    model = load_model(a.model)
    v, t = _load_scan(a.scan)
    lm = _load_landmarks(a.landmarks, model.template)
    surf = ScanSurface(v, t)
    names = a.names.split(",") if a.names else None
    tpl = model.template
    if a.reference:
        from ..errors import FacespaceError
        from ..fitting.static import align_to_reference
        from ..io import read_mesh
        mean = read_mesh(a.reference).vertices
        if len(mean) != tpl.n_vertices:
            raise FacespaceError(f"reference has {len(mean)} vertices, the template "
                                 f"{tpl.n_vertices}", a.reference)
        pose, used, notes = align_to_reference(mean, tpl, surf, lm, names, a.scale)
    else:
        pose, used, notes = align_scan_to_model(model, surf, lm, names, a.scale)
        mean = model.reconstruct()
    if a.icp_iterations is None:
        a.icp_iterations = 30 if a.reference else 0
    # ICP against the parts of the mean face that expressions move least
    rigid = np.zeros(tpl.n_vertices, bool)
    for r in ("forehead", "nose", "left_eye", "right_eye"):
        if r in tpl.region_names:
            rigid |= tpl.region_mask(r)
    if not rigid.any():
        rigid[:] = True
    icp = None
    if a.icp_iterations > 0:
        # the model's rigid region moves onto the scan (scan points beyond the face, e.g. the
        # neck, never pull); the scan -> model pose is the inverse of that motion
        icp = icp_point_to_plane(pose.inverse().apply(mean[rigid]), surf.vertices,
                                 surf.normals, max_iterations=a.icp_iterations, trim=a.trim,
                                 tree=surf.tree)
        pose = pose.compose(icp.transform.inverse())
    write_mesh(a.out, pose.apply(v), t)
    report = {"scan_to_model": pose.as_dict(), "landmarks_used": list(used),
              "icp": None if icp is None else {
                  "iterations": icp.iterations, "rms_mm": icp.rms_mm,
                  "inlier_fraction": icp.inlier_fraction, "converged": icp.converged},
              "warnings": notes}
    if a.json:
        write_json(a.json, report)
    console.print(f"wrote {a.out}" + ("" if icp is None else
                                      f" (ICP rms {icp.rms_mm:.2f} mm after {icp.iterations} "
                                      "iterations)"))
    return 0


def run_fit(a: argparse.Namespace) -> int:
    from ..fitting.static import FitOptions, fit_multilinear_to_scan
    from ..io import write_mesh
    from ..models import (LinearWaveletModel, MultilinearModel, MultilinearWaveletModel,
                          load_model)
    from ..errors import FacespaceError

    model = load_model(a.model)
    if isinstance(model, (MultilinearWaveletModel, LinearWaveletModel)):
        return _fit_wavelet(a, model)
    if not isinstance(model, MultilinearModel):
        raise FacespaceError("fit needs a multilinear or wavelet model", a.model)
    v, t = _load_scan(a.scan)
    lm = _load_landmarks(a.landmarks, model.template)
    opts = FitOptions(coarse_iterations=a.coarse_iterations, fine_iterations=a.fine_iterations,
                      landmark_weight=a.landmark_weight,
                      landmark_weight_later=a.landmark_weight_later, box_identity=a.box_identity,
                      box_expression=a.box_expression, max_distance_mm=a.max_distance,
                      max_angle_deg=a.max_angle,
                      tangential_weight=None if a.point_to_point else a.tangential_weight,
                      prior_identity=a.prior_identity, prior_expression=a.prior_expression)
    res = _with_warnings(a.scan, fit_multilinear_to_scan, model, v, t, lm, opts)
    write_mesh(a.out, res.vertices, model.template.triangles)
    if a.json:
        write_json(a.json, {"model": str(a.model), "scan": str(a.scan), **res.report()})
    d = res.distance_mm
    console.print(f"wrote {a.out}: fit in {res.seconds:.2f} s, {res.evaluations} evaluations; "
                  f"fit-to-scan median {d['median']:.2f} mm, {100 * res.valid_fraction:.0f} % "
                  "of vertices matched")
    return 0


def _with_warnings(path, func, *args):
    """Run a fit, printing its warnings as one line each (naming the scan)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = func(*args)
    for w in caught:
        console.print(f"[yellow]warning[/yellow]: {path}: {w.message}")
    return res


def _fit_wavelet(a: argparse.Namespace, model) -> int:
    from ..fitting.wavelet import WaveletFitOptions, fit_wavelet_to_scan
    from ..io import write_mesh

    v, t = _load_scan(a.scan)
    lm = _load_landmarks(a.landmarks, model.template)
    opts = WaveletFitOptions(regularization_weight=a.regularization_weight, box=a.wavelet_box,
                             init=a.wavelet_init, max_distance_mm=a.max_distance,
                             max_angle_deg=a.max_angle, group=a.expression_group)
    res = _with_warnings(a.scan, fit_wavelet_to_scan, model, v, t, lm, opts)
    write_mesh(a.out, res.vertices, model.template.triangles)
    if a.json:
        write_json(a.json, {"model": str(a.model), "scan": str(a.scan), "kind": model.kind,
                            "regularization_weight": a.regularization_weight,
                            "box": a.wavelet_box, "init": a.wavelet_init,
                            "scan_to_model": res.scan_to_model.as_dict(),
                            "model_to_scan": res.scan_to_model.inverse().as_dict(),
                            "seconds": res.seconds, "valid_fraction": res.valid_fraction,
                            "distance_to_scan_mm": res.distance_mm,
                            "landmarks_used": list(res.landmarks_used),
                            "warnings": res.warnings})
    d = res.distance_mm
    console.print(f"wrote {a.out}: {model.kind} fit in {res.seconds:.2f} s; fit-to-scan median "
                  f"{d['median']:.2f} mm, {100 * res.valid_fraction:.0f} % of grid points matched")
    return 0


def run_evaluate(a: argparse.Namespace) -> int:
    from pathlib import Path

    from ..data.kit import default_template
    from ..errors import FacespaceError
    from ..fitting.evaluation import (error_summary, oracle_projection, surface_errors,
                                      vertex_errors)
    from ..io import read_mesh
    from ..models import load_model
    from ..viz.plots import plot_cumulative_errors
    from ..viz.render import render_mesh

    fit, gt = read_mesh(a.fit), read_mesh(a.ground_truth)
    if len(fit.vertices) != len(gt.vertices):
        raise FacespaceError(f"fit has {len(fit.vertices)} vertices, ground truth "
                             f"{len(gt.vertices)} (mismatched topologies)", a.fit)
    tri = gt.triangles if gt.triangles is not None else default_template().triangles
    ve = vertex_errors(fit.vertices, gt.vertices)
    se = surface_errors(fit.vertices, gt.vertices, tri)
    report = {"fit": str(a.fit), "ground_truth": str(a.ground_truth),
              "vertex_error_mm": error_summary(ve), "surface_error_mm": error_summary(se)}
    curves = {"vertex": ve, "surface": se}
    if a.scan:
        s = read_mesh(a.scan)
        from scipy.spatial import cKDTree
        # scan points near the face (within 10 mm of the fit) against the fit surface
        d0, _ = cKDTree(fit.vertices).query(s.vertices)
        near = s.vertices[d0 < 10.0]
        sf = surface_errors(near, fit.vertices, tri) if len(near) else np.zeros(0)
        report["scan_to_fit_mm"] = error_summary(sf)
        curves["scan to fit"] = sf
    if a.model:
        model = load_model(a.model)
        if not hasattr(model, "project"):
            raise FacespaceError("the oracle needs a global multilinear model", a.model)
        if model.template.n_vertices != len(gt.vertices):
            raise FacespaceError("model and ground truth have different vertex counts", a.model)
        orc, _ = oracle_projection(model, gt.vertices)
        oe = vertex_errors(orc, gt.vertices)
        report["oracle_vertex_error_mm"] = error_summary(oe)
        report["oracle_surface_error_mm"] = error_summary(surface_errors(orc, gt.vertices, tri))
        curves["oracle vertex"] = oe
    plots = Path(a.plots) if a.plots else Path(a.json).parent
    from ..geometry.rigid import similarity_from_points
    tpl_v = default_template().vertices
    frontal = (similarity_from_points(gt.vertices, tpl_v, scale=False).apply(gt.vertices)
               if len(gt.vertices) == len(tpl_v) else gt.vertices)      # render face-on
    stem = Path(a.json).stem
    report["plots"] = [
        str(plot_cumulative_errors(curves, plots / f"{stem}_cumulative.png")),
        str(render_mesh(plots / f"{stem}_heatmap.png", frontal, tri, values=ve,
                        title="per-vertex error", colorbar_label="vertex error [mm]",
                        vmin=0.0, vmax=max(3.0, float(np.quantile(ve, 0.95))))),
    ]
    write_json(a.json, report)
    v = report["vertex_error_mm"]
    line = (f"vertex error median {v['median']:.3f} mm, {100 * v['fraction_below_1mm']:.1f} % "
            f"below 1 mm; surface error median {report['surface_error_mm']['median']:.3f} mm")
    if "oracle_vertex_error_mm" in report:
        line += f"; oracle median {report['oracle_vertex_error_mm']['median']:.3f} mm"
    out.print(line)
    console.print(f"wrote {a.json}")
    return 0
