#!/usr/bin/env python
"""Choosing the defaults on a validation set (issue #10 §4): the static fit's and the sequence
registration's settings that measure best on *validation* people.

Validation data: population seed 555 — neither the default model's training people (seed 2016)
nor the test people whose numbers BENCHMARKS.md reports (seed 777). Fitted with the shipped
default 30 × 7 model, errors against the ground truth in template topology.

* ``static``: ``--scans`` 3dmd scans (unseen people, training expressions), a grid over the
  landmark weight after the first iteration and the tangential pull (``None`` = the author's
  projected-target term), and over the coefficient box ``c`` (thesis: ±1σ) with a Gaussian
  (Mahalanobis) prior of weight ``p`` (issue #11 §5), the weight of the scan-to-model half of
  a symmetric data term, and the same scans with the 68 Multi-PIE landmarks as well; the thesis
  preset as a row. Ranked by the median over scans of the
  per-scan median vertex error.
* ``static-landmarks``: the landmark term's covariance (isotropic, or each landmark's
  annotation uncertainty) over the later landmark weight and the model's error at a
  landmark, on the ``static`` scans (18 named and 68 + named landmarks) and on scans of
  validation people of the model's own training population (issue #11's training-person
  target), ranked by the sum of the four ratios to the vertex oracle.
* ``sequence``: ``--sequences`` di3d sequences (``--frames`` frames, the six expressions in
  turn) with landmarks predicted by the landmark model, over the temporal weight w_T and, at
  w_T = 1000, a landmark term during the optimisation, the tangential pull and the box, and at
  w_T = 300 a Gaussian prior (``--grid prior``: those rows alone; ``--grid around``: the rows
  around the best of them; ``--grid landmarks``: a landmark term in the optimisation and the
  pose updates, with predicted and with given landmarks; ``--grid predicted-landmarks``: the
  landmark weight with predicted landmarks alone; ``--grid init-landmarks``: their weight in
  the per-frame initial fits; ``--grid init-covariance``: their landmark term weighted by
  the annotation uncertainty; ``--grid landmark-covariance``: the predicted landmarks in
  the optimisation and pose updates so weighted; ``landmark-covariance-more``: heavier
  weights; ``--grid landmark-subsets``: only some of the tracked landmarks,
  ``LANDMARK_SUBSETS``). Ranked by
  the fraction registered (median vertex error ≤ 1.5 × the sequence's per-frame vertex oracle,
  issue #11), then the median vertex error.
* ``landmarks``: the landmark tracker's settings on ``--sequences`` di3d sequences of the same
  validation people: the thesis method (no shape prior), the first frame's scale estimate, the
  point-distribution model's noise level (its data-vs-prior balance), the prior's width and its
  iterations. Ranked by the success rate (frames with all 18 landmarks within 5 mm of the true
  ones), then the median landmark error. ``landmark-bias``: the error and per-sequence bias of
  the tracker's landmarks and of the simulated annotations on the ``sequence`` sequences
  (``--expressions``: of those expressions only), and per landmark the tracker's population
  offset and the part of its bias that is shrinkage towards the mean configuration.
  ``pdm-surface``: the landmark PDM fitted (as the tracker fits it) to the first frame's scan
  and to the complete true surface, against the least-squares projection of the true vertices
  onto the PDM, per validation person: whether a landmark error is the scan's or the PDM's.
  ``sequence-floor``: the per-frame static fits of the ``sequence`` sequences to the
  complete noise-free true surface with exact landmarks, to the scans with the simulated
  annotations and with the tracker's landmarks, and the sequence registration from tracked
  and given landmarks, each as a ratio to the sequence's per-frame vertex oracle (where the
  issue's 1.5 × stands against what a surface fit can reach).
  ``tracked-landmark-sets``: the sequence registration of the ``sequence`` sequences from the
  tracker's 18 landmarks, from 86 (its point-distribution model trained with the 68
  Multi-PIE points as landmark rows too) and from the simulated annotations.
  ``alignment``: the first frame's spin-image alignment (restarts, sequential RANSAC
  hypotheses) on the first frames of ``--sequences`` validation sequences (``--frames 3``
  suffices: only frame 0 is used).
* ``recognition``: the expression classifier's settings (training intensities, pooled
  variance, absolute positions, the named landmarks, the neutral face, the apex frame) on the
  anger, happiness, sadness and surprise sequences among ``--sequences``
  validation sequences registered with the defaults from predicted landmarks, for the two
  triplets of Table 4.1.
* ``drift-correction``: the landmark-guided drift correction of registered databases
  (:func:`facespace.groupwise.correct_drift`, issue #11 §5: a candidate for the shipped
  model's training data) on the validation population (seed 555, 10 people × 25 faces,
  annotated with the documented annotation noise, seed 555): its kernel width, the drift's
  prior sd, the annotation covariance (anisotropic or isotropic), ranked by the mean true
  correspondence error after the correction.
* ``groupwise``: the correspondence optimisation's regularisation weight w_R (issue #14) on the
  thesis's §6.2.3 experiment with ``--identities`` validation people of seed 11 (neither the
  groupwise benchmark's test seed 21 nor the seeds above), both noise factors, the true
  correspondence error after every one of ``--iterations`` iterations.

Usage: ``python benchmarks/validate_defaults.py
[static|static-landmarks|sequence|sequence-floor|tracked-landmark-sets|landmarks|landmark-bias|
pdm-surface|alignment|recognition|
drift-correction|groupwise|all]``.
Data are cached in ``benchmarks/.cache/``.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

import facespace as fs  # noqa: E402
from facespace.fitting.evaluation import oracle_projection, oracle_projections  # noqa: E402
from facespace.io.sequences import SequenceFrame  # noqa: E402
from facespace.landmarks import LandmarkModel, predict_sequence_landmarks  # noqa: E402
from facespace.geometry.mesh import vertex_normals  # noqa: E402
from facespace.landmarks.alignment import align_first_frame, mean_face_points  # noqa: E402
from facespace.landmarks.graph import LANDMARK_GRAPH_NODES  # noqa: E402
from facespace.landmarks.tracking import tracking_options  # noqa: E402
from facespace.landmarks.shape_prior import PDMState, fit_shape_prior  # noqa: E402
from facespace.geometry.rigid import similarity_from_points  # noqa: E402
from facespace.motion import (LandmarkExpressionClassifier, model_space_database,  # noqa: E402
                              feature_noise_covariance, temporally_register,
                              sequence_apex)
from facespace.motion.recognition import APEX_RULES, NEUTRAL_RULES  # noqa: E402
from facespace.groupwise import (  # noqa: E402
    DriftCorrectionOptions,
    correct_drift,
    noisy_start,
    optimize_correspondence,
)
from facespace.synth.annotation import annotate_database  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

import facespace.fitting  # noqa: E402
import facespace.landmarks  # noqa: E402
from _cache import cached, model_key, source_key, training_database  # noqa: E402

SEED = 555
EXPRESSIONS = ("anger", "disgust", "fear", "happiness", "sadness", "surprise")
#: The expressions of the two triplets of Tables 4.1-4.2 (recognition uses only these).
RECOGNITION_EXPRESSIONS = ("anger", "happiness", "sadness", "surprise")


def static(scans: int) -> None:
    model = fs.default_model()
    db = cached(f"val_pop_{SEED}_10.pkl",
                lambda: fs.synthesize_population(10, 4, seed=SEED))
    labels = [lab for lab in db.expression_labels]
    rng = np.random.default_rng(SEED)
    picks = [(int(rng.integers(db.n_identities)), labels[int(rng.integers(len(labels)))])
             for _ in range(scans)]
    data = [cached(f"val_scan_{SEED}_{k}.pkl",
                   lambda i=i, e=e, k=k: fs.simulate_scan(db, i, e, preset="3dmd", seed=900 + k))
            for k, (i, e) in enumerate(picks)]
    grid = [("default", {})] + [("thesis preset", "thesis")] + [
        (f"w_L later {wl:g}, tangential {tw}", {"landmark_weight_later": wl,
                                               "tangential_weight": tw})
        for wl, tw in itertools.product((0.0, 0.02, 0.05, 0.15, 0.3, 0.6, 1.2),
                                        (None, 0.01, 0.03, 0.1, 0.3))] + [
        (f"box {c:g}, Mahalanobis prior {p:g}", {"box_identity": c, "box_expression": c,
                                                  "prior_identity": p, "prior_expression": p})
        for c, p in itertools.product((1.0, 2.0, 3.0), (0.0, 0.01, 0.1, 1.0))
        if (c, p) != (1.0, 0.0)] + [
        (f"scan-to-model weight {w:g}", {"scan_to_model_weight": w}) for w in (0.3, 1.0, 3.0)]
    # the same scans with the 68 Multi-PIE landmarks as well as the named ones (an input
    # choice, not a fit setting: the fit uses every landmark it is given)
    data68 = [cached(f"val_scan68_{SEED}_{k}.pkl",
                     lambda i=i, e=e, k=k: fs.simulate_scan(db, i, e, preset="3dmd", seed=900 + k,
                                                            landmark_set="all"))
              for k, (i, e) in enumerate(picks)]
    grid += [("default, 68 + named landmarks", {"_data": data68}),
             ("scan-to-model weight 1, 68 + named landmarks",
              {"_data": data68, "scan_to_model_weight": 1.0})] + [
        (f"w_L later {wl:g}, 68 + named landmarks", {"_data": data68,
                                                     "landmark_weight_later": wl})
        for wl in (0.05, 0.3, 0.6, 1.2)]
    rows = []
    for name, opts in grid:
        errs, secs = [], []
        scans_of = data
        if isinstance(opts, dict) and "_data" in opts:
            opts = dict(opts)
            scans_of = opts.pop("_data")
        for s in scans_of:
            if opts == "thesis":
                r = fs.fit(model, s, preset="thesis")
            else:
                r = fs.fit(model, s, **opts)
            errs.append(np.median(np.linalg.norm(r.vertices - s.ground_truth, axis=1)))
            secs.append(r.seconds)
        rows.append((float(np.median(errs)), name, float(np.median(secs))))
        print(f"  {name}: {rows[-1][0]:.3f} mm", flush=True)
    print(f"\nStatic fit, validation ({scans} scans, seed {SEED}, {platform.processor() or ''}):")
    print("| setting | median vertex error mm | median s/scan |\n|---|---:|---:|")
    for e, name, sec in sorted(rows):
        print(f"| {name} | {e:.3f} | {sec:.2f} |")


def static_landmark_sets(scans: int) -> dict:
    """The four validation scan sets of ``static-landmarks``: ``scans`` 3dmd scans of unseen
    validation people (seed 555) with the 18 named and with the 68 + named landmarks, and of
    validation people of the default model's own training population (seed 2016; those
    ``bench_fitting.py`` reports left out), each with both landmark sets."""
    db = cached(f"val_pop_{SEED}_10.pkl", lambda: fs.synthesize_population(10, 4, seed=SEED))
    labels = [lab for lab in db.expression_labels]
    rng = np.random.default_rng(SEED)
    picks = [(int(rng.integers(db.n_identities)), labels[int(rng.integers(len(labels)))])
             for _ in range(scans)]
    sets = {}
    for lset, tag in (("named", "val_scan"), ("all", "val_scan68")):
        sets[f"unseen, {lset}"] = [
            cached(f"{tag}_{SEED}_{k}.pkl", lambda i=i, e=e, k=k, lset=lset: fs.simulate_scan(
                db, i, e, preset="3dmd", seed=900 + k, landmark_set=lset))
            for k, (i, e) in enumerate(picks)]
    train = training_database()
    # bench_fitting.py's training people: rng 1's draw of `scans` of the 100; the others here
    rng = np.random.default_rng(1)
    reported = set(int(i) for i in rng.choice(train.n_identities, scans, replace=False))
    rng = np.random.default_rng(SEED)
    people = [i for i in range(train.n_identities) if i not in reported][:scans]
    tpicks = [(i, train.expression_labels[int(rng.integers(1, train.n_expressions))])
              for i in people]
    for lset in ("named", "all"):
        sets[f"training people, {lset}"] = [
            cached(f"val_train_scan_{lset}_{k}.pkl", lambda i=i, e=e, k=k, lset=lset:
                   fs.simulate_scan(train, i, e, preset="3dmd", seed=1900 + k,
                                    landmark_set=lset))
            for k, (i, e) in enumerate(tpicks)]
    return sets


def static_landmarks(scans: int, grid_name: str = "all") -> None:
    """The landmark term's covariance (issue #11 §5): isotropic against each landmark's
    annotation uncertainty (``landmark_covariance="annotation"``), over the later landmark
    weight and the model's own error at a landmark ``σ_m``, on two validation sets: the
    ``static`` scans of unseen validation people (seed 555; 18 named, and 68 + named
    landmarks) and scans of validation people *of the model's own training population*
    (seed 2016; the people ``bench_fitting.py`` reports are left out), for the
    training-person target. Reported as the median vertex error and its ratio to the
    median per-scan vertex oracle."""
    model = fs.default_model()
    sets = static_landmark_sets(scans)
    oracle = {name: float(np.median([np.median(np.linalg.norm(
        oracle_projection(model, s.ground_truth)[0] - s.ground_truth, axis=1)) for s in ss]))
        for name, ss in sets.items()}
    # ``--grid references``: the defaults, then the same scans with their *true* landmarks
    # (no annotation noise), then the complete noise-free true surface (subdivided twice) with
    # exact landmarks — what the annotations' noise and the scanner cost
    references = [("default", {}), ("default, the true landmarks", {"_true": True}),
                  ("default, the complete true surface, exact landmarks", {"_floor": True})]
    grid = [("isotropic (previous default)", {"landmark_covariance": "isotropic"})] + [
        (f"isotropic, w_L later {wl:g}", {"landmark_covariance": "isotropic",
                                          "landmark_weight_later": wl}) for wl in (0.6, 1.2)] + [
        (f"annotation, w_L later {wl:g}, σ_m {sm:g}",
         {"landmark_covariance": "annotation", "landmark_weight_later": wl,
          "landmark_model_sd_mm": sm})
        for wl, sm in itertools.product((0.3, 0.6, 1.0, 1.5, 3.0), (0.5, 1.0, 2.0))]
    # ``--grid count``: the landmark term summed, each landmark weighted w/18 however many
    # are given (``landmark_reference_count``), instead of the thesis's mean over them
    count = [("default", {})] + [
        (f"per landmark (L₀ = 18), w_L later {wl:g}, σ_m {sm:g}",
         {"landmark_reference_count": 18, "landmark_weight_later": wl,
          "landmark_model_sd_mm": sm})
        for wl, sm in itertools.product((0.2, 0.3, 0.45), (1.0, 2.0))]
    if grid_name in ("references", "count"):
        grid = references if grid_name == "references" else count
    rows = []
    tri = model.template.triangles
    for name, opts in grid:
        cells = []
        for sname, ss in sets.items():
            errs = []
            for s in ss:
                if opts.get("_floor"):
                    v2, f2 = trimesh.remesh.subdivide(s.ground_truth, tri)
                    v2, f2 = trimesh.remesh.subdivide(v2, f2)
                    r = fs.fit(model, (v2, f2), s.true_landmarks, reject_boundary=False)
                elif opts.get("_true"):
                    r = fs.fit(model, s, s.true_landmarks)
                else:
                    r = fs.fit(model, s, **opts)
                errs.append(np.median(np.linalg.norm(r.vertices - s.ground_truth, axis=1)))
            cells.append((float(np.median(errs)), float(np.median(errs)) / oracle[sname]))
        rows.append((name, cells))
        print(f"  {name}: " + ", ".join(f"{e:.3f} ({r:.2f}×)" for e, r in cells), flush=True)
    print(f"\nLandmark covariance, validation ({scans} scans per set; unseen seed {SEED}, "
          f"training people of seed 2016 not reported by bench_fitting.py):")
    print("vertex oracle (median): " + ", ".join(f"{k} {v:.3f} mm" for k, v in oracle.items()))
    print("| setting | " + " | ".join(sets) + " |\n|---|" + "---:|" * len(sets))
    for name, cells in sorted(rows, key=lambda r: sum(c[1] for c in r[1])):
        print(f"| {name} | " + " | ".join(f"{e:.3f} mm ({r:.2f} ×)" for e, r in cells) + " |")


def drift_correction(grid_name: str = "all", scans: int = 20) -> None:
    """The landmark-guided drift correction's options on the validation population: the true
    correspondence error (mm) of its 250 registered faces before and after, with the 68 +
    named and with the named landmarks annotated. ``--grid models``: instead, 30 × 7 models
    trained on the default model's training faces as registered (drifted), corrected with the
    default options, and in true correspondence, their vertex oracles and default fits on the
    ``static-landmarks`` validation scans with 68 + named landmarks."""
    if grid_name == "models":
        _training_data_models(scans)
        return
    db = cached(f"val_pop_{SEED}_10.pkl", lambda: fs.synthesize_population(10, 4, seed=SEED))
    truth = db.true_shapes
    before = np.linalg.norm(db.shapes - truth, axis=-1)
    print(f"registered (drift): median {np.median(before):.3f} mm, mean {before.mean():.3f}")
    grid = [("default", "all", {}),
            ("annotation covariance", "all", {"covariance": "annotation"})]
    grid += [(f"isotropic, annotation sd {s:g} mm", "all",
              {"covariance": "isotropic", "annotation_sd_mm": s}) for s in (1.0, 2.0, 3.0)]
    grid += [(f"kernel {k:g} mm", "all", {"kernel_mm": k}) for k in (25.0, 50.0)]
    grid += [(f"drift sd {d:g} mm", "all", {"drift_sd_mm": d}) for d in (1.0, 2.5)]
    grid += [("default, named landmarks only", "named", {})]
    annotations = {lset: annotate_database(db, lset, seed=SEED) for lset in ("all", "named")}
    rows = []
    for name, lset, opts in grid:
        t = time.perf_counter()
        names, lm = annotations[lset]
        fixed = correct_drift(db, names, lm, DriftCorrectionOptions(**opts))
        after = np.linalg.norm(fixed.shapes - truth, axis=-1)
        dt = (time.perf_counter() - t) / int(db.present.sum())
        rows.append((name, float(np.median(after)), float(after.mean()),
                     float(np.percentile(after, 90)), dt))
        print(f"  {name}: median {rows[-1][1]:.3f}, mean {rows[-1][2]:.3f} mm", flush=True)
    print(f"\nLandmark-guided drift correction, validation population seed {SEED} "
          f"({int(db.present.sum())} faces; registered: median {np.median(before):.3f} mm, "
          f"mean {before.mean():.3f}, p90 {np.percentile(before, 90):.3f}):")
    print("| setting | median mm | mean mm | p90 mm | s/face |\n|---|---:|---:|---:|---:|")
    for name, med, mean, p90, dt in sorted(rows, key=lambda r: r[2]):
        print(f"| {name} | {med:.3f} | {mean:.3f} | {p90:.3f} | {dt:.3f} |")


def _training_data_models(scans: int) -> None:
    train = training_database()
    fixed = cached("train_pop_100_landmarks.pkl",
                   lambda: fs.landmark_corrected_population(100, 4, seed=2016))
    true = dataclasses.replace(train, shapes=np.asarray(train.true_shapes, np.float32))
    sets = {k: v for k, v in static_landmark_sets(scans).items() if k.endswith("all")}
    print("| training data | drift mean mm | " + " | ".join(
        f"{k}: oracle mm | fit mm (ratio)" for k in sets) + " |\n|---|---:|"
        + "---:|---:|" * len(sets))
    for name, db in (("as registered (drift; the shipped model's data)", train),
                     ("drift corrected at 86 annotated landmarks", fixed),
                     ("true correspondence (not available for real data)", true)):
        model = fs.build_model(db, identity_components=30, expression_components=7)
        drift = float(np.linalg.norm(db.shapes - train.true_shapes, axis=-1).mean())
        cells = []
        for ss in sets.values():
            o = float(np.median([np.median(np.linalg.norm(oracle_projection(
                model, s.ground_truth)[0] - s.ground_truth, axis=1)) for s in ss]))
            e = float(np.median([np.median(np.linalg.norm(
                fs.fit(model, s).vertices - s.ground_truth, axis=1)) for s in ss]))
            cells.append(f"{o:.3f} | {e:.3f} ({e / o:.2f} ×)")
        print(f"| {name} | {drift:.3f} | " + " | ".join(cells) + " |", flush=True)


_JOB = None


def _sequence_job(job):
    """Worker (forked, data from the parent's globals): for ``(k, None)`` the median vertex
    error of sequence k's per-frame vertex oracle (issue #11: registered = median vertex error
    within 1.5 × the oracle's); for ``(k, w_T)`` its registration's median vertex error,
    fraction of consecutive movements < 1 mm and seconds."""
    k, setting = job
    model, seqs, predicted = _JOB
    s, lm = seqs[k], predicted[k]
    truths = np.stack([f.ground_truth for f in s.scans])
    if setting is None:
        proj = oracle_projections(model, truths)[0]
        return float(np.median(np.linalg.norm(proj - truths, axis=2)))
    setting = dict(setting)
    if setting.pop("given landmarks", 0):     # the simulated annotations instead of predictions
        lm = [f.landmarks for f in s.scans]
    subset = setting.pop("landmarks", None)   # only these of the landmarks (LANDMARK_SUBSETS)
    if subset is not None:
        lm = [{n: p for n, p in d.items() if n in LANDMARK_SUBSETS[subset]} for d in lm]
    fr = [SequenceFrame(f.vertices, f.triangles, p, f"frame_{j:04d}")
          for j, (f, p) in enumerate(zip(s.scans, lm))]
    reg = fs.register_sequence(model, fr, **setting)
    err = np.linalg.norm(reg.vertices - truths, axis=2)
    mv = np.linalg.norm(np.diff(reg.registration.model_vertices, axis=0), axis=2)
    return float(np.median(err)), float((mv < 1).mean()), reg.seconds


#: subsets of the tracked landmarks for the sequence registration (``--grid landmark-subsets``):
#: without the chin and outer brows (the least reliable, per-person offsets 1.9-2.3 mm),
#: and the core of eyes, nose and upper lip (offsets 0.85-1.9 mm)
_CORE = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer", "nasion",
         "nose_tip", "right_alar", "left_alar", "subnasale", "upper_lip_center")
LANDMARK_SUBSETS = {
    "no-chin-outer-brows": _CORE + ("right_brow_inner", "left_brow_inner", "right_mouth_corner",
                                    "left_mouth_corner", "lower_lip_center"),
    "core": _CORE,
    "core-mouth": _CORE + ("right_mouth_corner", "left_mouth_corner", "lower_lip_center")}


def _validation_sequence(k):
    """Worker (forked): validation sequence k, simulated and cached (see
    :func:`validation_sequences`)."""
    db, frames, cases = _JOB
    i, e = cases[k]
    cached(f"val_seq_{SEED}_{i}_{e}_{frames}.pkl",
           lambda: fs.simulate_sequence(db, i, e, frames=frames, seed=500 + k))


def _validation_landmarks(job):
    """Worker (forked): the default tracker's landmarks of one validation sequence, cached."""
    name, scans = job
    lmk = _JOB
    cached(name, lambda: predict_sequence_landmarks(scans, lmk))


def validation_sequences(count: int, frames: int, processes: int = 1,
                         expressions: tuple[str, ...] = EXPRESSIONS):
    """The landmark model (of the default model's training people) and ``count`` validation
    di3d sequences (``frames`` frames, the six expressions in turn; only those of
    ``expressions`` are returned, each with the seed it has in the full list), cached; those
    not yet cached are simulated in ``processes`` processes."""
    global _JOB
    n_ids = int(np.ceil(count / len(EXPRESSIONS)))
    db = cached(f"val_seq_pop_{SEED}_{n_ids}.pkl",
                lambda: fs.synthesize_population(n_ids, 4, seed=SEED))
    train_db = training_database()
    lmk = cached("lmk_model.pkl", lambda: LandmarkModel.train(train_db))
    cases = [(k // len(EXPRESSIONS), EXPRESSIONS[k % len(EXPRESSIONS)]) for k in range(count)]
    keep = [k for k, (_, e) in enumerate(cases) if e in expressions]
    if processes > 1:
        _JOB = (db, frames, cases)
        with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
            list(ex.map(_validation_sequence, keep))
    seqs = [cached(f"val_seq_{SEED}_{cases[k][0]}_{cases[k][1]}_{frames}.pkl",
                   lambda k=k: fs.simulate_sequence(db, *cases[k], frames=frames,
                                                    seed=500 + k))
            for k in keep]
    return lmk, seqs


def predicted_landmarks(lmk, seqs, frames: int, processes: int = 1) -> list:
    """The default tracker's landmarks of every sequence, cached per tracker source code
    (those not yet cached predicted in ``processes`` processes)."""
    global _JOB
    tracker = source_key(facespace.landmarks)          # predictions of this tracker code
    names = [f"val_lmk_{SEED}_{s.identity_id}_{s.expression}_{frames}_{tracker}.pkl"
             for s in seqs]
    if processes > 1:
        _JOB = lmk
        with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
            list(ex.map(_validation_landmarks, [
                (n, [(f.vertices, f.triangles) for f in s.scans]) for n, s in zip(names, seqs)]))
    return [cached(n, lambda s=s: predict_sequence_landmarks(
                [(f.vertices, f.triangles) for f in s.scans], lmk))
            for n, s in zip(names, seqs)]


def sequence(count: int, frames: int, weights: tuple[float, ...], processes: int = 2,
             grid: str = "all", expressions: tuple[str, ...] = EXPRESSIONS) -> None:
    model = fs.default_model()
    lmk, seqs = validation_sequences(count, frames, expressions=expressions)
    predicted = predicted_landmarks(lmk, seqs, frames)
    global _JOB
    _JOB = (model, seqs, predicted)
    # the temporal weight, then at the default w_T the settings the static fit's validation
    # changed (issue #11): a landmark term during the optimisation, the tangential pull, the box
    settings = [(("temporal_weight", wt),) for wt in weights] + [
        (("temporal_weight", 1000.0),) + extra for extra in (
            (("landmark_weight", 0.3),), (("tangential_weight", 0.1),),
            (("box_identity", 2.0), ("box_expression", 2.0)),
            (("landmark_weight", 0.3), ("tangential_weight", 0.1), ("box_identity", 2.0),
             ("box_expression", 2.0)))]
    # the Gaussian (Mahalanobis) prior that the static fit gained from, at w_T = 300
    prior_rows = [(("temporal_weight", 300.0),)] + [
        (("temporal_weight", 300.0), ("prior_identity", p), ("prior_expression", p)) + box
        for p, box in ((0.03, ()), (0.1, ()), (0.3, ()),
                       (0.1, (("box_identity", 2.0), ("box_expression", 2.0))))]
    # around the best of those (prior 0.1, ±2σ box): wider boxes, stronger priors, w_T, τ
    box2, box3 = (("box_identity", 2.0), ("box_expression", 2.0)), (("box_identity", 3.0),
                                                                    ("box_expression", 3.0))
    around = [(("temporal_weight", wt), ("prior_identity", p), ("prior_expression", p))
              + box + extra for wt, p, box, extra in (
                  (300.0, 0.3, box2, ()), (300.0, 0.1, box3, ()), (300.0, 0.3, box3, ()),
                  (1000.0, 0.1, box2, ()), (100.0, 0.1, box2, ()),
                  (300.0, 0.1, box2, (("tangential_weight", 0.1),)))]
    # landmarks in the optimisation (and, with them, in each frame's pose update), predicted
    # or given (the simulated annotations: accurate, with definitional noise)
    given = (("given landmarks", 1),)
    landmark_rows = [(), (("landmark_weight", 0.1),), (("landmark_weight", 0.3),),
                     (("pose_landmark_weight", 0.3),), given,
                     given + (("landmark_weight", 0.1),), given + (("landmark_weight", 0.3),),
                     given + (("landmark_weight", 1.0),)]
    # the landmark weight with predicted landmarks alone (after a change of the tracker)
    predicted_rows = [(), (("landmark_weight", 0.03),), (("landmark_weight", 0.1),),
                      (("landmark_weight", 0.3),)]
    # the weight of the predicted landmarks in the per-frame initial fits (default 0.2)
    init_rows = [(), (("init_landmark_weight", 0.05),), (("init_landmark_weight", 0.0),),
                 (("init_landmark_weight", 0.5),)]
    # the per-frame initial fits' landmark term weighted by the annotation uncertainty
    # (the static fit's landmark_covariance; a tracker's errors also run along the contours)
    cov = (("init_landmark_covariance", "annotation"),)
    init_cov_rows = [(), cov, cov + (("init_landmark_weight", 0.5),),
                     cov + (("init_landmark_weight", 1.0),)]
    # the predicted landmarks in the optimisation and the pose updates, weighted by the
    # annotation uncertainty (landmark_covariance; the chin and brows count less along their
    # contours)
    lcov = (("landmark_covariance", "annotation"),)
    landmark_cov_rows = [(), (("landmark_weight", 0.1),)] + [
        lcov + (("landmark_weight", w),) for w in (0.1, 0.3, 1.0)] + [
        lcov + cov + (("landmark_weight", 0.3),)]
    # around the best of those (w_L 1 with the annotation covariance): heavier weights
    landmark_cov_more = [lcov + (("landmark_weight", w),) for w in (1.0, 3.0, 10.0)] + [
        (("landmark_weight", 1.0),), lcov + cov + (("landmark_weight", 3.0),)]
    # only some of the tracked landmarks in the registration (the initial alignment keeps its
    # eye and nose landmarks), at the default weight and a heavier one
    subset_rows = [()] + [(("landmarks", k),) for k in LANDMARK_SUBSETS] + [
        (("landmarks", "core"), ("landmark_weight", 0.3))]
    settings = {"all": settings + prior_rows[1:] + around + landmark_rows[1:],
                "prior": prior_rows, "around": around, "landmarks": landmark_rows,
                "predicted-landmarks": predicted_rows, "init-landmarks": init_rows,
                "init-covariance": init_cov_rows, "landmark-covariance": landmark_cov_rows,
                "landmark-covariance-more": landmark_cov_more,
                "landmark-subsets": subset_rows}[grid]
    jobs = [(k, None) for k in range(len(seqs))] + [(k, st) for st in settings
                                                    for k in range(len(seqs))]
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
        res = dict(zip(jobs, ex.map(_sequence_job, jobs)))
    oracles = [res[(k, None)] for k in range(len(seqs))]
    rows = []
    for st in settings:
        out = [res[(k, st)] for k in range(len(seqs))]
        name = ", ".join(k if k == "given landmarks" else f"{k} {v}" if isinstance(v, str)
                         else f"{k} {v:g}" for k, v in st) or "default"
        med = [o[0] for o in out]
        ok = [m <= 1.5 * orc for m, orc in zip(med, oracles)]
        rows.append((-np.mean(ok), float(np.median(med)), name,
                     float(np.mean([o[1] for o in out])), float(np.median([o[2] for o in out]))))
        print(f"  {name}: registered {100 * np.mean(ok):.0f} %, median {np.median(med):.3f} mm",
              flush=True)
    print(f"\nSequence registration, validation ({len(seqs)} sequences × {frames} frames, seed "
          f"{SEED}):")
    print("| setting | registered (≤ 1.5 × oracle) | median vertex error mm | movements < 1 mm "
          "| s/seq |")
    print("|---|---:|---:|---:|---:|")
    print(f"per-frame vertex oracle: median over sequences {np.median(oracles):.3f} mm")
    for neg_ok, m, name, mv, sec in sorted(rows):
        print(f"| {name} | {-100 * neg_ok:.0f} % | {m:.3f} | {100 * mv:.1f} % | {sec:.1f} |")


_MODELS: dict = {}                 # landmark models by PDM size (grid "pdm")


def _landmark_job(job):
    """Worker (forked): per-frame landmark errors (F, 18) of sequence k tracked with ``opts``
    (a ``pdm_components`` entry picks the landmark model trained with that many PDM
    components)."""
    k, opts = job
    lmk, seqs = _JOB
    opts = dict(opts)
    if "pdm_components" in opts:
        lmk = _MODELS[opts.pop("pdm_components")]
    s = seqs[k]
    try:
        pred = predict_sequence_landmarks([(f.vertices, f.triangles) for f in s.scans], lmk,
                                          **opts)
    except fs.FacespaceError:                     # no alignment: every frame failed
        return np.full((len(s.scans), lmk.n_landmarks), np.inf)
    return np.array([[np.linalg.norm(p[n] - f.true_landmarks[n]) for n in lmk.names]
                     for p, f in zip(pred, s.scans)])


def landmarks(count: int, frames: int, processes: int = 2, grid_name: str = "all") -> None:
    """The landmark tracker's settings, ranked by success rate on validation sequences
    (``grid_name`` "short": the default and the shape prior's balance alone; "trim": the
    PDM fit's trimming of its matches; "prior-only": weak landmarks at the PDM's position)."""
    lmk, seqs = validation_sequences(count, frames)
    global _JOB
    _JOB = (lmk, seqs)
    thesis = tuple(tracking_options("thesis").items())     # --preset thesis
    grid = [(), thesis, (("estimate_scale", True), ("pdm_noise_mm", 1.0)),  # (the old default)
            (("estimate_scale", True),)] + [
        (("pdm_noise_mm", w),) for w in (0.5, 1.0, 1.5, 2.5, 3.0, 4.0)] + [
        (("prior_sigma_mm", 0.5),), (("prior_sigma_mm", 2.0),), (("pdm_iterations", 10),),
        (("extrapolate_mm", float("inf")),), (("conditional_edges", False),)]
    if grid_name == "short":
        grid = [(), (("pdm_noise_mm", 1.5),), (("pdm_noise_mm", 4.0),),
                (("prior_sigma_mm", 0.5),), (("prior_sigma_mm", 2.0),)]
    elif grid_name == "trim":                # the PDM fit's trimming of its matches
        grid = [(), (("pdm_trim", 0.95),), (("pdm_trim", 1.0),)]
    elif grid_name == "prior-only":          # weak landmarks at the fitted PDM's position
        grid = [(), (("prior_only", ("chin",)),),
                (("prior_only", ("chin", "right_brow_outer", "left_brow_outer")),)]
    elif grid_name == "pdm":                 # the point-distribution model's size
        train_db = training_database()
        for c in (120, 250):
            _MODELS[c] = cached(f"lmk_model_pdm{c}.pkl",
                                lambda c=c: LandmarkModel.train(train_db, pdm_components=c))
        grid = [(), (("pdm_components", 120),), (("pdm_components", 250),),
                (("pdm_components", 250), ("pdm_noise_mm", 1.5))]
    elif grid_name in ("prior-all", "prior-more"):   # every landmark at the PDM's position
        train_db = training_database()
        _MODELS[250] = cached("lmk_model_pdm250.pkl",
                              lambda: LandmarkModel.train(train_db, pdm_components=250))
        every = (("prior_only", tuple(lmk.names)),)
        grid = [every, every + (("pdm_components", 250),), every + (("pdm_noise_mm", 4.0),),
                every + (("pdm_points", 2000),), every + (("pdm_iterations", 10),),
                every + (("pdm_trim", 0.95),)]
        if grid_name == "prior-more":        # around the new default (every landmark, 10 its)
            grid = [(), (("pdm_iterations", 20),), (("pdm_components", 250),)]
    if grid_name == "pdm-fit":               # the PDM fit's balance, trimming, iterations
        grid = [(), (("pdm_noise_mm", 2.0),), (("pdm_noise_mm", 3.0),), (("pdm_trim", 0.9),),
                (("pdm_iterations", 30), ("pdm_first_iterations", 30))]
    if grid_name == "pdm-fit-more":          # the best two of "pdm-fit" combined
        grid = [(), (("pdm_trim", 0.9),), (("pdm_trim", 0.9), ("pdm_iterations", 30),
                                           ("pdm_first_iterations", 30))]
    if grid_name == "boundary":              # the PDM fit's matches to the scan's hole rims
        grid = [(), (("pdm_reject_boundary", True),),
                (("pdm_reject_boundary", True), ("pdm_trim", 0.95))]
    jobs = [(k, st) for st in grid for k in range(len(seqs))]
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
        res = dict(zip(jobs, ex.map(_landmark_job, jobs)))
    rows = []
    for st in grid:
        err = np.concatenate([res[(k, st)] for k in range(len(seqs))])
        ok = (err <= 5.0).all(axis=1)
        per_seq = [float((res[(k, st)] <= 5.0).all(axis=1).mean()) for k in range(len(seqs))]
        name = ("thesis method (--preset thesis)" if st == thesis else
                ", ".join(f"{k} {v:g}" if isinstance(v, float) and not isinstance(v, bool)
                          else f"{k} all" if v == tuple(lmk.names)
                          else f"{k} {v}" for k, v in st) or "default")
        rows.append((-float(ok.mean()), float(np.median(err)), name,
                     float(np.min(per_seq)), float(np.percentile(err, 90))))
        within = (err <= 5.0).mean(axis=0)
        worst3 = ", ".join(f"{lmk.names[j]} {100 * within[j]:.0f} %"
                           for j in np.argsort(within)[:3])
        print(f"  {name}: success {100 * ok.mean():.1f} %, median {np.median(err):.2f} mm; "
              f"least often within 5 mm: {worst3}", flush=True)
    print(f"\nLandmark tracking, validation ({count} sequences × {frames} frames, seed {SEED}; "
          "success: all 18 landmarks within 5 mm):")
    print("| setting | success | median error mm | p90 error mm | worst sequence |")
    print("|---|---:|---:|---:|---:|")
    for neg_ok, m, name, worst, p90 in sorted(rows):
        print(f"| {name} | {-100 * neg_ok:.1f} % | {m:.2f} | {p90:.2f} | {100 * worst:.0f} % |")


def alignment(count: int, frames: int, processes: int = 2) -> None:
    """The first frame's spin-image alignment (restarts × sequential RANSAC hypotheses), on the
    first frames of ``count`` validation sequences: the aligned mean face's landmarks against
    the true ones (before any landmark prediction). Failed: median landmark error > 12 mm."""
    lmk, seqs = validation_sequences(count, frames)
    global _JOB
    _JOB = (lmk, seqs)
    before = (("restarts", 1), ("hypotheses", 1), ("spin_icp_iterations", 40))
    grid = [before] + [(("restarts", r), ("hypotheses", h), ("margin_mm", m))
                       for r, h, m in ((1, 2, 0.2), (3, 2, 0.0), (3, 2, 0.2), (3, 2, 0.4),
                                       (5, 2, 0.2))]
    jobs = [(k, st) for st in grid for k in range(len(seqs))]
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
        res = dict(zip(jobs, ex.map(_alignment_job, jobs)))
    print(f"\nFirst-frame alignment, validation ({count} first frames of di3d sequences, seed "
          f"{SEED}; the aligned mean face's 18 landmarks vs the true ones; failed: median > 12 "
          "mm):")
    print("| setting | failed | median of medians mm | worst median mm | s/frame |")
    print("|---|---:|---:|---:|---:|")
    for st in grid:
        med = np.array([res[(k, st)][0] for k in range(len(seqs))])
        sec = np.median([res[(k, st)][1] for k in range(len(seqs))])
        name = ", ".join(f"{k} {v}" for k, v in st)
        print(f"| {name} | {int((med > 12).sum())} of {len(med)} | {np.median(med):.2f} | "
              f"{med.max():.2f} | {sec:.1f} |", flush=True)


def _alignment_job(job):
    """Worker (forked): (median landmark error mm, seconds) of the first-frame alignment."""
    k, opts = job
    lmk, seqs = _JOB
    f = seqs[k].scans[0]
    v, t = np.asarray(f.vertices, float), np.asarray(f.triangles)
    t0 = time.perf_counter()
    to_scan = align_first_frame(              # as track_sequence_landmarks calls it
        v, t, vertex_normals(v, t), cKDTree(v), lmk,
        mean_face_points(lmk, 1500), None, 0, 30, False, **dict(opts))
    sec = time.perf_counter() - t0
    pred = to_scan.apply(lmk.mean_landmarks)
    return float(np.median([np.linalg.norm(pred[j] - f.true_landmarks[n])
                            for j, n in enumerate(lmk.names)])), sec


def landmark_bias(count: int, frames: int, expressions: tuple[str, ...] = EXPRESSIONS) -> None:
    """Error and per-sequence bias of the tracker's landmarks and of the simulated annotations
    (``frame.landmarks``), against the true landmarks, on the validation sequences of
    ``sequence`` (the same cached predictions; only those of ``expressions``); then, per
    landmark, what of the tracker's bias a correction could know without the truth: the
    population's mean offset, and the part that is shrinkage towards the population's mean
    landmark configuration (the slope and R² of each person's mean offset regressed on that
    person's true deviation from the mean configuration, all in the face's own frame)."""
    lmk, seqs = validation_sequences(count, frames, expressions=expressions)
    predicted = predicted_landmarks(lmk, seqs, frames)
    out: dict = {"tracker": ([], []), "annotations": ([], [])}
    offsets, truths = [], []                      # tracker, per frame: (L, 3) in the face frame
    for s, pred in zip(seqs, predicted):
        for name, lms in (("tracker", pred), ("annotations", [f.landmarks for f in s.scans])):
            # offsets in the face's own frame (head pose removed), NaN where not annotated
            d = np.array([[f.pose.inverse().apply_vectors((lm[n] - f.true_landmarks[n])[None])[0]
                           if n in lm else np.full(3, np.nan) for n in lmk.names]
                          for lm, f in zip(lms, s.scans)])
            out[name][0].append(np.linalg.norm(d, axis=2))
            out[name][1].append(np.linalg.norm(np.nanmean(d, axis=0), axis=1))
            if name == "tracker":
                offsets.append(d)
                truths.append(np.array([[f.pose.inverse().apply(f.true_landmarks[n][None])[0]
                                         for n in lmk.names] for f in s.scans]))
    print(f"\nLandmark error and bias, validation ({len(seqs)} sequences × {frames} frames, "
          f"seed {SEED}):")
    print("| landmarks | median error mm | median per-sequence bias mm | frames with all within "
          "5 mm |\n|---|---:|---:|---:|")
    for name, (err, bias) in out.items():
        e = np.concatenate(err)
        ok = np.where(np.isnan(e), 0.0, e) <= 5.0
        print(f"| {name} | {np.nanmedian(e):.2f} | {np.nanmedian(np.array(bias)):.2f} | "
              f"{100 * ok.all(axis=1).mean():.1f} % |")
    people = np.array([s.identity_id for s in seqs])
    frame_people = np.repeat(people, [len(d) for d in offsets])
    d_all, t_all = np.concatenate(offsets), np.concatenate(truths)      # (frames, L, 3)
    ids = sorted(set(people))
    person_bias = np.array([d_all[frame_people == i].mean(0) for i in ids])
    person_dev = np.array([t_all[frame_people == i].mean(0) for i in ids])
    person_dev -= person_dev.mean(0)
    person_bias_c = person_bias - person_bias.mean(0)
    print(f"\nThe tracker's bias, per landmark ({len(ids)} validation people): the population's "
          "mean offset, the median per-sequence offset, and each person's mean offset regressed "
          "on the person's true deviation from the mean configuration (shrinkage: slope < 0)")
    print("| landmark | population offset mm | per-sequence offset mm | slope | R² |")
    print("|---|---:|---:|---:|---:|")
    seq_bias = np.array(out["tracker"][1])                             # (sequences, L)
    for j, n in enumerate(lmk.names):
        x, y = person_dev[:, j].ravel(), person_bias_c[:, j].ravel()
        slope = float(x @ y / (x @ x))
        r2 = 1.0 - float(((y - slope * x) ** 2).sum() / (y ** 2).sum())
        print(f"| {n} | {np.linalg.norm(d_all[:, j].mean(0)):.2f} | "
              f"{np.median(seq_bias[:, j]):.2f} | {slope:+.2f} | {r2:.2f} |")
    # the population's mean offset removed, estimated on the other half of the people
    corrected = d_all.copy()
    for half in (0, 1):
        rest = np.isin(frame_people, ids[half::2])
        corrected[rest] = d_all[rest] - d_all[~rest].mean(0)
    for name, d in (("as tracked", d_all), ("population offset removed (2-fold over people)",
                                            corrected)):
        e = np.linalg.norm(d, axis=2)
        print(f"tracker, {name}: frames with all within 5 mm "
              f"{100 * (e <= 5.0).all(axis=1).mean():.1f} %, median {np.median(e):.2f} mm")


def pdm_surface(count: int, frames: int) -> None:
    """The landmark PDM on the first frame of one validation sequence per person: fitted as
    the tracker fits it (true pose, 30 iterations from the mean) to the scan and to the
    complete true surface, and the least-squares projection of the true vertices (rigidly
    aligned) onto its basis; errors of the chin, the outer brows and the median landmark."""
    lmk, seqs = validation_sequences(count, frames)
    pick = [lmk.names.index(n) for n in ("chin", "right_brow_outer", "left_brow_outer")]
    basis = lmk.pdm_basis.reshape(len(lmk.pdm_sdev), -1).T                 # (3k, c)
    print(f"\nThe landmark PDM on first frames, validation (one {frames}-frame sequence per "
          f"person of {count}, seed {SEED}; true pose): landmark error mm")
    print("| person | fit | chin | right brow outer | left brow outer | median of 18 |")
    print("|---|---|---:|---:|---:|---:|")
    for k in range(0, count, len(EXPRESSIONS)):
        f = seqs[k].scans[0]
        inv = f.pose.inverse()
        truth = np.array([inv.apply(f.true_landmarks[n][None])[0] for n in lmk.names])
        gt = inv.apply(np.asarray(f.ground_truth, float))
        rows = {}
        for name, (v, t) in (("scan", (inv.apply(np.asarray(f.vertices, float)),
                                        np.asarray(f.triangles))),
                             ("true surface", (gt, np.asarray(lmk.triangles)))):
            state = PDMState(np.zeros(len(lmk.pdm_sdev)))
            rows[name] = fit_shape_prior(lmk, cKDTree(v), vertex_normals(v, t), state, 30,
                                         2.5, trim=0.9)
        x = gt[lmk.pdm_vertices]
        x[:lmk.n_landmarks] = truth
        target = x
        for _ in range(5):                    # alternate the projection and a rigid alignment
            c = np.linalg.lstsq(basis, (target - lmk.pdm_mean).ravel(), rcond=None)[0]
            rec = lmk.pdm_mean + (basis @ c).reshape(-1, 3)
            target = similarity_from_points(x, rec, scale=False).apply(x)
        to_truth = similarity_from_points(target, x, scale=False)
        rows["projection of the true vertices"] = to_truth.apply(rec[:lmk.n_landmarks])
        for name, lm in rows.items():
            e = np.linalg.norm(lm - truth, axis=1)
            print(f"| {k // len(EXPRESSIONS)} | {name} | " + " | ".join(f"{e[j]:.2f}"
                                                                    for j in pick)
                  + f" | {np.median(e):.2f} |", flush=True)


def _floor_job(job):
    """Worker (forked): sequence k's per-frame vertex oracle, then on every ``step``-th frame
    a static fit (defaults) to the complete noise-free true surface with the exact landmarks,
    to the scan with the simulated annotations and to the scan with the tracker's landmarks,
    and the sequence registration (defaults) from the tracker's and from the given landmarks
    (w_L 0.1): the median vertex error of each (mm)."""
    k, step = job
    model, seqs, predicted = _JOB
    s, tpl = seqs[k], model.template
    truths = np.stack([f.ground_truth for f in s.scans])
    proj = oracle_projections(model, truths)[0]
    out = {"oracle": float(np.median(np.linalg.norm(proj - truths, axis=2)))}
    picks = range(0, len(s.scans), step)
    fits = {"true surface, exact landmarks": [], "scan, given landmarks": [],
            "scan, tracked landmarks": []}
    for j in picks:
        f, gt = s.scans[j], truths[j]
        exact = {n: gt[i] for n, i in tpl.landmarks.items()}
        for name, scan, lm in (("true surface, exact landmarks", (gt, tpl.triangles), exact),
                               ("scan, given landmarks", (f.vertices, f.triangles),
                                f.landmarks),
                               ("scan, tracked landmarks", (f.vertices, f.triangles),
                                predicted[k][j])):
            r = fs.fit(model, scan, landmarks=lm)
            fits[name].append(np.median(np.linalg.norm(r.vertices - gt, axis=1)))
    out.update({f"static fit: {n}": float(np.median(e)) for n, e in fits.items()})
    for name, lms in (("sequence registration, tracked landmarks", predicted[k]),
                      ("sequence registration, given landmarks",
                       [f.landmarks for f in s.scans])):
        fr = [SequenceFrame(f.vertices, f.triangles, p, f"frame_{j:04d}")
              for j, (f, p) in enumerate(zip(s.scans, lms))]
        reg = fs.register_sequence(model, fr)
        out[name] = float(np.median(np.linalg.norm(reg.vertices - truths, axis=2)))
    return out


def sequence_floor(count: int, frames: int, step: int = 5, processes: int = 2) -> None:
    """Where the sequence target's 1.5 × oracle stands (issue #11): per validation sequence,
    the median vertex error, and its ratio to the per-frame vertex oracle, of static fits of every
    ``step``-th frame — to the complete noise-free true surface with the exact landmarks (what
    a surface fit cannot beat), to the scan with the simulated annotations, to the scan with
    the tracker's landmarks — and of the sequence registration from tracked and from given
    landmarks."""
    model = fs.default_model()
    lmk, seqs = validation_sequences(count, frames)
    predicted = predicted_landmarks(lmk, seqs, frames)
    global _JOB
    _JOB = (model, seqs, predicted)
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
        res = list(ex.map(_floor_job, [(k, step) for k in range(len(seqs))]))
    print(f"\nThe sequence target's floor, validation ({count} sequences × {frames} frames, "
          f"seed {SEED}; static fits of every {step}th frame; default 30 × 7 model):")
    print(f"per-frame vertex oracle: median over sequences "
          f"{np.median([r['oracle'] for r in res]):.3f} mm\n")
    print("| fit | median vertex error mm | ratio to the oracle (median over sequences) | "
          "range | within 1.5 × |\n|---|---:|---:|---|---:|")
    for name in [n for n in res[0] if n != "oracle"]:
        ratio = np.array([r[name] / r["oracle"] for r in res])
        print(f"| {name} | {np.median([r[name] for r in res]):.3f} | {np.median(ratio):.2f} × "
              f"| {ratio.min():.2f}–{ratio.max():.2f} × | {100 * np.mean(ratio <= 1.5):.0f} % |")


def _landmark_sets_job(k):
    """Worker (forked): sequence k's per-frame vertex oracle (mm), the 18 named landmarks'
    errors (F, 18) of the two trackers, and the median vertex error (mm) of the sequence
    registration (defaults) from each landmark set."""
    model, seqs, sets = _JOB
    s = seqs[k]
    truths = np.stack([f.ground_truth for f in s.scans])
    proj = oracle_projections(model, truths)[0]
    out = {"oracle": float(np.median(np.linalg.norm(proj - truths, axis=2))), "errors": {}}
    for name, lms in sets.items():
        lms = lms[k]
        if name.startswith("tracked"):
            out["errors"][name] = np.array([[np.linalg.norm(p[n] - f.true_landmarks[n])
                                             for n in LANDMARK_GRAPH_NODES if n in p]
                                            for p, f in zip(lms, s.scans)])
        fr = [SequenceFrame(f.vertices, f.triangles, p, f"frame_{j:04d}")
              for j, (f, p) in enumerate(zip(s.scans, lms))]
        reg = fs.register_sequence(model, fr)
        out[name] = float(np.median(np.linalg.norm(reg.vertices - truths, axis=2)))
    return out


def tracked_landmark_sets(count: int, frames: int, processes: int = 2) -> None:
    """The sequence registration from more tracked landmarks: the tracker's point-distribution
    model trained with the 68 Multi-PIE points as landmark rows as well (annotated, like the
    18 named, at the true correspondence), so that it returns 86 landmarks, against the
    default 18, and the simulated annotations (the named 18)."""
    model = fs.default_model()
    lmk, seqs = validation_sequences(count, frames)
    train_db = training_database()
    names86 = tuple(lmk.names) + tuple(f"mp68_{i:02d}" for i in range(68))
    lmk86 = cached("lmk_model_86.pkl", lambda: LandmarkModel.train(train_db, names=names86))
    tracker = source_key(facespace.landmarks)
    track86 = [cached(f"val_lmk86_{SEED}_{s.identity_id}_{s.expression}_{frames}_{tracker}.pkl",
                      lambda s=s: predict_sequence_landmarks(
                          [(f.vertices, f.triangles) for f in s.scans], lmk86)) for s in seqs]
    sets = {"tracked, 18 named (default)": predicted_landmarks(lmk, seqs, frames),
            "tracked, 18 named + 68 Multi-PIE": track86,
            "given (the simulated annotations, 18 named)": [[f.landmarks for f in s.scans]
                                                            for s in seqs]}
    global _JOB
    _JOB = (model, seqs, sets)
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
        res = list(ex.map(_landmark_sets_job, range(len(seqs))))
    print(f"\nSequence registration from tracked landmark sets, validation ({len(seqs)} "
          f"sequences × {frames} frames, seed {SEED}; defaults):")
    print(f"per-frame vertex oracle: median over sequences "
          f"{np.median([r['oracle'] for r in res]):.3f} mm\n")
    print("| landmarks | median vertex error mm | ratio to the oracle (median) | within 1.5 × | "
          "tracking: all 18 named within 5 mm |\n|---|---:|---:|---:|---:|")
    for name in sets:
        ratio = np.array([r[name] / r["oracle"] for r in res])
        track = ""
        if name in res[0]["errors"]:
            err = np.concatenate([r["errors"][name] for r in res])
            track = f"{100 * (err <= 5.0).all(axis=1).mean():.1f} %"
        print(f"| {name} | {np.median([r[name] for r in res]):.3f} | {np.median(ratio):.2f} × | "
              f"{100 * np.mean(ratio <= 1.5):.0f} % | {track} |", flush=True)


def _recognition_job(k):
    """Worker (forked): sequence k registered with the defaults from its predicted landmarks;
    its identity and expression curve."""
    model, seqs, predicted = _JOB
    fr = [SequenceFrame(f.vertices, f.triangles, p, f"frame_{j:04d}")
          for j, (f, p) in enumerate(zip(seqs[k].scans, predicted[k]))]
    reg = fs.register_sequence(model, fr).registration
    return reg.identity, reg.expression


def validation_registrations(count: int, frames: int, processes: int = 2):
    """The default model, the validation sequences of the recognition expressions and their
    registrations (identity, expression curve) with the defaults from predicted landmarks
    (cached per fitting and tracking code and model)."""
    model = fs.default_model()
    lmk, seqs = validation_sequences(count, frames, processes, RECOGNITION_EXPRESSIONS)
    predicted = predicted_landmarks(lmk, seqs, frames, processes)
    global _JOB
    _JOB = (model, seqs, predicted)
    key = source_key(facespace.fitting) + source_key(facespace.landmarks) + model_key()

    def register_all() -> list:
        with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
            return list(ex.map(_recognition_job, range(len(seqs))))

    regs = cached(f"val_regs4_{SEED}_{count}_{frames}_{key}.pkl", register_all)
    return model, lmk, seqs, regs


#: The noise-aware classifier (recognize_registrations with noise_covariance): trained on the
#: model's projections, the full covariance without shrinkage plus the registration's feature
#: noise, that shrunk by 0.3 towards its diagonal (chosen by cross-validation over the
#: validation people, ``recognition``'s last table).
NOISE_AWARE = {"full_covariance": True, "shrinkage": 0.0}
NOISE_SHRINKAGE = 0.3


def true_apex(seq) -> tuple[np.ndarray, np.ndarray]:
    """A simulated sequence's true apex face and neutral face (the simulated apex frame's and
    the first frame's true surfaces, template topology, mm)."""
    return seq.scans[seq.apex_frame].ground_truth, seq.scans[0].ground_truth


def noise_pairs(model, clf, seqs, regs, picks) -> tuple[np.ndarray, ...]:
    """Registered and true apex and neutral landmarks of the sequences ``picks`` (the
    registration at its arc-length apex with the model's neutral, the truth at the simulated
    apex frame with the true first frame)."""
    tpl = model.template
    reg = [sequence_apex(model, *regs[k]) for k in picks]
    true = [true_apex(seqs[k]) for k in picks]
    return tuple(clf.landmarks_of(tpl, np.stack([x[i] for x in pairs]))
                 for pairs in (reg, true) for i in (0, 1))


_NOISE_PAIRS: dict = {}


def validation_feature_noise(clf, count: int = 180, frames: int = 20,
                             processes: int = 2) -> np.ndarray:
    """The registration's feature noise covariance for classifier ``clf``, estimated on every
    validation registration of ``recognition`` (seed 555): for the test benchmark."""
    key = (clf.landmark_names, count, frames)
    if key not in _NOISE_PAIRS:                # the validation data are read once
        model, _, seqs, regs = validation_registrations(count, frames, processes)
        _NOISE_PAIRS[key] = noise_pairs(model, clf, seqs, regs, range(len(seqs)))
    return feature_noise_covariance(clf, *_NOISE_PAIRS[key], NOISE_SHRINKAGE)


def recognition(count: int, frames: int, processes: int = 2) -> None:
    """The expression classifier's settings (thesis §4.4.4), on validation sequences registered
    with the defaults from predicted landmarks, classified at the apex of their curves, trained
    on the default model's training population (as ``bench_sequences.py``)."""
    model, lmk, seqs, regs = validation_registrations(count, frames, processes)
    train_db = training_database()
    truth = [s.expression for s in seqs]
    count = len(seqs)
    faces = {(nb, ap): [sequence_apex(model, w2, c, neutral=nb, apex=ap) for w2, c in regs]
             for nb in NEUTRAL_RULES for ap in APEX_RULES}
    # the log-likelihoods summed over a window of the arc-length-resampled curve around its
    # midpoint (2h + 1 of the F + 1 samples apex_expression resamples an even F-frame curve
    # to: 21 for 20 frames) instead of the midpoint alone
    samples = max(3, frames + 1 - frames % 2)
    mid = samples // 2
    for h in (1, 2, 3):
        faces[("model", f"window {h}")] = [
            (model.reconstruct(w2, temporally_register([c], samples)[0, mid - h:mid + h + 1]),
             model.reconstruct(w2, model.neutral_expression)) for w2, c in regs]
    # references without registration: the true surface of the simulated apex frame, the
    # sequence's true first (neutral) frame as its neutral face
    faces[("truth", "truth")] = [true_apex(s) for s in seqs]
    # the defaults before pooling: per-class variance, one for all landmarks, apex only
    old = {"pooled_variance": False, "intensities": None, "per_landmark_variance": False}
    pooled = {"pooled_variance": True, "intensities": None, "per_landmark_variance": False}
    grid = [("per-class variance, apex only, first frame (previous defaults)", old,
             "first-frame"),
            ("intensities all", {**old, "intensities": "all"}, "first-frame"),
            ("intensities 3 4", {**old, "intensities": (3, 4)}, "first-frame"),
            ("pooled variance", pooled, "first-frame"),
            ("absolute positions (thesis)", {**old, "relative_to_neutral": False},
             "first-frame"),
            ("named 18 landmarks", {**old, "landmarks": lmk.names}, "first-frame"),
            ("the model's neutral", old, "model"),
            ("pooled variance, the model's neutral", pooled, "model"),
            ("pooled variance, intensities all", {**pooled, "intensities": "all"},
             "first-frame"),
            ("pooled variance, named 18 landmarks", {**pooled, "landmarks": lmk.names},
             "first-frame"),
            ("pooled variance, intensities all, the model's neutral (defaults: one variance "
             "for all landmarks)",
             {**pooled, "intensities": "all", "per_landmark_variance": False}, "model"),
            ("pooled variance, intensities all, the model's neutral, one variance per landmark",
             {**pooled, "intensities": "all", "per_landmark_variance": True},
             "model"),
            ("per-class variance, intensities all, the model's neutral, one variance per "
             "landmark", {**old, "intensities": "all", "per_landmark_variance": True},
             "model")]
    # the apex frame: the frame farthest from the neutral face instead of the arc-length
    # midpoint (thesis), which blinks and uneven onsets and offsets shift
    defaults = {**pooled, "intensities": "all", "per_landmark_variance": False}
    grid += [("defaults, apex the frame farthest from neutral", defaults, ("model", "farthest")),
             ("defaults, the first frame as neutral, apex the farthest frame from it", defaults,
              ("first-frame", "farthest"))]
    # the neutral face from both ends of the sequence (it starts and ends neutral)
    grid += [("defaults, the mean of the first and last frames as neutral", defaults,
              "endpoints"),
             ("defaults, the mean of the first and last frames as neutral, apex the farthest "
              "frame from it", defaults, ("endpoints", "farthest"))]
    # one full covariance of the landmark coordinates pooled over the classes (LDA), shrunk
    grid += [(f"defaults, full covariance, shrinkage {lam:g}",
              {**defaults, "full_covariance": True, "shrinkage": lam}, "model")
             for lam in (0.03, 0.1, 0.3)]
    # the classifier trained where the registered faces lie: the training faces projected onto
    # the model, one identity per person, the neutral at w3^ne (recognize_registrations'
    # training="model")
    grid += [("defaults, trained on the model's projections", {**defaults, "_db": "model"},
              "model"),
             ("defaults, trained on the model's projections, one variance per landmark",
              {**defaults, "per_landmark_variance": True, "_db": "model"}, "model"),
             ("defaults, trained on the model's projections, endpoints' neutral",
              {**defaults, "_db": "model"}, "endpoints"),
             ("defaults, trained on the model's projections, apex only",
              {**defaults, "intensities": None, "_db": "model"}, "model")]
    grid += [(f"defaults, trained on the model's projections, full covariance, shrinkage {lam:g}",
              {**defaults, "full_covariance": True, "shrinkage": lam, "_db": "model"}, "model")
             for lam in (0.03, 0.1, 0.3)]
    grid += [(f"defaults, log-likelihoods summed over {2 * h + 1} of {samples} resampled frames "
              "around the apex", defaults, ("model", f"window {h}")) for h in (1, 2, 3)]
    grid += [("defaults, trained on the model's projections, log-likelihoods summed over 5 of "
              f"{samples} resampled frames", {**defaults, "_db": "model"}, ("model", "window 2"))]
    grid += [("defaults, the true apex frame and neutral (no registration: the reference)",
              defaults, ("truth", "truth")),
             ("defaults, trained on the model's projections, the true apex frame and neutral",
              {**defaults, "_db": "model"}, ("truth", "truth")),
             ("defaults, full covariance, shrinkage 0.1, the true apex frame and neutral",
              {**defaults, "full_covariance": True, "shrinkage": 0.1}, ("truth", "truth")),
             ("defaults, trained on the model's projections, full covariance, shrinkage 0.1, "
              "the true apex frame and neutral",
              {**defaults, "full_covariance": True, "shrinkage": 0.1, "_db": "model"},
              ("truth", "truth"))]
    dbs = {"faces": train_db, "model": model_space_database(model, train_db)}
    print(f"\nExpression recognition, validation ({count} sequences × {frames} frames, seed "
          f"{SEED}; registered with the defaults from predicted landmarks):")
    print("| setting | anger/happiness/surprise | happiness/sadness/surprise |\n|---|---:|---:|")
    for name, opts, nb in grid:
        accs = []
        for classes in (("anger", "happiness", "surprise"),
                        ("happiness", "sadness", "surprise")):
            fit_opts = {k: v for k, v in opts.items() if k != "_db"}
            clf = LandmarkExpressionClassifier.fit(dbs[opts.get("_db", "faces")], classes,
                                                   **fit_opts)
            pick = [k for k in range(count) if truth[k] in classes]
            key = nb if isinstance(nb, tuple) else (nb, "arc-length")
            right = []
            for k in pick:
                apex, neutral = faces[key][k]
                apex = apex[None] if apex.ndim == 2 else apex        # (frames, n, 3)
                ll = clf.log_likelihoods(clf.landmarks_of(model.template, apex),
                                         clf.landmarks_of(model.template, neutral[None]))
                right.append(clf.classes[int(ll.sum(0).argmax())] == truth[k])
            accs.append(np.mean(right))
        print(f"| {name} | {100 * accs[0]:.1f} % | {100 * accs[1]:.1f} % |", flush=True)
    # the full covariance with the registration's feature noise added, the noise estimated on
    # the other validation people's sequences (k-fold over people: person i in fold i mod k)
    people = np.array([int(s.identity) for s in seqs])
    print(f"\nThe noise-aware classifier (full covariance + the registration's feature noise), "
          f"cross-validated over the {len(set(people))} validation people:")
    print("| training | noise shrinkage | folds | anger/happiness/surprise | "
          "happiness/sadness/surprise |\n|---|---:|---:|---:|---:|")
    for db_name, lam, folds in itertools.product(("model", "faces"), (0.1, 0.3), (2, 5)):
        accs = []
        for classes in (("anger", "happiness", "surprise"),
                        ("happiness", "sadness", "surprise")):
            base = LandmarkExpressionClassifier.fit(dbs[db_name], classes, **NOISE_AWARE)
            right = total = 0
            for fold in range(folds):
                est = [k for k in range(count) if people[k] % folds != fold]
                tst = [k for k in range(count) if people[k] % folds == fold
                       and truth[k] in classes]
                noise = feature_noise_covariance(base, *noise_pairs(model, base, seqs, regs,
                                                                    est), lam)
                clf = LandmarkExpressionClassifier.fit(dbs[db_name], classes, **NOISE_AWARE,
                                                       noise_covariance=noise)
                x, n = noise_pairs(model, clf, seqs, regs, tst)[:2]
                right += int(sum(p == truth[k] for p, k in zip(clf.predict(x, n), tst)))
                total += len(tst)
            accs.append(100 * right / total)
        print(f"| {db_name} | {lam:g} | {folds} | {accs[0]:.1f} % | {accs[1]:.1f} % |",
              flush=True)


GROUPWISE_SEED = 11                    # neither the groupwise benchmark's test seed (21) nor 555


def _groupwise_job(job):
    """Worker: one §6.2.3 run (noise factor f, w_R) on the validation database."""
    identities, f, weight, iterations = job
    db = fs.synthesize_population(identities, 1, seed=GROUPWISE_SEED, drift_mm=0.0)
    db = db.subset(range(identities), range(db.n_expressions))
    start = noisy_start(db, f, seed=GROUPWISE_SEED)
    r = optimize_correspondence(start.database, iterations=iterations,
                                initial_parameters=start.initial_parameters,
                                regularization_weight=weight)
    return [it["correspondence_error_mm"]["mean"] for it in r.iterations]


def groupwise(identities: int, iterations: int, factors, weights, processes: int = 2) -> None:
    """The regularisation weight w_R of the correspondence optimisation (issue #14) on the
    thesis's §6.2.3 experiment (parameter noise f × the mean edge on a clean registration,
    neutral + six apexes) of validation people (seed 11): the true correspondence error after
    every iteration of the thesis's fifteen."""
    jobs = [(identities, f, w, iterations) for f in factors for w in weights]
    with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as pool:
        curves = list(pool.map(_groupwise_job, jobs))
    print(f"\nCorrespondence optimisation, validation (§6.2.3, {identities} × 7 of seed "
          f"{GROUPWISE_SEED}, {iterations} iterations): mean true correspondence error mm")
    print("| f | w_R | start | after 1 | after 3 | after 5 | after 10 | after "
          f"{iterations} | removed after {iterations} | best (iteration) |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (_, f, w, _), c in zip(jobs, curves):
        at = [f"{c[k]:.3f}" if k < len(c) else "–" for k in (0, 1, 3, 5, 10, iterations)]
        best = int(np.argmin(c))
        print(f"| {f} | {w} | " + " | ".join(at) + f" | {100 * (1 - c[-1] / c[0]):.1f} % | "
              f"{c[best]:.3f} ({best}) |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", nargs="?", default="all",
                    choices=["static", "static-landmarks", "sequence", "landmarks",
                             "landmark-bias", "pdm-surface", "sequence-floor",
                             "tracked-landmark-sets",
                             "alignment", "recognition", "drift-correction", "groupwise",
                             "all"])
    ap.add_argument("--scans", type=int, default=20)
    ap.add_argument("--expressions", nargs="+", choices=EXPRESSIONS, default=list(EXPRESSIONS),
                    help="sequence, landmark-bias: the sequences of these expressions only")
    ap.add_argument("--sequences", type=int, default=12)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--weights", type=float, nargs="+", default=[300.0, 1000.0, 3000.0, 1e4])
    ap.add_argument("--processes", type=int, default=2, help="registrations in parallel")
    ap.add_argument("--identities", type=int, default=12, help="groupwise: identities")
    ap.add_argument("--iterations", type=int, default=15, help="groupwise: iterations")
    ap.add_argument("--noise-factors", type=float, nargs="+", default=[0.25, 0.75])
    ap.add_argument("--regularization-weights", type=float, nargs="+",
                    default=[0.5, 2.0, 8.0, 32.0], help="groupwise: the w_R grid")
    ap.add_argument("--grid", choices=["all", "prior", "around", "landmarks",
                                       "predicted-landmarks", "init-landmarks",
                                       "init-covariance", "landmark-covariance",
                                       "landmark-covariance-more", "landmark-subsets",
                                       "references", "count",
                                       "models",
                                       "short",
                                       "trim", "prior-only", "pdm", "prior-all",
                                       "prior-more", "boundary", "pdm-fit",
                                       "pdm-fit-more"],
                    default="all",
                    help="sequence settings: all, only the prior rows and their baseline, "
                    "the rows around the best prior setting, the landmark rows (predicted "
                    "and given landmarks in the optimisation and the pose updates), or the "
                    "landmark weight with predicted landmarks alone, or the predicted landmarks' "
                    "weight in the per-frame initial fits; for landmarks: all, short (the "
                    "default and the shape prior's balance), trim (the PDM fit's trimming) "
                    "or prior-only (weak landmarks at the PDM's position), pdm (its size), "
                    "prior-all (every landmark at the PDM's position, and the PDM fit's "
                    "settings), prior-more (around the new default), boundary (the PDM fit's "
                    "matches to hole rims dropped), pdm-fit (its balance, trim, iterations), "
                    "pdm-fit-more (the best two of those combined)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if a.what in ("static", "all"):
        static(a.scans)
    if a.what == "static-landmarks":
        static_landmarks(a.scans, a.grid)
    if a.what in ("sequence", "all"):
        sequence(a.sequences, a.frames, tuple(a.weights), a.processes, a.grid,
                 tuple(a.expressions))
    if a.what == "landmarks":
        landmarks(a.sequences, a.frames, a.processes, a.grid)
    if a.what == "alignment":
        alignment(a.sequences, a.frames, a.processes)
    if a.what == "recognition":
        recognition(a.sequences, a.frames, a.processes)
    if a.what == "landmark-bias":
        landmark_bias(a.sequences, a.frames, tuple(a.expressions))
    if a.what == "sequence-floor":
        sequence_floor(a.sequences, a.frames, processes=a.processes)
    if a.what == "pdm-surface":
        pdm_surface(a.sequences, a.frames)
    if a.what == "tracked-landmark-sets":
        tracked_landmark_sets(a.sequences, a.frames, a.processes)
    if a.what == "drift-correction":
        drift_correction(a.grid, a.scans)
    if a.what == "groupwise":
        groupwise(a.identities, a.iterations, a.noise_factors, a.regularization_weights,
                  a.processes)
    print(f"\n({time.perf_counter() - t0:.0f} s; {platform.machine()}, {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
