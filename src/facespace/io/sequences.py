"""Sequence folders (4D scans) and registered-sequence folders.

A *sequence folder* holds one scan per frame and, optionally, ``sequence.json`` (written by
``facespace synth sequence``) listing the frames in order with their ground truth::

    {"format": "facespace-sequence", "expression": "surprise", "apex_frame": 47,
     "frames": [{"scan": "frame_0000.ply", "ground_truth": "ground_truth/frame_0000.ply",
                 "landmarks_ground_truth": "ground_truth/frame_0000.lmk.txt",
                 "pose": {...model -> scan...}}, ...]}

Without ``sequence.json`` the frames are the folder's ``.ply``/``.off``/``.obj`` files in sorted
order. A *landmark folder* holds ``<scan stem>.lmk.txt`` per frame (``name x y z``).

A *registration folder* (``facespace register-sequence``) holds one mesh per frame in template
topology and the scan's frame (``<scan stem>.ply``), ``registration.npz`` (no pickle) with
``identity`` (m2,), ``expression`` (F, m3), ``scan_to_model`` (F, 4, 4), ``frames`` (F,) names,
``expression_label``, ``subject``, ``variant``, and ``registration.json`` (the report; written
last, it marks the folder complete).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import FacespaceError
from ..geometry.rigid import RigidTransform
from .landmarks import read_landmarks
from .meshes import read_mesh
from .npzfile import read_versioned, require, write_versioned
from .validate import check_landmark_units, contained, read_json, safe_name

REGISTRATION_FORMAT = "facespace-sequence-registration"
REGISTRATION_VERSION = 1


@dataclass
class SequenceFrame:
    """One frame of a 4D sequence: a scan and its named landmarks.

    Attributes
    ----------
    vertices : ndarray, shape (m, 3)
        Scan points, mm, any pose.
    triangles : ndarray, shape (t, 3), optional
        None for a point cloud.
    landmarks : dict
        Name -> (3,) mm in scan coordinates (may be empty).
    name : str
        The frame's name (its scan file's stem).
    path : str
        The scan file, where the frame was read from one (named in error messages).
    """

    vertices: np.ndarray
    triangles: np.ndarray | None = None
    landmarks: dict = field(default_factory=dict)
    name: str = ""
    path: str = ""


def read_sequence_meta(seq_dir: str | Path) -> dict:
    """``sequence.json`` of a sequence folder, or the sorted meshes in it when there is none.

    Returns a dict with ``frames``: a list of dicts with at least ``scan`` (path relative to
    the folder), and, where known, ``ground_truth`` and ``landmarks_ground_truth``.
    """
    d = Path(seq_dir)
    if not d.is_dir():
        raise FacespaceError("not a folder (expected a sequence folder)", d)
    meta_path = d / "sequence.json"
    if meta_path.exists():
        meta = read_json(meta_path, "sequence.json")
        if not isinstance(meta.get("frames"), list) or not meta["frames"] or not all(
                isinstance(f, dict) and isinstance(f.get("scan"), str) for f in meta["frames"]):
            raise FacespaceError("no 'frames' list with a 'scan' file name per frame", meta_path)
        stems = []
        for k, fr in enumerate(meta["frames"]):
            for key in ("scan", "ground_truth", "landmarks_ground_truth"):
                if key in fr:
                    if not isinstance(fr[key], str) or not fr[key]:
                        raise FacespaceError(f"frame {k}: {key!r} is not a file name", meta_path)
                    contained(d, d / fr[key], meta_path)
            stems.append(safe_name(frame_stem(fr), meta_path))
        if len(set(stems)) != len(stems):
            raise FacespaceError("two frames have the same scan name", meta_path)
        return meta
    scans = sorted(p for p in d.iterdir() if p.suffix.lower() in (".ply", ".off", ".obj"))
    if not scans:
        raise FacespaceError("no sequence.json and no .ply/.off/.obj frames", d)
    return {"frames": [{"scan": p.name} for p in scans]}


def frame_stem(frame: dict) -> str:
    """The frame's name: its scan file name without the suffix."""
    return Path(frame["scan"]).stem


def load_sequence_frames(seq_dir: str | Path, landmarks_dir: str | Path | None = None,
                         known_landmarks=None) -> tuple[dict, list]:
    """Read every frame of a sequence folder as :class:`SequenceFrame`.

    Landmarks come from ``landmarks_dir/<stem>.lmk.txt`` (a frame without a file gets none).
    Returns ``(meta, frames)``.
    """
    d = Path(seq_dir)
    meta = read_sequence_meta(d)
    frames = []
    lm_dir = Path(landmarks_dir) if landmarks_dir else None
    if lm_dir is not None and not lm_dir.is_dir():
        raise FacespaceError("not a folder (expected landmark files <frame>.lmk.txt)", lm_dir)
    for fr in meta["frames"]:
        m = read_mesh(d / fr["scan"])
        lm = {}
        if lm_dir is not None:
            p = lm_dir / f"{frame_stem(fr)}.lmk.txt"
            if p.exists():
                lm = read_landmarks(p, known_landmarks)
                check_landmark_units(lm, m.vertices, p, scan_name=d / fr["scan"])
        frames.append(SequenceFrame(m.vertices, m.triangles, lm, frame_stem(fr),
                                    str(d / fr["scan"])))
    return meta, frames


def write_registration_arrays(out_dir: str | Path, identity: np.ndarray, expression: np.ndarray,
                              scan_to_model: list[RigidTransform], frames: list[str],
                              expression_label: str = "", subject: str = "",
                              variant: str = "") -> Path:
    """Write ``registration.npz`` (atomically, no pickle)."""
    mats = np.stack([np.vstack([np.hstack([p.scale * p.rotation, p.translation[:, None]]),
                                [0, 0, 0, 1]]) for p in scan_to_model])
    return write_versioned(Path(out_dir) / "registration.npz", REGISTRATION_FORMAT,
                           REGISTRATION_VERSION,
                           dict(identity=np.asarray(identity, float),
                                expression=np.asarray(expression, float), scan_to_model=mats,
                                frames=np.array(frames),
                                expression_label=np.array(expression_label),
                                subject=np.array(subject), variant=np.array(variant)))


def read_registration(reg_dir: str | Path) -> dict:
    """Arrays of a registration folder plus ``meshes``: the per-frame mesh paths."""
    d = Path(reg_dir)
    p = d / "registration.npz"
    if not p.exists():
        raise FacespaceError("no registration.npz: not a registered sequence folder", d)
    out = read_versioned(p, REGISTRATION_FORMAT, REGISTRATION_VERSION, legacy_unversioned=True)
    require(out, "identity", p, shape=(None,))
    w3 = require(out, "expression", p, shape=(None, None))
    require(out, "scan_to_model", p, shape=(len(w3), 4, 4))
    frames = require(out, "frames", p, kind="U", shape=(len(w3),))
    for k in ("expression_label", "subject", "variant", "format"):
        if k in out:
            out[k] = str(out[k])
    out["frames"] = [safe_name(str(f), p) for f in frames]
    out["meshes"] = [d / f"{f}.ply" for f in out["frames"]]
    rep = d / "registration.json"
    out["report"] = read_json(rep, "registration report") if rep.exists() else {}
    return out


def rigid_from_matrix(m: np.ndarray) -> RigidTransform:
    """A :class:`RigidTransform` from a 4 × 4 matrix (no scale)."""
    m = np.asarray(m, float)
    return RigidTransform(m[:3, :3], m[:3, 3], 1.0)
