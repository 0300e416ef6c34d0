#!/usr/bin/env python
"""Benchmark: static model fitting and template fitting on simulated scans (issue #3).

20 scans of *unseen* identities (a population with another seed than the model's) in training
expressions, fitted with the shipped default 30 × 7 model (trained on 100 synthetic identities ×
25 expressions). Per condition (clean 3dmd, the four occlusions, kinect) it reports the median
fit time, the median vertex error against ground truth, the oracle's (least-squares projection
of the ground truth onto the model after rigid alignment), their ratio and the fraction of
vertices below 1 mm (thesis: 56 % on motion data, 62 % for the global model on Bosphorus). Two
fit settings: the thesis/author defaults (box c = 1) and a wider box (c = 3). Occlusion errors
are measured on all vertices (the occluded regions included). Template fitting (non-rigid ICP)
runs on the clean scans. Clean 3dmd scans are also fitted with the 68 Multi-PIE landmarks as
well as the 18 named ones, and scans of the model's own training people (true surfaces) for
issue #11's training-person target. Usage: ``python benchmarks/bench_fitting.py [--scans 20]
[--clean-only | --only-nicp] [--no-nicp]``; ``--clean-only`` runs only the clean 3dmd rows
with the defaults, ``--only-nicp`` only the template-fitting row.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import trimesh

from facespace.data import load_kit
from facespace.io import write_landmarks, write_mesh
from facespace.fitting.evaluation import oracle_projection, surface_errors, vertex_errors
from facespace.fitting.engine import fit_options
from facespace.fitting.static import FitOptions, fit_multilinear_to_scan
from facespace.fitting.template_fit import fit_template_to_scan
from facespace.models import load_model
from facespace.synth import synthesize_population
from facespace.synth.scanner import simulate_scan

sys.path.insert(0, os.path.dirname(__file__))
from _cache import training_database  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--no-nicp", action="store_true")
    ap.add_argument("--cli-runs", type=int, default=5, help="`facespace fit` processes timed")
    ap.add_argument("--only-nicp", action="store_true",
                    help="only the template-fitting (NICP) row")
    ap.add_argument("--clean-only", action="store_true",
                    help="only the clean 3dmd row with the thesis defaults (no floor, no NICP)")
    a = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    model = load_model("default")
    tri = load_kit().template.triangles
    db = synthesize_population(a.scans, 4, seed=777)         # unseen identities
    rng = np.random.default_rng(0)
    cases = [(i, int(rng.integers(1, db.n_expressions))) for i in range(a.scans)]
    gt = db.ground_truth
    # the default model's training people (seed 2016), scanned on their true surfaces
    train_db = training_database()
    rng = np.random.default_rng(1)
    train_cases = [(int(i), int(rng.integers(1, train_db.n_expressions)))
                   for i in rng.choice(train_db.n_identities, a.scans, replace=False)]
    # (scanner, occlusion, landmark set, people): "named" = the 18 named landmarks, "all" = the
    # 68 Multi-PIE points as well (issue #11 §5); "test" = unseen people, "train" = the model's
    conditions = [("3dmd", None, "named", "test"), ("3dmd", None, "all", "test"),
                  ("3dmd", None, "named", "train"), ("3dmd", None, "all", "train"),
                  ("3dmd", "hand-mouth", "named", "test"), ("3dmd", "hand-eye", "named", "test"),
                  ("3dmd", "glasses", "named", "test"), ("3dmd", "hair", "named", "test"),
                  ("kinect", None, "named", "test")]
    # "default": facespace's settings (chosen on validation scans, benchmarks/validate_defaults.py);
    # "thesis preset": the thesis's method and constants (fs.fit(..., preset="thesis"))
    d = fit_options(model)
    settings = [(f"default (c = {d.box_identity:g}, prior {d.prior_identity:g}, w_L later "
                 f"{d.landmark_weight_later:g}, {d.landmark_covariance} landmark covariance)", d),
                ("wide box (c = 3)", fit_options(model, box_identity=3.0, box_expression=3.0)),
                ("thesis preset (c = 1)", fit_options(model, "thesis"))]
    if a.clean_only:
        conditions = conditions[:4]
    rows = []
    oracle_cache = {}
    for preset, occ, lset, people in ([] if a.only_nicp else conditions):
        pdb, pcases = (db, cases) if people == "test" else (train_db, train_cases)
        pgt = pdb.ground_truth
        scans = [simulate_scan(pdb.true_shapes[i, j], pgt["identity_coefficients"][i],
                               pgt["expression_weights"][i, j], preset=preset, occlusion=occ,
                               seed=100 + k, landmark_set=lset)
                 for k, (i, j) in enumerate(pcases)]
        for k, s in enumerate(scans):
            if (people, k) not in oracle_cache:
                o, _ = oracle_projection(model, s.ground_truth)
                oracle_cache[(people, k)] = (
                    float(np.median(vertex_errors(o, s.ground_truth))),
                    float(np.median(surface_errors(o, s.ground_truth, tri))))
        label = (f"{preset}" + (f" + {occ}" if occ else "")
                 + (", 68 + named landmarks" if lset == "all" else "")
                 + (", training people" if people == "train" else ""))
        for sname, opt in (settings[:1] if (a.clean_only or lset == "all"
                                            or people == "train") else settings):
            t, v, f1, sf = [], [], [], []
            for s in scans:
                r = fit_multilinear_to_scan(model, s.vertices, s.triangles, s.landmarks, opt)
                e = vertex_errors(r.vertices, s.ground_truth)
                t.append(r.seconds)
                v.append(np.median(e))
                f1.append((e < 1).mean())
                sf.append(np.median(surface_errors(r.vertices, s.ground_truth, tri)))
            orc = np.median([oracle_cache[(people, k)][0] for k in range(len(scans))])
            orc_s = np.median([oracle_cache[(people, k)][1] for k in range(len(scans))])
            rows.append((label, sname, np.median(t),
                         np.median(v), orc, np.median(v) / orc, np.mean(f1), np.median(sf),
                         orc_s, np.median(sf) / orc_s))
            print(rows[-1], flush=True)
    # the floor of surface-based fitting: fit to the complete, noise-free ground-truth surface
    # (subdivided twice) with exact landmarks; vertex error against the vertex oracle
    floor = []
    tpl = load_kit().template
    for k, (i, j) in enumerate([] if (a.only_nicp or a.clean_only) else cases):
        s = simulate_scan(db.true_shapes[i, j], gt["identity_coefficients"][i],
                          gt["expression_weights"][i, j], preset="3dmd", seed=100 + k)
        v2, f2 = trimesh.remesh.subdivide(s.ground_truth, tpl.triangles)
        v2, f2 = trimesh.remesh.subdivide(v2, f2)
        r = fit_multilinear_to_scan(model, v2, f2, s.true_landmarks,
                                    FitOptions(reject_boundary=False))
        floor.append(np.median(vertex_errors(r.vertices, s.ground_truth))
                     / oracle_cache[("test", k)][0])
    nicp = None
    if a.only_nicp or not (a.no_nicp or a.clean_only):
        t, v, sf = [], [], []
        for k, (i, j) in enumerate(cases):
            s = simulate_scan(db.true_shapes[i, j], gt["identity_coefficients"][i],
                              gt["expression_weights"][i, j], preset="3dmd", seed=100 + k)
            r = fit_template_to_scan(load_kit().template, s.vertices, s.triangles, s.landmarks,
                                     reference=model.reconstruct())
            t.append(r.seconds)
            v.append(np.median(vertex_errors(r.vertices, s.ground_truth)))
            sf.append(np.median(surface_errors(r.vertices, s.ground_truth, tri)))
        nicp = (np.median(t), np.median(v), np.median(sf))
    # `facespace fit` from fresh processes (one core): the JSON's seconds and the wall time
    cli = None
    if not a.only_nicp and a.cli_runs > 0:
        i, j = cases[0]
        s = simulate_scan(db.true_shapes[i, j], gt["identity_coefficients"][i],
                          gt["expression_weights"][i, j], preset="3dmd", seed=100)
        with tempfile.TemporaryDirectory() as d:
            write_mesh(f"{d}/s.ply", s.vertices, s.triangles)
            write_landmarks(f"{d}/s.lmk.txt", s.landmarks)
            secs, walls = [], []
            for _ in range(a.cli_runs):
                t0 = time.perf_counter()
                subprocess.run(["taskset", "-c", "0", sys.executable, "-m", "facespace", "fit",
                                "default", f"{d}/s.ply", "--landmarks", f"{d}/s.lmk.txt",
                                "--out", f"{d}/f.ply", "--json", f"{d}/f.json"], check=True,
                               capture_output=True)
                walls.append(time.perf_counter() - t0)
                secs.append(json.loads(open(f"{d}/f.json").read())["seconds"])
        cli = (np.median(secs), np.median(walls), len(secs))
    print(f"\nfacespace fitting benchmark: {a.scans} scans of unseen identities, default "
          f"30 × 7 model")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
          f"(fits single-threaded BLAS), Python {platform.python_version()}, numpy "
          f"{np.__version__}\n")
    if rows:
        print("| condition | fit setting | median s/scan | vertex error mm | oracle mm | ratio | "
              "fraction < 1 mm | surface error mm | oracle surface mm | ratio |")
        print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r[0]} | {r[1]} | {r[2]:.2f} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.2f} | "
                  f"{100 * r[6]:.1f} % | {r[7]:.3f} | {r[8]:.3f} | {r[9]:.2f} |")
    if floor:
        print(f"\nfloor of surface fitting (complete noise-free ground-truth surface, exact "
              f"landmarks): median vertex error {np.median(floor):.2f} × the oracle's")
    if cli:
        print(f"\n`facespace fit` (3dmd scan, {len(s.vertices)} vertices, pinned to one core, "
              f"{cli[2]} fresh processes): JSON seconds median {cli[0]:.3f} s, wall "
              f"{cli[1]:.2f} s")
    if nicp:
        print(f"\ntemplate fitting (optimal-step NICP, clean 3dmd): median {nicp[0]:.2f} s/scan, "
              f"correspondence (vertex) error median {nicp[1]:.3f} mm, surface error median "
              f"{nicp[2]:.3f} mm")


if __name__ == "__main__":
    main()
