"""The motion analyses as folders of files: morphs, synthesised sequences, animated scans and
recognition reports (thesis §4.4, Figs. 4.13–4.16; what ``facespace morph``,
``synthesize-motion``, ``animate`` and ``recognize`` write).

Each ``write_*`` function runs one analysis of :mod:`facespace.motion` on registered sequences
(:class:`~facespace.motion.registrations.RegisteredSequence`), writes its meshes (PLY, mm), a PNG
strip, a GIF and a JSON report into a folder, and returns the report (a dict, the JSON's
content). Nothing is printed; warnings go into the report's ``warnings``.

Examples
--------
>>> import facespace as fs                                           # doctest: +SKIP
>>> from facespace.reports.motion import write_morph                # doctest: +SKIP
>>> model = fs.load_model("default")                                 # doctest: +SKIP
>>> a = fs.motion.load_registered_sequence("reg/happy", model)       # doctest: +SKIP
>>> write_morph(model, a, "0", a, "apex", "morph_out")["frames"]     # doctest: +SKIP
30
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import FacespaceError
from ..fitting.engine import landmarks_for, prepare_scan
from ..fitting.static import FitOptions
from ..io.atomic import write_json
from ..models.multilinear import MultilinearModel
from ..viz.animation import write_face_sequence, write_frame_strip
from ..viz.plots import plot_confusion_matrix
from ..motion.recognition import recognize_registrations
from ..motion.registrations import RegisteredSequence, frame_coefficients
from ..motion.synthesis import animate_scan, morph_coefficients, synthesize_motion


@dataclass(frozen=True)
class Pictures:
    """How a written sequence is shown: GIF frame rate, frames in the PNG strip, GIF side."""

    fps: float = 12.0
    strip_frames: int = 5
    gif_size: int = 320

    def __post_init__(self) -> None:
        if self.strip_frames < 1 or self.gif_size < 32 or not self.fps > 0:
            raise FacespaceError("--strip-frames must be at least 1, --gif-size at least 32 and "
                                 "--fps positive")

    def write(self, folder: Path, frames: np.ndarray, triangles: np.ndarray,
              display: np.ndarray, stem: str, label: str | None = None,
              strip: bool = True) -> dict:
        """:func:`facespace.viz.animation.write_face_sequence` with these settings."""
        return write_face_sequence(folder, frames, triangles, display, stem, fps=self.fps,
                                   gif_size=self.gif_size, strip_frames=self.strip_frames,
                                   label=label, strip=strip)


def _frames(n: int | None, what: str = "--frames") -> int | None:
    if n is not None and n < 2:
        raise FacespaceError(f"{what} must be at least 2, got {n}")
    return n


def write_morph(model: MultilinearModel, start: RegisteredSequence, start_frame: str,
                end: RegisteredSequence, end_frame: str, out: str | os.PathLike,
                frames: int = 30, pictures: Pictures = Pictures(),
                model_name: str | None = None) -> dict:
    """Expression morphing (thesis §4.4.1, Fig. 4.13) written to ``out``.

    The mean identity of the two frames with linearly interpolated expression coefficients:
    ``out/frames/frame_NNN.ply``, ``out/morph.png``, ``out/morph.gif`` and ``out/morph.json``.

    Parameters
    ----------
    model : MultilinearModel
        The model both sequences were registered with.
    start, end : RegisteredSequence
    start_frame, end_frame : str
        Frame index, frame name or ``"apex"``.
    out : path
        Output folder.
    frames : int
        Frames of the morph (≥ 2).
    pictures : Pictures
    model_name : str, optional
        Recorded in the report.

    Returns
    -------
    dict
        The report: ``start``/``end`` (sequence and frame), ``frames``, the coefficients
        (``identity_coefficients`` (m2,), ``expression_coefficients`` (frames, m3)), the files
        and ``warnings``.
    """
    w3a, fa = frame_coefficients(start, start_frame)
    w3b, fb = frame_coefficients(end, end_frame)
    w2, w3 = morph_coefficients(start.identity, w3a, end.identity, w3b, _frames(frames))
    warnings = []
    if start.subject != end.subject:
        warnings.append(f"the frames show different subjects ({start.subject!r}, "
                        f"{end.subject!r}); the morph uses their mean identity")
    faces = model.reconstruct(w2, w3)
    outdir = Path(out)
    files = pictures.write(outdir / "frames", faces, model.template.triangles, faces, "morph",
                           f"{start.subject} {start.label} {fa} → {end.subject} {end.label} "
                           f"{fb}")
    report = {"model": model_name, "start": {**start.describe(), "frame": fa},
              "end": {**end.describe(), "frame": fb}, "frames": len(faces),
              "identity_coefficients": w2, "expression_coefficients": w3, **files,
              "warnings": warnings}
    write_json(outdir / "morph.json", report)
    return report


def write_synthesis(model: MultilinearModel, registrations: Sequence[RegisteredSequence],
                    out: str | os.PathLike, mode: str = "expression",
                    sigmas: Sequence[float] = (-3.0, 0.0, 3.0), component: int = 0,
                    frames: int | None = None, pictures: Pictures = Pictures(),
                    expression: str | None = None, model_name: str | None = None) -> dict:
    """Combined PCA synthesis (thesis §4.4.2, Figs. 4.14–4.15) written to ``out``.

    Per variation ``out/<mode>_pc<k>_<s>sigma/frame_NNN.ply`` and a GIF beside it, one PNG
    ``out/synthesis.png`` with a row per variation and ``out/synthesis.json``.

    Parameters
    ----------
    model : MultilinearModel
    registrations : sequence of RegisteredSequence
        At least two (usually of one expression).
    out : path
    mode : {"expression", "identity"}
        Vary the expression curve (Fig. 4.14) or the identity (Fig. 4.15).
    sigmas : sequence of float
        Variations in standard deviations of the component.
    component : int
    frames : int, optional
        Common length of the resampled curves (default: the median frame count).
    pictures : Pictures
    expression : str, optional
        The expression the sequences were selected by (recorded, and in the PNG's title).
    model_name : str, optional

    Returns
    -------
    dict
        The report: the sequences, both PCAs' standard deviations, the varied space's
        ``explained_variance_ratio``, ``variations`` (files per sigma) and ``overview``.
    """
    syn = synthesize_motion(model, registrations, mode, sigmas, component, _frames(frames))
    pca, count = syn.pca, syn.frames
    outdir = Path(out)
    rows, variations = [], []
    for s, faces in syn.variations:
        stem = f"{mode}_pc{component}_{s:+g}sigma"
        files = pictures.write(outdir / stem, faces, model.template.triangles, faces, stem,
                               strip=False)
        rows.append(faces)
        variations.append({"sigma": s, **files})
    overview = write_frame_strip(outdir / "synthesis.png", np.stack(rows),
                                 model.template.triangles, pictures.strip_frames,
                                 row_labels=[f"{s:+g}σ" for s in sigmas],
                                 title=f"{expression or 'all sequences'}: {mode} component "
                                 f"{component} (" + ("mean expression curve)" if mode ==
                                                     "identity" else "mean identity)"))
    sig = pca.identity_sigmas_ if mode == "identity" else pca.curve_sigmas_
    report = {"model": model_name, "expression": expression, "mode": mode,
              "component": component, "frames": count,
              "sequences": [r.describe() for r in registrations],
              "identity_sigmas": pca.identity_sigmas_, "curve_sigmas": pca.curve_sigmas_,
              "explained_variance_ratio": sig ** 2 / (sig ** 2).sum(),
              "variations": variations, "overview": str(overview)}
    write_json(outdir / "synthesis.json", report)
    return report


def write_animation(model: MultilinearModel, scan: str | os.PathLike,
                    landmarks: str | os.PathLike, candidates: Sequence[RegisteredSequence],
                    out: str | os.PathLike, fit_options: FitOptions | None = None,
                    pictures: Pictures = Pictures(), model_name: str | None = None) -> dict:
    """Static scan animation (thesis §4.4.3, Fig. 4.16) written to ``out``.

    The scan is fitted with the expression of each candidate's first frame; the candidate
    whose identity is closest (weighted by the identity mode's variability) is transferred:
    ``out/frames/frame_NNN.ply`` (in the scan's frame), ``animation.png``, ``animation.gif``
    (model frame) and ``animation.json``.

    Parameters
    ----------
    model : MultilinearModel
    scan : path
        Static scan (mesh or point cloud, mm), ideally neutral.
    landmarks : path
        The scan's landmark file.
    candidates : sequence of RegisteredSequence
    out : path
    fit_options : FitOptions, optional
    pictures : Pictures
    model_name : str, optional

    Returns
    -------
    dict
        The report: ``best`` (index), ``best_sequence``, per-candidate distances (mm) and fitted
        identities, the transferred coefficients, both rigid transforms and the files.
    """
    prepared = prepare_scan(scan)
    v, t = prepared.surface.vertices, prepared.surface.triangles
    lm = landmarks_for(model.template, landmarks, prepared)
    res = animate_scan(model, v, t, lm, [(r.identity, r.expression) for r in candidates],
                       fit_options or FitOptions())
    best = candidates[res.best_index]
    outdir = Path(out)
    files = pictures.write(outdir / "frames", res.frames, model.template.triangles,
                           res.model_frames, "animation",
                           f"{Path(scan).stem} as {best.subject} {best.label}")
    cands = [{**r.describe(), "distance": float(d), "fitted_identity": w,
              "fit_to_scan_mm": fd}
             for r, d, w, fd in zip(candidates, res.distances, res.fitted_identities,
                                    res.fit_distance_mm)]
    report = {"model": model_name, "scan": str(scan), "best": res.best_index,
              "best_sequence": {**best.describe(),
                                "distance": float(res.distances[res.best_index])},
              "distances": res.distances, "candidates": cands,
              "identity_coefficients": res.identity, "expression_coefficients": res.expression,
              "scan_to_model": res.scan_to_model.as_dict(),
              "model_to_scan": res.scan_to_model.inverse().as_dict(),
              "distance_definition": "sqrt(sum_k lambda_k (w2_fit - w2_seq)_k^2 / n) mm, "
                                     "lambda_k the identity-mode eigenvalues, n vertices",
              "frames": len(res.frames), **files}
    write_json(outdir / "animation.json", report)
    return report


def write_recognition(model: MultilinearModel, database, registrations: Sequence,
                      path: str | os.PathLike, classes: Sequence[str] | None = None,
                      model_name: str | None = None, **options) -> dict:
    """Expression recognition (thesis §4.4.4) written to ``path`` (JSON) and a confusion
    PNG beside it (``<stem>_confusion.png``).

    Parameters
    ----------
    model : MultilinearModel
    database : FaceDatabase or path
        The static registered training database.
    registrations : sequence of paths
        Registered sequence folders to classify.
    path : path
        The JSON report.
    classes : sequence of str, optional
    model_name : str, optional
    **options
        Passed to :func:`facespace.motion.recognition.recognize_registrations`
        (``landmarks``, ``relative_to_neutral``, ``intensities``, ``pooled_variance``,
        ``per_landmark_variance``, ``neutral``, ``apex``, ``full_covariance``,
        ``shrinkage``, ``training``).

    Returns
    -------
    dict
        :func:`~facespace.motion.recognition.recognize_registrations`'s report (its
        ``notes`` kept) with ``model``, ``database`` and ``confusion_png``.
    """
    res = recognize_registrations(model, database, registrations, classes, **options)
    acc, cm = res["accuracy"], np.array(res["confusion_matrix"], dtype=float)
    path = Path(path)
    png = plot_confusion_matrix(path.with_name(path.stem + "_confusion.png"), cm, res["classes"],
                                None if acc is None else f"classification rate {acc:.2f} %")
    report = {"model": model_name, "database": str(database), **res, "confusion_png": str(png)}
    write_json(path, report)
    return report


__all__ = ["Pictures", "write_animation", "write_morph", "write_recognition",
           "write_synthesis"]
