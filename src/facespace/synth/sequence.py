"""4D face sequences like BU-4DFE (thesis §3.1, §4.5): neutral → apex → neutral, scanned frame by
frame, with per-frame ground truth.

Each frame is an independent simulated scan (:func:`~facespace.synth.scanner.simulate_scan`):
its own noise, holes, cropping and triangulation, no vertex correspondence between frames. The
subject's faces come from :func:`~facespace.synth.population.person_basis` (the true, undrifted
face, with the identity detail the database stores), with blendshape weights per frame
(:func:`sequence_weights`) that are the ground truth (``Sequence.expression_weights``, (F, 53)).

Time base
    ``fps`` (default 25, the frame rate of BU-4DFE; its sequences are about 100 frames, 4 s,
    of neutral → onset → apex → offset → neutral, Yin et al. 2008). All durations below are in
    seconds or fractions of the sequence and converted to frames with ``fps``.

Expression: per-AU timing (:func:`expression_trajectory`)
    A global envelope first: onset start ``U(0.05, 0.2)``, apex start ``U(0.38, 0.5)``, an apex
    plateau of ``max(1 frame, U(0.02, 0.15))`` and an offset end ``U(max(apex end + 0.15, 0.8),
    0.95)`` (fractions of the sequence). Every active blendshape of the apex is an action unit
    (AU); the kit's ``_L``/``_R`` pairs are one AU. Each AU gets its own timing inside the
    envelope, seeded:

    - onset lag ``rank · U(0.04, 0.12) + U(0, 0.05)`` of the onset window, by an order of regions
      (:data:`AU_ONSET_RANK`: brows and eye widening first (rank 0), mouth and nose (1), jaw
      (1.5), cheek and eye squint last (2), the Duchenne squint following the smile);
    - its apex (the time it reaches its apex weight) ``U(0, 0.25)`` of its rise before the apex
      start, its offset start ``U(0, 0.3)`` of the offset window after the apex end and its end
      ``U(0.6, 1)`` of the remaining window later;
    - easing ``e(x) = y^p / (y^p + (1 − y)^p)``, ``y = x^q``, with its own rise and fall
      steepness ``p ~ U(1.3, 3)`` and skew ``q ~ U(0.7, 1.4)`` (the time of the fastest motion
      varies);
    - a left/right lag ``U(0, 1.5)`` frames at 25 fps (``U(0, 60)`` ms) of a random side.

    Every AU is at its apex weight on the plateau, so the apex frame is the subject's database
    apex (the highest intensity of the expression in ``ground_truth["expression_weights"]``),
    while the trajectory from neutral to it is a curve in expression space, not a line.
    ``fast``: the whole expression (onset start to offset end) within ``U(0.10, 0.15)`` of the
    sequence; ``start_neutral=False``: the onset starts ``U(0.1, 0.3)`` before the first frame;
    ``return_to_neutral=False``: no offset. ``tongue``: the jaw AU opens to at least 0.7.
    ``Sequence.intensity`` is the projection of the expression weights onto the apex weights
    (1 at the apex, 0 at neutral).

Blinks (``blinks=True``, :func:`blink_track`)
    Spontaneous blinks at ``blink_rate_per_min`` (default 15 /min; Bentivoglio et al. 1997,
    Mov. Disord. 12:1028: mean 17 /min at rest, 26 in conversation, 4.5 reading), inter-blink
    intervals of a 0.3 s refractory gap plus a gamma-distributed rest (shape 2), the
    first one as if the process had run before the sequence. Each blink lasts ``U(0.15, 0.30)``
    s (4–8 frames at 25 fps; Caffier et al. 2003, Eur. J. Appl. Physiol. 89:319, measured blink
    duration, closing and reopening times of alert subjects in this range, reopening the
    longer phase): closing 30 %, closed 20 %, reopening 50 % of it, smoothstep ramps, peak
    ``eyeBlink_L/R`` weight ``U(0.9, 1)`` (incomplete blinks are not modelled), the right eye
    within 10 ms of the left. A blink replaces ``eyeWide`` and ``eyeSquint`` in proportion
    (weight × (1 − blink)). No blink touches the first or the last frame, so the endpoints stay
    neutral (BU-4DFE sequences start neutral; the registration's neutral-endpoint term).

Speech-like mouth motion (``speech=False``, :func:`speech_track`)
    Quasi-periodic syllables at ``U(3, 6)`` Hz (the syllable rate of speech; the mouth-opening
    rhythm of audiovisual speech peaks at 2–7 Hz, Chandrasekaran et al. 2009, PLoS Comput.
    Biol. 5:e1000436) with a slowly varying rate (±10 %), in phrases of ``U(1, 2.5)`` s
    separated by pauses of ``U(0.2, 0.6)`` s. Each syllable opens the jaw (``jawOpen`` +
    ``U(0.5, 1) · A``, ``A ~ U(0.1, 0.22)``), a bilabial one (p = 0.3) closes the lips
    (``mouthClose``) and a rounded one (p = 0.3) adds ``mouthFunnel`` or ``mouthPucker``
    (``U(0.1, 0.3)``), each as a ``sin²`` bump over the syllable.

Head motion (:func:`head_trajectory`)
    A low-frequency drift: per axis, white noise smoothed with a Gaussian of ``U(0.5, 1)`` s,
    scaled so that ``head_rotation_deg`` / ``head_translation_mm`` are two stationary standard
    deviations (roll half of it); plus occasional nods (``head_nods_per_min``, default 6 /min,
    Poisson; our assumption, BU-4DFE publishes no head-motion statistics): a down-and-up pitch
    of ``U(0.5, 1) · head_rotation_deg`` over ``U(0.4, 0.8)`` s. Rotations are about a neck
    pivot :data:`NECK_PIVOT_MM` from the face centre, so they move the face too. The first frame
    is the reference pose; the whole sequence has one random pose in scanner coordinates.

Each component draws from its own random stream (``default_rng([seed, identity, 4, k])``), so
switching blinks or speech off leaves the rest of a sequence unchanged. The timing parameters
are ``Sequence.timing`` and ``sequence.json``'s ``timing``.

Hard cases of the thesis (§4.5.1–4.5.2) are options: fast motion (the expression within a few
frames), a visible tongue (the mouth opens, teeth and tongue in view), noisy frames, and
sequences that do not return to neutral.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from collections.abc import Callable, Sequence as SequenceOf

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from ..data.database import FaceDatabase
from ..data.kit import FaceKit, load_kit
from ..errors import FacespaceError
from ..geometry.rigid import RigidTransform
from ..io.atomic import write_text
from ..io.landmarks import write_landmarks
from ..io.meshes import write_mesh
from .deformation_transfer import deformation_gradients
from .population import person_basis
from .recipes import recipe_blendshapes
from .scanner import Scan, ScanOptions, simulate_scan

FORMAT = "facespace-sequence"
VERSION = 1

#: Onset order of the AUs by blendshape-name prefix (lower = earlier): the brows and the eye
#: widening lead, the mouth and nose follow, the jaw after the brows, the cheek and eye squint of
#: a smile after the smile itself.
AU_ONSET_RANK: dict[str, float] = {
    "brow": 0.0, "eyeWide": 0.0, "eyeLook": 0.0, "eyeBlink": 0.0, "noseSneer": 1.0,
    "mouth": 1.0, "cheekPuff": 1.0, "jaw": 1.5, "cheekSquint": 2.0, "eyeSquint": 2.0}

#: Rotation centre of the head motion relative to the face centre (mm; x right, y up, z towards
#: the viewer): roughly the upper cervical spine, below and behind the face.
NECK_PIVOT_MM = np.array([0.0, -50.0, -80.0])

#: Blendshapes a sequence may use beyond the expression recipes (blinks and speech).
SEQUENCE_BLENDSHAPES = ("eyeBlink_L", "eyeBlink_R", "jawOpen", "mouthClose", "mouthFunnel",
                        "mouthPucker")

_STREAM_TIMING, _STREAM_BLINKS, _STREAM_SPEECH, _STREAM_HEAD = 1, 2, 3, 5


@dataclass(frozen=True)
class SimulatedSequenceOptions:
    """Seeded options of :func:`synthesize_sequence` (defaults: a BU-4DFE-like sequence; see the
    module docstring for every distribution)."""

    frames: int = 100
    preset: str = "di3d"
    seed: int = 0
    fast: bool = False                  # the expression within ~15 % of the sequence
    tongue: bool = False                # mouth opens wide: tongue and teeth visible
    noisy_frames: float = 0.0           # fraction of frames with 4× noise and more outliers
    return_to_neutral: bool = True      # False: ends at the apex (no offset)
    start_neutral: bool = True          # False: starts part-way into the expression
    head_rotation_deg: float = 3.0      # amplitude of the head drift (2 SD), degrees
    head_translation_mm: float = 4.0    # amplitude of the head drift (2 SD), mm
    landmark_noise_mm: float = 1.0
    blinks: bool = True                 # spontaneous blinks
    blink_rate_per_min: float = 15.0
    speech: bool = False                # speech-like jaw and lip motion
    head_nods_per_min: float = 6.0      # occasional nods (0: none)
    fps: float = 25.0                   # frame rate (BU-4DFE: 25)

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.frames < 3:
            raise FacespaceError(f"a sequence needs at least 3 frames, got {self.frames}")
        if not 0 <= self.noisy_frames <= 1:
            raise FacespaceError("noisy_frames must be a fraction in [0, 1]")
        if not self.fps > 0:
            raise FacespaceError(f"fps must be positive, got {self.fps}")
        if self.blink_rate_per_min < 0 or self.head_nods_per_min < 0:
            raise FacespaceError("blink_rate_per_min and head_nods_per_min must be >= 0")
        if self.head_rotation_deg < 0 or self.head_translation_mm < 0:
            raise FacespaceError("head motion amplitudes must be >= 0")


def intensity_profile(frames: int, rng: np.random.Generator, fast: bool = False,
                      return_to_neutral: bool = True, start_neutral: bool = True
                      ) -> tuple[np.ndarray, int]:
    """One expression intensity curve per frame, (F,) in [0, 1], and the apex frame.

    Onset, apex time, plateau and offset are random; the rise and the fall are smooth
    (raised-cosine) ramps with random exponents, so the speed varies over the sequence. A single
    curve for all AUs (a straight line in expression space); :func:`expression_trajectory` gives
    every AU its own timing.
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


def ease(x: np.ndarray, steepness: float = 2.0, skew: float = 1.0) -> np.ndarray:
    """Ease-in-out ``y^p / (y^p + (1 − y)^p)`` of ``y = clip(x, 0, 1)^q``: 0 → 1, flat ends.

    ``p = steepness`` (1: linear, 2: close to smoothstep), ``q = skew`` (< 1: fastest early,
    > 1: late). Same shape as ``x``.
    """
    y = np.clip(np.asarray(x, float), 0.0, 1.0) ** skew
    a, b = y ** steepness, (1.0 - y) ** steepness
    return a / np.maximum(a + b, 1e-300)


def _au_name(blendshape: str) -> str:
    return blendshape[:-2] if blendshape.endswith(("_L", "_R")) else blendshape


def _au_rank(au: str) -> float:
    return max((r for p, r in AU_ONSET_RANK.items() if au.startswith(p)), default=1.0)


def _activation(t: np.ndarray, onset: float, apex: float, offset: float, end: float,
                p_up: float, p_down: float, skew: float) -> np.ndarray:
    """0 before ``onset``, eased rise to 1 at ``apex``, 1 until ``offset``, eased fall to 0 at
    ``end`` (times in frames; ``offset = inf`` holds to the end)."""
    rise = ease((t - onset) / max(apex - onset, 1e-9), p_up, skew)
    if np.isfinite(offset):
        fall = ease((end - t) / max(end - offset, 1e-9), p_down, 1.0 / skew)
    else:
        fall = np.ones_like(t)
    return np.where(t <= apex, rise, np.where(t <= offset, 1.0, fall))


def expression_trajectory(apex_weights: np.ndarray, names: SequenceOf[str], frames: int,
                          rng: np.random.Generator, fast: bool = False,
                          return_to_neutral: bool = True, start_neutral: bool = True,
                          fps: float = 25.0) -> tuple[np.ndarray, list[int], dict]:
    """Blendshape weights of an expression with per-AU timing (module docstring).

    Parameters
    ----------
    apex_weights : ndarray, shape (B,)
        Blendshape weights at the apex (kit order, ``names``).
    names : sequence of str
        The B blendshape names (``_L``/``_R`` pairs form one AU).
    frames : int
    rng : numpy.random.Generator
    fast, return_to_neutral, start_neutral : bool
    fps : float
        Frames per second (the left/right lag is in seconds).

    Returns
    -------
    weights : ndarray, shape (F, B)
        Every active blendshape ramps from 0 to its apex weight and back on its own timing.
    plateau : list of int
        The frames at which every AU is at its apex weight (not empty).
    timing : dict
        ``envelope`` (``onset``, ``apex_start``, ``apex_end``, ``offset_end``, frames; ``None``
        where there is none) and ``action_units``: per AU its ``rank``, ``rise_steepness``,
        ``fall_steepness``, ``skew``, ``lag_side`` and per blendshape ``apex_weight``,
        ``onset``, ``apex``, ``offset``, ``end`` (frames).
    """
    w = np.asarray(apex_weights, float)
    names = list(names)
    if w.shape != (len(names),):
        raise FacespaceError(f"apex_weights must have shape ({len(names)},), got {w.shape}")
    T = float(frames - 1)
    if fast:
        width = rng.uniform(0.10, 0.15) * T
        centre = rng.uniform(0.35, 0.65) * T
        onset = centre - width / 2
        a0 = onset + 0.4 * width
        a1 = a0 + max(1.0, 0.1 * width)
        off_end = max(onset + width, a1 + 1.0)
    else:
        onset = rng.uniform(0.05, 0.2) * T
        a0 = rng.uniform(0.38, 0.5) * T
        a1 = a0 + max(1.0, rng.uniform(0.02, 0.15) * T)
        lo = max(a1 / T + 0.15, 0.8)
        off_end = rng.uniform(lo, max(lo, 0.95)) * T       # short sequences: ends late
    if not start_neutral:
        onset = -rng.uniform(0.1, 0.3) * T
    a1 = min(a1, T)
    a0 = min(a0, a1 - 1.0) if a1 - 1.0 >= 0 else a0
    off_end = min(max(off_end, a1), T)
    if not return_to_neutral:
        a1 = off_end = np.inf
    t = np.arange(frames, dtype=float)
    out = np.zeros((frames, len(names)))
    active = [j for j in range(len(names)) if w[j] > 1e-9]
    groups: dict[str, list[int]] = {}
    for j in active:
        groups.setdefault(_au_name(names[j]), []).append(j)
    rise_win = a0 - onset
    fall_win = off_end - a1 if np.isfinite(a1) else 0.0
    aus = []
    for au, members in groups.items():
        rank = _au_rank(au)
        lag = (rank * rng.uniform(0.04, 0.12) + rng.uniform(0.0, 0.05)) * rise_win
        on_g = onset + lag
        ap_g = a0 - rng.uniform(0.0, 0.25) * (a0 - on_g)
        if np.isfinite(a1):
            off_g = a1 + rng.uniform(0.0, 0.3) * fall_win
            end_g = off_g + rng.uniform(0.6, 1.0) * (off_end - off_g)
        else:
            off_g = end_g = np.inf
        p_up, p_down = rng.uniform(1.3, 3.0), rng.uniform(1.3, 3.0)
        skew = rng.uniform(0.7, 1.4)
        side_lag = min(rng.uniform(0.0, 1.5) * fps / 25.0, 0.1 * max(rise_win, 0.0))
        lag_side = "L" if rng.random() < 0.5 else "R"
        per = {}
        for j in members:
            d = side_lag if names[j].endswith("_" + lag_side) else 0.0
            on_j, ap_j = on_g + d, min(ap_g + d, a0)
            on_j = min(on_j, ap_j - 1e-3)
            off_j = min(off_g + d, off_end) if np.isfinite(off_g) else off_g
            end_j = min(end_g + d, off_end) if np.isfinite(end_g) else end_g
            end_j = max(end_j, off_j + 1e-3) if np.isfinite(end_j) else end_j
            out[:, j] = w[j] * _activation(t, on_j, ap_j, off_j, end_j, p_up, p_down, skew)
            per[names[j]] = {"apex_weight": float(w[j]), "onset": float(on_j),
                             "apex": float(ap_j), "offset": _finite(off_j),
                             "end": _finite(end_j)}
        aus.append({"au": au, "rank": rank, "rise_steepness": float(p_up),
                    "fall_steepness": float(p_down), "skew": float(skew),
                    "lag_side": lag_side if len(members) > 1 else None,
                    "lag_side_frames": float(side_lag) if len(members) > 1 else 0.0,
                    "blendshapes": per})
    hi = T if not np.isfinite(a1) else a1
    plateau = [f for f in range(frames) if a0 - 1e-9 <= f <= hi + 1e-9]
    if not plateau:          # tiny sequences: the frame nearest the apex start
        plateau = [int(np.clip(np.ceil(a0), 0, frames - 1))]
        out[plateau[0]] = np.where(w > 1e-9, w, 0.0)
    timing = {"envelope": {"onset": float(onset), "apex_start": float(a0),
                           "apex_end": _finite(a1), "offset_end": _finite(off_end)},
              "action_units": aus}
    return np.clip(out, 0.0, 1.0), plateau, timing


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def blink_track(frames: int, rng: np.random.Generator, fps: float = 25.0,
                rate_per_min: float = 15.0) -> tuple[np.ndarray, list[dict]]:
    """Spontaneous blinks: eyelid closure per frame (F, 2) (left, right) in [0, 1] and the blinks.

    Blink starts ``60 / rate_per_min`` s apart on average: the blink, a 0.3 s refractory gap
    and a gamma-distributed rest (shape 2), durations ``U(0.15, 0.30)`` s (closing 30 %, closed 20 %, reopening
    50 %), peak ``U(0.9, 1)``, the right eye ``U(-10, 10)`` ms from the left. Blinks that would
    touch the first or the last frame are dropped. Returns the blinks as dicts (``start``,
    ``duration``, frames; ``amplitude``; ``right_lag``, frames).
    """
    out = np.zeros((frames, 2))
    blinks: list[dict] = []
    if rate_per_min <= 0:
        return out, blinks
    refractory = 0.3
    # start to start: blink (0.225 s on average) + refractory gap + gamma, mean 60 / rate s
    gap = max(60.0 / rate_per_min - refractory - 0.225, 0.05)
    t = np.arange(frames, dtype=float)
    # the process runs before the sequence: start inside the first interval
    start = -rng.uniform(0.0, 1.0) * (refractory + rng.gamma(2.0, gap / 2.0)) * fps
    end_frames = frames - 1
    while True:
        start += (refractory + rng.gamma(2.0, gap / 2.0)) * fps
        if start >= end_frames:
            break
        dur = rng.uniform(0.15, 0.30) * fps
        amp = rng.uniform(0.9, 1.0)
        lag = rng.uniform(-0.01, 0.01) * fps
        if start + min(lag, 0) <= 0 or start + dur + max(lag, 0) >= end_frames:
            start += dur
            continue
        for e, s0 in enumerate((start, start + lag)):
            close_end, open_start = s0 + 0.3 * dur, s0 + 0.5 * dur
            up = ease((t - s0) / (close_end - s0))
            down = ease((s0 + dur - t) / (s0 + dur - open_start))
            b = np.where(t <= close_end, up, np.where(t <= open_start, 1.0, down))
            out[:, e] = np.maximum(out[:, e], amp * b)
        blinks.append({"start": float(start), "duration": float(dur), "amplitude": float(amp),
                       "right_lag": float(lag)})
        start += dur
    return out, blinks


def speech_track(frames: int, rng: np.random.Generator, fps: float = 25.0
                 ) -> tuple[dict[str, np.ndarray], dict]:
    """Speech-like mouth motion: added weights per blendshape, each (F,), and its parameters.

    Syllables at ``U(3, 6)`` Hz with a slowly varying rate (±10 %), in phrases of
    ``U(1, 2.5)`` s between pauses of ``U(0.2, 0.6)`` s; every syllable a ``sin²`` bump of
    ``jawOpen`` (``U(0.5, 1) · A``, ``A ~ U(0.1, 0.22)``), with p = 0.3 a ``mouthClose``
    (bilabial) and with p = 0.3 a ``mouthFunnel`` or ``mouthPucker`` (rounded vowel) of
    ``U(0.1, 0.3)``.
    """
    t = np.arange(frames) / fps
    rate = rng.uniform(3.0, 6.0)
    jitter = gaussian_filter1d(rng.standard_normal(frames + 50), 0.5 * fps, mode="nearest")
    jitter = jitter[25:25 + frames] / max(jitter.std(), 1e-12)
    f_inst = rate * (1.0 + 0.1 * np.clip(jitter, -2, 2) / 2)          # Hz, within ±10 %
    phase = np.concatenate([[0.0], np.cumsum(f_inst[1:]) / fps]) + rng.uniform(0, 1)
    # phrases and pauses: speaking mask in time
    speaking = np.zeros(frames, bool)
    phrases = []
    s = -rng.uniform(0.0, 1.0)
    while s < t[-1]:
        length = rng.uniform(1.0, 2.5)
        speaking |= (t >= s) & (t < s + length)
        phrases.append([float(s * fps), float((s + length) * fps)])
        s += length + rng.uniform(0.2, 0.6)
    syl = np.floor(phase).astype(int)
    n_syl = syl.max() + 1
    amp_jaw = rng.uniform(0.1, 0.22)
    jaw_k = amp_jaw * rng.uniform(0.5, 1.0, n_syl)
    close_k = np.where(rng.random(n_syl) < 0.3, rng.uniform(0.3, 0.7, n_syl), 0.0)
    rounded = rng.random(n_syl) < 0.3
    round_k = np.where(rounded, rng.uniform(0.1, 0.3, n_syl), 0.0)
    pucker = rng.random(n_syl) < 0.5
    # syllables do not straddle a pause: a syllable speaks where its phrase does
    syl_on = np.zeros(n_syl)
    np.maximum.at(syl_on, syl, speaking.astype(float))
    bump = np.sin(np.pi * (phase - syl)) ** 2 * speaking
    tracks = {"jawOpen": jaw_k[syl] * bump,
              "mouthClose": close_k[syl] * bump,
              "mouthFunnel": np.where(pucker, 0.0, round_k)[syl] * bump,
              "mouthPucker": np.where(pucker, round_k, 0.0)[syl] * bump}
    info = {"syllable_rate_hz": float(rate), "jaw_amplitude": float(amp_jaw),
            "syllables": int(syl_on.sum()), "phrases": phrases}
    return tracks, info


@dataclass(frozen=True)
class SequenceWeights:
    """What :func:`sequence_weights` returns."""

    weights: np.ndarray        # (F, B) blendshape weights, the ground truth
    intensity: np.ndarray      # (F,) projection of the expression part onto the apex
    apex_frame: int
    timing: dict               # every timing parameter (JSON-ready)


def sequence_weights(apex_weights: np.ndarray, names: SequenceOf[str],
                     options: SimulatedSequenceOptions, key: SequenceOf[int] = (0,)
                     ) -> SequenceWeights:
    """All blendshape weights of a simulated sequence: per-AU expression timing, blinks, speech.

    Parameters
    ----------
    apex_weights : ndarray, shape (B,)
        The apex weights of the expression (kit order).
    names : sequence of str
        Blendshape names, B.
    options : SimulatedSequenceOptions
        ``frames``, ``fps``, ``fast``, ``tongue``, ``return_to_neutral``, ``start_neutral``,
        ``blinks``, ``blink_rate_per_min``, ``speech``.
    key : sequence of int
        Random-stream key; component ``k`` draws from ``default_rng([*key, k])``.

    Returns
    -------
    SequenceWeights
        ``apex_frame`` is the plateau frame with the least blink and speech motion (ties:
        nearest the plateau's middle); without blinks and speech its weights are the apex.
    """
    names = list(names)
    opt = options
    w_apex = np.asarray(apex_weights, float).copy()
    jaw = names.index("jawOpen") if "jawOpen" in names else None
    if opt.tongue and jaw is not None:
        w_apex[jaw] = max(w_apex[jaw], 0.7)
    F = opt.frames
    expr, plateau, timing = expression_trajectory(
        w_apex, names, F, np.random.default_rng([*key, _STREAM_TIMING]), opt.fast,
        opt.return_to_neutral, opt.start_neutral, opt.fps)
    weights = expr.copy()
    extra = np.zeros(F)                      # how much blinks and speech move each frame
    timing["fps"] = float(opt.fps)
    timing["blinks"] = []
    if opt.blinks and {"eyeBlink_L", "eyeBlink_R"} <= set(names):
        lids, timing["blinks"] = blink_track(F, np.random.default_rng([*key, _STREAM_BLINKS]),
                                             opt.fps, opt.blink_rate_per_min)
        for e, side in enumerate("LR"):
            b = lids[:, e]
            for n in (f"eyeWide_{side}", f"eyeSquint_{side}"):
                if n in names:
                    weights[:, names.index(n)] *= 1.0 - b
            k = names.index(f"eyeBlink_{side}")
            weights[:, k] = np.maximum(weights[:, k], b)
        extra += lids.sum(1)
    timing["speech"] = None
    if opt.speech:
        tracks, timing["speech"] = speech_track(F, np.random.default_rng([*key, _STREAM_SPEECH]),
                                                opt.fps)
        for n, v in tracks.items():
            if n in names:
                weights[:, names.index(n)] += v
                extra += v
    weights = np.clip(weights, 0.0, 1.0)
    mid = 0.5 * (plateau[0] + plateau[-1])
    apex_frame = int(min(plateau, key=lambda f: (round(extra[f], 9), abs(f - mid))))
    norm = float(w_apex @ w_apex)
    intensity = expr @ w_apex / norm if norm > 0 else np.zeros(F)
    timing["apex_frame"] = apex_frame
    timing["plateau"] = [int(plateau[0]), int(plateau[-1])]
    return SequenceWeights(weights, np.clip(intensity, 0.0, 1.0), apex_frame, timing)


def head_trajectory(frames: int, rng: np.random.Generator, rotation_deg: float = 3.0,
                    translation_mm: float = 4.0, center: np.ndarray | None = None,
                    fps: float = 25.0, nods_per_min: float = 6.0
                    ) -> tuple[list[RigidTransform], dict]:
    """Rigid head motion: low-frequency drift plus occasional nods (module docstring).

    Parameters
    ----------
    frames : int
    rng : numpy.random.Generator
    rotation_deg, translation_mm : float
        Drift amplitudes: two stationary standard deviations per axis (roll: half).
    center : ndarray, shape (3,), optional
        Face centre, mm; rotations are about ``center + NECK_PIVOT_MM``.
    fps, nods_per_min : float

    Returns
    -------
    motions : list of RigidTransform
        One per frame; the first is the identity.
    info : dict
        ``drift_smoothing_s`` and ``nods`` (``start``, ``duration`` in frames, ``degrees``).
    """
    c = np.zeros(3) if center is None else np.asarray(center, float)
    pivot = c + NECK_PIVOT_MM
    sigma_s = rng.uniform(0.5, 1.0)
    sigma = sigma_s * fps
    pad = int(np.ceil(4 * sigma))

    def drift(amp: np.ndarray) -> np.ndarray:
        g = gaussian_filter1d(rng.standard_normal((frames + 2 * pad, 3)), sigma, axis=0)
        g = g[pad:pad + frames] / np.sqrt(1.0 / (2.0 * np.sqrt(np.pi) * sigma))   # unit SD
        return 0.5 * amp * g

    rot = drift(np.radians(rotation_deg) * np.array([1.0, 1.0, 0.5]))   # pitch, yaw, roll
    tr = drift(translation_mm * np.ones(3))
    nods = []
    t = np.arange(frames, dtype=float)
    if nods_per_min > 0 and rotation_deg > 0:
        s = rng.exponential(60.0 / nods_per_min) * fps - 0.8 * fps
        while s < frames:
            dur = rng.uniform(0.4, 0.8) * fps
            deg = rng.uniform(0.5, 1.0) * rotation_deg
            x = np.clip((t - s) / dur, 0.0, 1.0)
            rot[:, 0] += np.radians(deg) * np.sin(np.pi * x) ** 2
            nods.append({"start": float(s), "duration": float(dur), "degrees": float(deg)})
            s += dur + rng.exponential(60.0 / nods_per_min) * fps
    out = []
    r0 = Rotation.from_rotvec(rot[0])
    for r, d in zip(rot, tr - tr[:1]):
        m = (Rotation.from_rotvec(r) * r0.inv()).as_matrix()   # the first frame is the reference
        out.append(RigidTransform(m, d + pivot - m @ pivot, 1.0))
    return out, {"drift_smoothing_s": float(sigma_s), "nods": nods,
                 "pivot_from_face_centre_mm": NECK_PIVOT_MM.tolist()}


def head_motion(frames: int, rng: np.random.Generator, rotation_deg: float = 3.0,
                translation_mm: float = 4.0, center: np.ndarray | None = None,
                fps: float = 25.0, nods_per_min: float = 6.0) -> list[RigidTransform]:
    """The rigid head motion of :func:`head_trajectory` without its parameters."""
    return head_trajectory(frames, rng, rotation_deg, translation_mm, center, fps,
                           nods_per_min)[0]


_SOURCES: dict[int, tuple] = {}


def sequence_sources(kit: FaceKit) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deformation-transfer sources of a sequence: the recipe blendshapes plus
    :data:`SEQUENCE_BLENDSHAPES`, as ``(indices (k,), gradients (k, t, 3, 3), mean
    displacements (k, 3))`` for :func:`~facespace.synth.population.person_basis`."""
    hit = _SOURCES.get(id(kit))
    if hit is not None and hit[0] is kit:
        return hit[1]
    names = list(kit.expression_names)
    want = set(recipe_blendshapes(kit.expression_names)) | (set(SEQUENCE_BLENDSHAPES)
                                                             & set(names))
    idx = np.array([j for j, n in enumerate(names) if n in want])
    tpl = kit.template
    base = tpl.vertices.astype(np.float64)
    deltas = kit.expression_modes[idx].astype(np.float64)
    grads = np.stack([deformation_gradients(base, base + d, tpl.triangles) for d in deltas])
    out = (idx, grads, deltas.mean(1))
    _SOURCES.clear()
    _SOURCES[id(kit)] = (kit, out)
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
    timing: dict = field(default_factory=dict)   # per-AU timing, blinks, speech, head motion
    triangles: np.ndarray | None = None          # of the ground truth (default: the kit's)

    @property
    def frames(self) -> list[Scan]:
        """The scans, one per frame (same as ``scans``)."""
        return self.scans

    def write(self, out_dir: str | Path) -> Path:
        """Write the folder layout read by ``facespace landmarks`` and ``register-sequence``:

        ``frame_0000.ply`` … (scans), ``ground_truth/frame_0000.ply`` (template topology, scan
        frame) and ``.lmk.txt`` (true landmarks), ``simulated_landmarks/frame_0000.lmk.txt``
        (noisy, occluded ones omitted: what a person would click) and ``sequence.json``
        (per frame its files, pose, intensity and blendshape weights; ``options`` and
        ``timing``: the per-AU timing, blinks, speech and head motion parameters, times in
        frames). Every file is written atomically; ``sequence.json`` last.
        """
        out = Path(out_dir)
        frames = []
        for f, s in enumerate(self.scans):
            name = f"frame_{f:04d}"
            write_mesh(out / f"{name}.ply", s.vertices, s.triangles)
            write_mesh(out / "ground_truth" / f"{name}.ply", s.ground_truth,
                       load_kit().template.triangles if self.triangles is None
                       else self.triangles)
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
                "options": asdict(self.options), "timing": self.timing}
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
        ``expression_weights``), e.g. from :func:`~facespace.synth.synthesize_population`;
        any other registered database (any topology) gives a blended sequence
        (:func:`_blended_sequence`: neutral → apex shapes under the same intensity curve, head
        motion and scanner).
    identity : int or str
        Index or id of the subject.
    expression : str
        Expression name (``surprise``); the apex is the subject's highest intensity of it.
    options : SimulatedSequenceOptions
        ``overrides`` replace single fields.
    kit : FaceKit, optional
    progress : callable(done, total), optional

    Returns
    -------
    Sequence
        Scans, per-frame blendshape weights (F, 53), intensity (F,), the apex frame and
        ``timing`` (module docstring).
    """
    opt = SimulatedSequenceOptions(**{**asdict(options or SimulatedSequenceOptions()), **overrides})
    opt.validate()
    kit = kit or load_kit()
    gt = db.ground_truth
    i = db.identity_index(identity)
    rows = [e for e, n in enumerate(db.expression_names) if n == expression]
    if not rows:
        known = sorted(set(db.expression_names) - {"neutral"})
        raise FacespaceError(f"unknown expression {expression!r} (known: {', '.join(known)})")
    apex_row = max(rows, key=lambda e: db.expression_intensities[e])
    if "identity_coefficients" not in gt or "expression_weights" not in gt \
            or not db.template.same_topology(kit.template):
        return _blended_sequence(db, i, apex_row, expression, opt, kit, progress)
    w_apex = np.asarray(gt["expression_weights"][i, apex_row], float)
    names = list(kit.expression_names)
    sw = sequence_weights(w_apex, names, opt, (opt.seed, i, 4))
    weights = sw.weights
    rng = np.random.default_rng([opt.seed, i, 4])
    neutral, used, deltas = person_basis(db, i, kit, sequence_sources(kit))
    faces = neutral[None] + np.tensordot(weights[:, used], deltas, 1)        # (F, n, 3)
    motion, head_info = head_trajectory(
        opt.frames, np.random.default_rng([opt.seed, i, 4, _STREAM_HEAD]), opt.head_rotation_deg,
        opt.head_translation_mm, neutral.mean(0), opt.fps, opt.head_nods_per_min)
    timing = {**sw.timing, "head": head_info}
    world, shift = _sequence_pose(rng, neutral)
    noisy = rng.random(opt.frames) < opt.noisy_frames
    w_id = np.asarray(gt["identity_coefficients"][i], float)
    scans = []
    for f in range(opt.frames):
        sc = simulate_scan(faces[f], w_id, weights[f], ScanOptions(
            preset=opt.preset, seed=int(rng.integers(2**31)), pose=False,
            noise_scale=4.0 if noisy[f] else 1.0, landmark_noise_mm=opt.landmark_noise_mm),
            kit=kit, head_motion=world.compose(motion[f]))
        scans.append(_moved(sc, shift))
        if progress:
            progress(f + 1, opt.frames)
    return Sequence(scans, sw.intensity, sw.apex_frame, weights, i, db.identity_ids[i],
                    expression, opt, timing)


def _sequence_pose(rng: np.random.Generator, neutral: np.ndarray
                   ) -> tuple[RigidTransform, RigidTransform]:
    """One random pose of a whole sequence in scanner coordinates: a rotation about the face
    centre (≤ 15°, applied before scanning) and a translation (±40 mm, after: the crop stays on
    the face)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rot = Rotation.from_rotvec(axis * np.radians(rng.uniform(0, 15))).as_matrix()
    c = neutral.mean(0)
    return (RigidTransform(rot, c - rot @ c, 1.0),
            RigidTransform(np.eye(3), rng.uniform(-1, 1, 3) * 40, 1.0))


def _blended_sequence(db: FaceDatabase, i: int, apex_row: int, expression: str,
                      opt: SimulatedSequenceOptions, kit: FaceKit,
                      progress: Callable[[int, int], None] | None) -> Sequence:
    """A sequence of a database without generating coefficients (a registered database of
    one's own, any topology): every frame blends the subject's neutral (else first) and apex
    shapes,
    ``neutral + s(t) · (apex − neutral)`` with the intensity curve ``s`` of
    :func:`intensity_profile` (one curve for the whole face: no per-AU timing, blinks or speech,
    which need the kit's blendshapes), under the same head motion, pose and scanner as
    :func:`synthesize_sequence`. The blended face is the ground truth;
    ``expression_weights`` is the (F, 1) intensity."""
    start = db.neutral_index if db.neutral_index is not None else 0
    if start == apex_row:
        raise FacespaceError(f"{db.expression_labels[apex_row]!r} is the sequence's start "
                             "(the neutral, else the first expression): pick another")
    for row in (start, apex_row):
        if not db.present[i, row]:
            raise FacespaceError(f"shape {db.identity_ids[i]} / {db.expression_labels[row]} is "
                                 "missing")
    neutral = np.asarray(db.true_shapes[i, start], float)
    apex = np.asarray(db.true_shapes[i, apex_row], float)
    rng = np.random.default_rng([opt.seed, i, 4])
    s, apex_frame = intensity_profile(opt.frames, rng, opt.fast, opt.return_to_neutral,
                                      opt.start_neutral)
    motion, head_info = head_trajectory(
        opt.frames, np.random.default_rng([opt.seed, i, 4, _STREAM_HEAD]), opt.head_rotation_deg,
        opt.head_translation_mm, neutral.mean(0), opt.fps, opt.head_nods_per_min)
    world, shift = _sequence_pose(rng, neutral)
    noisy = rng.random(opt.frames) < opt.noisy_frames
    scans = []
    for f in range(opt.frames):
        sc = simulate_scan(neutral + s[f] * (apex - neutral), None, None, ScanOptions(
            preset=opt.preset, seed=int(rng.integers(2**31)), pose=False,
            noise_scale=4.0 if noisy[f] else 1.0, landmark_noise_mm=opt.landmark_noise_mm),
            kit=kit, head_motion=world.compose(motion[f]), template=db.template)
        scans.append(_moved(sc, shift))
        if progress:
            progress(f + 1, opt.frames)
    return Sequence(scans, s, apex_frame, s[:, None].copy(), i, db.identity_ids[i], expression,
                    opt, {"blend": "neutral-apex", "head": head_info}, db.template.triangles)


def _moved(scan: Scan, t: RigidTransform) -> Scan:
    """The scan and all its ground truth after a rigid motion ``t``."""
    return replace(scan, vertices=t.apply(scan.vertices),
                   landmarks={k: t.apply(v) for k, v in scan.landmarks.items()},
                   ground_truth=t.apply(scan.ground_truth), pose=t.compose(scan.pose),
                   true_landmarks={k: t.apply(v) for k, v in scan.true_landmarks.items()})
