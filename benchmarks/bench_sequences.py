#!/usr/bin/env python
"""Benchmark: 4D sequences — landmark tracking, sequence registration, motion analyses (issue #4).

Test data: ``--sequences`` (default 30) simulated ``di3d`` sequences of *unseen* identities
(population seed 777; the shipped default 30 × 7 model is trained on seed 2016), the six
expressions in turn, ``--frames`` frames each (default 60), seeds fixed. The landmark model is
trained on the default model's training population, its landmarks at the true correspondence
(``annotations="auto"``, as manual landmarks are). Reported:

* timing of one 100-frame sequence (registration, one core; landmark tracking);
* over all sequences, with predicted landmarks: median vertex error to ground truth and
  fraction below 1 mm, the fraction of sequences registered successfully (issue #11: median
  vertex error ≤ 1.5 × the median of the sequence's per-frame vertex oracle, the least-squares
  projection of each true frame onto the model; the old absolute rule, ≤ 1.5 mm, beside it),
  consecutive-frame movement (fraction below 1 mm, Fig. 4.11), for the defaults, facespace's
  method at the thesis's w_T = 10⁴, and the thesis's method (``preset="thesis"``);
* a row registered from the given landmarks (the simulated annotations) with a landmark term
  w_L = 0.1 (the best with them on validation sequences), which then also steers each
  frame's pose update;
* landmark errors per landmark and the success rate per frame: all 18 landmarks within 5 mm,
  and all landmarks the scanner saw within 5 mm (a landmark in a hole has no data to be found
  on; the occluded ones are listed per frame by the scanner) — of the tracking, and of the
  registrations (the template's landmark vertices of the registered faces); the success
  rate of the thesis's tracker (``--preset thesis``) on the first ``--variant-sequences``;
* success counts of the four variants of Table 4.3 (on the first ``--variant-sequences``);
* consecutive-frame movement of per-frame template fitting (NICP) on a subsequence;
* expression recognition at the apex for {anger, happiness, surprise} and
  {happiness, sadness, surprise}, trained on the static training population.

With ``--only recognition``, expression recognition alone on a test set closer to the thesis's
(Tables 4.1–4.2 classify about 230 BU-4DFE sequences per triplet; the 15 per triplet above
leave a binomial standard error of ±8 points): ``--recognition-people`` test people of seed
777 (default 30; the first five are the people above), each performing the four expressions of
the two triplets (anger, happiness, sadness, surprise) in ``--recognition-frames``-frame di3d
sequences (default 20, neutral → apex → neutral; sequence seeds 10 000 + k), landmarks
tracked, registered with the defaults and with the thesis's preset, classified at the apex;
rates with 95 % Wilson intervals and the confusion matrices. Beside the default classifier:
one trained on the model's projections of the training faces, the noise-aware one (its
registration noise estimated on the *validation* registrations of ``validate_defaults.py
recognition``, computed there if not cached), and the reference without registration (the
true apex frame's surface). The registrations are cached per fitting and tracking code.

Usage: ``python benchmarks/bench_sequences.py [--sequences 30] [--frames 60] [--only tracking]``
(``--only tracking``: the landmark tracking rows alone; ``--only registration``: those, the
default's and the thesis's registration rows and recognition; ``--only timing``: the 100-frame
sequence's timing rows; ``--only recognition``: the larger recognition test). Sequences
are cached in ``benchmarks/.cache/``.
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from facespace.fitting.evaluation import oracle_projections  # noqa: E402
from facespace.fitting.registration import sequence_options  # noqa: E402
from facespace.fitting.sequence import (  # noqa: E402
    SequenceFrame,
    landmarks_of_faces,
    register_sequence,
)
from facespace.models import load_model  # noqa: E402
import facespace  # noqa: E402
from facespace.motion import (LandmarkExpressionClassifier, model_space_database,  # noqa: E402
                              sequence_apex)
from facespace.synth import synthesize_population  # noqa: E402
from facespace.synth.sequence import synthesize_sequence  # noqa: E402

from _cache import cached, model_key, source_key, training_database  # noqa: E402
from validate_defaults import NOISE_AWARE, true_apex, validation_feature_noise  # noqa: E402

EXPRESSIONS = ("anger", "disgust", "fear", "happiness", "sadness", "surprise")
ORACLE_FACTOR = 1.5       # registered: median vertex error ≤ 1.5 × the per-frame oracle's


def frames_of(seq, lms):
    return [SequenceFrame(s.vertices, s.triangles, lm, str(f))
            for f, (s, lm) in enumerate(zip(seq.scans, lms))]


def errors(reg, seq):
    err = np.array([np.linalg.norm(reg.vertices[f] - s.ground_truth, axis=1)
                    for f, s in enumerate(seq.scans)])
    move = np.linalg.norm(np.diff(reg.model_vertices, axis=0), axis=2)
    return err, move


_JOB = None


def _register(job):
    """Worker: one registration, or the oracle of a sequence (``setting`` "oracle": the median
    vertex error of its per-frame vertex oracles); forked, reads the sequences from the
    parent's globals."""
    k, setting, variant = job
    model, seqs, predicted, frames_of = _JOB
    if setting == "oracle":
        truths = np.stack([f.ground_truth for f in seqs[k].scans])
        proj = oracle_projections(model, truths)[0]
        return float(np.median(np.linalg.norm(proj - truths, axis=2)))
    lms = predicted[k] if setting not in GIVEN else [s.landmarks for s in seqs[k].scans]
    r = register_sequence(model, frames_of(seqs[k], lms), options_for(model, setting, variant))
    err, move = errors(r, seqs[k])
    # the landmarks of the registration: the template's landmark vertices, scan frame
    per: dict = {}             # the registration's landmarks (SequenceResult.landmarks)
    lm = landmark_score(landmarks_of_faces(model.template, r.vertices), seqs[k], per)
    r.vertices = r.vertices[:1]          # keep the result small for the pipe
    return {"median": float(np.median(err)), "f1": float((err < 1).mean()),
            "move": float((move < 1).mean()), "seconds": r.seconds, "reg": r,
            "landmarks": lm, "per_landmark": per}


#: the rows: facespace's defaults (w_T = 300, chosen on validation sequences), facespace's
#: method at the thesis's weight, and the thesis's method (`preset="thesis"`: w_T = 10⁴, poses
#: fixed after the initialisation, L-BFGS-B only)
SETTINGS = {"default": ("default", {}),
            "w_T = 10⁴ (thesis weight, facespace method)": ("default", {"temporal_weight": 1e4}),
            "thesis (preset thesis)": ("thesis", {}),
            "given landmarks, w_L = 0.1": ("default", {"landmark_weight": 0.1})}
#: rows registered from the simulated annotations (accurate landmarks with definitional
#: noise; `synth sequence` writes them as simulated_landmarks/) instead of predicted ones
GIVEN = {"given landmarks, w_L = 0.1"}


def options_for(model, setting: str, variant: str = "combined"):
    preset, over = SETTINGS[setting]
    return sequence_options(model, preset, variant=variant, **over)


def landmark_score(pred, seq, per: dict | None = None):
    """Median landmark error (mm), the fraction of frames with all landmarks within 5 mm and
    with all seen landmarks within 5 mm; ``per`` collects (error, seen) per landmark."""
    errs, ok, ok_seen = [], [], []
    for p, s in zip(pred, seq.scans):
        e = {k: np.linalg.norm(p[k] - v) if k in p else np.inf
             for k, v in s.true_landmarks.items() if not k.startswith("mp68_")}
        seen = {k: k not in s.occluded_landmarks for k in e}
        errs += [x for x in e.values() if np.isfinite(x)]
        ok.append(max(e.values()) <= 5.0)
        ok_seen.append(all(x <= 5.0 for k, x in e.items() if seen[k]))
        if per is not None:
            for k, x in e.items():
                per.setdefault(k, []).append((x, seen[k]))
    return float(np.median(errs)), float(np.mean(ok)), float(np.mean(ok_seen))


def print_tracking(lm_scores, thesis_scores, per_landmark) -> None:
    """The landmark tracking's success rates (facespace's and the thesis's tracker) and the
    per-landmark table."""
    n_th = len(thesis_scores)
    print(f"\nlandmarks (tracking): median error {np.median([x[0] for x in lm_scores]):.2f} mm, "
          "success "
          f"(all within 5 mm) {100 * np.mean([x[1] for x in lm_scores]):.1f} % of frames, "
          f"(all seen landmarks within 5 mm) {100 * np.mean([x[2] for x in lm_scores]):.1f} %\n")
    if thesis_scores:
        print(f"landmarks (tracking, --preset thesis: the thesis's method, first {n_th} "
              f"sequences): median error {np.median([x[0] for x in thesis_scores]):.2f} mm, "
              f"success {100 * np.mean([x[1] for x in thesis_scores]):.1f} % of frames "
              f"(facespace's on the same sequences: "
              f"{100 * np.mean([x[1] for x in lm_scores[:n_th]]):.1f} %)\n")
    print("| landmark | median mm | p90 mm | within 5 mm | seen | within 5 mm where seen |\n"
          "|---|---:|---:|---:|---:|---:|")
    for k, v in per_landmark.items():
        e = np.array([x for x, _ in v])
        seen = np.array([y for _, y in v])
        fin = e[np.isfinite(e)]
        print(f"| {k} | {np.median(fin):.2f} | {np.percentile(fin, 90):.2f} | "
              f"{100 * np.mean(e <= 5):.1f} % | {100 * seen.mean():.1f} % | "
              f"{100 * np.mean(e[seen] <= 5):.1f} % |")


def timing_rows(model, lmk, test_db) -> None:
    """The timing table of one 100-frame sequence: registration (defaults, preset thesis) and
    landmark tracking."""
    from facespace.landmarks import predict_sequence_landmarks
    seq100 = cached("seq_timing_100.pkl", lambda: synthesize_sequence(
        test_db, 0, "surprise", frames=100, seed=4))
    t = time.perf_counter()
    lm100 = predict_sequence_landmarks([(s.vertices, s.triangles) for s in seq100.scans], lmk)
    t_lm100 = time.perf_counter() - t
    r100 = register_sequence(model, frames_of(seq100, lm100), options_for(model, "default"))
    err100, move100 = errors(r100, seq100)
    r100t = register_sequence(model, frames_of(seq100, lm100),
                              options_for(model, "thesis (preset thesis)"))
    print(f"100-frame sequence: vertex error median {np.median(err100):.3f} mm, "
          f"consecutive movement < 1 mm {100 * (move100 < 1).mean():.1f} %\n")
    print("| step | seconds | target |\n|---|---:|---|")
    print(f"| register a 100-frame sequence (defaults) | {r100.seconds:.1f} | ≤ 60 s |")
    for k, v in r100.timings.items():
        print(f"| … {k.replace('_', ' ')} | {v:.1f} | |")
    print(f"| register a 100-frame sequence (preset thesis) | {r100t.seconds:.1f} | |")
    print(f"| landmark tracking, 100 frames | {t_lm100:.1f} | ≤ 10 s |")


TRIPLETS = (("anger", "happiness", "surprise"), ("happiness", "sadness", "surprise"))
RECOGNITION_EXPRESSIONS = ("anger", "happiness", "sadness", "surprise")


def _recognition_job(k):
    """Worker (forked; data from the parent's globals): sequence k of the recognition test set
    (simulated, cached), its landmarks tracked, registered with the defaults and with the
    thesis's preset; returns each registration's identity and expression curve."""
    from facespace.landmarks import predict_sequence_landmarks
    model, lmk, test_db, cases, frames = _JOB
    i, e = cases[k]
    seq = cached(f"recog_seq_{i}_{e}_{frames}.pkl", lambda: synthesize_sequence(
        test_db, i, e, frames=frames, seed=10_000 + k))
    lms = predict_sequence_landmarks([(s.vertices, s.triangles) for s in seq.scans], lmk)
    out = {}
    for setting in ("default", "thesis (preset thesis)"):
        r = register_sequence(model, frames_of(seq, lms), options_for(model, setting))
        out[setting] = (r.identity, r.expression)
    # the reference without registration: the simulated apex frame's true surface, the true
    # first (neutral) frame as its neutral face
    out["truth"] = true_apex(seq)
    return out


def classify_at_apex(clf, model, coefficients) -> np.ndarray:
    """The classifier's expression of each registration ``(identity, expression curve)`` at
    its apex, relative to its identity's neutral face (the recogniser's defaults)."""
    apex, neutral = zip(*(sequence_apex(model, w2, curve) for w2, curve in coefficients))
    return clf.predict(clf.landmarks_of(model.template, np.stack(apex)),
                       clf.landmarks_of(model.template, np.stack(neutral)))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % Wilson score interval of a rate k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def recognition_rows(model, people: int, frames: int, processes: int) -> None:
    """Expression recognition (thesis §4.5.7) on ``people`` test people × the four expressions
    of the two triplets: rates with Wilson intervals and confusion matrices, default
    registrations and the thesis's preset."""
    from facespace.landmarks import LandmarkModel
    test_db = cached(f"seq_pop_{people}.pkl",
                     lambda: synthesize_population(people, 4, seed=777))
    train_db = training_database()
    lmk = cached("lmk_model.pkl", lambda: LandmarkModel.train(train_db))
    cases = [(i, e) for i in range(people) for e in RECOGNITION_EXPRESSIONS]
    global _JOB
    _JOB = (model, lmk, test_db, cases, frames)
    t = time.perf_counter()
    key = source_key(facespace.fitting) + source_key(facespace.landmarks) + model_key()

    def register_all() -> list:
        with ProcessPoolExecutor(processes, mp_context=get_context("fork")) as ex:
            return list(ex.map(_recognition_job, range(len(cases))))

    regs = cached(f"recog_regs_{people}_{frames}_{key}.pkl", register_all)
    seconds = time.perf_counter() - t
    projected = model_space_database(model, train_db)
    print(f"\nfacespace expression recognition (thesis §4.5.7): {people} test people (seed 777) "
          f"× {len(RECOGNITION_EXPRESSIONS)} expressions, di3d sequences of {frames} frames, "
          f"tracked landmarks, default 30 × 7 model, classifier trained on the static training "
          f"population with its defaults (other classifiers named); "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"{processes} processes, {seconds:.0f} s (registrations cached: their time is the "
          f"first run's)\n")
    print("| triplet | registrations | sequences | recognised | 95 % interval |\n"
          "|---|---|---:|---:|---|")
    confusions = {}
    for classes in TRIPLETS:
        clf = LandmarkExpressionClassifier.fit(train_db, classes)
        pick = [k for k, (_, e) in enumerate(cases) if e in classes]
        # the noise-aware classifier: trained on the model's projections of the training
        # faces, its full covariance plus the registration's feature noise estimated on the
        # *validation* registrations (validate_defaults.py recognition, seed 555)
        base = LandmarkExpressionClassifier.fit(projected, classes, **NOISE_AWARE)
        aware = LandmarkExpressionClassifier.fit(projected, classes, **NOISE_AWARE,
                                                 noise_covariance=validation_feature_noise(
                                                     base, processes=processes))
        classifiers = {
            "thesis (preset thesis)": (clf, "thesis (preset thesis)"),
            "default": (clf, "default"),
            "default, classifier trained on the model's projections": (
                LandmarkExpressionClassifier.fit(projected, classes), "default"),
            "default, noise-aware classifier (noise from the validation registrations)": (
                aware, "default"),
            "none: the true apex frame (reference)": (clf, "truth"),
            "none: the true apex frame, noise-aware classifier": (aware, "truth")}
        for setting, (c, source) in classifiers.items():
            if source == "truth":
                tpl = model.template
                pred = c.predict(c.landmarks_of(tpl, np.stack([regs[k]["truth"][0]
                                                                for k in pick])),
                                 c.landmarks_of(tpl, np.stack([regs[k]["truth"][1]
                                                                for k in pick])))
            else:
                pred = classify_at_apex(c, model, [regs[k][source] for k in pick])
            truth = [cases[k][1] for k in pick]
            hits = int(sum(p == t for p, t in zip(pred, truth)))
            lo, hi = wilson(hits, len(pick))
            print(f"| {'/'.join(classes)} | {setting} | {len(pick)} | "
                  f"{100 * hits / len(pick):.1f} % | {100 * lo:.1f}–{100 * hi:.1f} % |")
            confusions[("/".join(classes), setting)] = (classes, truth, pred)
    for (name, setting), (classes, truth, pred) in confusions.items():
        print(f"\nconfusion, {name}, {setting} registrations (rows: true, % of the row)\n")
        print("| true \\ recognised | " + " | ".join(classes) + " |\n|---|"
              + "---:|" * len(classes))
        for c in classes:
            row = [p for p, t in zip(pred, truth) if t == c]
            print(f"| {c} | " + " | ".join(f"{100 * np.mean([p == d for p in row]):.1f}"
                                           for d in classes) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=30)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--variant-sequences", type=int, default=10)
    ap.add_argument("--processes", type=int, default=2, help="registrations in parallel")
    ap.add_argument("--recognition-people", type=int, default=30,
                    help="--only recognition: test people (four sequences each; 30: 90 per "
                    "triplet)")
    ap.add_argument("--recognition-frames", type=int, default=20,
                    help="--only recognition: frames per sequence")
    ap.add_argument("--only", choices=["tracking", "registration", "timing", "recognition"],
                    default=None,
                    help="tracking: the landmark tracking rows alone (no registrations); "
                    "registration: those and the default's and the thesis's registration rows "
                    "and recognition (no variants, NICP, 100-frame timing); timing: the "
                    "100-frame sequence's timing rows alone; recognition: the larger "
                    "recognition test alone")
    a = ap.parse_args()
    model = load_model("default")
    if a.only == "recognition":
        recognition_rows(model, a.recognition_people, a.recognition_frames, a.processes)
        return
    n_ids = int(np.ceil(a.sequences / len(EXPRESSIONS)))
    test_db = cached(f"seq_pop_{n_ids}.pkl", lambda: synthesize_population(n_ids, 4, seed=777))
    cases = [(k // len(EXPRESSIONS), EXPRESSIONS[k % len(EXPRESSIONS)])
             for k in range(a.sequences)]

    def make(k):
        i, e = cases[k]
        return cached(f"seq_{i}_{e}_{a.frames}.pkl", lambda: synthesize_sequence(
            test_db, i, e, frames=a.frames, seed=10 + k))

    t0 = time.perf_counter()
    seqs = [make(k) for k in range(a.sequences)]
    print(f"sequences ready ({time.perf_counter() - t0:.0f} s)", flush=True)

    # landmark model and tracking
    from facespace.landmarks import LandmarkModel, predict_sequence_landmarks
    from facespace.landmarks.tracking import tracking_options
    train_db = training_database()          # the shipped model's
    lmk = cached("lmk_model.pkl", lambda: LandmarkModel.train(train_db))
    if a.only == "timing":                  # one 100-frame sequence, alone
        timing_rows(model, lmk, test_db)
        return
    predicted, lm_times = [], []
    for seq in seqs:
        t = time.perf_counter()
        predicted.append(predict_sequence_landmarks([(s.vertices, s.triangles)
                                                     for s in seq.scans], lmk))
        lm_times.append(time.perf_counter() - t)
    per_landmark = {}
    lm_scores = [landmark_score(p, s, per_landmark) for p, s in zip(predicted, seqs)]
    # the thesis's tracker (no shape prior; `facespace landmarks --preset thesis`), on the
    # first --variant-sequences sequences
    n_th = min(a.variant_sequences, len(seqs))
    thesis_scores = [landmark_score(predict_sequence_landmarks(
        [(s.vertices, s.triangles) for s in seqs[k].scans], lmk,
        **tracking_options("thesis")), seqs[k]) for k in range(n_th)]
    print("landmarks", np.median([x[0] for x in lm_scores]), np.mean([x[1] for x in lm_scores]),
          flush=True)
    if a.only == "tracking":
        print(f"\nfacespace landmark tracking: {a.sequences} di3d test sequences × {a.frames} "
              f"frames; {platform.processor() or platform.machine()}, {os.cpu_count()} cores")
        print(f"landmark tracking, {a.frames} frames: median {np.median(lm_times):.1f} s")
        print_tracking(lm_scores, thesis_scores, per_landmark)
        return


    global _JOB
    _JOB = (model, seqs, predicted, frames_of)
    full = a.only is None
    settings = list(SETTINGS) if full else ["default", "thesis (preset thesis)"]
    n_var = min(a.variant_sequences, len(seqs)) if full else 0
    jobs = [(k, "oracle", "") for k in range(len(seqs))]
    jobs += [(k, name, "combined") for name in settings for k in range(len(seqs))]
    jobs += [(k, "default", v) for v in ("base", "base-multires", "base-lmks")
             for k in range(n_var)]
    t = time.perf_counter()
    with ProcessPoolExecutor(a.processes, mp_context=get_context("fork")) as ex:
        results = dict(zip(jobs, ex.map(_register, jobs)))
    print(f"registrations done ({time.perf_counter() - t:.0f} s)", flush=True)
    oracle = [results[(k, "oracle", "")] for k in range(len(seqs))]

    def registered(r, k):
        return r["median"] <= ORACLE_FACTOR * oracle[k]

    rows = {}
    for name in settings:
        rs = [results[(k, name, "combined")] for k in range(len(seqs))]
        rows[name] = (np.median([r["median"] for r in rs]), np.mean([r["f1"] for r in rs]),
                      np.mean([registered(r, k) for k, r in enumerate(rs)]),
                      np.mean([r["median"] <= 1.5 for r in rs]), np.mean([r["move"] for r in rs]),
                      np.median([r["seconds"] for r in rs]))
        print(name, rows[name], flush=True)
    regs_thesis = [results[(k, "thesis (preset thesis)", "combined")]["reg"]
                   for k in range(len(seqs))]
    regs_light = [results[(k, "default", "combined")]["reg"] for k in range(len(seqs))]
    regs_by = {"thesis": regs_thesis, "light": regs_light}
    if full:
        regs_by["given"] = [results[(k, "given landmarks, w_L = 0.1", "combined")]["reg"]
                            for k in range(len(seqs))]
    variants = {}
    for v in ("base", "base-multires", "base-lmks", "combined") if full else ():
        ok = [registered(results[(k, "default", v)], k) for k in range(n_var)]
        variants[v] = (int(np.sum(ok)), len(ok))

    # per-frame template fitting: temporal coherence
    from facespace.data import load_kit
    from facespace.fitting.template_fit import fit_template_to_scan
    tpl = load_kit().template
    sub = seqs[0].scans[: min(20, a.frames)] if full else []
    nicp = []
    for s in sub:
        r = fit_template_to_scan(tpl, s.vertices, s.triangles, s.landmarks,
                                 reference=model.reconstruct())
        nicp.append(s.pose.inverse().apply(r.vertices))
    if full:
        nicp_move = np.linalg.norm(np.diff(np.array(nicp), axis=0), axis=2)
        ours_move = np.linalg.norm(np.diff(regs_light[0].model_vertices[: len(sub)], axis=0),
                                   axis=2)

    # expression recognition at the apex (arc-length middle), trained on the static population;
    # features: landmark displacements from the subject's neutral face (its identity in the
    # model's neutral expression), the classifier's defaults (as `facespace recognize`)
    recog = {}
    for classes in (("anger", "happiness", "surprise"), ("happiness", "sadness", "surprise")):
        clf = LandmarkExpressionClassifier.fit(train_db, classes)
        for label, regs in regs_by.items():
            pick = [k for k, (_, e) in enumerate(cases) if e in classes]
            if not pick:
                recog[("/".join(classes), label)] = float("nan")
                continue
            pred = classify_at_apex(clf, model, [(regs[k].identity, regs[k].expression)
                                                 for k in pick])
            recog[("/".join(classes), label)] = float(np.mean(
                [p == cases[k][1] for p, k in zip(pred, pick)]))

    print(f"\nfacespace sequence benchmark: {a.sequences} di3d sequences × {a.frames} frames, "
          f"unseen identities, default 30 × 7 model" + ("" if full else " (--only registration)"))
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores "
          f"(single-threaded BLAS), Python {platform.python_version()}, numpy {np.__version__}\n")
    if full:
        timing_rows(model, lmk, test_db)
        print(f"| landmark tracking, {a.frames} frames (median) | {np.median(lm_times):.1f} | |\n")
    else:
        print(f"landmark tracking, {a.frames} frames: median {np.median(lm_times):.1f} s\n")
    print(f"per-frame vertex oracle: median over sequences {np.median(oracle):.3f} mm "
          f"(range {min(oracle):.3f}–{max(oracle):.3f})\n")
    print("| setting | median vertex error mm | fraction < 1 mm | registered (≤ 1.5 × oracle) | "
          "registered (≤ 1.5 mm) | movement < 1 mm | median s |\n"
          "|---|---:|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r[0]:.3f} | {100 * r[1]:.1f} % | {100 * r[2]:.0f} % | "
              f"{100 * r[3]:.0f} % | {100 * r[4]:.1f} % | {r[5]:.1f} |")
    for name in settings:
        rs = [results[(k, name, "combined")] for k in range(len(seqs))]
        print(f"landmarks of the registrations ({name}): median error "
              f"{np.median([r['landmarks'][0] for r in rs]):.2f} mm, success (all within 5 mm) "
              f"{100 * np.mean([r['landmarks'][1] for r in rs]):.1f} % of frames, (all seen) "
              f"{100 * np.mean([r['landmarks'][2] for r in rs]):.1f} %")
    print("\n| landmark of the default registrations | median mm | within 5 mm |\n|---|---:|---:|")
    for name in per_landmark:
        e = np.array([x for k in range(len(seqs))
                      for x, _ in results[(k, "default", "combined")]["per_landmark"][name]])
        print(f"| {name} | {np.median(e):.2f} | {100 * np.mean(e <= 5):.1f} % |")
    print_tracking(lm_scores, thesis_scores, per_landmark)
    if full:
        print(f"\nper-frame template fitting (NICP), {len(sub)} frames: movement < 1 mm "
              f"{100 * (nicp_move < 1).mean():.1f} % (ours {100 * (ours_move < 1).mean():.1f} %)")
        print("\n| variant (Table 4.3) | registered |\n|---|---:|")
        for v, (k, n) in variants.items():
            print(f"| {v} | {k} / {n} |")
    labels = {"thesis": "thesis (preset)", "light": "default",
              "given": "given landmarks, w_L = 0.1"}
    print("\n| recognition | " + " | ".join(labels[k] for k in regs_by) + " |\n|---|"
          + "---:|" * len(regs_by))
    for c in ("anger/happiness/surprise", "happiness/sadness/surprise"):
        print(f"| {c} | " + " | ".join(f"{100 * recog[(c, k)]:.1f} %" for k in regs_by) + " |")


if __name__ == "__main__":
    main()
