"""4D commands: ``synth sequence``, ``register-sequence``, ``register-batch``,
``evaluate-sequences``."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..batch.jobs import register_batch
from ..data.database import FaceDatabase
from ..reports.sequences import write_sequence_evaluation
from ..reports.summaries import (raise_for_failures, sequence_batch_lines, sequence_batch_table,
                                 sequence_evaluation_line)
from ..fitting.registration import register_sequence
from ..fitting.sequence import VARIANTS, SequenceOptions
from ..models import default_model_path, load_model
from ..synth.scans import simulate_sequence
from ._common import (UNSET, console, given, option_flags, out, print_table, progress_bar,
                      simple)
from .fit import BOX_PRIOR_FLAGS, add_box_prior_options, add_preset_option


def add_synth_parser(synth_sub) -> None:
    p = synth_sub.add_parser(
        "sequence", help="a simulated 4D sequence (neutral → apex → neutral) with ground truth",
        description="Scan a database subject frame by frame while performing an expression, "
        "like BU-4DFE (25 fps): every action unit with its own onset, apex, offset and easing "
        "(a curve in expression space), spontaneous blinks, optional speech-like mouth motion, "
        "head drift with occasional nods; each frame an independent scan. Writes "
        "DIR/frame_NNNN.ply, DIR/ground_truth/ (template topology and true landmarks per "
        "frame), DIR/simulated_landmarks/ and DIR/sequence.json (per-frame blendshape weights "
        "and, under `timing`, every timing parameter).")
    p.add_argument("--database", required=True, help="a database from `synth population`")
    p.add_argument("--identity", required=True, help="identity id or row number")
    p.add_argument("--expression", required=True, help="expression name, e.g. surprise")
    p.add_argument("--frames", type=int, default=100, help="number of frames (default 100)")
    p.add_argument("--preset", default="di3d", choices=["3dmd", "di3d", "kinect"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fast", action="store_true", help="fast motion (apex within a few frames)")
    p.add_argument("--tongue", action="store_true", help="mouth wide open, tongue visible")
    p.add_argument("--noisy-frames", type=float, default=0.0,
                   help="fraction of frames with 4× scanner noise (default 0)")
    p.add_argument("--no-return", action="store_true",
                   help="the sequence ends at the apex (does not return to neutral)")
    p.add_argument("--head-rotation", type=float, default=3.0,
                   help="amplitude of the head motion, degrees (default 3)")
    p.add_argument("--head-translation", type=float, default=4.0,
                   help="amplitude of the head motion, mm (default 4)")
    p.add_argument("--no-blinks", action="store_true", help="no spontaneous blinks")
    p.add_argument("--blink-rate", type=float, default=15.0,
                   help="spontaneous blinks per minute (default 15)")
    p.add_argument("--speech", action="store_true",
                   help="speech-like jaw and lip motion at 3-6 syllables per second")
    p.add_argument("--head-nods", type=float, default=6.0,
                   help="head nods per minute (default 6; 0: none)")
    p.add_argument("--fps", type=float, default=25.0,
                   help="frame rate, frames per second (default 25, as BU-4DFE)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=run_synth_sequence)


def add_parser(sub) -> None:
    r = sub.add_parser(
        "register-sequence", help="register a 4D sequence with a multilinear model",
        description="Spatial registration of a whole sequence (thesis §4.3): one identity and "
        "an expression curve minimising E_D + w_L E_L + w_T E_T with box priors; per-frame "
        "initial fits, multi-resolution. Writes one mesh per frame (template topology, scan "
        "frame), registration.npz and registration.json into --out.")
    r.add_argument("model", help="model file or 'default'")
    r.add_argument("sequence", help="sequence folder")
    r.add_argument("--landmarks", help="folder of <frame>.lmk.txt (predicted or given; "
                   "default: SEQDIR/simulated_landmarks, where `synth sequence` writes them)")
    _registration_options(r)
    r.add_argument("--out", required=True, help="output folder")
    r.add_argument("--json", help="also write the report here (holds `seconds`)")
    r.set_defaults(func=run_register_sequence)

    b = sub.add_parser(
        "register-batch", help="register many sequences (dask, resumable)",
        description="Register every sequence of a manifest CSV (columns sequence and "
        "optionally landmarks, id; paths relative to the manifest) on dask.distributed. "
        "Finished registrations are skipped; a summary (success counts per variant, error "
        "table) closes the run.")
    b.add_argument("model", help="model file or 'default'")
    b.add_argument("manifest")
    b.add_argument("--out", required=True, help="output folder (one sub-folder per item)")
    b.add_argument("--variants", nargs="+", default=["combined"],
                   help="variants of Table 4.3 to run for every sequence (default combined)")
    _registration_options(b, variant=False)
    b.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    b.add_argument("--scheduler", help="address of an existing dask scheduler")
    b.set_defaults(func=run_register_batch, incremental=True)

    e = sub.add_parser(
        "evaluate-sequences", help="errors of registered sequences against ground truth",
        description="Vertex errors, temporal coherence (consecutive-frame movement, Fig. 4.11), "
        "landmark errors and success counts of registered sequences against their ground-truth "
        "sequence folders (one per registration, same order); optional expression recognition. "
        "The model oracle is the per-frame least-squares projection of the ground truth onto "
        "the registration's model after rigid alignment; a sequence is registered when its "
        "median vertex error is within --oracle-factor × its oracle's (the absolute "
        "--success-mm rule is reported too, and used where the model has no oracle). "
        "Writes the JSON and PNG plots next to it.")
    e.add_argument("registrations", nargs="+", metavar="REGDIR")
    e.add_argument("--ground-truth", nargs="+", required=True, metavar="GTDIR")
    e.add_argument("--landmarks", nargs="+", metavar="LMKDIR",
                   help="predicted landmark folders (default: those the registrations used)")
    e.add_argument("--success-mm", type=float, default=1.5,
                   help="the absolute rule: median vertex error of a successful registration "
                   "(default 1.5 mm)")
    e.add_argument("--oracle-factor", type=float, default=1.5,
                   help="registered: median vertex error at most this × the oracle's (default "
                   "1.5)")
    e.add_argument("--model", help="the registrations' model, for the oracle (default: the one "
                   "recorded in each registration, else the shipped model) and, with "
                   "--train-database, expression recognition")
    e.add_argument("--train-database", help="static database to train the recogniser on")
    e.add_argument("--json", required=True)
    e.set_defaults(func=run_evaluate_sequences)


#: The registration flags of :class:`~facespace.fitting.sequence.SequenceOptions` declared
#: from it (``dest`` = field: help).
SEQUENCE_FLAGS = {
    "temporal_weight": "w_T (the best on validation sequences; thesis 10 000, eq. 4.5; wavelet "
                       "models: 1, eq. 5.8)",
    "landmark_weight": "w_L during the sequence optimisation; the landmarks then also steer "
                       "each frame's pose update (the best on two validation sets with "
                       "predicted landmarks and with accurate, e.g. annotated, ones; thesis 0)",
    "landmark_covariance": "the landmark term of the optimisation and the pose updates: every "
                           "landmark alike (isotropic, thesis) or weighted by the inverse of "
                           "its annotation uncertainty along its contour, across it and the "
                           "normal (annotation; global models)",
    "pose_landmark_weight": "landmark weight of the pose updates alone, when --landmark-weight "
                            "is 0 (global models)",
    "init_landmark_weight": "w_L of the per-frame initial fits",
    "coarse_iterations": "iterations on the coarse vertex subset",
    "fine_iterations": "iterations on all vertices"}
#: The registration flags that override the preset's options (their ``dest`` names).
REGISTRATION_FLAGS = ("variant", *SEQUENCE_FLAGS, "neutral_endpoints", "refine_poses",
                      *BOX_PRIOR_FLAGS)


def _registration_options(r, variant: bool = True) -> None:
    add_preset_option(r)
    if variant:
        option_flags(r, SequenceOptions, {"variant": "Table 4.3 variant (combined: landmarks "
                                          "+ multi-resolution)"}, choices={"variant": VARIANTS})
    option_flags(r, SequenceOptions, SEQUENCE_FLAGS,
                 choices={"landmark_covariance": ("isotropic", "annotation")})
    r.add_argument("--no-neutral-endpoints", dest="neutral_endpoints", action="store_false",
                   default=UNSET, help="the sequence need not start and end neutral")
    r.add_argument("--fixed-poses", dest="refine_poses", action="store_false", default=UNSET,
                   help="keep each frame's pose from the initialisation (thesis); default: "
                   "a rigid update per frame and step")
    add_box_prior_options(r, SequenceOptions, ", global models")


def run_synth_sequence(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    ident = int(a.identity) if a.identity.isdigit() else a.identity
    with progress_bar() as update:
        seq = simulate_sequence(db, ident, a.expression, frames=a.frames, preset=a.preset,
                                seed=a.seed, fast=a.fast, tongue=a.tongue,
                                noisy_frames=a.noisy_frames, return_to_neutral=not a.no_return,
                                head_rotation_deg=a.head_rotation,
                                head_translation_mm=a.head_translation,
                                blinks=not a.no_blinks, blink_rate_per_min=a.blink_rate,
                                speech=a.speech, head_nods_per_min=a.head_nods, fps=a.fps,
                                progress=simple(update, "scanning frames"))
    seq.write(a.out)
    console.print(f"wrote {a.out}: {a.frames} frames of {seq.identity_id} / {a.expression} "
                  f"({a.preset}), apex at frame {seq.apex_frame}")
    return 0


def run_register_sequence(a: argparse.Namespace) -> int:
    model_file = str(default_model_path()) if a.model == "default" else a.model
    model = load_model(model_file)
    with progress_bar() as update:
        reg = register_sequence(model, a.sequence, a.landmarks, preset=a.preset,
                                progress=update, model_name=model_file,
                                **given(a, REGISTRATION_FLAGS))
    reg.write(a.out, model.template.triangles, a.json)
    console.print(f"wrote {a.out}: registered ({reg.preset}) in {reg.seconds:.1f} s, scan "
                  f"distance median {reg.distance_median_mm:.2f} mm")
    return 0


def run_register_batch(a: argparse.Namespace) -> int:
    opts = given(a, REGISTRATION_FLAGS)
    with progress_bar() as update:
        s = register_batch(a.model, a.manifest, a.out, variants=tuple(a.variants),
                           workers=a.workers, scheduler=a.scheduler, preset=a.preset,
                           progress=simple(update, "registering sequences"), **opts)
    print_table(sequence_batch_table(s))
    for line in sequence_batch_lines(s):
        out.print(line)
    raise_for_failures(sum(not r["ok"] for r in s["records"]), len(s["records"]), a.manifest,
                       Path(a.out) / "summary.json")
    return 0


def run_evaluate_sequences(a: argparse.Namespace) -> int:
    report = write_sequence_evaluation(a.registrations, a.ground_truth, a.json, a.landmarks,
                                       a.success_mm, model=a.model,
                                       oracle_factor=a.oracle_factor,
                                       train_database=a.train_database)
    out.print(sequence_evaluation_line(report["summary"], a.success_mm))
    console.print(f"wrote {a.json}")
    return 0
