"""``facespace db ...``: registered databases <-> mesh files."""
from __future__ import annotations

import argparse

from ..data.database import FaceDatabase
from ..data.exchange import export_database, import_database
from ..groupwise.landmark_drift import DriftCorrectionOptions
from ..reports.groupwise import write_drift_correction
from ..reports.summaries import drift_correction_line
from ._common import console, given, option_flags, out, progress_bar, simple

#: The ``db correct-drift`` flags: fields of :class:`DriftCorrectionOptions`.
DRIFT_FLAGS = {"kernel_mm": "correlation length of the drift, mm",
               "drift_sd_mm": "prior sd of the drift, mm",
               "covariance": "annotation noise in the tangent plane: isotropic, or the "
                             "documented anisotropic one",
               "annotation_sd_mm": "isotropic annotation sd, mm",
               "max_offset_mm": "landmarks farther off the registration are ignored, mm"}


def add_parser(sub) -> None:
    p = sub.add_parser("db", help="import, export and inspect registered databases")
    s = p.add_subparsers(dest="db_command", required=True, metavar="COMMAND")
    imp = s.add_parser("import", help="meshes -> database",
                       description="Read registered meshes (a folder with manifest.csv, "
                       "FileCollection.txt or Id_<i>_Exp<j> meshes; or a manifest .csv; or a "
                       "file collection .txt) into one database file.")
    imp.add_argument("source")
    imp.add_argument("--out", required=True, help="output database (.npz)")
    imp.add_argument("--template", help="topology of the meshes: 'first' (built from the first "
                     "listed mesh), a mesh, or a template / model / database file (default: "
                     "the embedded kit's template). With 'first', the author's template files "
                     "next to the listing (LmksAll_Indices.txt or landmarks.txt, "
                     "TextureCoordinates.txt, OuterBoundaryIndices.txt, InnerBoundaryIndices.txt) "
                     "give its landmarks, UVs and boundary loops")
    imp.add_argument("--template-landmarks",
                     help="landmarks of a template built from a mesh ('first' or a mesh): "
                     "'name index' lines or a landmark file (snapped to the nearest vertex)")
    imp.set_defaults(func=run_import)
    exp = s.add_parser("export", help="database -> meshes + manifest.csv",
                       description="Write every shape as Id_<i>_Exp<j>.<format> with a "
                       "manifest.csv (identity,expression,intensity,path) and the author's "
                       "FileCollection.txt.")
    exp.add_argument("database")
    exp.add_argument("--out", required=True, help="output folder")
    exp.add_argument("--format", default="off", choices=["off", "obj", "ply"])
    exp.set_defaults(func=run_export)
    cor = s.add_parser("correct-drift", help="remove registration drift at annotated landmarks",
                       description="Slide the drift that template fitting left in each "
                       "registered face out of it, as its annotated landmarks reveal it "
                       "(Gaussian-process interpolation of the tangential offsets; surfaces "
                       "unchanged). LANDMARKS lists one landmark file per face like a mesh "
                       "manifest: manifest.csv (identity,expression,intensity,path) or the "
                       "author's FileCollection.txt; files give template landmark names in mm.")
    cor.add_argument("database")
    cor.add_argument("--landmarks", required=True,
                     help="manifest of the faces' landmark files (or a folder holding one)")
    cor.add_argument("--out", required=True, help="output database (.npz)")
    cor.add_argument("--json", help="report: landmarks used, how far vertices moved, and the "
                     "correspondence error before/after where the database knows it")
    cor.add_argument("--plots", help="folder for PNGs: mean move per vertex (and the "
                     "correspondence error before/after)")
    option_flags(cor, DriftCorrectionOptions, DRIFT_FLAGS,
                 choices={"covariance": ("isotropic", "annotation")})
    cor.set_defaults(func=run_correct_drift)
    info = s.add_parser("info", help="print what a database holds")
    info.add_argument("database")
    info.set_defaults(func=run_info)


def run_import(a: argparse.Namespace) -> int:
    with progress_bar() as update:
        db = import_database(a.source, a.template, progress=simple(update, "reading meshes"),
                             template_landmarks=a.template_landmarks)
    db.save(a.out)
    miss = int((~db.present).sum())
    console.print(f"wrote {a.out}: {db.n_identities} identities × {db.n_expressions} "
                  f"expressions" + (f", {miss} missing" if miss else "")
                  + f"; template {db.n_vertices} vertices, {len(db.template.landmarks)} "
                  "landmarks")
    return 0


def run_export(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    with progress_bar() as update:
        manifest = export_database(db, a.out, a.format, progress=simple(update, "writing meshes"))
    console.print(f"wrote {int(db.present.sum())} meshes and {manifest}")
    return 0


def run_correct_drift(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    opt = DriftCorrectionOptions(**given(a, DRIFT_FLAGS))
    with progress_bar() as update:
        _, rep = write_drift_correction(db, a.landmarks, a.out, opt, json_path=a.json,
                                        plots=a.plots, source=a.database,
                                        progress=simple(update, "correcting the drift"))
    console.print(drift_correction_line(rep))
    return 0


def run_info(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    out.print(f"{a.database}: {db.n_identities} identities × {db.n_expressions} expressions × "
              f"{db.n_vertices} vertices, {int(db.present.sum())} present")
    out.print("expressions: " + ", ".join(db.expression_labels))
    if db.ground_truth:
        out.print("ground truth: " + ", ".join(sorted(db.ground_truth)))
    return 0
