"""Batches of fits and registrations on dask.distributed, resumable: :func:`fit_batch`,
:func:`register_batch` (sequences) and :func:`register_scans` (template fitting into a
database).

Every item writes its results atomically, its JSON last; an item whose JSON exists is skipped,
so an interrupted batch continues where it stopped (byte-identical results). Workers load a
model file once per process.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.database import FaceDatabase
from ..data.kit import default_template
from ..errors import FacespaceError, excerpt
from ..evaluation.sequences import evaluate_registration
from ..fitting.engine import fit, fit_options, register_template
from ..fitting.evaluation import error_summary, vertex_errors
from ..fitting.registration import register_sequence, sequence_options
from ..fitting.sequence import VARIANTS
from ..io.atomic import write_json
from ..io.collections import read_scan_manifest, read_sequence_manifest
from ..io.meshes import read_mesh, write_mesh
from ..io.validate import contained
from ..models import default_model_path, load_model
from .runner import BatchItem, run_batch

_MODELS: dict[tuple[str, float], Any] = {}


def _model(path: str):
    """A model file loaded once per worker process (models are immutable values)."""
    key = (str(path), os.path.getmtime(path))
    if key not in _MODELS:
        _MODELS.clear()
        _MODELS[key] = load_model(path)
    return _MODELS[key]


def _model_file(model: str | os.PathLike) -> str:
    return str(default_model_path()) if str(model) == "default" else str(model)


def fit_one(model_path: str, scan: str, landmarks: str, out_mesh: str, out_json: str,
            ground_truth: str | None = None, preset: str = "default",
            options: dict | None = None) -> dict:
    """Worker task: fit one scan, write its mesh and JSON atomically (JSON last)."""
    model = _model(model_path)
    res = fit(model, scan, landmarks, preset=preset, **(options or {}))
    write_mesh(out_mesh, res.vertices, model.template.triangles)
    rep = res.to_json(model_path, scan)
    if ground_truth:
        rep["vertex_error_mm"] = error_summary(vertex_errors(res.vertices,
                                                             read_mesh(ground_truth).vertices))
    write_json(out_json, rep)
    return {"seconds": res.seconds, "distance_median_mm": res.distance_mm["median"],
            "vertex_error_median_mm": rep.get("vertex_error_mm", {}).get("median")}


def summarise_records(records: list[dict]) -> dict:
    """``summary.json`` of a batch: counts, median seconds of the items run, the records."""
    recs = sorted(records, key=lambda r: r["key"])
    secs = [r["seconds"] for r in recs if r["ok"] and not r.get("skipped")]
    return {"items": len(recs), "ok": sum(r["ok"] for r in recs),
            "failed": sum(not r["ok"] for r in recs),
            "skipped": sum(bool(r.get("skipped")) for r in recs),
            "median_seconds": float(np.median(secs)) if secs else None, "records": recs}


def fit_batch(model: str | os.PathLike, manifest: str | os.PathLike, out: str | os.PathLike,
              *, workers: int | None = None, scheduler: str | None = None,
              preset: str = "default", progress: Callable[[int, int], None] | None = None,
              **options) -> dict:
    r"""Fit a model to every scan of a manifest on dask.distributed (resumable).

    Parameters
    ----------
    model : path or "default"
        A model file of any kind that :func:`facespace.fit` takes.
    manifest : path
        CSV with columns ``scan,landmarks`` and optionally ``id,ground_truth`` (paths relative
        to the manifest).
    out : path
        Output folder: ``<id>.ply`` (the fit), ``<id>.json`` (its report, written last) and
        ``summary.json``.
    workers : int, optional
        Local worker processes (default: one per core); or ``scheduler``, the address of a
        running dask scheduler.
    preset : {"default", "thesis"}
    progress : callable(done, total), optional
    **options
        Options of :func:`facespace.fit` for every scan (checked before the batch starts).

    Returns
    -------
    dict
        ``summary.json``'s content plus ``median_vertex_error`` ((n,) per-vertex median error
        over the fits with ground truth, mm, or None), ``vertex_errors`` and the template's
        ``triangles`` and ``template_vertices`` (for pictures).

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> s = fs.simulate_scan(db, identity=1, expression="surprise", seed=2)
    >>> _ = fs.write_mesh(os.path.join(d, "s.ply"), s.vertices, s.triangles)
    >>> _ = fs.write_landmarks(os.path.join(d, "s.lmk.txt"), s.landmarks)
    >>> _ = open(os.path.join(d, "m.csv"), "w").write("scan,landmarks\ns.ply,s.lmk.txt\n")
    >>> r = fs.fit_batch("default", os.path.join(d, "m.csv"), os.path.join(d, "out"),
    ...                  workers=1)
    >>> r["ok"], os.path.exists(os.path.join(d, "out", "s.json"))
    (1, True)
    """
    path = _model_file(model)
    m = load_model(path)
    fit_options(m, preset, **options)                       # unknown options fail here
    rows = read_scan_manifest(manifest)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    for r in rows:
        contained(outdir, outdir / f"{r['id']}.ply", manifest)
    items = [BatchItem(r["id"], str(outdir / f"{r['id']}.json"),
                       dict(model_path=path, scan=r["scan"], landmarks=r["landmarks"],
                            out_mesh=str(outdir / f"{r['id']}.ply"),
                            out_json=str(outdir / f"{r['id']}.json"),
                            ground_truth=r.get("ground_truth") or None, preset=preset,
                            options=options)) for r in rows]
    recs = run_batch(fit_one, items, workers, scheduler, progress)
    summary = summarise_records(recs)
    write_json(outdir / "summary.json", summary)
    errs = []
    for r in rows:
        f = outdir / f"{r['id']}.ply"
        if r.get("ground_truth") and f.exists():
            errs.append(vertex_errors(read_mesh(f).vertices, read_mesh(r["ground_truth"]).vertices))
    summary["median_vertex_error"] = np.median(np.stack(errs), axis=0) if errs else None
    summary["vertex_errors"] = np.concatenate(errs) if errs else None
    summary["triangles"] = m.template.triangles
    summary["template_vertices"] = m.template.vertices
    return summary


def sequence_ground_truth_errors(out_dir: str | os.PathLike, seq_dir: str | os.PathLike) -> dict:
    """Median vertex error and success of a registration whose sequence has ground truth
    (empty where it has none)."""
    if not (Path(seq_dir) / "sequence.json").exists():
        return {}
    try:
        ev = evaluate_registration(out_dir, seq_dir)
    except FacespaceError:
        return {}
    return {"vertex_error_median_mm": ev["vertex_error_mm"]["median"],
            "registered": float(ev["registered"])}


def register_one(model_path: str, seq_dir: str, out_dir: str, landmarks_dir: str | None,
                 preset: str = "default", options: dict | None = None) -> dict:
    """Worker task: register one sequence folder, write its registration folder (JSON last)."""
    model = _model(model_path)
    reg = register_sequence(model, seq_dir, landmarks_dir, preset=preset,
                            model_name=model_path, **(options or {}))
    reg.write(out_dir, model.template.triangles)
    return {"seconds": reg.seconds, "distance_median_mm": reg.distance_median_mm,
            **sequence_ground_truth_errors(out_dir, seq_dir)}


def register_batch(model: str | os.PathLike, manifest: str | os.PathLike,
                   out: str | os.PathLike, *, variants: tuple[str, ...] = ("combined",),
                   workers: int | None = None, scheduler: str | None = None,
                   preset: str = "default", progress: Callable[[int, int], None] | None = None,
                   **options) -> dict:
    r"""Register every sequence of a manifest on dask.distributed (resumable).

    Parameters
    ----------
    model : path or "default"
        A multilinear or multilinear wavelet model file.
    manifest : path
        CSV with column ``sequence`` and optionally ``landmarks`` (default: the sequence's
        ``simulated_landmarks/``) and ``id`` (paths relative to the manifest).
    out : path
        One registration folder per item (``<id>/`` or, with several variants,
        ``<id>/<variant>/``) and ``summary.json``.
    variants : tuple of str
        Table 4.3 variants to run for every sequence (global models only).
    workers, scheduler, preset, progress
        As :func:`fit_batch`.
    **options
        Options of :func:`facespace.register_sequence` for every sequence (checked first).

    Returns
    -------
    dict
        ``summary.json``'s content: ``items``, ``variants`` (per variant: sequences, ok,
        registered) and ``records`` (each with ``result``: seconds, distances and, where ground
        truth is known, ``vertex_error_median_mm`` and ``registered``).

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> _ = fs.simulate_sequence(db, 1, "surprise", frames=4, seed=3).write(
    ...     os.path.join(d, "seq"))
    >>> _ = open(os.path.join(d, "m.csv"), "w").write("sequence\nseq\n")
    >>> r = fs.register_batch("default", os.path.join(d, "m.csv"), os.path.join(d, "out"),
    ...                       workers=1, coarse_iterations=1, fine_iterations=1)
    >>> r["variants"]["combined"]["ok"]
    1
    """
    path = _model_file(model)
    m = load_model(path)
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise FacespaceError(f"unknown variant {bad[0]!r} (known: {', '.join(VARIANTS)})")
    wavelet = getattr(m, "kind", "") == "wavelet-multilinear"
    if wavelet and (len(variants) > 1 or variants[0] != "combined"):
        raise FacespaceError("variants are those of the global model's registration (Table "
                             "4.3); a wavelet model has none")
    sequence_options(m, preset, **options)                  # unknown options fail here
    rows = read_sequence_manifest(manifest)
    outdir = Path(out)
    outdir.mkdir(parents=True, exist_ok=True)
    items = []
    for r in rows:
        lm = r.get("landmarks") or None      # None: register_sequence's simulated_landmarks/
        for v in variants:
            d = outdir / r["id"] / v if len(variants) > 1 else outdir / r["id"]
            contained(outdir, d, manifest)
            opts = dict(options) if wavelet else {**options, "variant": v}
            items.append(BatchItem(f"{r['id']}/{v}", str(d / "registration.json"),
                                   dict(model_path=path, seq_dir=r["sequence"], out_dir=str(d),
                                        landmarks_dir=lm, preset=preset, options=opts)))
    recs = run_batch(register_one, items, workers, scheduler, progress)
    recs = sorted(recs, key=lambda r: r["key"])
    by_key = {it.key: it for it in items}
    per_variant: dict[str, dict] = {}
    for r in recs:
        v = r["key"].rsplit("/", 1)[1]
        if r.get("skipped"):
            kw = by_key[r["key"]].kwargs
            r["result"] = sequence_ground_truth_errors(kw["out_dir"], kw["seq_dir"])
        res = r.get("result") or {}
        pv = per_variant.setdefault(v, {"sequences": 0, "ok": 0, "registered": 0})
        pv["sequences"] += 1
        pv["ok"] += int(r["ok"])
        pv["registered"] += int(res.get("registered", 0) or 0)
    summary = {"items": len(recs), "preset": preset, "variants": per_variant, "records": recs}
    write_json(outdir / "summary.json", summary)
    return summary


def register_scan(scan: str, landmarks: str, out_mesh: str, options: dict | None = None) -> dict:
    """Worker task: template fitting (NICP) of one scan, written atomically."""
    tpl = default_template()
    res = register_template(tpl, scan, landmarks, **(options or {}))
    write_mesh(out_mesh, res.vertices, tpl.triangles)
    return {"seconds": res.seconds, "distance_median_mm": res.distance_mm["median"],
            "valid_fraction": res.valid_fraction}


def register_scans(manifest: str | os.PathLike, out: str | os.PathLike, *,
                   work: str | os.PathLike | None = None, workers: int | None = None,
                   scheduler: str | None = None,
                   progress: Callable[[int, int], None] | None = None, **options) -> dict:
    """Template fitting of every scan of a manifest into one registered database (resumable).

    Parameters
    ----------
    manifest : path
        CSV with columns ``scan,landmarks,identity,expression`` and optionally ``intensity``,
        ``id``.
    out : path
        The database ``.npz`` (shapes that failed are missing).
    work : path, optional
        Folder for the per-scan meshes (default ``OUT.parts``).
    **options
        Options of :func:`facespace.register` (NICP).

    Returns
    -------
    dict
        ``summary`` (as :func:`fit_batch`'s) and ``present`` (shapes registered).
    """
    rows = read_scan_manifest(manifest)
    for r in rows:
        if not r.get("identity") or not r.get("expression"):
            raise FacespaceError("a registration manifest needs identity and expression "
                                 "columns", manifest)
        try:
            r["intensity"] = int(r.get("intensity") or 0)
        except ValueError:
            raise FacespaceError(f"row {r['row'] + 2}: intensity {excerpt(r['intensity'])} is "
                                 "not an integer", manifest) from None
        if not 0 <= r["intensity"] <= 1000:
            raise FacespaceError(f"row {r['row'] + 2}: intensity {r['intensity']} out of "
                                 "range", manifest)
    wdir = Path(work or f"{out}.parts")
    wdir.mkdir(parents=True, exist_ok=True)
    for r in rows:
        contained(wdir, wdir / f"{r['id']}.ply", manifest)
    items = [BatchItem(r["id"], str(wdir / f"{r['id']}.ply"),
                       dict(scan=r["scan"], landmarks=r["landmarks"],
                            out_mesh=str(wdir / f"{r['id']}.ply"), options=options))
             for r in rows]
    recs = run_batch(register_scan, items, workers, scheduler, progress)
    summary = summarise_records(recs)
    write_json(wdir / "summary.json", summary)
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
        p = wdir / f"{r['id']}.ply"
        if p.exists():
            i = ids.index(r["identity"])
            j = exps.index((r["expression"], int(r.get("intensity") or 0)))
            shapes[i, j] = read_mesh(p).vertices
            present[i, j] = True
    FaceDatabase(shapes, present, ids, [e[0] for e in exps], [e[1] for e in exps],
                 tpl).save(out)
    return {"summary": summary, "present": int(present.sum()), "work": str(wdir)}


__all__ = ["fit_batch", "fit_one", "register_batch", "register_one", "register_scan",
           "register_scans", "sequence_ground_truth_errors", "summarise_records"]
