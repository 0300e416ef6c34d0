"""4D face sequences like BU-4DFE (thesis §3.1, §4.5): neutral → apex → neutral, scanned frame by
frame, with per-frame ground truth.

Each frame is an independent simulated scan (:func:`~facespace.synth.scanner.simulate_scan`):
its own noise, holes, cropping and triangulation, no vertex correspondence between frames. The
expression follows an intensity profile ``s(t) ∈ [0, 1]`` with a random onset, apex time,
plateau and offset (random speeds), times the subject's apex blendshape weights of that
expression in the database; the head makes a small, smooth rigid motion in front of the fixed
cameras (so what the views see changes), and the whole sequence has one random pose in scanner
coordinates.

Hard cases of the thesis (§4.5.1–4.5.2) are options: fast motion (the expression within a few
frames), a visible tongue (the mouth opens, teeth and tongue in view), noisy frames, and
sequences that do not return to neutral.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..data.database import FaceDatabase
from ..data.kit import FaceKit, load_kit
from ..errors import FacespaceError
from ..geometry.rigid import RigidTransform
from ..io.atomic import write_text
from ..io.landmarks import write_landmarks
from ..io.meshes import write_mesh
from .population import identity_expression_basis
from .scanner import Scan, ScanOptions, simulate_scan

FORMAT = "facespace-sequence"
VERSION = 1


@dataclass(frozen=True)
class SimulatedSequenceOptions:
    """Seeded options of :func:`synthesize_sequence` (defaults: a BU-4DFE-like sequence)."""

    frames: int = 100
    preset: str = "di3d"
    seed: int = 0
    fast: bool = False                  # the expression within ~15 % of the sequence
    tongue: bool = False                # mouth opens wide: tongue and teeth visible
    noisy_frames: float = 0.0           # fraction of frames with 4× noise and more outliers
    return_to_neutral: bool = True      # False: ends at the apex (no offset)
    start_neutral: bool = True          # False: starts part-way into the expression
    head_rotation_deg: float = 3.0      # amplitude of the smooth head motion
    head_translation_mm: float = 4.0
    landmark_noise_mm: float = 1.0

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.frames < 3:
            raise FacespaceError(f"a sequence needs at least 3 frames, got {self.frames}")
        if not 0 <= self.noisy_frames <= 1:
            raise FacespaceError("noisy_frames must be a fraction in [0, 1]")


def intensity_profile(frames: int, rng: np.random.Generator, fast: bool = False,
                      return_to_neutral: bool = True, start_neutral: bool = True
                      ) -> tuple[np.ndarray, int]:
    """Expression intensity per frame, (F,) in [0, 1], and the apex frame.

    Onset, apex time, plateau and offset are random; the rise and the fall are smooth
    (raised-cosine) ramps with random exponents, so the speed varies over the sequence.
    """
    t = np.linspace(0.0, 1.0, frames)
    if fast:
        width = rng.uniform(0.08, 0.15)
        apex = rng.uniform(0.35, 0.65)
        onset, plateau = apex - width, rng.uniform(0.0, 0.05)
        offset = apex + plateau + width
    else:
        onset = rng.uniform(0.05, 0.2)
        apex = rng.uniform(0.38, 0.55)
        plateau = rng.uniform(0.0, 0.12)
        offset = rng.uniform(max(apex + plateau + 0.15, 0.8), 0.95)
    if not start_neutral:
        onset = -rng.uniform(0.1, 0.3)
    if not return_to_neutral:
        plateau, offset = 2.0, 3.0
    p_up, p_down = rng.uniform(0.7, 1.6), rng.uniform(0.7, 1.6)

    def ramp(x):
        return 0.5 - 0.5 * np.cos(np.pi * np.clip(x, 0, 1))

    s = np.where(t < apex, ramp((t - onset) / (apex - onset)) ** p_up,
                 np.where(t <= apex + plateau, 1.0,
                          ramp((offset - t) / (offset - apex - plateau)) ** p_down))
    mid = min(apex + plateau / 2, 1.0)
    return np.clip(s, 0.0, 1.0), int(np.argmin(np.abs(t - mid)))


def head_motion(frames: int, rng: np.random.Generator, rotation_deg: float = 3.0,
                translation_mm: float = 4.0, center: np.ndarray | None = None
                ) -> list[RigidTransform]:
    """A smooth small rigid head motion: a sum of two random sinusoids per axis."""
    t = np.linspace(0, 1, frames)[:, None]
    c = np.zeros(3) if center is None else np.asarray(center, float)

    def wave(amp):
        out = np.zeros((frames, 3))
        for _ in range(2):
            f = rng.uniform(0.3, 1.5, 3)
            ph = rng.uniform(0, 2 * np.pi, 3)
            out += amp * rng.uniform(0.2, 0.5, 3) * np.sin(2 * np.pi * f * t + ph)
        return out - out[:1]          # the first frame is the reference pose

    rot = wave(np.radians(rotation_deg))
    tr = wave(translation_mm)
    out = []
    for r, d in zip(rot, tr):
        m = Rotation.from_rotvec(r).as_matrix()
        out.append(RigidTransform(m, d + c - m @ c, 1.0))
    return out


@dataclass
class Sequence:
    """A synthetic 4D sequence: one :class:`Scan` per frame plus the generating values."""

    scans: list[Scan]
    intensity: np.ndarray            # (F,) expression intensity profile
    apex_frame: int
    expression_weights: np.ndarray   # (F, 53) kit blendshape weights per frame
    identity: int
    identity_id: str
    expression: str
    options: SimulatedSequenceOptions

    @property
    def frames(self) -> list[Scan]:
        """The scans, one per frame (same as ``scans``)."""
        return self.scans

    def write(self, out_dir: str | Path) -> Path:
        """Write the folder layout read by ``facespace landmarks`` and ``register-sequence``:

        ``frame_0000.ply`` … (scans), ``ground_truth/frame_0000.ply`` (template topology, scan
        frame) and ``.lmk.txt`` (true landmarks), ``simulated_landmarks/frame_0000.lmk.txt``
        (noisy, occluded ones omitted: what a person would click) and ``sequence.json``.
        Every file is written atomically; ``sequence.json`` last.
        """
        out = Path(out_dir)
        frames = []
        for f, s in enumerate(self.scans):
            name = f"frame_{f:04d}"
            write_mesh(out / f"{name}.ply", s.vertices, s.triangles)
            write_mesh(out / "ground_truth" / f"{name}.ply", s.ground_truth,
                       load_kit().template.triangles)
            write_landmarks(out / "ground_truth" / f"{name}.lmk.txt", s.true_landmarks)
            write_landmarks(out / "simulated_landmarks" / f"{name}.lmk.txt", s.landmarks)
            frames.append({"scan": f"{name}.ply", "ground_truth": f"ground_truth/{name}.ply",
                           "landmarks_ground_truth": f"ground_truth/{name}.lmk.txt",
                           "landmarks": f"simulated_landmarks/{name}.lmk.txt",
                           "pose": s.pose.as_dict(), "intensity": float(self.intensity[f]),
                           "expression_weights": self.expression_weights[f].tolist(),
                           "occluded_landmarks": list(s.occluded_landmarks),
                           "vertices": int(len(s.vertices))})
        meta = {"format": FORMAT, "version": VERSION, "identity": self.identity,
                "identity_id": self.identity_id, "expression": self.expression,
                "apex_frame": self.apex_frame, "frames": frames,
                "options": asdict(self.options)}
        write_text(out / "sequence.json", json.dumps(meta, indent=1) + "\n")
        return out


def synthesize_sequence(db: FaceDatabase, identity: int | str, expression: str,
                        options: SimulatedSequenceOptions | None = None, kit: FaceKit | None = None,
                        progress: Callable[[int, int], None] | None = None,
                        **overrides) -> Sequence:
    """Simulate a 4D sequence of one database subject performing one expression.

    Parameters
    ----------
    db : FaceDatabase
        A synthetic database with ground truth (``identity_coefficients``,
        ``expression_weights``), e.g. from :func:`~facespace.synth.synthesize_population`.
    identity : int or str
        Index or id of the subject.
    expression : str
        Expression name (``surprise``); the apex is the subject's highest intensity of it.
    options : SimulatedSequenceOptions
        ``overrides`` replace single fields.
    """
    opt = SimulatedSequenceOptions(**{**asdict(options or SimulatedSequenceOptions()), **overrides})
    opt.validate()
    kit = kit or load_kit()
    gt = db.ground_truth
    if "identity_coefficients" not in gt or "expression_weights" not in gt:
        raise FacespaceError("the database has no generating coefficients (ground truth): "
                             "sequences are synthesised from a `facespace synth population`")
    i = db.identity_index(identity)
    rows = [e for e, n in enumerate(db.expression_names) if n == expression]
    if not rows:
        known = sorted(set(db.expression_names) - {"neutral"})
        raise FacespaceError(f"unknown expression {expression!r} (known: {', '.join(known)})")
    apex_row = max(rows, key=lambda e: db.expression_intensities[e])
    w_apex = np.asarray(gt["expression_weights"][i, apex_row], float)
    rng = np.random.default_rng([opt.seed, i, 4])
    s, apex_frame = intensity_profile(opt.frames, rng, opt.fast, opt.return_to_neutral,
                                      opt.start_neutral)
    weights = s[:, None] * w_apex[None]
    names = list(kit.expression_names)
    if opt.tongue:
        weights[:, names.index("jawOpen")] = np.maximum(weights[:, names.index("jawOpen")],
                                                        0.7 * s)
    weights = np.clip(weights, 0.0, 1.0)
    w_id = np.asarray(gt["identity_coefficients"][i], float)
    neutral, used, deltas = identity_expression_basis(w_id, kit)
    faces = neutral[None] + np.tensordot(weights[:, used], deltas, 1)        # (F, n, 3)
    motion = head_motion(opt.frames, rng, opt.head_rotation_deg, opt.head_translation_mm,
                         neutral.mean(0))
    # one random pose of the whole sequence in scanner coordinates: the rotation (about the
    # face centre) before scanning, the translation after (the crop stays on the face)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rot = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 15))).as_matrix()
    c = neutral.mean(0)
    world = RigidTransform(rot, c - rot @ c, 1.0)
    shift = RigidTransform(np.eye(3), rng.uniform(-1, 1, 3) * 40, 1.0)
    noisy = rng.random(opt.frames) < opt.noisy_frames
    scans = []
    for f in range(opt.frames):
        sc = simulate_scan(faces[f], w_id, weights[f], ScanOptions(
            preset=opt.preset, seed=int(rng.integers(2**31)), pose=False,
            noise_scale=4.0 if noisy[f] else 1.0, landmark_noise_mm=opt.landmark_noise_mm),
            kit=kit, head_motion=world.compose(motion[f]))
        scans.append(_moved(sc, shift))
        if progress:
            progress(f + 1, opt.frames)
    return Sequence(scans, s, apex_frame, weights, i, db.identity_ids[i], expression, opt)


def _moved(scan: Scan, t: RigidTransform) -> Scan:
    """The scan and all its ground truth after a rigid motion ``t``."""
    return replace(scan, vertices=t.apply(scan.vertices),
                   landmarks={k: t.apply(v) for k, v in scan.landmarks.items()},
                   ground_truth=t.apply(scan.ground_truth), pose=t.compose(scan.pose),
                   true_landmarks={k: t.apply(v) for k, v in scan.true_landmarks.items()})
