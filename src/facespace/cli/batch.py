"""``facespace fit-batch`` and ``facespace register``: many scans on dask.distributed."""
from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

from ..errors import FacespaceError
from ._common import console, out, progress_bar, simple, write_json


def add_parser(sub) -> None:
    b = sub.add_parser("fit-batch", help="fit a model to many scans (dask, resumable)",
                       description="Fit a multilinear model to every scan of a manifest CSV "
                       "(columns scan,landmarks and optionally id,ground_truth; paths relative "
                       "to the manifest). Finished items are skipped; each result is written "
                       "atomically; a summary table and summary.json close the run.")
    b.add_argument("model", help="model file or 'default'")
    b.add_argument("manifest")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    b.add_argument("--scheduler", help="address of an existing dask scheduler")
    b.set_defaults(func=run_fit_batch)

    r = sub.add_parser("register", help="template fitting (non-rigid ICP) of scans",
                       description="Register a scan into template topology by optimal-step "
                       "non-rigid ICP (Amberg et al. 2007), guided by landmarks. With a "
                       "manifest CSV (scan,landmarks,identity,expression,intensity) all scans "
                       "are registered (dask, resumable) into one FaceDatabase.")
    r.add_argument("scan", help="scan mesh, or a manifest .csv for a batch")
    r.add_argument("--landmarks", help="landmarks of a single scan")
    r.add_argument("--out", required=True, help="registered mesh, or database .npz (batch)")
    r.add_argument("--work", help="batch: folder for per-scan results (default: OUT.parts)")
    r.add_argument("--workers", type=int)
    r.add_argument("--scheduler")
    r.set_defaults(func=run_register)


def read_scan_manifest(path) -> list[dict]:
    path = Path(path)
    if not path.exists():
        raise FacespaceError("no such file", path)
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    if not rows or not {"scan", "landmarks"} <= set(rows[0]):
        raise FacespaceError("manifest needs columns scan,landmarks", path)
    for k, r in enumerate(rows):
        r["id"] = r.get("id") or Path(r["scan"]).stem
        for c in ("scan", "landmarks", "ground_truth"):
            if r.get(c):
                r[c] = str(path.parent / r[c])
        r["row"] = k
    ids = [r["id"] for r in rows]
    if len(set(ids)) != len(ids):
        raise FacespaceError("manifest has repeated ids", path)
    return rows


def fit_one(model_path: str, scan: str, landmarks: str, out_mesh: str, out_json: str,
            ground_truth: str | None = None) -> dict:
    """Worker task: fit, write mesh and JSON atomically (JSON last: it marks completion)."""
    from ..fitting.evaluation import error_summary, vertex_errors
    from ..fitting.static import fit_multilinear_to_scan
    from ..io import read_landmarks, read_mesh, write_mesh
    from ..models import load_model

    model = load_model(model_path)
    m = read_mesh(scan)
    lm = read_landmarks(landmarks, model.template.landmark_names)
    res = fit_multilinear_to_scan(model, m.vertices, m.triangles, lm)   # validates the scan
    write_mesh(out_mesh, res.vertices, model.template.triangles)
    rep = {"scan": scan, **res.report()}
    if ground_truth:
        rep["vertex_error_mm"] = error_summary(vertex_errors(res.vertices,
                                                             read_mesh(ground_truth).vertices))
    write_json(out_json, rep)
    return {"seconds": res.seconds, "distance_median_mm": res.distance_mm["median"],
            "vertex_error_median_mm": rep.get("vertex_error_mm", {}).get("median")}


def run_fit_batch(a: argparse.Namespace) -> int:
    from ..batch import BatchItem, run_batch
    from ..models import default_model_path

    rows = read_scan_manifest(a.manifest)
    model = str(default_model_path()) if a.model == "default" else a.model
    outdir = Path(a.out)
    outdir.mkdir(parents=True, exist_ok=True)
    items = [BatchItem(r["id"], str(outdir / f"{r['id']}.json"),
                       dict(model_path=model, scan=r["scan"], landmarks=r["landmarks"],
                            out_mesh=str(outdir / f"{r['id']}.ply"),
                            out_json=str(outdir / f"{r['id']}.json"),
                            ground_truth=r.get("ground_truth") or None)) for r in rows]
    with progress_bar() as update:
        recs = run_batch(fit_one, items, a.workers, a.scheduler, simple(update, "fitting scans"))
    _summarise(recs, outdir, "fit-batch")
    _error_maps(rows, outdir)
    return 0 if all(r["ok"] for r in recs) else 1


def _error_maps(rows, outdir: Path) -> None:
    """With ground truth: per-vertex median error over all fits (heatmap) and cumulative curve."""
    from ..data.kit import default_template
    from ..fitting.evaluation import vertex_errors
    from ..io import read_mesh
    from ..viz.plots import plot_cumulative_errors
    from ..viz.render import render_mesh

    errs = []
    for r in rows:
        fit = outdir / f"{r['id']}.ply"
        if r.get("ground_truth") and fit.exists():
            gt = read_mesh(r["ground_truth"]).vertices
            errs.append(vertex_errors(read_mesh(fit).vertices, gt))
    if not errs:
        return
    e = np.stack(errs)
    tpl = default_template()
    med = np.median(e, axis=0)
    render_mesh(outdir / "median_error_heatmap.png", tpl.vertices, tpl.triangles, values=med,
                title=f"per-vertex median error over {len(e)} fits",
                colorbar_label="vertex error [mm]", vmin=0.0, vmax=max(2.0, float(med.max())))
    plot_cumulative_errors({"vertex error (all fits)": e.ravel()},
                           outdir / "cumulative_errors.png")
    console.print(f"wrote {outdir / 'median_error_heatmap.png'} and "
                  f"{outdir / 'cumulative_errors.png'}")


def _summarise(recs, outdir: Path, title: str) -> None:
    from rich.table import Table

    recs = sorted(recs, key=lambda r: r["key"])
    t = Table(title=f"{title}: {len(recs)} items")
    for c in ("item", "status", "seconds", "notes"):
        t.add_column(c)
    for r in recs:
        status = "skipped" if r.get("skipped") else "ok" if r["ok"] else "FAILED"
        note = r.get("error", "")
        if r.get("result"):
            note = ", ".join(f"{k} {v:.3f}" for k, v in r["result"].items()
                             if isinstance(v, float))
        t.add_row(r["key"], status, f"{r['seconds']:.2f}", note)
    out.print(t)
    secs = [r["seconds"] for r in recs if r["ok"] and not r.get("skipped")]
    write_json(outdir / "summary.json", {
        "items": len(recs), "ok": sum(r["ok"] for r in recs),
        "failed": sum(not r["ok"] for r in recs),
        "skipped": sum(bool(r.get("skipped")) for r in recs),
        "median_seconds": float(np.median(secs)) if secs else None, "records": recs})


def register_one(scan: str, landmarks: str, out_mesh: str) -> dict:
    """Worker task: template fitting of one scan, written atomically."""
    from ..data.kit import default_template
    from ..fitting.template_fit import fit_template_to_scan
    from ..io import read_landmarks, read_mesh, write_mesh

    tpl = default_template()
    m = read_mesh(scan)
    lm = read_landmarks(landmarks, tpl.landmark_names)
    res = fit_template_to_scan(tpl, m.vertices, m.triangles, lm)
    write_mesh(out_mesh, res.vertices, tpl.triangles)
    return {"seconds": res.seconds, "distance_median_mm": res.distance_mm["median"],
            "valid_fraction": res.valid_fraction}


def run_register(a: argparse.Namespace) -> int:
    if not a.scan.lower().endswith(".csv"):
        if not a.landmarks:
            raise FacespaceError("register needs --landmarks for a single scan")
        r = register_one(a.scan, a.landmarks, a.out)
        console.print(f"wrote {a.out}: registered in {r['seconds']:.1f} s, scan distance "
                      f"median {r['distance_median_mm']:.2f} mm")
        return 0
    from ..batch import BatchItem, run_batch
    from ..data.database import FaceDatabase
    from ..data.kit import default_template
    from ..io import read_mesh

    rows = read_scan_manifest(a.scan)
    for r in rows:
        if not r.get("identity") or not r.get("expression"):
            raise FacespaceError("a registration manifest needs identity and expression "
                                 "columns", a.scan)
    work = Path(a.work or f"{a.out}.parts")
    work.mkdir(parents=True, exist_ok=True)
    items = [BatchItem(r["id"], str(work / f"{r['id']}.ply"),
                       dict(scan=r["scan"], landmarks=r["landmarks"],
                            out_mesh=str(work / f"{r['id']}.ply"))) for r in rows]
    with progress_bar() as update:
        recs = run_batch(register_one, items, a.workers, a.scheduler,
                         simple(update, "registering scans"))
    _summarise(recs, work, "register")
    tpl = default_template()
    ids, exps = [], []
    for r in rows:
        e = (r["expression"], int(r.get("intensity") or 0))
        if r["identity"] not in ids:
            ids.append(r["identity"])
        if e not in exps:
            exps.append(e)
    shapes = np.full((len(ids), len(exps), tpl.n_vertices, 3), np.nan, np.float32)
    present = np.zeros((len(ids), len(exps)), bool)
    for r in rows:
        p = work / f"{r['id']}.ply"
        if p.exists():
            i = ids.index(r["identity"])
            j = exps.index((r["expression"], int(r.get("intensity") or 0)))
            shapes[i, j] = read_mesh(p).vertices
            present[i, j] = True
    FaceDatabase(shapes, present, ids, [e[0] for e in exps], [e[1] for e in exps], tpl).save(a.out)
    console.print(f"wrote {a.out}: {int(present.sum())} registered shapes")
    return 0 if all(r["ok"] for r in recs) else 1
