"""``facespace morph``, ``synthesize-motion``, ``animate`` and ``recognize``: analyses of
registered motion sequences (thesis §4.4, §4.5.4-4.5.7).

A registered sequence is a folder written by ``facespace register-sequence`` holding
``registration.npz`` (``identity`` (m2,), ``expression`` (F, m3), ``scan_to_model``
(F, 4, 4), ``frames`` (F,), ``expression_label``, ``subject``; format in
:mod:`facespace.io.sequences`); the same multilinear model must be given on the command line.
Reading and selecting sequences live in :mod:`facespace.motion`, the analyses' folders of
files in :mod:`facespace.reports.motion`; this module only parses arguments, calls the
library and prints what it wrote.
"""
from __future__ import annotations

import argparse

from ..errors import FacespaceError
from ..fitting.static import FitOptions
from ..models import load_model
from ..motion import expression_name, load_registered_sequence, select_by_expression
from ..motion.recognition import APEX_RULES, NEUTRAL_RULES, TRAINING_RULES
from ..reports.motion import (
    Pictures,
    write_animation,
    write_morph,
    write_recognition,
    write_synthesis,
)
from ._common import console, out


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
    r.add_argument("--intensities", nargs="+", default="all",
                   help="training intensity levels, 'all' (default) or 'apex' (each class's "
                   "highest level)")
    r.add_argument("--absolute", action="store_true",
                   help="absolute aligned landmark positions (thesis) instead of displacements "
                   "from the subject's neutral face")
    r.add_argument("--neutral", choices=NEUTRAL_RULES, default="model",
                   help="a sequence's neutral face: its identity in the model's neutral "
                   "expression (default), its first frame, or the mean of its first and last "
                   "frames (endpoints)")
    r.add_argument("--apex", choices=APEX_RULES, default="arc-length",
                   help="a sequence's apex frame: the midpoint of its arc-length-resampled "
                   "expression curve (default, thesis) or the frame farthest from its neutral "
                   "face")
    r.add_argument("--pooled-variance", action=argparse.BooleanOptionalAction, default=True,
                   help="one variance for all classes, i.e. the nearest class mean (default); "
                   "--no-pooled-variance: one per class")
    r.add_argument("--per-landmark-variance", action="store_true",
                   help="one variance per landmark (default: one for all landmarks; the two "
                   "tie on validation sequences)")
    r.add_argument("--full-covariance", action="store_true",
                   help="one full covariance of all landmark coordinates pooled over the "
                   "classes (linear discriminant analysis), shrunk towards the isotropic "
                   "variance by --shrinkage")
    r.add_argument("--shrinkage", type=float, default=0.1,
                   help="shrinkage of --full-covariance, 0-1 (default 0.1)")
    r.add_argument("--training", choices=TRAINING_RULES, default="faces",
                   help="train on the database's faces (default, thesis) or on their "
                   "projections onto the model, where registered sequences' faces lie (model)")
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


def _pictures(a: argparse.Namespace) -> Pictures:
    return Pictures(fps=a.fps, strip_frames=a.strip_frames, gif_size=a.gif_size)


def _warn(report: dict) -> None:
    for w in report.get("warnings", []):
        console.print(f"[yellow]warning[/yellow]: {w}")


# -- commands ----------------------------------------------------------------------------------
def run_morph(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    r = write_morph(model, load_registered_sequence(a.regdir_a, model), a.frame_a,
                    load_registered_sequence(a.regdir_b, model), a.frame_b, a.out, a.frames,
                    _pictures(a), str(a.model))
    _warn(r)
    out.print(f"wrote {r['frames']} morph frames, {r['strip']} and {r['gif']}")
    return 0


def run_synthesize(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    regs = _select(_read_all(a.regdirs, model), a.expression)
    r = write_synthesis(model, regs, a.out, a.mode, a.sigmas, a.component, a.frames,
                        _pictures(a), a.expression, str(a.model))
    out.print(f"wrote {len(a.sigmas)} synthesized sequences of {r['frames']} frames from "
              f"{len(regs)} registered sequences; overview {r['overview']}")
    return 0


def run_animate(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    regs = _select(_read_all(a.regdirs, model), a.expression)
    opts = FitOptions(box_identity=a.box_identity, coarse_iterations=a.coarse_iterations,
                      fine_iterations=a.fine_iterations, max_evaluations=a.max_evaluations)
    r = write_animation(model, a.scan, a.landmarks, regs, a.out, opts, _pictures(a),
                        str(a.model))
    best = r["best_sequence"]
    out.print(f"best match {best['subject']} ({best['registration']}), distance "
              f"{best['distance']:.3g} mm; wrote {r['frames']} frames, {r['gif']}")
    return 0


def run_recognize(a: argparse.Namespace) -> int:
    model = _load_multilinear(a.model)
    r = write_recognition(model, a.database, a.regdirs, a.json, a.classes, str(a.model),
                          landmarks=a.landmarks, relative_to_neutral=not a.absolute,
                          intensities=a.intensities, pooled_variance=a.pooled_variance,
                          per_landmark_variance=a.per_landmark_variance, neutral=a.neutral,
                          apex=a.apex, full_covariance=a.full_covariance,
                          shrinkage=a.shrinkage, training=a.training)
    for note in r["notes"]:
        kind, text = note.split(": ", 1)
        console.print(f"[yellow]{kind}[/yellow]: {text}")
    acc = r["accuracy"]
    out.print(f"classified {len(r['sequences'])} sequences" + ("" if acc is None else
              f": {acc:.2f} % correct over {r['evaluated']}") + f"; wrote {a.json}")
    return 0
