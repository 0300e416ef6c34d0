"""``facespace model ...``: build, evaluate and show statistical models."""
from __future__ import annotations

import argparse
import os
import time

from ..data.database import FaceDatabase
from ..io.tensor_files import AUTHOR_DIGITS
from ..models import load_model
from ..models.build import build_model, describe_model
from ..models.exchange import EXPORT_FORMATS, UNITS, export_model, import_model
from ..reports.models import write_model_evaluation, write_variation_pictures
from ..reports.summaries import model_quality_table
from ._common import console, print_table, progress_bar


def add_parser(sub) -> None:
    p = sub.add_parser("model", help="build, evaluate and show face models")
    s = p.add_subparsers(dest="model_command", required=True, metavar="COMMAND")
    b = s.add_parser("build", help="learn a model from a registered database",
                     description="Learn a multilinear (Tucker2, thesis eq. 3.15), PCA "
                     "(eq. 3.3), additive or wavelet model. Truncate by component counts or by "
                     "kept variance.")
    b.add_argument("database")
    b.add_argument("--kind", default="multilinear",
                   choices=["multilinear", "pca", "additive", "wavelet-multilinear",
                            "wavelet-linear", "local-multiple-pca"],
                   help="multilinear (eq. 3.15), pca (eq. 3.3), additive (PCA of the neutral "
                   "faces + PCA of the expression offsets from each person's neutral), "
                   "wavelet-multilinear (§5.1: one "
                   "3 × m2 × m3 model per wavelet coefficient, m2 = m3 = 3 by default), "
                   "wavelet-linear (§3.3, PCA per coefficient), local-multiple-pca (§5.3: one "
                   "linear wavelet model per expression)")
    b.add_argument("--wavelet-basis", choices=["linear", "cubic"], default="linear",
                   help="lifting basis of wavelet models (default linear, as the author)")
    b.add_argument("--wavelet-levels", type=int, default=5,
                   help="refinements of the 5 × 7 base grid (default 5: 129 × 193)")
    b.add_argument("--identity-components", type=int, help="m2 (multilinear, additive)")
    b.add_argument("--expression-components", type=int, help="m3 (multilinear, additive)")
    b.add_argument("--identity-variance", type=float,
                   help="keep this fraction of identity variance instead (0..1]")
    b.add_argument("--expression-variance", type=float,
                   help="keep this fraction of expression variance instead (0..1]")
    b.add_argument("--components", type=int, help="PCA components")
    b.add_argument("--variance", type=float, help="PCA: kept variance fraction")
    b.add_argument("--method", choices=["hosvd", "hooi"], default="hosvd")
    b.add_argument("--max-iter", type=int, default=50, help="HOOI sweeps at most (default 50)")
    b.add_argument("--tol", type=float, default=1e-10,
                   help="HOOI stops when the captured energy changes less (default 1e-10)")
    b.add_argument("--out", required=True, help="output model file (.npz)")
    b.set_defaults(func=run_build)

    e = s.add_parser("evaluate", help="compactness, generalization, specificity (Fig. 4.5)",
                     description="Quality of a multilinear model per mode (thesis section 4.2.2, "
                     "Fig. 4.5) or of a PCA model (section 3.2) on its training database.")
    e.add_argument("model")
    e.add_argument("database")
    e.add_argument("--json", required=True, help="output JSON report")
    e.add_argument("--plots", help="folder for PNG plots")
    e.add_argument("--specificity-samples", type=int, default=10000,
                   help="Gaussian samples for specificity (default 10000)")
    e.add_argument("--curve-samples", type=int, default=1000,
                   help="samples per point of the specificity curves (default 1000)")
    e.add_argument("--curve-points", type=int, default=12,
                   help="component counts per curve (default 12)")
    e.add_argument("--candidates", type=int, default=8,
                   help="training shapes compared exactly per specificity sample, nearest by "
                   "RMS distance first (default 8; 0 = all, brute force)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="processes sharing the leave-one-out folds and the specificities "
                   "(default: the machine's cores; the report does not depend on it)")
    e.set_defaults(func=run_evaluate)

    w = s.add_parser("show", help="render ±3σ variations of the first components (Fig. 3.4)")
    w.add_argument("model")
    w.add_argument("--out", required=True, help="output folder for PNGs")
    w.add_argument("--components", type=int, default=3)
    w.add_argument("--sigma", type=float, default=3.0)
    w.set_defaults(func=run_show)

    i = s.add_parser("import", help="read a model in the thesis author's formats",
                     description="Import a .rmm (restricted multilinear model, text), a full "
                     "text multilinear model (MultilinearModel / UMatrix / SVector / Mean "
                     "blocks) or a .lmm (multilinear wavelet model, binary) as a facespace "
                     "model file.")
    i.add_argument("file", help=".rmm, full text model or .lmm")
    i.add_argument("--template", default="default",
                   help="template, model or database file of the model's topology (and UVs, "
                   "for .lmm; a database or model also gives a .lmm its mean face); default: "
                   "the embedded kit's template")
    i.add_argument("--global-model",
                   help=".lmm: a multilinear model of the same data (.npz or .rmm) to start "
                   "fits from (else they start from the landmarks alone, as the author's tools)")
    i.add_argument("--units", choices=sorted(UNITS), default="mm",
                   help="length unit of the file (the author's models are in metres: m)")
    i.add_argument("--neutral-expression", type=int,
                   help="full text models: index of the neutral training expression")
    i.add_argument("--out", required=True, help="output model file (.npz)")
    i.set_defaults(func=run_import)

    x = s.add_parser("export", help="write a model in the thesis author's formats",
                     description="Export a multilinear model as .rmm (or the full text model) "
                     "or a multilinear wavelet model as .lmm, in millimetres.")
    x.add_argument("model")
    x.add_argument("--format", choices=list(EXPORT_FORMATS),
                   help="rmm (default for multilinear models), full (text model with U "
                   "matrices) or lmm (default for multilinear wavelet models)")
    x.add_argument("--digits", type=int, default=AUTHOR_DIGITS,
                   help=f"significant digits of text formats (default {AUTHOR_DIGITS}, within "
                   "the author's reader's token length; 17: bit-exact)")
    x.add_argument("--out", required=True)
    x.set_defaults(func=run_export)


def run_build(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    t0 = time.perf_counter()
    m = build_model(db, a.kind, a.identity_components, a.expression_components,
                    identity_variance=a.identity_variance,
                    expression_variance=a.expression_variance, components=a.components,
                    variance=a.variance, method=a.method, max_iter=a.max_iter, tol=a.tol,
                    wavelet_levels=a.wavelet_levels, wavelet_basis=a.wavelet_basis)
    m.save(a.out)
    secs = time.perf_counter() - t0
    what = describe_model(m)
    console.print(f"wrote {a.out}: {what} from {db.n_identities} × {db.n_expressions} shapes "
                  f"({secs:.2f} s)")
    return 0


def run_import(a: argparse.Namespace) -> int:
    model = import_model(a.file, None if a.template == "default" else a.template,
                         units=a.units, neutral_expression=a.neutral_expression,
                         global_model=a.global_model)
    model.save(a.out)
    console.print(f"wrote {a.out}: {describe_model(model)} (imported from {a.file})")
    return 0


def run_export(a: argparse.Namespace) -> int:
    model = load_model(a.model)
    path = export_model(model, a.out, a.format, a.digits)
    console.print(f"wrote {path}: {describe_model(model)}")
    return 0


def run_evaluate(a: argparse.Namespace) -> int:
    with progress_bar() as update:
        r = write_model_evaluation(load_model(a.model), FaceDatabase.load(a.database), a.json,
                                   a.plots, model_file=str(a.model),
                                   database_file=str(a.database),
                                   specificity_samples=a.specificity_samples,
                                   curve_samples=a.curve_samples, curve_points=a.curve_points,
                                   candidates=a.candidates or None, seed=a.seed, progress=update,
                                   workers=a.workers)
    print_table(model_quality_table(r))
    console.print(f"wrote {a.json}" + (f" and {', '.join(r['plots'])}" if a.plots else ""))
    return 0


def run_show(a: argparse.Namespace) -> int:
    for p in write_variation_pictures(load_model(a.model), a.out, a.components, a.sigma):
        console.print(f"wrote {p}")
    return 0
