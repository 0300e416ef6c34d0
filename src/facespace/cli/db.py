"""``facespace db ...``: registered databases <-> mesh files."""
from __future__ import annotations

import argparse

from ..data.database import FaceDatabase
from ..data.exchange import export_database, import_database
from ._common import console, out, progress_bar, simple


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


def run_info(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    out.print(f"{a.database}: {db.n_identities} identities × {db.n_expressions} expressions × "
              f"{db.n_vertices} vertices, {int(db.present.sum())} present")
    out.print("expressions: " + ", ".join(db.expression_labels))
    if db.ground_truth:
        out.print("ground truth: " + ", ".join(sorted(db.ground_truth)))
    return 0
