"""Comparing the wavelet, global and local multiple PCA models on hard scans of unseen people
(thesis §5.3), resumable per condition: :func:`compare_models`."""
from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..fitting.wavelet import WaveletFitOptions
from ..io.atomic import save_npz
from ..io.npzfile import read_versioned
from ..models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from ..synth.population import synthesize_population
from ..synth.recipes import PROTOTYPICAL
from .models import (
    ASYMMETRIC,
    CHARACTERISTIC,
    CONDITIONS,
    fit_models,
    make_test_scans,
    scan_errors,
    summarise,
)

CHECKPOINT_FORMAT = "facespace-model-comparison-checkpoint"
CHECKPOINT_VERSION = 1

_MODELS: dict = {}                 # the models of the running comparison (forked workers)


def _fit_one(scan):
    return scan_errors(scan, fit_models(_MODELS, scan), _MODELS["GMM"][0].template.triangles)


def _save_checkpoint(path: Path, errors: list[dict], settings: str) -> None:
    arrays = {f"{k}|{m}|{what}": np.asarray(r[what]) for k, e in enumerate(errors)
              for m, r in e.items() for what in ("surface", "vertex", "seconds")}
    save_npz(path, compress=True, format=np.array(CHECKPOINT_FORMAT),
             version=np.array(CHECKPOINT_VERSION), settings=np.array(settings), **arrays)


def _load_checkpoint(path: Path, models: list[str], count: int, settings: str
                     ) -> list[dict] | None:
    """The saved results of a condition if they were made with the same settings (anything
    unreadable or different is recomputed)."""
    if not path.exists():
        return None
    try:
        data = read_versioned(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, nonfinite=("",))
    except FacespaceError:
        return None
    if str(data.get("settings", "")) != settings:
        return None
    try:
        return [{m: {"surface": data[f"{k}|{m}|surface"], "vertex": data[f"{k}|{m}|vertex"],
                     "seconds": float(data[f"{k}|{m}|seconds"])} for m in models}
                for k in range(count)]
    except (KeyError, TypeError, ValueError):
        return None


def compare_models(database: FaceDatabase, *, mwm: MultilinearWaveletModel | None = None,
                   lmpca: LinearWaveletModel | None = None,
                   test_database: FaceDatabase | None = None, test_identities: int = 10,
                   test_seed: int = 777, scans: int = 20,
                   conditions: tuple[str, ...] | None = None, preset: str = "3dmd",
                   detail_mm: float = 0.3, workers: int = 1,
                   checkpoints: str | os.PathLike | None = None, settings: str = "",
                   log: Callable[[str], None] | None = None) -> tuple[dict, dict]:
    """Fit the multilinear wavelet model (w_R = 0 and 100), its embedded global model and local
    multiple PCA to simulated scans of unseen people per condition (thesis §5.3).

    Parameters
    ----------
    database : FaceDatabase
        Training database (models not given are built from it).
    mwm, lmpca : optional
        A multilinear wavelet model with an embedded global model, and a local multiple PCA
        model (``build_model(..., kind="local-multiple-pca")``).
    test_database : FaceDatabase, optional
        Unseen people (default: ``test_identities`` synthesised with seed ``test_seed``, with
        one-sided expressions for the asymmetric condition).
    scans : int
        Scans per condition.
    conditions : tuple of str, optional
        Subset of :data:`~facespace.evaluation.models.CONDITIONS`.
    preset, detail_mm : scanner preset and RMS of the fine skin detail (mm).
    workers : int
        Processes.
    checkpoints : path, optional
        Folder for per-condition results: a rerun with the same ``settings`` reuses them.
    log : callable(str), optional

    Returns
    -------
    report, errors
        The JSON report (``conditions``: per condition and model the error summaries;
        ``summary`` for the noisy condition) and per condition the per-scan error arrays
        (``errors[cond][k][model]["surface" | "vertex"]``, (n,) mm) for pictures.
    """
    say = log or (lambda _m: None)
    conditions = tuple(conditions or CONDITIONS)
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad:
        raise FacespaceError(f"unknown condition(s) {', '.join(bad)} (known: "
                             f"{', '.join(CONDITIONS)})")
    t0 = time.perf_counter()
    mwm = mwm if mwm is not None else MultilinearWaveletModel.from_database(database)
    if mwm.global_model is None:
        raise FacespaceError("needs a multilinear wavelet model with an embedded global model")
    lmpca = lmpca if lmpca is not None else LinearWaveletModel.from_database(
        database, per_expression=True)
    say(f"models ready ({time.perf_counter() - t0:.0f} s)")
    test_db = test_database if test_database is not None else synthesize_population(
        test_identities, 1, seed=test_seed, expressions=PROTOTYPICAL + ASYMMETRIC)
    _MODELS.clear()        # every wavelet model with the default (facespace) initialisation
    _MODELS.update({
        "LMPCA": (lmpca, "lmpca", WaveletFitOptions(regularization_weight=0.0)),
        "GMM": (mwm.global_model, "global", None),
        "MWM w_R=0": (mwm, "wavelet", WaveletFitOptions(regularization_weight=0.0)),
        "MWM w_R=100": (mwm, "wavelet", WaveletFitOptions(regularization_weight=100.0)),
    })
    tpl = mwm.template
    report = {"test_identities": test_db.n_identities, "scans_per_condition": scans,
              "preset": preset, "detail_mm": detail_mm, "models": list(_MODELS),
              "characteristic_regions": list(CHARACTERISTIC), "conditions": {}}
    all_errors = {}
    for ci, cond in enumerate(conditions):
        ckpt = Path(checkpoints) / f".{cond}_errors.npz" if checkpoints else None
        errors = _load_checkpoint(ckpt, list(_MODELS), scans, settings) if ckpt else None
        if errors is None:
            test = make_test_scans(test_db, cond, scans, seed=test_seed + 10 * ci,
                                   preset=preset, detail_mm=detail_mm)
            if workers > 1:
                with ProcessPoolExecutor(workers, mp_context=get_context("fork")) as ex:
                    errors = list(ex.map(_fit_one, test))
            else:
                errors = [_fit_one(s) for s in test]
            if ckpt:
                _save_checkpoint(ckpt, errors, settings)
        else:
            say(f"{cond}: reusing the finished fits in {checkpoints}")
        table = summarise(errors, tpl)
        report["conditions"][cond] = table
        all_errors[cond] = errors
        say(f"{cond}: " + ", ".join(
            f"{m} {100 * t['surface_error_mm']['fraction_below_1mm']:.0f} %"
            for m, t in table.items()) + " of vertices < 1 mm")
    noisy = report["conditions"].get("noisy")
    if noisy:
        report["summary"] = {m: {"median_map_fraction_below_1mm":
                                 t["median_map_fraction_below_1mm"],
                                 "characteristic_fraction_below_1mm":
                                 t["characteristic_regions_surface_error_mm"]
                                 ["fraction_below_1mm"]
                                 if isinstance(t["characteristic_regions_surface_error_mm"], dict)
                                 else None} for m, t in noisy.items()}
    report["seconds"] = time.perf_counter() - t0
    return report, all_errors


__all__ = ["compare_models"]
