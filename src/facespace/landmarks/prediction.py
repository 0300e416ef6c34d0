"""Landmarks of whole sequences, from files or objects: :func:`track_landmarks`,
:func:`predict_landmarks_folder`, :func:`train_landmark_model`."""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..io.atomic import write_json
from ..io.landmarks import read_landmarks, write_landmarks
from ..io.meshes import read_mesh
from ..io.sequences import read_sequence_meta
from ..io.validate import validate_scan
from .evaluation import landmark_errors
from .model import LandmarkModel
from .tracking import LandmarkTrack, track_sequence_landmarks, tracking_options


def train_landmark_model(database: FaceDatabase | str | os.PathLike, **options) -> LandmarkModel:
    """Learn the landmark graph's potentials from a registered database (thesis §4.1.1).

    Parameters
    ----------
    database : FaceDatabase or path
    **options
        Of :meth:`LandmarkModel.train` (``smoothing_mm``, ``temporal_min_mm`` …).

    Returns
    -------
    LandmarkModel
    """
    db = database if isinstance(database, FaceDatabase) else FaceDatabase.load(database)
    return LandmarkModel.train(db, **options)


def _model(model) -> LandmarkModel:
    return model if isinstance(model, LandmarkModel) else LandmarkModel.load(model)


def _scan_frames(frames: Any) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[dict]]:
    """(vertices, triangles) per frame and their entries (``scan`` path, ``truth`` path)."""
    if isinstance(frames, (str, os.PathLike)):
        d = Path(frames)
        meta = read_sequence_meta(d)
        rows = [{"scan": d / fr["scan"],
                 "truth": d / fr["landmarks_ground_truth"]
                 if isinstance(fr.get("landmarks_ground_truth"), str) else None}
                for fr in meta["frames"]]
        stems = [r["scan"].name.rsplit(".", 1)[0] for r in rows]
        if len(set(stems)) != len(stems):
            raise FacespaceError("two frames have the same file name stem", d)
        out = []
        for r in rows:
            m = read_mesh(r["scan"])
            if m.is_point_cloud:
                raise FacespaceError("landmark prediction needs triangle meshes, got a point "
                                     "cloud", r["scan"])
            v, t, _ = validate_scan(m.vertices, m.triangles, r["scan"])
            if t is None:
                raise FacespaceError("landmark prediction needs triangle meshes (every "
                                     "triangle is degenerate)", r["scan"])
            out.append((v, t))
        return out, rows
    scans = getattr(frames, "scans", frames)
    out = []
    for k, f in enumerate(scans):
        if isinstance(f, tuple):
            out.append(f)
        elif getattr(f, "triangles", None) is None:
            raise FacespaceError(f"frame {k}: landmark prediction needs triangle meshes")
        else:
            out.append((np.asarray(f.vertices, float), np.asarray(f.triangles)))
    return out, [{"scan": None, "truth": None} for _ in out]


def track_landmarks(model: LandmarkModel | str | os.PathLike, frames: Any,
                    progress: Callable[[int, int], None] | None = None,
                    preset: str | None = None, **options) -> LandmarkTrack:
    """Predict landmarks in every frame of a 3D face sequence (thesis §4.1.2, MRF + loopy BP).

    Parameters
    ----------
    model : LandmarkModel or path
        From :func:`train_landmark_model` / ``facespace landmarks train``.
    frames : path, simulated sequence or list of meshes / (vertices, triangles)
        A sequence folder or scans in temporal order (mm; triangle meshes).
    progress : callable(done, total), optional
    preset : {"default", "thesis"}, optional
        Named settings (:data:`~facespace.landmarks.tracking.TRACKING_PRESETS`): ``"thesis"``
        runs the thesis's method alone; explicit ``options`` override the preset.
    **options
        Of :func:`~facespace.landmarks.tracking.track_sequence_landmarks` (``radius_mm``,
        ``search_radius_mm``, ``max_labels``, ``temporal``, ``shape_prior``,
        ``pdm_noise_mm`` …).

    Returns
    -------
    LandmarkTrack
        ``landmarks``: per frame, name -> (3,) mm in scan coordinates; ``poses``; ``seconds``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=6, intensities=1, seed=0)
    >>> lmodel = fs.train_landmark_model(db)
    >>> seq = fs.simulate_sequence(db, identity=1, expression="happiness", frames=3, seed=1)
    >>> track = fs.track_landmarks(lmodel, seq)
    >>> len(track.landmarks), "nose_tip" in track.landmarks[0]
    (3, True)
    """
    fr, _ = _scan_frames(frames)
    return track_sequence_landmarks(fr, _model(model), progress=progress,
                                    **tracking_options(preset, **options))


def predict_landmarks_folder(model: LandmarkModel | str | os.PathLike,
                             sequence: str | os.PathLike, out: str | os.PathLike, *,
                             threshold_mm: float = 5.0,
                             progress: Callable[[int, int], None] | None = None,
                             preset: str | None = None, **options) -> dict:
    """Predict the landmarks of a sequence folder and write ``<frame>.lmk.txt`` per frame and
    ``landmarks.json`` (the report; errors against the true landmarks where the folder has
    them) into ``out``. Returns the report (``preset`` and ``options`` as for
    :func:`track_landmarks`; the report names the preset)."""
    seq_dir, out_dir = Path(sequence), Path(out)
    t_read = time.perf_counter()
    frames, rows = _scan_frames(seq_dir)
    t_read = time.perf_counter() - t_read
    options = tracking_options(preset, **options)
    track = track_sequence_landmarks(frames, _model(model), progress=progress, **options)
    report_frames, errs = [], []
    for r, lm, pose in zip(rows, track.landmarks, track.poses):
        stem = r["scan"].name.rsplit(".", 1)[0]
        path = out_dir / f"{stem}.lmk.txt"
        write_landmarks(path, lm)
        entry = {"scan": str(r["scan"].relative_to(seq_dir)), "landmarks_file": path.name,
                 "landmarks": dict(lm), "scan_to_model": pose.as_dict()}
        if r["truth"] is not None:
            e = landmark_errors(lm, read_landmarks(r["truth"]), threshold_mm)
            entry["landmark_error_mm"] = e["per_landmark"]
            entry["success"] = e["success"]
            errs.append(e)
        report_frames.append(entry)
    n = len(frames)
    secs = dict(track.seconds)
    report = {"sequence": str(seq_dir), "model": str(model) if not isinstance(
                  model, LandmarkModel) else "", "frames": report_frames,
              "n_frames": n, "seconds": {"reading": t_read, **secs},
              "seconds_per_frame": secs["total"] / n,
              "preset": preset or "default", "radius_mm": options.get("radius_mm", 4.0),
              "temporal": options.get("temporal", True), "sequence_bp": track.sequence_bp}
    if errs:
        names = list(errs[0]["per_landmark"])
        table = np.array([[e["per_landmark"].get(k, np.nan) for k in names] for e in errs])
        report["landmark_error_mm"] = {
            "median": float(np.nanmedian(table)), "mean": float(np.nanmean(table)),
            "per_landmark": {k: float(np.nanmedian(table[:, j])) for j, k in enumerate(names)}}
        report["success_rate"] = float(np.mean([e["success"] for e in errs]))
        report["success_threshold_mm"] = threshold_mm
    write_json(out_dir / "landmarks.json", report)
    return report


__all__ = ["predict_landmarks_folder", "track_landmarks", "train_landmark_model"]
