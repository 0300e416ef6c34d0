"""``facespace evaluate-models``: localised versus global models on noisy, asymmetric and
occluded scans (thesis §5.3)."""
from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..evaluation.models import (
    ASYMMETRIC,
    CHARACTERISTIC,
    CONDITIONS,
    _nanmedian,
    fit_models,
    make_test_scans,
    scan_errors,
    summarise,
)
from ..fitting.wavelet import WaveletFitOptions
from ..io.atomic import save_npz
from ..models import load_model
from ..models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from ..synth import synthesize_population
from ..synth.recipes import PROTOTYPICAL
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
    p.set_defaults(func=run_evaluate_models)


_MODELS: dict = {}


def _fit_one(scan):
    return scan_errors(scan, fit_models(_MODELS, scan), _MODELS["GMM"][0].template.triangles)


def _save_checkpoint(path: Path, errors: list[dict], a: argparse.Namespace) -> None:
    """Per-condition results, so that an interrupted run resumes after the last condition."""
    arrays = {}
    for k, e in enumerate(errors):
        for m, r in e.items():
            for what in ("surface", "vertex", "seconds"):
                arrays[f"{k}|{m}|{what}"] = np.asarray(r[what])
    save_npz(path, compress=True, settings=np.array(_settings(a)), **arrays)


def _settings(a: argparse.Namespace) -> str:
    return (f"{a.database}|{a.mwm}|{a.lmpca}|{a.test_database}|{a.test_identities}|"
            f"{a.test_seed}|{a.preset}|{a.detail_mm}")


def _load_checkpoint(path: Path, models: list[str], count: int, settings: str
                     ) -> list[dict] | None:
    """The saved results of a condition if they were made with the same settings."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError):
        return None
    if str(data.get("settings", "")) != settings:
        return None
    errors = [{} for _ in range(count)]
    try:
        for k in range(count):
            for m in models:
                errors[k][m] = {w: data[f"{k}|{m}|{w}"] for w in ("surface", "vertex")}
                errors[k][m]["seconds"] = float(data[f"{k}|{m}|seconds"])
    except KeyError:
        return None
    return errors


def run_evaluate_models(a: argparse.Namespace) -> int:
    conditions = a.conditions or list(CONDITIONS)
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        raise FacespaceError(f"unknown condition(s) {', '.join(bad)} (known: "
                             f"{', '.join(CONDITIONS)})")
    t0 = time.perf_counter()
    db = FaceDatabase.load(a.database)
    mwm = load_model(a.mwm, kinds=("wavelet-multilinear",)) if a.mwm else \
        MultilinearWaveletModel.from_database(db)
    if mwm.global_model is None:
        raise FacespaceError("needs a multilinear wavelet model with an embedded global model",
                             a.mwm)
    lmpca = load_model(a.lmpca) if a.lmpca else LinearWaveletModel.from_database(
        db, per_expression=True)
    console.print(f"models ready ({time.perf_counter() - t0:.0f} s)")
    if a.test_database:
        test_db = FaceDatabase.load(a.test_database)
    else:
        test_db = synthesize_population(a.test_identities, 1, seed=a.test_seed,
                                        expressions=PROTOTYPICAL + ASYMMETRIC)
    _MODELS.clear()        # every wavelet model with the default (facespace) initialisation
    _MODELS.update({
        "LMPCA": (lmpca, "lmpca", WaveletFitOptions(regularization_weight=0.0)),
        "GMM": (mwm.global_model, "global", None),
        "MWM w_R=0": (mwm, "wavelet", WaveletFitOptions(regularization_weight=0.0)),
        "MWM w_R=100": (mwm, "wavelet", WaveletFitOptions(regularization_weight=100.0)),
    })
    out = Path(a.out)
    tpl = mwm.template
    report = {"database": str(a.database), "test_identities": test_db.n_identities,
              "scans_per_condition": a.scans, "preset": a.preset, "detail_mm": a.detail_mm,
              "models": list(_MODELS), "characteristic_regions": list(CHARACTERISTIC),
              "conditions": {}, "plots": []}
    for ci, cond in enumerate(conditions):
        ckpt = out / f".{cond}_errors.npz"
        errors = _load_checkpoint(ckpt, list(_MODELS), a.scans, _settings(a))
        if errors is None:
            scans = make_test_scans(test_db, cond, a.scans, seed=a.test_seed + 10 * ci,
                                    preset=a.preset, detail_mm=a.detail_mm)
            if a.workers > 1:
                with ProcessPoolExecutor(a.workers, mp_context=get_context("fork")) as ex:
                    errors = list(ex.map(_fit_one, scans))
            else:
                errors = [_fit_one(s) for s in scans]
            _save_checkpoint(ckpt, errors, a)
        else:
            console.print(f"{cond}: reusing the finished fits in {out}")
        table = summarise(errors, tpl)
        report["conditions"][cond] = table
        console.print(f"{cond}: " + ", ".join(
            f"{m} {100 * t['surface_error_mm']['fraction_below_1mm']:.0f} %"
            for m, t in table.items()) + " of vertices < 1 mm")
        # per-vertex median maps (Fig. 5.5) and cumulative errors (Figs. 5.6, 5.8)
        panels = []
        for m in _MODELS:
            s = np.stack([e[m]["surface"] for e in errors])
            med = _nanmedian(s)
            panels.append(Panel(tpl.vertices, tpl.triangles, np.nan_to_num(med, nan=0.0), m))
        report["plots"].append(str(render_panels(
            panels, out / f"{cond}_median_error.png", vmin=0.0, vmax=2.0,
            colorbar_label="median surface error [mm]", title=f"{cond}: median error per vertex")))
        char = np.zeros(tpl.n_vertices, bool)
        for r in CHARACTERISTIC:
            char |= tpl.region_mask(r)
        region = char if cond in ("noisy", "asymmetric") else np.ones(tpl.n_vertices, bool)
        curves = {m: np.concatenate([e[m]["surface"][region] for e in errors]) for m in _MODELS}
        report["plots"].append(str(plot_cumulative_errors(
            {m: c[np.isfinite(c)] for m, c in curves.items()}, out / f"{cond}_cumulative.png",
            max_mm=3.0)))
    noisy = report["conditions"].get("noisy")
    if noisy:
        report["summary"] = {m: {"median_map_fraction_below_1mm":
                                 t["median_map_fraction_below_1mm"],
                                 "characteristic_fraction_below_1mm":
                                 t["characteristic_regions_surface_error_mm"]
                                 ["fraction_below_1mm"]} for m, t in noisy.items()}
    report["seconds"] = time.perf_counter() - t0
    write_json(a.json, report)
    console.print(f"wrote {a.json} and {len(report['plots'])} plots in {out} "
                  f"({report['seconds']:.0f} s)")
    return 0
