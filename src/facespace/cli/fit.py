"""``facespace align``, ``fit`` and ``evaluate-fit``: scans -> fits -> errors."""
from __future__ import annotations

import argparse

from ..fitting.align import align
from ..fitting.engine import fit
from ..fitting.static import FitOptions
from ..fitting.wavelet.options import WaveletFitOptions
from ..io import write_mesh
from ..models import load_model
from ..reports.fits import write_fit_evaluation
from ..reports.summaries import fit_evaluation_line
from ._common import UNSET, console, given, option_flags, out, write_json

#: Flags of the coefficient box and Gaussian prior (``dest`` = the option field: help).
BOX_PRIOR_FLAGS = {
    "box_identity": "c2 of the coefficient box w̄ ± c/√d{scope} (thesis 1)",
    "box_expression": "c3{scope} (thesis 1)",
    "prior_identity": "weight of a Gaussian (Mahalanobis) prior on the identity{scope} "
                      "(thesis 0: the box only)",
    "prior_expression": "the same on the expression{scope} (thesis 0)"}
#: The ``fit`` flags of :class:`~facespace.fitting.static.FitOptions` (``dest`` = field: help).
GLOBAL_FIT_FLAGS = {
    "landmark_weight": "w_L in the first iteration (as the author's tool; wavelet models: 0.5 "
                       "in a level's first pass)",
    "landmark_weight_later": "w_L in later iterations (thesis 0)",
    "landmark_covariance": "isotropic: every landmark counts alike (thesis); annotation: each "
                           "landmark weighted by the inverse of its annotation uncertainty "
                           "along its contour, across it and along the normal, so a jaw-line "
                           "point slides",
    "landmark_model_sd_mm": "the model's own error at a landmark, mm, added to the annotation "
                            "uncertainty",
    "landmark_reference_count": "each landmark counts w_L / N, however many are given; 0: "
                                "w_L / (number of landmarks), the thesis's mean",
    "scan_to_model_weight": "weight of the scan-to-model half of a symmetric data term (0: "
                            "off; measured worse on validation)",
    "coarse_iterations": "iterations on the coarse vertex subset",
    "fine_iterations": "iterations on all vertices",
    "max_distance_mm": "correspondences farther than this are rejected, mm",
    "max_angle_deg": "correspondences whose normals differ more are rejected, degrees"}
#: The wavelet fit's flags (:class:`~facespace.fitting.wavelet.options.WaveletFitOptions`).
WAVELET_FIT_FLAGS = {
    "regularization_weight": "w_R of the bi-Laplacian term (thesis 100 or 0)",
    "box": "c2 = c3 of the refinement (thesis 0.5)",
    "init": "global: fit the embedded global model and project it onto the local models "
            "(facespace); landmarks: the thesis's landmark-only stage",
    "group": "local multiple PCA: the expression model to use (e.g. happiness)"}
_FIT_FLAG_NAMES = {"landmark_model_sd_mm": "--landmark-model-sd",
                   "max_distance_mm": "--max-distance", "max_angle_deg": "--max-angle",
                   "box": "--wavelet-box", "init": "--wavelet-init", "group": "--expression-group"}
#: The ``fit`` flags that override the preset's options (``dest`` names = the fields of
#: :class:`~facespace.fitting.static.FitOptions` or
#: :class:`~facespace.fitting.wavelet.options.WaveletFitOptions`, whichever the model takes:
#: a flag the model's fit does not have is an error naming the known ones).
FIT_FLAGS = (*BOX_PRIOR_FLAGS, *GLOBAL_FIT_FLAGS, "tangential_weight", *WAVELET_FIT_FLAGS)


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
                       "fitted mesh is written in the scan's frame. Options left out keep the "
                       "preset's values.")
    f.add_argument("model", help="model file or 'default' (shipped 30 × 7 model)")
    f.add_argument("scan")
    f.add_argument("--landmarks", required=True)
    f.add_argument("--out", required=True, help="fitted mesh (template topology)")
    f.add_argument("--json", help="report: coefficients, pose, iterations, seconds, distances")
    add_preset_option(f)
    add_fit_options(f)
    f.set_defaults(func=run_fit)

    e = sub.add_parser("evaluate-fit", help="errors of a fit against ground truth",
                       description="Vertex and surface errors of a fit against the ground "
                       "truth in template topology (and scan-to-fit distances, and the model's "
                       "oracles: least-squares projection of the ground truth, the same inside "
                       "the fit's box, and the model shape closest to the true surface); "
                       "cumulative error curves and a per-vertex error heatmap.")
    e.add_argument("fit")
    e.add_argument("--ground-truth", required=True)
    e.add_argument("--scan")
    e.add_argument("--model", help="model file (or 'default') for the oracles")
    e.add_argument("--fit-json", help="the fit's report (`fit --json`): the box oracle uses "
                   "the box the fit ran with")
    e.add_argument("--preset", choices=["default", "thesis"], default="default",
                   help="the fit's preset, for the box oracle's box where no --fit-json gives "
                   "it (default: default)")
    e.add_argument("--json", required=True)
    e.add_argument("--plots", help="folder for PNGs (default: next to the JSON)")
    e.set_defaults(func=run_evaluate)


def add_fit_options(f: argparse.ArgumentParser) -> None:
    """The options of one fit (:data:`FIT_FLAGS`), for ``fit`` and ``fit-batch``."""
    add_box_prior_options(f, FitOptions)
    option_flags(f, FitOptions, GLOBAL_FIT_FLAGS, flags=_FIT_FLAG_NAMES,
                 choices={"landmark_covariance": ("isotropic", "annotation")})
    data = f.add_mutually_exclusive_group()
    data.add_argument("--tangential-weight", type=float, default=UNSET,
                      help="pull towards the projected targets beside point-to-plane (default "
                           f"{FitOptions().tangential_weight:g})")
    data.add_argument("--point-to-point", dest="tangential_weight", action="store_const",
                      const=None, default=UNSET,
                      help="the author's projected-target data term instead of point-to-plane")
    option_flags(f.add_argument_group("wavelet models (thesis §5.2)"), WaveletFitOptions,
                 WAVELET_FIT_FLAGS, flags=_FIT_FLAG_NAMES,
                 choices={"init": ("global", "landmarks")})


def add_box_prior_options(p: argparse.ArgumentParser, options_class: type,
                          scope: str = "") -> None:
    """``--box-identity/--box-expression`` (the coefficient box ``w̄ ± c/√d``) and
    ``--prior-identity/--prior-expression`` (Gaussian prior weights), their help showing the
    defaults of ``options_class``; ``scope`` qualifies them (e.g. ", global models")."""
    option_flags(p, options_class, {k: v.format(scope=scope) for k, v in BOX_PRIOR_FLAGS.items()})


def add_preset_option(p) -> None:
    p.add_argument("--preset", choices=["default", "thesis"], default="default",
                   help="default: facespace's settings (chosen on validation data); thesis: "
                   "every constant as in the thesis")


def run_align(a: argparse.Namespace) -> int:
    model = load_model(a.model)
    r = align(model, a.scan, a.landmarks, names=a.names.split(",") if a.names else None,
              scale=a.scale, reference=a.reference, icp_iterations=a.icp_iterations,
              trim=a.trim)
    write_mesh(a.out, r.vertices, r.triangles)
    if a.json:
        write_json(a.json, r.to_json())
    icp = r.icp
    console.print(f"wrote {a.out}" + ("" if icp is None else
                                      f" (ICP rms {icp.rms_mm:.2f} mm after {icp.iterations} "
                                      "iterations)"))
    return 0


def run_fit(a: argparse.Namespace) -> int:
    model = load_model(a.model)
    res = fit(model, a.scan, a.landmarks, preset=a.preset, **given(a, FIT_FLAGS))
    write_mesh(a.out, res.vertices, model.template.triangles)
    if a.json:
        write_json(a.json, res.to_json(a.model, a.scan))
    d = res.distance_mm
    console.print(f"wrote {a.out}: {res.kind} fit ({res.preset}) in {res.seconds:.2f} s, "
                  f"{res.evaluations} evaluations; fit-to-scan median {d['median']:.2f} mm, "
                  f"{100 * res.valid_fraction:.0f} % matched")
    return 0


def run_evaluate(a: argparse.Namespace) -> int:
    report = write_fit_evaluation(a.fit, a.ground_truth, a.json, scan=a.scan,
                                  model=load_model(a.model) if a.model else None,
                                  fit_json=a.fit_json, preset=a.preset, plots=a.plots)
    out.print(fit_evaluation_line(report))
    console.print(f"wrote {a.json}")
    return 0
