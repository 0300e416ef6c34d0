#!/usr/bin/env python
"""Benchmark: localised wavelet models (issue #5).

* model build time (multilinear wavelet model, 129 × 193 grid, m2 = m3 = 3) on the default
  model's training population (100 × 25 faces, seed 2016);
* static fit of ~35 000-vertex ``3dmd`` scans of unseen people (one core, model loaded and its
  operators built once, as in a batch): median seconds without (w_R = 0) and with (w_R = 100)
  regularisation, facespace initialisation, the thesis schedule and the thesis preset;
* sequence tracking seconds per frame (a 40-frame ``di3d`` sequence);
* the error table of ``facespace evaluate-models`` (20 scans per condition, two processes).

Usage: ``python benchmarks/bench_wavelets.py [--scans 20] [--timing-scans 10]``; the training
population and models are cached in ``benchmarks/.cache/``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from facespace.evaluation.models import make_test_scans  # noqa: E402
from facespace.fitting.engine import fit_options  # noqa: E402
from facespace.io.sequences import SequenceFrame  # noqa: E402
from facespace.fitting.wavelet import (WaveletFitOptions, fit_wavelet_to_scan,  # noqa: E402
                                       operators, register_sequence_wavelet)
from facespace.models.wavelet import MultilinearWaveletModel  # noqa: E402
from facespace.synth import synthesize_population  # noqa: E402
from facespace.synth.sequence import synthesize_sequence  # noqa: E402

from _cache import CACHE, cached, training_database, world_key  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20, help="scans per condition (error table)")
    ap.add_argument("--timing-scans", type=int, default=10)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--skip-table", action="store_true")
    a = ap.parse_args()
    train = training_database()
    db_path = CACHE / f"world-{world_key()}" / "train_pop_100.npz"
    if not db_path.exists():
        train.save(db_path)
    mwm_path = CACHE / f"world-{world_key()}" / "mwm_100.npz"
    t = time.perf_counter()
    if not mwm_path.exists():
        MultilinearWaveletModel.from_database(train).save(mwm_path)
        build_s = time.perf_counter() - t
    else:
        build_s = float("nan")
    model = MultilinearWaveletModel.load(mwm_path)
    t = time.perf_counter()
    ops = operators(model)
    ops.colours(False)
    ops.colours(True)
    ops_s = time.perf_counter() - t

    from facespace.evaluation.models import ASYMMETRIC
    from facespace.synth.recipes import PROTOTYPICAL
    test_db = cached("wavelet_test_pop_10.pkl", lambda: synthesize_population(
        10, 1, seed=777, expressions=PROTOTYPICAL + ASYMMETRIC))
    scans = make_test_scans(test_db, "noisy", a.timing_scans, seed=5)
    rows = {}
    for name, opt in (("w_R = 0", WaveletFitOptions(regularization_weight=0.0)),
                      ("w_R = 100", WaveletFitOptions(regularization_weight=100.0)),
                      ("thesis schedule, w_R = 0", WaveletFitOptions(
                          init="landmarks", regularization_weight=0.0,
                          init_regularization_weight=0.0)),
                      ("thesis schedule, w_R = 100", WaveletFitOptions(
                          init="landmarks", regularization_weight=100.0)),
                      ("thesis preset (w_R = 100)", fit_options(model, "thesis"))):
        fit_wavelet_to_scan(model, scans[0].vertices, scans[0].triangles, scans[0].landmarks,
                            opt)                                    # warm the slice caches
        sec, err = [], []
        for s in scans:
            r = fit_wavelet_to_scan(model, s.vertices, s.triangles, s.landmarks, opt)
            sec.append(r.seconds)
            err.append(np.median(np.linalg.norm(r.vertices - s.truth, axis=1)))
        rows[name] = (float(np.median(sec)), float(np.median(err)))
        print(name, rows[name], flush=True)

    seq = cached(f"wavelet_seq_{a.frames}.pkl", lambda: synthesize_sequence(
        test_db, 2, "happiness", frames=a.frames, seed=8))
    frames = [SequenceFrame(s.vertices, s.triangles, s.landmarks, str(f))
              for f, s in enumerate(seq.scans)]
    reg = register_sequence_wavelet(model, frames, WaveletFitOptions(regularization_weight=0.0))
    seq_err = np.array([np.linalg.norm(reg.vertices[f] - s.ground_truth, axis=1)
                        for f, s in enumerate(seq.scans)])
    move = np.linalg.norm(np.diff(reg.model_vertices, axis=0), axis=2)
    reg100 = register_sequence_wavelet(model, frames[:10],
                                       WaveletFitOptions(regularization_weight=100.0))

    print(f"\nfacespace wavelet benchmark: machine {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores (single-threaded BLAS), Python {platform.python_version()}, "
          f"numpy {np.__version__}\n")
    print(f"model build (100 × 25 faces): {build_s:.1f} s; operators and colourings: "
          f"{ops_s:.1f} s; scans ~{int(np.median([len(s.vertices) for s in scans]))} vertices\n")
    print("| fit (one core) | median s | median vertex error mm | target |\n|---|---:|---:|---|")
    for name, (s, e) in rows.items():
        tgt = "≤ 1 s" if name == "w_R = 0" else "≤ 2 s" if name == "w_R = 100" else ""
        print(f"| {name} | {s:.2f} | {e:.3f} | {tgt} |")
    print(f"\nsequence tracking ({a.frames} frames, w_R = 0): "
          f"{reg.seconds / a.frames:.2f} s per frame (≤ 0.5 s); w_R = 100: "
          f"{reg100.seconds / 10:.2f} s per frame; vertex error median "
          f"{np.median(seq_err):.3f} mm, consecutive movement < 1 mm "
          f"{100 * (move < 1).mean():.1f} %")
    if a.skip_table:
        return
    out = CACHE / f"world-{world_key()}" / "evaluate_models"
    cmd = [sys.executable, "-m", "facespace", "evaluate-models", "--database", str(db_path),
           "--mwm", str(mwm_path), "--scans", str(a.scans), "--workers", "2",
           "--out", str(out), "--json", str(out / "report.json")]
    t = time.perf_counter()
    subprocess.run(cmd, check=True)
    rep = json.loads((out / "report.json").read_text())
    print(f"\nerror table ({a.scans} scans per condition, {time.perf_counter() - t:.0f} s): "
          "fraction of evaluated vertices with surface error < 1 mm (all / characteristic "
          "regions), per-vertex median map < 1 mm, median vertex error\n")
    models = rep["models"]
    print("| condition | " + " | ".join(models) + " |\n|---|" + "---:|" * len(models))
    for cond, table in rep["conditions"].items():
        cells = []
        for m in models:
            t_ = table[m]
            char = t_["characteristic_regions_surface_error_mm"]["fraction_below_1mm"]
            cells.append(f"{100 * t_['surface_error_mm']['fraction_below_1mm']:.1f} / "
                         f"{100 * char:.1f} / {100 * t_['median_map_fraction_below_1mm']:.1f} / "
                         f"{t_['vertex_error_mm']['median']:.2f}")
        print(f"| {cond} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
