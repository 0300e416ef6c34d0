"""``facespace morph``, ``synthesize-motion``, ``animate`` and ``recognize``: analyses of
registered motion sequences (thesis §4.4, §4.5.4-4.5.7).

A registered sequence is a folder written by ``facespace register-sequence`` holding
``registration.npz`` (``identity`` (m2,), ``expression`` (F, m3), ``scan_to_model``
(F, 4, 4), ``frames`` (F,), ``expression_label``, ``subject``; format in
:mod:`facespace.io.sequences`); the same multilinear model must be given on the command line.
Reading and selecting sequences and the recognition live in :mod:`facespace.motion`; this
module only parses arguments, calls the library and writes the outputs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..errors import FacespaceError
from ..fitting.engine import landmarks_for, prepare_scan
from ..fitting.static import FitOptions
from ..models import load_model
from ..motion import (
    animate_scan,
    expression_name,
    frame_coefficients,
    load_registered_sequence,
    morph_coefficients,
    recognize_registrations,
    select_by_expression,
)
from ..motion.synthesis import synthesize_motion
from ..viz.animation import write_face_sequence, write_frame_strip
from ..viz.plots import plot_confusion_matrix
from ._common import console, out, write_json


def add_parser(sub) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--fps", type=float, default=12.0, help="GIF frame rate (default 12)")
    common.add_argument("--strip-frames", type=int, default=5,
                        help="evenly spaced frames in the PNG strip (default 5)")
    common.add_argument("--gif-size", type=int, default=320, help="GIF side in pixels (320)")

    m = sub.add_parser("morph", parents=[common], help="morph between two registered frames",
                       description="Expression morphing (thesis §4.4.1, Fig. 4.13): the mean "
                       "identity of two frames (of one subject) with linearly interpolated "
                       "expression coefficients. Writes one PLY per frame, a PNG strip, a GIF "
                       "and morph.json into --out.")
    m.add_argument("model", help="multilinear model file (the one the sequences were "
                   "registered with) or 'default'")
    m.add_argument("regdir_a", help="registered sequence of the start frame")
    m.add_argument("frame_a", help="start frame: index, frame name or 'apex'")
    m.add_argument("regdir_b", help="registered sequence of the end frame")
    m.add_argument("frame_b", help="end frame: index, frame name or 'apex'")
    m.add_argument("--frames", type=int, default=30, help="frames of the morph (default 30)")
    m.add_argument("--out", required=True, help="output folder")
    m.set_defaults(func=run_morph)

    s = sub.add_parser("synthesize-motion", parents=[common],
                       help="new motion sequences from PCAs of identities and expression curves",
                       description="Combined PCA synthesis (thesis §4.4.2, Figs. 4.14-4.15): a "
                       "PCA of the identity vectors and one of the (arc-length resampled) "
                       "expression curves of registered sequences of one expression; varies "
                       "one component by the given multiples of its standard deviation, the "
                       "other space at its mean. Writes per variation one PLY per frame and a "
                       "GIF, one PNG with a row per variation and synthesis.json.")
    s.add_argument("model")
    s.add_argument("regdirs", nargs="+", metavar="REGDIR", help="registered sequences")
    s.add_argument("--expression", help="use only sequences of this expression label")
    s.add_argument("--component", type=int, default=0, help="principal component (0 = first)")
    s.add_argument("--sigmas", type=float, nargs="+", default=[-3.0, 0.0, 3.0],
                   help="variations in standard deviations (default -3 0 3)")
    s.add_argument("--mode", choices=("expression", "identity"), default="expression",
                   help="vary the expression curve (Fig. 4.14) or the identity (Fig. 4.15)")
    s.add_argument("--frames", type=int, help="common length of the resampled curves "
                   "(default: the median frame count)")
    s.add_argument("--out", required=True, help="output folder")
    s.set_defaults(func=run_synthesize)

    a = sub.add_parser("animate", parents=[common],
                       help="animate a static scan with the best-matching registered sequence",
                       description="Static scan animation (thesis §4.4.3, Fig. 4.16): for each "
                       "candidate sequence the scan is fitted with the expression fixed to the "
                       "sequence's first frame and the identity started at the sequence's; the "
                       "candidate whose identity is closest (weighted by the identity-mode "
                       "variability) is transferred. Frames are written in the scan's frame.")
    a.add_argument("model")
    a.add_argument("scan", help="static scan (mesh or point cloud, mm), ideally neutral")
    a.add_argument("--landmarks", required=True, help="landmark file of the scan")
    a.add_argument("regdirs", nargs="+", metavar="REGDIR", help="candidate sequences")
    a.add_argument("--expression", help="use only candidates of this expression label")
    a.add_argument("--box-identity", type=float, default=1.0, help="c2 (default 1)")
    a.add_argument("--coarse-iterations", type=int, default=4)
    a.add_argument("--fine-iterations", type=int, default=3)
    a.add_argument("--max-evaluations", type=int, default=200,
                   help="L-BFGS-B evaluations per fitting iteration (default 200)")
    a.add_argument("--out", required=True, help="output folder")
    a.set_defaults(func=run_animate)

    r = sub.add_parser("recognize", help="classify registered sequences by expression",
                       description="Expression recognition (thesis §4.4.4, §4.5.7; Mpiperis et "
                       "al. 2008): trains a maximum-likelihood landmark classifier on a static "
                       "registered database and classifies each registered sequence at its apex "
                       "frame (middle of the arc-length-resampled expression curve). Writes "
                       "predictions, the confusion matrix (percent, rows = true class) and the "
                       "accuracy to --json and a confusion PNG beside it.")
    r.add_argument("model")
    r.add_argument("database", help="registered static database (training)")
    r.add_argument("regdirs", nargs="+", metavar="REGDIR", help="sequences to classify")
    r.add_argument("--classes", nargs="+", default=["anger", "happiness", "surprise"],
                   help="expression classes (default: anger happiness surprise, Table 4.1)")
    r.add_argument("--landmarks", nargs="+", help="landmark names (default: the 68 Multi-PIE "
                   "points mp68_00..mp68_67)")
    r.add_argument("--intensities", nargs="+",
                   help="training intensity levels, or 'all' (default: the highest level)")
    r.add_argument("--absolute", action="store_true",
                   help="absolute aligned landmark positions (thesis) instead of displacements "
                   "from the subject's neutral face")
    r.add_argument("--neutral", choices=("first-frame", "model"), default="first-frame",
                   help="a sequence's neutral face: its first frame (default) or its identity "
                   "in the model's neutral expression")
    r.add_argument("--pooled-variance", action="store_true",
                   help="one variance for all classes (nearest class mean)")
    r.add_argument("--json", required=True, help="report")
    r.set_defaults(func=run_recognize)


# -- inputs ----------------------------------------------------------------------------------
def _load_multilinear(path):
    return load_model(path, kinds=("multilinear",))


def _read_all(paths, model) -> list:
    return [load_registered_sequence(p, model) for p in paths]


def _select(regs, expression):
    """:func:`~facespace.motion.select_by_expression` with a note on the skipped sequences."""
    def note(skipped: int) -> None:
        if expression and skipped:
            console.print(f"[yellow]note[/yellow]: skipped {skipped} sequence(s) that are not "
                          f"{expression_name(expression)!r}")

    try:
        keep = select_by_expression(regs, expression)
    except FacespaceError:
        note(len(regs))
        raise
    note(len(regs) - len(keep))
    return keep


# -- outputs -----------------------------------------------------------------------------------
def _write_sequence(folder: Path, frames: np.ndarray, triangles, display: np.ndarray,
                    stem: str, a: argparse.Namespace, label: str | None = None,
                    strip: bool = True) -> dict:
    """:func:`~facespace.motion.outputs.write_face_sequence` with the command's picture flags."""
    if a.strip_frames < 1 or a.gif_size < 32:
        raise FacespaceError("--strip-frames must be at least 1 and --gif-size at least 32")
    return write_face_sequence(folder, frames, triangles, display, stem, fps=a.fps,
                               gif_size=a.gif_size, strip_frames=a.strip_frames, label=label,
                               strip=strip)


def _positive_frames(n: int, what: str = "--frames") -> int:
    if n < 2:
        raise FacespaceError(f"{what} must be at least 2, got {n}")
    return n


# -- commands ----------------------------------------------------------------------------------
def run_morph(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    ra, rb = (load_registered_sequence(a.regdir_a, model),
              load_registered_sequence(a.regdir_b, model))
    w3a, fa = frame_coefficients(ra, a.frame_a)
    w3b, fb = frame_coefficients(rb, a.frame_b)
    w2, w3 = morph_coefficients(ra.identity, w3a, rb.identity, w3b,
                                _positive_frames(a.frames))
    notes = []
    if ra.subject != rb.subject:
        notes.append(f"the frames show different subjects ({ra.subject!r}, {rb.subject!r}); "
                     "the morph uses their mean identity")
        console.print(f"[yellow]warning[/yellow]: {notes[-1]}")
    frames = model.reconstruct(w2, w3)
    outdir = Path(a.out)
    files = _write_sequence(outdir / "frames", frames, model.template.triangles, frames,
                            "morph", a, f"{ra.subject} {ra.label} {fa} → {rb.subject} "
                            f"{rb.label} {fb}")
    report = {"model": str(a.model),
              "start": {**ra.describe(), "frame": fa}, "end": {**rb.describe(), "frame": fb},
              "frames": len(frames), "identity_coefficients": w2,
              "expression_coefficients": w3, **files, "warnings": notes}
    write_json(outdir / "morph.json", report)
    out.print(f"wrote {len(frames)} morph frames, {files['strip']} and {files['gif']}")
    return 0


def run_synthesize(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    regs = _select(_read_all(a.regdirs, model), a.expression)
    syn = synthesize_motion(model, regs, a.mode, a.sigmas, a.component, a.frames)
    pca, count = syn.pca, syn.frames
    outdir = Path(a.out)
    rows, variations = [], []
    for s, frames in syn.variations:
        stem = f"{a.mode}_pc{a.component}_{s:+g}sigma"
        files = _write_sequence(outdir / stem, frames, model.template.triangles, frames, stem,
                                a, strip=False)
        rows.append(frames)
        variations.append({"sigma": s, **files})
    overview = write_frame_strip(outdir / "synthesis.png", np.stack(rows),
                                 model.template.triangles, a.strip_frames,
                                 row_labels=[f"{s:+g}σ" for s in a.sigmas],
                                 title=f"{a.expression or 'all sequences'}: {a.mode} "
                                 f"component {a.component} ("
                                 + ("mean expression curve)" if a.mode == "identity"
                                    else "mean identity)"))
    sig = pca.identity_sigmas_ if a.mode == "identity" else pca.curve_sigmas_
    report = {"model": str(a.model), "expression": a.expression, "mode": a.mode,
              "component": a.component, "frames": count,
              "sequences": [r.describe() for r in regs],
              "identity_sigmas": pca.identity_sigmas_, "curve_sigmas": pca.curve_sigmas_,
              "explained_variance_ratio": sig ** 2 / (sig ** 2).sum(),
              "variations": variations, "overview": str(overview)}
    write_json(outdir / "synthesis.json", report)
    out.print(f"wrote {len(a.sigmas)} synthesized sequences of {count} frames from "
              f"{len(regs)} registered sequences; overview {overview}")
    return 0


def run_animate(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    regs = _select(_read_all(a.regdirs, model), a.expression)
    scan = prepare_scan(a.scan)
    v, t = scan.surface.vertices, scan.surface.triangles
    lm = landmarks_for(model.template, a.landmarks, scan)
    opts = FitOptions(box_identity=a.box_identity, coarse_iterations=a.coarse_iterations,
                      fine_iterations=a.fine_iterations, max_evaluations=a.max_evaluations)
    res = animate_scan(model, v, t, lm, [(r.identity, r.expression) for r in regs], opts)
    best = regs[res.best_index]
    outdir = Path(a.out)
    files = _write_sequence(outdir / "frames", res.frames, model.template.triangles,
                            res.model_frames, "animation", a,
                            f"{Path(a.scan).stem} as {best.subject} {best.label}")
    cands = [{**r.describe(), "distance": float(d), "fitted_identity": w,
              "fit_to_scan_mm": fd}
             for r, d, w, fd in zip(regs, res.distances, res.fitted_identities,
                                    res.fit_distance_mm)]
    report = {"model": str(a.model), "scan": str(a.scan), "best": res.best_index,
              "best_sequence": {**best.describe(), "distance": float(res.distances[
                  res.best_index])},
              "distances": res.distances, "candidates": cands,
              "identity_coefficients": res.identity, "expression_coefficients": res.expression,
              "scan_to_model": res.scan_to_model.as_dict(),
              "model_to_scan": res.scan_to_model.inverse().as_dict(),
              "distance_definition": "sqrt(sum_k lambda_k (w2_fit - w2_seq)_k^2 / n) mm, "
                                     "lambda_k the identity-mode eigenvalues, n vertices",
              **files}
    write_json(outdir / "animation.json", report)
    out.print(f"best match {best.subject} ({best.path}), distance "
              f"{res.distances[res.best_index]:.3g} mm; wrote {len(res.frames)} frames, "
              f"{files['gif']}")
    return 0


def run_recognize(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    intensities = None
    if a.intensities:
        if a.intensities == ["all"]:
            intensities = "all"
        else:
            try:
                intensities = [int(k) for k in a.intensities]
            except ValueError:
                raise FacespaceError("--intensities takes integer levels or 'all'") from None
    res = recognize_registrations(model, a.database, a.regdirs, a.classes, a.landmarks,
                                  relative_to_neutral=not a.absolute, intensities=intensities,
                                  pooled_variance=a.pooled_variance, neutral=a.neutral)
    for note in res.pop("notes"):
        kind, text = note.split(": ", 1)
        console.print(f"[yellow]{kind}[/yellow]: {text}")
    acc, cm = res["accuracy"], np.array(res["confusion_matrix"], dtype=float)
    path = Path(a.json)
    png = plot_confusion_matrix(path.with_name(path.stem + "_confusion.png"), cm, res["classes"],
                                None if acc is None else f"classification rate {acc:.2f} %")
    report = {"model": str(a.model), "database": str(a.database), **res,
              "confusion_png": str(png)}
    write_json(path, report)
    out.print(f"classified {len(res['sequences'])} sequences" + ("" if acc is None else
              f": {acc:.2f} % correct over {res['evaluated']}") + f"; wrote {path}")
    return 0
