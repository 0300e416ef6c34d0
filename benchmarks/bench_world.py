#!/usr/bin/env python
"""Benchmark: the synthetic world's second anchor and per-landmark prediction errors (issue #11).

1. **Anchor** (issue #11 §3): clean ``3dmd`` scans (default scan options) of *unseen test*
   people (population seed 777, ``--scans`` identities × 4 intensities, one seeded random
   expression label each, neutral included) are fitted with default options by (a) the shipped
   default model (``fs.default_model()``, global 30 × 7 multilinear) and (b) a multilinear
   wavelet model (129 × 193 grid, m2 = m3 = 3, the defaults of ``fs.build_model(...,
   kind="wavelet-multilinear")``) trained on a *training* population (seed 2016,
   ``--train-identities`` × ``--train-intensities``). The measure is the distance of every fitted
   vertex (scan frame) to the TRUE surface (``scan.ground_truth`` with the template's
   triangles), leaving out the two vertex rings at the template's border (the outer boundary
   loop and its 1-ring). Reported per model, over all kept vertices of all scans pooled: the
   median (mm) and the fraction below 1 mm, against the issue's target ranges (global
   0.40–0.60 mm and 72–82 %; wavelet 0.18–0.30 mm and 79–89 %); the per-scan medians and
   fractions are reported beside them.
2. **Per-landmark prediction errors** (issue #11 §2): a landmark model (thesis §4.1.1) trained
   on a training population (seed 2016, ``--landmark-identities`` × ``--landmark-intensities``)
   predicts the named landmarks of the same test scans (one frame each, no temporal
   propagation: what ``facespace landmarks`` does per frame); per landmark the median and p90
   Euclidean error (mm) against ``scan.true_landmarks`` (the definitions' true points, without
   annotation noise).

Trained models are cached in ``benchmarks/.cache/`` under a key of the population defaults
and the generator's source, so a recalibrated world retrains them. Usage:
``python benchmarks/bench_world.py [--scans 20] [--train-identities 100]
[--train-intensities 4] [--landmark-identities 20] [--landmark-intensities 1] [--quick]``.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402

import facespace as fs  # noqa: E402
import facespace.synth  # noqa: E402
from facespace.errors import FacespaceError  # noqa: E402
from facespace.fitting.evaluation import surface_errors  # noqa: E402
from facespace.landmarks import predict_sequence_landmarks  # noqa: E402
from facespace.models import default_model_path  # noqa: E402
from facespace.models.wavelet import MultilinearWaveletModel  # noqa: E402
from facespace.synth.population import PopulationSpec  # noqa: E402

from _cache import CACHE, cached  # noqa: E402

TEST_SEED = 777         # test population: numbers are reported on it
VALIDATION_SEED = 555   # validation population: the world's detail was calibrated on it
TRAINING_SEED = 2016    # training population of the wavelet and landmark models
CASE_SEED = 0           # draws each test person's expression label
SCAN_SEED = 100         # scan k has seed SCAN_SEED + k
# issue #11 §3 targets on unseen test people: (median lo, hi) mm, (fraction < 1 mm lo, hi)
TARGETS = {"global 30 × 7 multilinear (shipped default)": ((0.40, 0.60), (0.72, 0.82)),
           "multilinear wavelet (3 × 3)": ((0.18, 0.30), (0.79, 0.89))}


def world_key() -> str:
    """A short hash of the population defaults and of the synthetic-world source code."""
    h = hashlib.sha1(json.dumps(asdict(PopulationSpec()), sort_keys=True, default=str).encode())
    for p in sorted(Path(facespace.synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:10]


def interior_mask(triangles: np.ndarray, loop: np.ndarray, n: int, rings: int = 1) -> np.ndarray:
    """Vertices (n,) bool that are neither on ``loop`` nor within ``rings`` edge rings of it."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    adj = sp.csr_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                        shape=(n, n))
    border = np.zeros(n, bool)
    border[np.asarray(loop)] = True
    for _ in range(rings):
        border |= np.asarray(adj @ border.astype(float)).ravel() > 0
    return ~border


def anchor_rows(models, scans, tri, keep):
    """Per model: pooled median, pooled fraction < 1 mm, per-scan medians and fractions, s."""
    rows = []
    for name, model in models:
        pooled, med, frac, secs = [], [], [], []
        for s in scans:
            r = fs.fit(model, s)
            e = surface_errors(r.vertices[keep], s.ground_truth, tri)
            pooled.append(e)
            med.append(np.median(e))
            frac.append((e < 1.0).mean())
            secs.append(r.seconds)
        p = np.concatenate(pooled)
        rows.append((name, float(np.median(p)), float((p < 1.0).mean()), np.array(med),
                     np.array(frac), float(np.median(secs))))
        print(f"  fitted {name}: {rows[-1][1]:.3f} mm, {100 * rows[-1][2]:.1f} %", flush=True)
    return rows


def verdict(value: float, lo: float, hi: float) -> str:
    return "pass" if lo <= value <= hi else ("low" if value < lo else "high")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20, help="unseen test people (one scan each)")
    ap.add_argument("--train-identities", type=int, default=100,
                    help="wavelet model's training population: identities")
    ap.add_argument("--train-intensities", type=int, default=4)
    ap.add_argument("--landmark-identities", type=int, default=20,
                    help="landmark model's training population: identities")
    ap.add_argument("--landmark-intensities", type=int, default=1)
    ap.add_argument("--validation", action="store_true",
                    help=f"fit the validation people (seed {VALIDATION_SEED}) instead of the test "
                    f"people (seed {TEST_SEED}): for calibrating the world, never for reporting")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 3 scans, 8 × 1 wavelet and 6 × 1 landmark training people")
    a = ap.parse_args()
    if a.quick:
        a.scans, a.train_identities, a.train_intensities = 3, 8, 1
        a.landmark_identities, a.landmark_intensities = 6, 1
    t_start = time.perf_counter()
    key = world_key()
    default = fs.default_model()
    tpl = default.template
    tri = tpl.triangles
    keep = interior_mask(tri, tpl.boundary_loops["outer"], tpl.n_vertices)

    t = time.perf_counter()
    seed = VALIDATION_SEED if a.validation else TEST_SEED
    test = fs.synthesize_population(a.scans, 4, seed=seed)
    rng = np.random.default_rng(CASE_SEED)
    labels = [test.expression_labels[int(rng.integers(0, test.n_expressions))]
              for _ in range(a.scans)]
    scans = [fs.simulate_scan(test, i, labels[i], preset="3dmd", seed=SCAN_SEED + i)
             for i in range(a.scans)]
    t_test = time.perf_counter() - t
    print(f"test population and scans ready ({t_test:.0f} s)", flush=True)

    # the wavelet model holds factorisations pickle cannot store: cached with its own save()
    t = time.perf_counter()
    mwm_path = CACHE / (f"world_mwm_{a.train_identities}x{a.train_intensities}_"
                        f"s{TRAINING_SEED}_{key}.npz")
    build_s = float("nan")
    if not mwm_path.exists():
        db = fs.synthesize_population(a.train_identities, a.train_intensities,
                                      seed=TRAINING_SEED)
        t0 = time.perf_counter()
        m = fs.build_model(db, kind="wavelet-multilinear")
        build_s = time.perf_counter() - t0
        del db
        CACHE.mkdir(exist_ok=True)
        m.save(mwm_path)                 # atomic; the fits always use the saved model
    wavelet = MultilinearWaveletModel.load(mwm_path)
    print(f"wavelet model ready ({time.perf_counter() - t:.0f} s)", flush=True)
    models = [(n, m) for n, m in zip(TARGETS, (default, wavelet))]
    rows = anchor_rows(models, scans, tri, keep)

    def train_landmarks():
        db = fs.synthesize_population(a.landmark_identities, a.landmark_intensities,
                                      seed=TRAINING_SEED)
        t0 = time.perf_counter()
        m = fs.train_landmark_model(db)
        return m, time.perf_counter() - t0

    lmk, lmk_s = cached(f"world_lmk_{a.landmark_identities}x{a.landmark_intensities}_"
                        f"s{TRAINING_SEED}_{key}.pkl", train_landmarks)
    names = [k for k in scans[0].true_landmarks if k in lmk.names]
    err = np.full((len(scans), len(names)), np.nan)
    lm_secs, failed = [], []
    for k, s in enumerate(scans):
        t = time.perf_counter()
        try:
            pred = predict_sequence_landmarks([(s.vertices, s.triangles)], lmk, seed=k,
                                              temporal=False)[0]
        except FacespaceError as exc:       # e.g. the spin-image alignment found no pose
            failed.append(f"scan {k} ({labels[k]}): {exc}")
            continue
        lm_secs.append(time.perf_counter() - t)
        for j, nm in enumerate(names):
            if nm in pred and nm in s.true_landmarks:
                err[k, j] = np.linalg.norm(np.asarray(pred[nm]) - s.true_landmarks[nm])
    print("landmarks predicted", flush=True)

    print(f"\nfacespace synthetic-world benchmark (issue #11): {a.scans} clean 3dmd scans of "
          f"unseen test people")
    print(f"machine: {platform.platform()}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores (shared; single-threaded BLAS), Python "
          f"{platform.python_version()}, numpy {np.__version__}")
    print(f"seeds: {'VALIDATION' if a.validation else 'test'} population {seed} ({a.scans} × 4 intensities, one expression label "
          f"each drawn with seed {CASE_SEED}, scan seeds {SCAN_SEED}..{SCAN_SEED + a.scans - 1});"
          f" training population {TRAINING_SEED} (wavelet model {a.train_identities} × "
          f"{a.train_intensities}, landmark model {a.landmark_identities} × "
          f"{a.landmark_intensities}); world key {key}")
    shipped = hashlib.sha1(default_model_path().read_bytes()).hexdigest()[:10]
    print(f"shipped default model: {default.n_identity_components} × "
          f"{default.n_expression_components}, default_model.npz sha1 {shipped}")
    print(f"test expressions: {', '.join(labels)}")
    print(f"evaluated vertices: {int(keep.sum())} of {tpl.n_vertices} (outer boundary loop "
          f"and its 1-ring left out); wall time {time.perf_counter() - t_start:.0f} s\n")

    print("### Anchor: fit vertices to the true surface (clean 3dmd, default fit options)\n")
    print("| model | median mm | target | | fraction < 1 mm | target | | per-scan median mm "
          "(min–max) | per-scan < 1 mm (min–max) | median s/fit |")
    print("|---|---:|---|---|---:|---|---|---:|---:|---:|")
    for name, med, frac, smed, sfrac, secs in rows:
        (mlo, mhi), (flo, fhi) = TARGETS[name]
        print(f"| {name} | {med:.3f} | {mlo:.2f}–{mhi:.2f} | {verdict(med, mlo, mhi)} | "
              f"{100 * frac:.1f} % | {100 * flo:.0f}–{100 * fhi:.0f} % | "
              f"{verdict(frac, flo, fhi)} | {np.median(smed):.3f} ({smed.min():.3f}–"
              f"{smed.max():.3f}) | {100 * np.median(sfrac):.1f} % ({100 * sfrac.min():.1f}–"
              f"{100 * sfrac.max():.1f} %) | {secs:.2f} |")
    print(f"\nwavelet model build: " + (f"{build_s:.0f} s (now cached)" if np.isfinite(build_s)
                                        else "cached"))

    print("\n### Predicted landmarks: error against the true landmarks (mm)\n")
    print(f"landmark model trained on {a.landmark_identities} × {a.landmark_intensities} "
          f"training people (seed {TRAINING_SEED}; training {lmk_s:.0f} s); one frame per scan, "
          f"median {np.median(lm_secs) if lm_secs else float('nan'):.1f} s per scan\n")
    print("| landmark | median mm | p90 mm | max mm | scans |")
    print("|---|---:|---:|---:|---:|")
    ok = np.isfinite(err).all(axis=1)            # scans whose prediction ran
    if ok.any():
        for j in np.argsort(-np.median(err[ok], axis=0)):    # worst first
            col = err[ok, j]
            print(f"| {names[j]} | {np.median(col):.2f} | {np.percentile(col, 90):.2f} | "
                  f"{col.max():.2f} | {len(col)} |")
        allv = err[ok].ravel()
        print(f"| **all** | {np.median(allv):.2f} | {np.percentile(allv, 90):.2f} | "
              f"{allv.max():.2f} | {int(ok.sum())} |")
    within = np.all(np.nan_to_num(err, nan=np.inf) <= 5.0, axis=1)
    print(f"\nscans with every landmark within 5 mm: {100 * within.mean():.0f} % "
          f"(failed predictions count as misses)")
    print(f"failed predictions: {len(failed)} of {len(scans)}"
          + "".join(f"\n- {f}" for f in failed))


if __name__ == "__main__":
    main()
