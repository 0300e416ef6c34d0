#!/usr/bin/env python
"""Benchmark: groupwise correspondence optimisation (thesis chapter 6, issue #14).

Prints tables. Sections (``--only``):

``mapping``
    How faithful the surface maps are on the embedded kit's template (6 706 vertices): the exact
    TPS through every vertex (its largest weight, how far its surface leaves the mesh half an
    edge length away from the vertices) and the bicubic grid against the exact TPS at the same
    points (issue #14's rule for the grid default: within 0.01 mm).
``speed``
    One evaluation of E and ∇E for one shape and one iteration over ``--identities`` × 7 shapes
    (neutral + six apexes), mesh mapping, one process (targets: ≤ 20 ms, ≤ 5 min at 50 × 7).
``memory`` (only when asked: its own process)
    Peak resident memory of a run over ``--identities`` × 7 shapes (target ≤ 4 GB at 50 × 7).
``drift``
    The true correspondence error before / after ``--iterations`` iterations on a drift world
    (``--drift-mm``, test seed 21): MM-MDL with the defaults, the thesis's energy, w_R = 0, the
    displacement regulariser at two small weights; PCA-MDL.
``regularization``
    Thesis §6.2.2 on the drift world: E_C only, E_R only, both; E_C, E_R, correspondence error,
    edge-length CV and flipped UV triangles.
``noise``
    Thesis §6.2.3: the start parameters disturbed by Gaussian noise of f × the mean 3-D edge
    (``--noise-factors``; converted to each vertex's parameter units) on a drift-free world of
    ``--noise-identities`` × 7 whose surfaces stay, then ``--iterations`` iterations per
    variant (``--variants``); the share of the injected correspondence error removed (target
    ≥ 50 %) and the change of the model's mean compactness, generalisation and specificity
    (both modes' curves; the thesis's Fig. 6.6 numbers).

``nicp``
    Thesis §6.2.4: a ``--drift-identities`` × 7 database registered by our NICP from simulated
    3dMD scans, then PCA-MDL, MM-MDL (defaults) and MM-MDL with the thesis's energy and
    variables: true correspondence error and the model's mean compactness, generalisation and
    specificity, before / after.
``decomposition``
    Thesis §6.2.1: HOSVD vs HOOI models of the registered (drift) and of the optimised data,
    each fitted to unseen people, 10-fold by identity (least-squares projections of the held-out
    true faces); vertex error to the truth.

``landscape``
    Where the energies put the truth: E_C (MM-MDL and PCA-MDL), E_R (mean-value and the
    thesis's uniform one, summed over the shapes) and the two totals (E_C + 8 E_R, the default;
    E_C + 0.5 E_R uniform, the thesis's) at the registration (t = 0), at the true correspondence
    (t = 1) and half-way on the straight line between them (t = 0.5, off the surfaces by a
    fraction of a millimetre), for the NICP-registered world of ``nicp`` and for the drift world
    (``--drift-mm``); each shape set rigidly aligned (generalised Procrustes) first. An
    optimiser can only find the truth where the truth has the lower energy.

``scale`` (only when asked)
    One iteration over ``--scale-identities`` × (1 + 6 × ``--scale-intensities``) shapes (41 ×
    25 = 1 025 by default; the thesis's Bosphorus 39 × 26) with each ``--parallel-shapes`` K
    (target: ≤ 30 min with K = 2).

``--seed`` picks the world (21: the test seed the tables report; tune on others).
Usage: ``python benchmarks/bench_groupwise.py [--only mapping|speed|memory|drift|regularization|
noise|nicp|landscape|decomposition|scale] [--identities 50]``.
"""
from __future__ import annotations

import argparse
import os
import platform
import resource
import sys
import time

import numpy as np

from facespace._threads import single_threaded
from facespace.batch.population import registered_population
from facespace.data.kit import default_template
from facespace.fitting.evaluation import oracle_projections
from facespace.geometry.proximity import MeshProximity
from facespace.geometry.tps import ThinPlateSpline
from facespace.groupwise import optimize_correspondence
from facespace.groupwise.energy import BiLaplacianEnergy, CompactnessEnergy
from facespace.groupwise.noise import noisy_start
from facespace.groupwise.optimize import CorrespondenceOptions, _Run, procrustes
from facespace.groupwise.parametrization import GridMapping, TpsMapping
from facespace.groupwise.report import correspondence_errors, mesh_regularity
from facespace.models.build import build_model, evaluate_model
from facespace.synth import synthesize_population

from _cache import cached  # noqa: E402


def mapping_rows(rows, points: int = 2000):
    tpl = default_template()
    uv, v = np.asarray(tpl.uv, float), np.asarray(tpl.vertices, float)
    t0 = time.perf_counter()
    tps = ThinPlateSpline.fit(uv, v)
    fit_s = time.perf_counter() - t0
    e = tpl.triangles
    edge = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1).mean()
    rng = np.random.default_rng(0)
    idx = rng.choice(len(uv), points, replace=False)
    q = uv[idx] + rng.normal(size=(points, 2)) * edge * 0.5
    exact = tps(q)
    off = MeshProximity(v, tpl.triangles).query(exact)[0]
    rows.append(("exact TPS through all 6706 vertices (fit)", fit_s,
                 f"max |W| {np.abs(tps.W).max():.3g}; its surface ½ edge from the vertices "
                 f"leaves the mesh by median {np.median(off):.3f} / p99 "
                 f"{np.percentile(off, 99):.3f} / max {off.max():.3f} mm"))
    mapping = TpsMapping(uv, v[None])
    lo, hi = uv.min(0) - 0.02, uv.max(0) + 0.02
    for res in (128, 256):
        t0 = time.perf_counter()
        grid = GridMapping(uv, v[None], (lo, hi), res, tps=mapping)
        dt = time.perf_counter() - t0
        err = np.linalg.norm(grid.points(0, q) - exact, axis=1)
        rows.append((f"grid mapping {res} samples per side vs exact TPS (per shape)", dt,
                     f"median {np.median(err):.4f} / p99 {np.percentile(err, 99):.4f} / max "
                     f"{err.max():.4f} mm (rule: ≤ 0.01 mm)"))


#: the default regularisation weight (labels and the landscape's default total)
W_R = CorrespondenceOptions().regularization_weight

#: the thesis's E_R, solver variables and always-bounded runs (its exact TPS map stays off: see
#: the mapping rows)
THESIS_ENERGY = {"regularizer": "bilaplacian", "regularization_weight": 0.5,
                 "scaled_parameters": False, "lazy_bounds": False}


def world(identities: int, drift: float, seed: int = 21):
    db = synthesize_population(identities, 1, seed=seed, drift_mm=drift)
    return db.subset(range(identities), range(db.n_expressions))


def speed_rows(rows, identities: int, parallel=(1,)):
    db = world(identities, 1.5)
    @single_threaded                       # as optimize_correspondence runs it
    def evaluations(k, method="multilinear"):
        run = _Run(db, CorrespondenceOptions(method=method))
        fun, z = run.objective(0), run.variables(0)
        fun(z)
        t0 = time.perf_counter()
        for _ in range(k):
            fun(z)
        return (time.perf_counter() - t0) / k

    rows.append((f"E and ∇E, one shape of {db.n_identities} × {db.n_expressions} (mesh mapping, "
                 "one BLAS thread)", evaluations(20), "target ≤ 0.020 s"))
    rows.append((f"E and ∇E, one shape of {db.n_identities} × {db.n_expressions}, PCA-MDL "
                 f"({db.n_identities * db.n_expressions} shapes as one mode)",
                 evaluations(20, "pca"), "the thesis's PCA opt. baseline"))
    for k in parallel:
        t0 = time.perf_counter()
        r = optimize_correspondence(db, iterations=1, parallel_shapes=k)
        how = "1 process" if k == 1 else f"--parallel-shapes {k} (local dask cluster)"
        rows.append((f"one iteration over {db.n_identities} × {db.n_expressions} shapes, {how}",
                     time.perf_counter() - t0,
                     f"E {r.iterations[0]['energy']:.3f} → {r.iterations[1]['energy']:.3f}; "
                     "target ≤ 300 s at 50 × 7"))


def scale_rows(rows, identities: int, intensities: int, parallel=(1,)):
    """One iteration over a database of more than 1 000 shapes (the thesis's Bosphorus is 39 ×
    26; here ``identities`` × (1 + 6 × ``intensities``)); progress every 50 shapes on stderr."""
    t0 = time.perf_counter()
    db = synthesize_population(identities, intensities, seed=21, drift_mm=1.5)
    rows.append((f"scale world {db.n_identities} × {db.n_expressions} = "
                 f"{db.n_identities * db.n_expressions} shapes (synthesis)",
                 time.perf_counter() - t0, "drift 1.5 mm, test seed 21"))
    for k in parallel:
        t0 = time.perf_counter()

        def progress(it, its, shape, shapes, energy):
            if shape % 50 == 0:
                print(f"  K = {k}: shape {shape}/{shapes}, {time.perf_counter() - t0:.0f} s, "
                      f"E {energy:.3f}", file=sys.stderr, flush=True)

        r = optimize_correspondence(db, iterations=1, parallel_shapes=k, progress=progress)
        rows.append((f"one iteration over {db.n_identities * db.n_expressions} shapes, "
                     f"--parallel-shapes {k}", time.perf_counter() - t0,
                     f"E {r.iterations[0]['energy']:.3f} → {r.iterations[1]['energy']:.3f}; "
                     "target ≤ 30 min with --parallel-shapes 2"))


def memory_rows(rows, identities: int, shapes: int = 5):
    """Peak resident memory of a run over ``identities`` × 7 shapes (issue #14: ≤ 4 GB at
    50 × 7)."""
    db = world(identities, 1.5)
    t0 = time.perf_counter()
    run = _Run(db, CorrespondenceOptions())
    for q in range(shapes):
        run.optimise_shape(q)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20      # KiB → GiB
    rows.append((f"peak RSS: build the run over {db.n_identities} × {db.n_expressions} shapes, "
                 f"optimise {shapes} of them (process total, synthesis included)",
                 time.perf_counter() - t0, f"{peak:.2f} GiB; target ≤ 4 GB at 50 × 7"))


def drift_rows(rows, identities: int, drift: float, iterations: int):
    db = world(identities, drift)
    before = correspondence_errors(db)
    rows.append((f"drift world {db.n_identities} × {db.n_expressions}, drift {drift} mm (seed 21)",
                 0.0, f"true correspondence error median {np.median(before):.3f} mm, mean "
                 f"{before.mean():.3f} mm"))
    for label, kw in ((f"MM-MDL, facespace defaults (mean-value E_R, w_R = {W_R:g}, mm variables)",
                       {}),
                      ("MM-MDL, the thesis's energy and variables (mesh map)", THESIS_ENERGY),
                      ("MM-MDL w_R = 0", {"regularization_weight": 0.0}),
                      ("MM-MDL, E_R of the move from the registration (displacement), w_R = 0.1",
                       {"regularizer": "displacement", "regularization_weight": 0.1}),
                      ("MM-MDL, E_R of the move from the registration (displacement), w_R = 0.02",
                       {"regularizer": "displacement", "regularization_weight": 0.02}),
                      ("PCA-MDL, facespace defaults", {"method": "pca"})):
        t0 = time.perf_counter()
        r = optimize_correspondence(db, iterations=iterations,
                                    progress=stderr_progress(label, t0), **kw)
        after = correspondence_errors(r.database)
        it = r.iterations
        rows.append((f"{label}, {iterations} iterations", time.perf_counter() - t0,
                     f"E_C {it[0]['compactness_energy']:.3f} → {it[-1]['compactness_energy']:.3f};"
                     f" correspondence error median {np.median(before):.3f} → "
                     f"{np.median(after):.3f} mm, mean {before.mean():.3f} → {after.mean():.3f}; "
                     + errors_per_iteration(it)))


def quality_means(db) -> dict:
    """Mean over both modes' curves of compactness (fraction), generalisation and
    specificity (mm) of a multilinear model of the data's rank (at most 30 × 7)."""
    m2, m3 = min(30, db.n_identities - 1), min(7, db.n_expressions - 1)
    r = evaluate_model(build_model(db, "multilinear", m2, m3), db, specificity_samples=2000,
                       curve_samples=300, curve_points=6, seed=0)
    modes = ("identity", "expression")
    return {"compactness": np.mean([np.mean(r[m]["compactness"][:-1]) for m in modes]),
            "generalization": np.mean([np.mean(r[m]["generalization_curve_mm"]["mean"])
                                       for m in modes]),
            "specificity": np.mean([np.mean(r[m]["specificity_curve_mm"]["mean"])
                                    for m in modes])}


def noise_rows(rows, identities: int, factors, iterations: int, seed: int, variants):
    """Thesis §6.2.3: the start parameters disturbed by f × the mean 3-D edge (converted per
    vertex) while every shape's surface map stays its clean registration's; scored against
    the registration (the truth)."""
    registered = world(identities, 0.0, seed)
    q_clean = quality_means(registered)
    for f in factors:
        clean, a0, start = noisy_start(registered, f, seed=seed)
        before = correspondence_errors(start)
        q0 = quality_means(start)
        rows.append((f"noise f = {f}: {clean.n_identities} × {clean.n_expressions} shapes (seed "
                     f"{seed})", 0.0, f"injected mean 3D displacement {before.mean():.3f} mm "
                     f"(thesis { {0.25: 1.11, 0.75: 2.50}.get(f, float('nan')) } mm), median "
                     f"{np.median(before):.3f} mm; model quality (mean of both modes' curves) "
                     f"compactness {100 * q0['compactness']:.1f} % (clean "
                     f"{100 * q_clean['compactness']:.1f} %), generalisation "
                     f"{q0['generalization']:.3f} mm ({q_clean['generalization']:.3f}), "
                     f"specificity {q0['specificity']:.3f} mm ({q_clean['specificity']:.3f})"))
        for label, kw in variants:
            t0 = time.perf_counter()
            r = optimize_correspondence(clean, iterations=iterations, initial_parameters=a0,
                                        progress=stderr_progress(f"f = {f}, {label}", t0), **kw)
            secs = time.perf_counter() - t0
            after = correspondence_errors(r.database)
            q1 = quality_means(r.database)
            it = r.iterations
            removed = 1 - after.mean() / before.mean()
            rows.append((f"  {label}, {iterations} iterations", secs,
                         f"E_C {it[0]['compactness_energy']:.3f} → "
                         f"{it[-1]['compactness_energy']:.3f}; correspondence error mean "
                         f"{before.mean():.3f} → {after.mean():.3f} mm (removed "
                         f"{100 * removed:.1f} %; target ≥ 50 %), median {np.median(before):.3f}"
                         f" → {np.median(after):.3f}; compactness "
                         f"{100 * (q1['compactness'] - q0['compactness']):+.1f} %, "
                         f"generalisation {q1['generalization'] - q0['generalization']:+.3f} mm, "
                         f"specificity {q1['specificity'] - q0['specificity']:+.3f} mm; "
                         + errors_per_iteration(it)))


def errors_per_iteration(log) -> str:
    """The mean true correspondence error after every iteration of an optimiser log."""
    return "mean error after iteration " + ", ".join(
        f"{e['iteration']}: {e['correspondence_error_mm']['mean']:.3f}"
        for e in log[1:] if "correspondence_error_mm" in e)


def stderr_progress(label: str, t0: float):
    """A progress callback printing the energy after every iteration on stderr."""
    def progress(it, its, shape, shapes, energy):
        if shape == shapes:
            print(f"  {label}: iteration {it}/{its}, E {energy:.3f}, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return progress


def regularization_rows(rows, identities: int, drift: float, iterations: int, seed: int):
    """Thesis §6.2.2: E_C only, E_R only, both — correspondence error and mesh regularity."""
    db = world(identities, drift, seed)
    before = correspondence_errors(db)
    reg0 = mesh_regularity(db)
    rows.append((f"drift world {db.n_identities} × {db.n_expressions}, drift {drift} mm (seed "
                 f"{seed})", 0.0, f"correspondence error mean {before.mean():.3f} mm; edge-length"
                 f" CV {reg0['edge_length_cv']:.4f}"))
    for label, kw in (("E_C only (w_R = 0)", {"regularization_weight": 0.0}),
                      (f"E_R only (w_C = 0, w_R = {W_R:g}; mean-value)",
                       {"compactness_weight": 0.0}),
                      (f"E_C + {W_R:g} E_R (mean-value, the default)", {}),
                      ("E_C + 0.5 E_R (mean-value, the thesis's weight)",
                       {"regularization_weight": 0.5}),
                      ("E_C + 0.5 E_R (the thesis's uniform E_R and raw UV variables)",
                       THESIS_ENERGY)):
        t0 = time.perf_counter()
        r = optimize_correspondence(db, iterations=iterations, **kw)
        after = correspondence_errors(r.database)
        reg = mesh_regularity(r.database, r.parameters)
        it = r.iterations
        rows.append((f"  {label}, {iterations} iterations", time.perf_counter() - t0,
                     f"E_C {it[0]['compactness_energy']:.3f} → {it[-1]['compactness_energy']:.3f}"
                     f", E_R {it[0]['regularization_energy']:.3f} → "
                     f"{it[-1]['regularization_energy']:.3f}; correspondence error mean "
                     f"{before.mean():.3f} → {after.mean():.3f} mm; edge-length CV "
                     f"{reg0['edge_length_cv']:.4f} → {reg['edge_length_cv']:.4f}; flipped UV "
                     f"triangles {reg['flipped_triangles']}"))


def nicp_world(identities: int, seed: int):
    """``identities`` × 7 shapes registered by our NICP from simulated 3dMD scans (cached)."""
    return cached(f"groupwise_nicp_{identities}_{seed}",
                  lambda: registered_population(identities, 1, seed))


def nicp_rows(rows, identities: int, iterations: int, seed: int):
    """Thesis §6.2.4 on a database registered by template fitting (NICP of simulated 3dMD
    scans): the registration vs PCA-MDL vs MM-MDL — model quality and true correspondence."""
    t0 = time.perf_counter()
    db = nicp_world(identities, seed)
    before = correspondence_errors(db)
    q0 = quality_means(db)
    rows.append((f"NICP-registered world {db.n_identities} × {db.n_expressions} (3dMD scans, "
                 f"seed {seed}; seconds: registration or cache)", time.perf_counter() - t0,
                 f"true correspondence error mean {before.mean():.3f} mm, median "
                 f"{np.median(before):.3f}; compactness {100 * q0['compactness']:.1f} %, "
                 f"generalisation {q0['generalization']:.3f} mm, specificity "
                 f"{q0['specificity']:.3f} mm"))
    for label, kw in (("PCA-MDL, facespace defaults", {"method": "pca"}),
                      ("MM-MDL, facespace defaults", {}),
                      ("MM-MDL, the thesis's energy and variables (mesh map)", THESIS_ENERGY)):
        t0 = time.perf_counter()
        r = optimize_correspondence(db, iterations=iterations,
                                    progress=stderr_progress(label, t0), **kw)
        secs = time.perf_counter() - t0
        after = correspondence_errors(r.database)
        q1 = quality_means(r.database)
        rows.append((f"  {label}, {iterations} iterations", secs,
                     f"correspondence error mean {before.mean():.3f} → {after.mean():.3f} mm, "
                     f"median {np.median(before):.3f} → {np.median(after):.3f}; compactness "
                     f"{100 * (q1['compactness'] - q0['compactness']):+.1f} %, generalisation "
                     f"{q1['generalization'] - q0['generalization']:+.3f} mm, specificity "
                     f"{q1['specificity'] - q0['specificity']:+.3f} mm; "
                     + errors_per_iteration(r.iterations)))


def landscape_rows(rows, identities: int, drift: float, seed: int):
    """The energies at the registration, half-way and at the true correspondence."""
    for name, make in ((f"NICP-registered world {identities} × 7", lambda: nicp_world(
            identities, seed)), (f"drift world {identities} × 7, drift {drift} mm",
                                 lambda: world(identities, drift, seed))):
        t0 = time.perf_counter()
        db = make()
        tpl = db.template
        n = tpl.n_vertices
        mean_value = BiLaplacianEnergy(tpl.triangles, n, uv=np.asarray(tpl.uv, np.float64))
        uniform = BiLaplacianEnergy(tpl.triangles, n)
        reg = np.asarray(db.shapes, np.float64)
        truth = np.asarray(db.ground_truth["gt_shapes"], np.float64)
        # the registration's error (I, E, n, 3): its parts common to all shapes, to a
        # person's expressions, to an expression's people, and the rest (energy fractions)
        err = reg - truth
        common = err.mean(axis=(0, 1), keepdims=True)
        person = err.mean(axis=1, keepdims=True) - common
        expression = err.mean(axis=0, keepdims=True) - common
        parts = {"common": common, "per person": person, "per expression": expression,
                 "rest": err - common - person - expression}
        total = (err ** 2).sum()
        rows.append((f"{name} (seed {seed}): the registration's error", 0.0,
                     "energy fractions " + ", ".join(
                         f"{k} {np.sum(np.broadcast_to(v, err.shape) ** 2) / total:.3f}"
                         for k, v in parts.items())))
        for t in (0.0, 0.5, 1.0):
            x = (reg + t * (truth - reg)).reshape(-1, n, 3)
            rot, trans = procrustes(x)
            cube = (x @ rot.transpose(0, 2, 1) + trans[:, None]).reshape(reg.shape)
            ec = CompactnessEnergy(cube).value()
            ec_pca = CompactnessEnergy.pca(cube).value()
            er = sum(mean_value.value_and_gradient(s)[0] for s in x)
            eu = sum(uniform.value_and_gradient(s)[0] for s in x)
            where = {0.0: "the registration", 0.5: "half-way", 1.0: "the truth"}[t]
            rows.append((f"{name} (seed {seed}), t = {t} ({where})", time.perf_counter() - t0,
                         f"E_C {ec:.3f} (PCA-MDL {ec_pca:.3f}); E_R mean-value {er:.3f}, "
                         f"uniform {eu:.3f}; E = E_C + {W_R:g} E_R {ec + W_R * er:.3f}; "
                         f"thesis E = E_C + 0.5 E_R uniform {ec + 0.5 * eu:.3f}; "
                         "correspondence error mean "
                         f"{(1 - t) * np.linalg.norm(reg - truth, axis=-1).mean():.3f} mm"))
            t0 = time.perf_counter()


def decomposition_rows(rows, identities: int, drift: float, iterations: int, seed: int,
                       folds: int = 10):
    """Thesis §6.2.1: HOSVD vs HOOI models of the registered and of the optimised data,
    fitted to unseen people (``folds``-fold by identity): every held-out true face (in the
    true correspondence) projected onto a model of the others (least squares, pose included);
    vertex error to the truth."""
    db = world(identities, drift, seed)
    t0 = time.perf_counter()
    opt = optimize_correspondence(db, iterations=iterations).database
    secs = time.perf_counter() - t0
    truth = np.asarray(db.ground_truth["gt_shapes"], np.float64)
    split = np.array_split(np.random.default_rng(seed).permutation(db.n_identities), folds)
    m3 = min(7, db.n_expressions - 2)
    for name, data in (("as registered (drift)", db), (f"MM-MDL, {iterations} iterations", opt)):
        for method in ("hosvd", "hooi"):
            t1 = time.perf_counter()
            err = []
            for held in split:
                train = np.setdiff1d(np.arange(db.n_identities), held)
                m2 = min(30, len(train) - 1)
                model = build_model(data.subset(train, range(db.n_expressions)), "multilinear",
                                    m2, m3, method=method)
                target = truth[held].reshape(-1, db.n_vertices, 3)
                proj = oracle_projections(model, target)[0]
                err.append(np.linalg.norm(proj - target, axis=-1).ravel())
            e = np.concatenate(err)
            rows.append((f"  {name}: {method.upper()} model ({folds}-fold by identity, m3 = "
                         f"{m3})", time.perf_counter() - t1 + (secs if method == "hosvd" and
                                                               data is opt else 0.0),
                         f"unseen true faces: vertex error median {np.median(e):.3f} mm, mean "
                         f"{e.mean():.3f} mm, < 1 mm {100 * (e < 1).mean():.1f} %"))


NOISE_VARIANTS = {
    "thesis": ("MM-MDL, the thesis's energy and variables (E_R uniform, w_R = 0.5, raw UV; "
               "mesh map)", THESIS_ENERGY),
    "default": ("MM-MDL, facespace defaults (variables in mm)", {}),
    "bounded": ("MM-MDL, facespace defaults, every run within its box (no lazy bounds)",
                {"lazy_bounds": False}),
    "uniform-mm": ("MM-MDL, the thesis's uniform E_R, variables in mm",
                   {"regularizer": "bilaplacian"}),
    "thesis-weight": ("MM-MDL, facespace defaults but the thesis's w_R = 0.5",
                      {"regularization_weight": 0.5}),
    "pca": ("PCA-MDL, facespace defaults otherwise", {"method": "pca"}),
    "regularizer-only": (f"E_R alone (w_C = 0, w_R = {W_R:g}; no MDL term): the regulariser's "
                         "share",
                         {"compactness_weight": 0.0}),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=["mapping", "speed", "memory", "drift", "noise",
                                       "regularization", "nicp", "landscape", "decomposition",
                                       "scale"])
    ap.add_argument("--parallel-shapes", type=int, nargs="+", default=[1, 2],
                    help="speed: one iteration with each K")
    ap.add_argument("--noise-identities", type=int, default=50)
    ap.add_argument("--scale-identities", type=int, default=41,
                    help="scale: people (41 × 25 = 1 025 shapes)")
    ap.add_argument("--scale-intensities", type=int, default=4)
    ap.add_argument("--noise-factors", type=float, nargs="+", default=[0.25, 0.75])
    ap.add_argument("--seed", type=int, default=21, help="world seed (21: test; tune on others)")
    ap.add_argument("--variants", nargs="+", default=list(NOISE_VARIANTS),
                    choices=list(NOISE_VARIANTS))
    ap.add_argument("--identities", type=int, default=50)
    ap.add_argument("--drift-identities", type=int, default=20)
    ap.add_argument("--drift-mm", type=float, default=1.5)
    ap.add_argument("--iterations", type=int, default=3)
    a = ap.parse_args()
    rows = []
    if a.only in (None, "mapping"):
        mapping_rows(rows)
    if a.only in (None, "speed"):
        speed_rows(rows, a.identities, a.parallel_shapes)
    if a.only == "scale":                  # only when asked: one iteration takes ~40 min
        scale_rows(rows, a.scale_identities, a.scale_intensities, a.parallel_shapes)
    if a.only == "memory":                 # its own process: the peak is the process's
        memory_rows(rows, a.identities)
    if a.only in (None, "drift"):
        drift_rows(rows, a.drift_identities, a.drift_mm, a.iterations)
    if a.only in (None, "regularization"):
        regularization_rows(rows, a.drift_identities, a.drift_mm, a.iterations, a.seed)
    if a.only in (None, "nicp"):
        nicp_rows(rows, a.drift_identities, a.iterations, a.seed)
    if a.only in (None, "landscape"):
        landscape_rows(rows, a.drift_identities, a.drift_mm, a.seed)
    if a.only in (None, "decomposition"):
        decomposition_rows(rows, a.drift_identities, a.drift_mm, a.iterations, a.seed)
    if a.only in (None, "noise"):
        noise_rows(rows, a.noise_identities, a.noise_factors, a.iterations, a.seed,
                   [NOISE_VARIANTS[v] for v in a.variants])
    print(f"\nfacespace groupwise benchmark ({platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__})")
    print("\n| step | seconds | notes |\n|---|---:|---|")
    for name, t, note in rows:
        print(f"| {name} | {t:.3f} | {note} |")


if __name__ == "__main__":
    main()
