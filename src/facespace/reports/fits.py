"""Fits evaluated against ground truth, written with pictures (what ``facespace evaluate-fit``
and ``facespace evaluate-models`` write; thesis §4.2.3, §5.3)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..data.kit import default_template
from ..evaluation.comparison import compare_models
from ..evaluation.fits import evaluate_fit, read_fit_report_options
from ..evaluation.models import CHARACTERISTIC, _nanmedian, region_union
from ..io import read_mesh
from ..io.atomic import write_json
from ..viz.plots import plot_cumulative_errors, plot_fit_evaluation
from ..viz.render import Panel, render_panels


def write_fit_evaluation(fit, ground_truth: str | os.PathLike, json_path: str | os.PathLike,
                         *, scan=None, model=None, fit_json: str | os.PathLike | None = None,
                         preset: str = "default",
                         plots: str | os.PathLike | None = None) -> dict:
    """:func:`~facespace.evaluation.fits.evaluate_fit` written: the report as JSON and its
    pictures (cumulative errors and error heatmaps, :func:`facespace.viz.plots.
    plot_fit_evaluation`) in ``plots`` (default: beside the JSON, named after it).

    Parameters
    ----------
    fit : path, Mesh or FitResult
        The fitted face in template topology (mm).
    ground_truth : path
        The true face (a mesh file in the same topology and frame).
    scan, model, preset
        As :func:`~facespace.evaluation.fits.evaluate_fit` (``model`` adds the oracles).
    fit_json : path, optional
        The fit's own report (``facespace fit --json``): its options bound the box oracle.

    Returns
    -------
    dict
        The report written, with ``plots``.
    """
    gt = read_mesh(ground_truth)
    options = read_fit_report_options(fit_json) if fit_json else None
    report, curves = evaluate_fit(fit, ground_truth, scan=scan, model=model, return_errors=True,
                                  fit_options=options, preset=preset)
    tpl = model.template if model is not None else default_template()
    tri = gt.triangles if gt.triangles is not None and len(gt.triangles) else tpl.triangles
    report["plots"] = [str(p) for p in plot_fit_evaluation(
        curves, gt.vertices, tri, tpl.vertices, plots or Path(json_path).parent,
        Path(json_path).stem)]
    write_json(json_path, report)
    return report


def write_model_comparison(db: FaceDatabase, out: str | os.PathLike,
                           json_path: str | os.PathLike, *, database_file: str | None = None,
                           **options) -> dict:
    """:func:`~facespace.evaluation.comparison.compare_models` (thesis §5.3) written: per
    condition the per-vertex median error maps of the models (Fig. 5.5) and their cumulative
    errors — in the characteristic regions for the noisy and asymmetric scans (Fig. 5.6),
    everywhere else (Fig. 5.8) — as PNGs in ``out`` (which also keeps the finished conditions,
    so an interrupted run resumes), and the report as JSON.

    Parameters
    ----------
    db : FaceDatabase
        Registered training database.
    out : path
        Folder of the pictures and checkpoints.
    json_path : path
    database_file : str, optional
        Recorded as the report's ``database``.
    **options
        Passed to :func:`~facespace.evaluation.comparison.compare_models` (models, test
        database, scans, conditions, preset, workers, ``settings``, ``log`` …).

    Returns
    -------
    dict
        The report written, with ``database`` and ``plots``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    report, errors = compare_models(db, checkpoints=out, **options)
    report = {"database": database_file, **report, "plots": []}
    tpl = db.template
    char = region_union(tpl, CHARACTERISTIC)
    if char is None:
        char = np.ones(tpl.n_vertices, bool)
    for cond, errs in errors.items():
        panels = [Panel(tpl.vertices, tpl.triangles, np.nan_to_num(
            _nanmedian(np.stack([e[m]["surface"] for e in errs])), nan=0.0), m)
            for m in report["models"]]
        report["plots"].append(str(render_panels(
            panels, out / f"{cond}_median_error.png", vmin=0.0, vmax=2.0,
            colorbar_label="median surface error [mm]", title=f"{cond}: median error per vertex")))
        region = char if cond in ("noisy", "asymmetric") else np.ones(tpl.n_vertices, bool)
        curves = {m: np.concatenate([e[m]["surface"][region] for e in errs])
                  for m in report["models"]}
        report["plots"].append(str(plot_cumulative_errors(
            {m: c[np.isfinite(c)] for m, c in curves.items()}, out / f"{cond}_cumulative.png",
            max_mm=3.0)))
    write_json(json_path, report)
    return report


__all__ = ["write_fit_evaluation", "write_model_comparison"]
