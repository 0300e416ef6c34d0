"""``facespace landmarks``: train the landmark MRF, predict landmarks of a sequence (§4.1).

Two forms share one sub-command (the first positional decides):

* ``facespace landmarks train DB --out LMKMODEL``
* ``facespace landmarks SEQDIR --model LMKMODEL --out DIR``
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..landmarks.prediction import predict_landmarks_folder, train_landmark_model
from ..reports.summaries import landmark_prediction_line
from ._common import UNSET, console, given, out, progress_bar, simple

#: The prediction flags that override the preset's tracker keywords (their ``dest`` names).
TRACKER_FLAGS = ("shape_prior", "pdm_noise_mm", "pdm_iterations", "prior_only",
                 "estimate_scale", "alignment_restarts")
USAGE = ("facespace landmarks train DB --out LMKMODEL [training options]\n"
         "       facespace landmarks SEQDIR --model LMKMODEL --out DIR [prediction options]")

DESCRIPTION = """\
Landmark prediction for 3D face sequences with a Markov random field (thesis §4.1).

facespace landmarks train DB --out LMKMODEL
    Learn the landmark graph from a registered database (.npz of `facespace synth
    population` / `facespace db`): Gaussians over the curvature descriptor (H, K, shape
    index) at 18 landmarks, over the edge vectors of an anatomical graph, and of the
    landmarks' frame-to-frame motion, plus the mean face. Writes a .npz model.

facespace landmarks SEQDIR --model LMKMODEL --out DIR
    Predict the landmarks of every frame of a sequence folder: `sequence.json` (from
    `facespace synth sequence`) lists the frames, else the sorted .ply/.off/.obj meshes in
    SEQDIR are the frames. The first frame is aligned to the mean face by spin images and ICP,
    label sets are chosen per frame, and max-product belief propagation runs per frame and then
    over the whole sequence with temporal edges. Writes DIR/<scan stem>.lmk.txt per frame
    (`name x y z`, scan coordinates, mm) and DIR/landmarks.json (landmarks, poses, timings and,
    where sequence.json lists ground-truth landmarks, errors and the success rate).

A sequence folder literally named `train` must be given as `./train`."""


def add_parser(sub) -> None:
    p = sub.add_parser("landmarks", help="train the landmark MRF / predict sequence landmarks",
                       usage=USAGE, description=DESCRIPTION,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", nargs="+", metavar="train DB | SEQDIR",
                   help="`train` and a database file, or a sequence folder")
    p.add_argument("--out", required=True,
                   help="train: the model file (.npz); prediction: the output folder")
    p.add_argument("--model", help="prediction: the landmark model file (.npz)")
    t = p.add_argument_group("training options")
    t.add_argument("--smoothing", type=float, default=3.0,
                   help="radius of the curvature descriptors' smoothing, mm (default 3)")
    t.add_argument("--temporal-min", type=float, default=1.0,
                   help="smallest frame-to-frame landmark motion sd, mm (default 1)")
    t.add_argument("--annotations", choices=("auto", "registered", "truth"), default="auto",
                   help="where the training landmarks are: at the registered shapes' landmark "
                        "vertices, or at the stored true correspondence (as manual landmarks "
                        "are); auto: truth when the database stores one (default auto)")
    s = p.add_argument_group("prediction options")
    s.add_argument("--radius", type=float, default=4.0,
                   help="label sphere around the previous frame's landmark, mm (default 4)")
    s.add_argument("--search-radius", type=float, default=18.0,
                   help="first frame: candidates around the aligned mean landmark, mm "
                   "(default 18)")
    s.add_argument("--max-labels", type=int, default=200,
                   help="first frame: most labels per landmark (default 200)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--no-temporal", action="store_true",
                   help="per-frame prediction only (no sequence-wide propagation)")
    s.add_argument("--preset", choices=("default", "thesis"), default="default",
                   help="thesis: the thesis's method alone (no shape prior); default: "
                   "facespace's settings, chosen on validation sequences (default)")
    s.add_argument("--no-shape-prior", dest="shape_prior", action="store_false", default=UNSET,
                   help="without the point-distribution model's shape prior")
    s.add_argument("--pdm-noise", dest="pdm_noise_mm", type=float, default=UNSET,
                   help="noise level of the shape prior's fit, mm (default 2.5; larger trusts "
                   "the PCA prior more)")
    s.add_argument("--pdm-iterations", type=int, default=UNSET,
                   help="the shape prior's fit iterations per frame after the first (default "
                   "30)")
    s.add_argument("--prior-only", choices=("all", "weak", "none"), default=UNSET,
                   help="landmarks returned at the fitted shape prior's position: all (default, "
                   "best on validation), weak (the chin and outer brows; the MRF's scan vertices "
                   "for the rest) or none (the MRF's everywhere)")
    s.add_argument("--estimate-scale", action="store_true", default=UNSET,
                   help="let the first frame's alignment estimate a uniform scale")
    s.add_argument("--alignment-restarts", type=int, default=UNSET,
                   help="first frame: spin-image alignments with this many seeds, the best "
                   "kept (default 3; thesis 1)")
    s.add_argument("--threshold", type=float, default=5.0,
                   help="success: all landmarks of a frame within this error, mm (default 5)")
    p.set_defaults(func=run_landmarks, _landmarks_parser=p)


def run_landmarks(a: argparse.Namespace) -> int:
    """Dispatch on the first positional: ``train DB`` or ``SEQDIR``."""
    p = a._landmarks_parser
    if a.target[0] == "train":
        if len(a.target) != 2:
            p.error("train takes one database: facespace landmarks train DB --out LMKMODEL")
        if a.model:
            p.error("--model is for prediction (facespace landmarks SEQDIR --model ...)")
        return run_train(a, a.target[1])
    if len(a.target) != 1:
        p.error("expected one sequence folder (or `train DB`), got "
                + " ".join(map(repr, a.target)))
    if not a.model:
        p.error("prediction needs --model LMKMODEL")
    return run_predict(a, a.target[0])


def run_train(a: argparse.Namespace, db_path: str) -> int:
    t0 = time.perf_counter()
    with progress_bar() as update:
        model = train_landmark_model(db_path, smoothing_mm=a.smoothing,
                                     temporal_min_mm=a.temporal_min,
                                     annotations=a.annotations,
                                     progress=simple(update, "curvature descriptors"))
    model.save(a.out)
    console.print(f"wrote {a.out}: {model.n_landmarks} landmarks, {len(model.edges)} edges, "
                  f"from {model.n_training} faces ({time.perf_counter() - t0:.1f} s)")
    return 0


def run_predict(a: argparse.Namespace, seq: str) -> int:
    with progress_bar() as update:
        report = predict_landmarks_folder(
            a.model, seq, a.out, threshold_mm=a.threshold, radius_mm=a.radius, seed=a.seed,
            search_radius_mm=a.search_radius, max_labels=a.max_labels,
            temporal=not a.no_temporal, progress=simple(update, "predicting landmarks"),
            preset=a.preset, **given(a, TRACKER_FLAGS))
    out.print(landmark_prediction_line(report, a.threshold))
    console.print(f"wrote {report['n_frames']} landmark files and "
                  f"{Path(a.out) / 'landmarks.json'}")
    return 0
