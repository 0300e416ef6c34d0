"""``facespace evaluate-models``: localised versus global models on noisy, asymmetric and
occluded scans (thesis §5.3)."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..evaluation.comparison import compare_models
from ..evaluation.models import (
    CHARACTERISTIC,
    region_union,
    _nanmedian,
)
from ..models import load_model
from ..viz.plots import plot_cumulative_errors
from ..viz.render import Panel, render_panels
from ._common import console, write_json


def add_parser(sub) -> None:
    p = sub.add_parser(
        "evaluate-models", help="compare wavelet and global models on hard scans (thesis §5.3)",
        description="Fit the multilinear wavelet model (w_R = 0 and 100), the global "
        "multilinear model and local multiple PCA to simulated scans of unseen people with "
        "noise, holes and fine detail, one-sided expressions, and four occlusions; write "
        "per-vertex median error maps (Fig. 5.5), cumulative errors in the characteristic "
        "regions (Fig. 5.6) and in the non-occluded regions (Fig. 5.8) as PNGs, and a JSON table. "
        "Finished conditions are kept in --out, so an interrupted run resumes.")
    p.add_argument("--database", required=True, help="registered training database (.npz)")
    p.add_argument("--mwm", help="multilinear wavelet model file (default: built from "
                   "--database; its embedded global model is the GMM)")
    p.add_argument("--lmpca", help="local multiple PCA model file (default: built)")
    p.add_argument("--test-database", help="database of unseen people (default: synthesised, "
                   "with one-sided expressions for the asymmetric condition)")
    p.add_argument("--test-identities", type=int, default=10)
    p.add_argument("--test-seed", type=int, default=777)
    p.add_argument("--scans", type=int, default=20, help="scans per condition (default 20)")
    p.add_argument("--conditions", nargs="+", default=None,
                   help="subset of: noisy asymmetric hand-mouth hand-eye glasses hair")
    p.add_argument("--preset", default="3dmd")
    p.add_argument("--detail-mm", type=float, default=0.3,
                   help="RMS of the fine skin detail on the test faces (default 0.3 mm)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--out", required=True, help="folder for the PNGs")
    p.add_argument("--json", required=True)
    p.set_defaults(func=run_evaluate_models, incremental=True)


def _settings(a: argparse.Namespace) -> str:
    return (f"{a.database}|{a.mwm}|{a.lmpca}|{a.test_database}|{a.test_identities}|"
            f"{a.test_seed}|{a.preset}|{a.detail_mm}")


def run_evaluate_models(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    report, errors = compare_models(
        db, mwm=load_model(a.mwm, kinds=("wavelet-multilinear",)) if a.mwm else None,
        lmpca=load_model(a.lmpca, kinds=("wavelet-linear",)) if a.lmpca else None,
        test_database=FaceDatabase.load(a.test_database) if a.test_database else None,
        test_identities=a.test_identities, test_seed=a.test_seed, scans=a.scans,
        conditions=a.conditions, preset=a.preset, detail_mm=a.detail_mm, workers=a.workers,
        checkpoints=out, settings=_settings(a), log=console.print)
    report = {"database": str(a.database), **report, "plots": []}
    tpl = db.template
    char = region_union(tpl, CHARACTERISTIC)
    if char is None:
        char = np.ones(tpl.n_vertices, bool)
    for cond, errs in errors.items():
        # per-vertex median maps (Fig. 5.5) and cumulative errors (Figs. 5.6, 5.8)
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
    write_json(a.json, report)
    console.print(f"wrote {a.json} and {len(report['plots'])} plots in {out} "
                  f"({report['seconds']:.0f} s)")
    return 0
