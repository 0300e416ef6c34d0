"""A correspondence optimisation written: its report as JSON and its pictures (what
``facespace optimize-correspondence --json --plots`` writes; thesis Figs. 6.3, 6.6, 6.8)."""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..data.exchange import import_database_landmarks
from ..groupwise.landmark_drift import DriftCorrectionOptions, correct_drift
from ..groupwise.noise import noisy_start
from ..groupwise.optimize import (
    CorrespondenceOptions,
    CorrespondenceResult,
    optimize_correspondence,
)
from ..groupwise.report import (
    correspondence_errors,
    correspondence_report,
    drift_correction_report,
)
from ..io.atomic import write_json
from ..viz.groupwise import (
    plot_correspondence_error,
    plot_drift_correction,
    plot_energy,
    plot_parameter_lines,
    plot_quality_comparison,
)


def correspondence_pictures(before: FaceDatabase, result: CorrespondenceResult, report: dict,
                            folder: str | os.PathLike) -> list[str]:
    """The PNGs of a run in ``folder``: quality before/after (Figs. 6.6/6.8; needs
    ``report["quality"]``), energy per iteration, the first shape's parameter mesh (Fig. 6.3)
    and, with a true correspondence, a face coloured by its mean error before/after."""
    out = Path(folder)
    tpl = before.template
    q = report["quality"]
    paths = [plot_quality_comparison(q["before"], q["after"], out / "quality.png"),
             plot_energy(result.iterations, out / "energy.png"),
             plot_parameter_lines(tpl.uv, result.parameters[0, 0], tpl.triangles,
                                  out / "parameters.png")]
    eb, ea = correspondence_errors(before), correspondence_errors(result.database)
    if eb is not None:
        paths.append(plot_correspondence_error(tpl.vertices, tpl.triangles, eb.mean((0, 1)),
                                               ea.mean((0, 1)),
                                               out / "correspondence_error.png"))
    return [str(p) for p in paths]


def write_correspondence_report(before: FaceDatabase, result: CorrespondenceResult,
                                json_path: str | os.PathLike | None = None,
                                plots: str | os.PathLike | None = None, *,
                                identity_components: int | None = None,
                                expression_components: int | None = None,
                                extra: dict | None = None, **evaluate_options) -> dict:
    """:func:`~facespace.groupwise.report.correspondence_report` of a run, written as JSON
    (``json_path``) and, with ``plots``, its PNGs there (:func:`correspondence_pictures`).

    Parameters
    ----------
    before : FaceDatabase
        The database the run started from (with its true correspondence, where known).
    result : CorrespondenceResult
    json_path, plots : path, optional
    identity_components, expression_components : int, optional
        Model size of the quality sections (default 30 × 7 or the data's rank).
    extra : dict, optional
        More keys for the report (the command adds its file names).
    **evaluate_options
        For the quality sections (``specificity_samples`` …).

    Returns
    -------
    dict
        The report (with ``plots``: the PNGs' paths, empty without ``plots``).
    """
    rep = correspondence_report(before, result, identity_components, expression_components,
                                quality=True, **evaluate_options)
    rep.update(extra or {})
    rep["plots"] = correspondence_pictures(before, result, rep, plots) if plots else []
    if json_path:
        write_json(json_path, rep)
    return rep


def write_correspondence_optimization(db: FaceDatabase, out: str | os.PathLike,
                                      options: CorrespondenceOptions | None = None, *,
                                      json_path: str | os.PathLike | None = None,
                                      plots: str | os.PathLike | None = None,
                                      parameter_noise: float | None = None,
                                      noise_seed: int = 0, noise_scale: str = "3d",
                                      source: str | os.PathLike | None = None,
                                      scheduler: str | None = None,
                                      checkpoint: str | os.PathLike | None = None,
                                      resume: bool = False,
                                      progress: Callable | None = None,
                                      identity_components: int | None = None,
                                      expression_components: int | None = None,
                                      **evaluate_options) -> tuple[CorrespondenceResult,
                                                                   dict | None]:
    """What ``facespace optimize-correspondence`` does: optimise ``db``'s correspondence
    (:func:`~facespace.groupwise.optimize_correspondence`), write the optimised database to
    ``out`` and, with ``json_path`` or ``plots``, its report
    (:func:`write_correspondence_report`).

    With ``parameter_noise`` F the run starts from the thesis's §6.2.3 noisy parameters
    (:func:`~facespace.groupwise.noise.noisy_start`, ``noise_seed``, ``noise_scale``) and the
    report scores against ``db`` as given. ``source`` names the input in the report.

    Returns
    -------
    result : CorrespondenceResult
    report : dict or None
        None without ``json_path`` and ``plots``.
    """
    initial, before = None, db
    if parameter_noise is not None:
        db, initial, before = noisy_start(db, parameter_noise, noise_seed, noise_scale)
    result = optimize_correspondence(db, options, scheduler=scheduler, checkpoint=checkpoint,
                                     resume=resume, progress=progress,
                                     initial_parameters=initial)
    result.database.save(out)
    if not (json_path or plots):
        return result, None
    extra = {"database": str(source), "out": str(out)} if source is not None \
        else {"out": str(out)}
    if parameter_noise is not None:
        extra["parameter_noise"] = {"factor": parameter_noise, "scale": noise_scale,
                                    "seed": noise_seed}
    report = write_correspondence_report(before, result, json_path, plots,
                                         identity_components=identity_components,
                                         expression_components=expression_components,
                                         extra=extra, **evaluate_options)
    return result, report


def write_drift_correction(db: FaceDatabase, landmarks: str | os.PathLike,
                           out: str | os.PathLike,
                           options: DriftCorrectionOptions | None = None, *,
                           json_path: str | os.PathLike | None = None,
                           plots: str | os.PathLike | None = None,
                           source: str | os.PathLike | None = None,
                           progress: Callable | None = None) -> tuple[FaceDatabase, dict]:
    """What ``facespace db correct-drift`` does: read the faces' annotated landmarks
    (``landmarks``: a manifest listed like the meshes,
    :func:`~facespace.data.exchange.import_database_landmarks`), slide the drift they reveal
    out of every registration (:func:`~facespace.groupwise.correct_drift`), write the corrected
    database to ``out`` and its report (:func:`~facespace.groupwise.report.drift_correction_report`)
    as JSON (``json_path``) and, with ``plots``, PNGs there: the mean move per vertex and, with
    a true correspondence, the correspondence error before / after.

    Returns
    -------
    database : FaceDatabase
        The corrected database.
    report : dict
    """
    opt = options or DriftCorrectionOptions()
    names, lm = import_database_landmarks(landmarks, db)
    fixed = correct_drift(db, names, lm, opt, progress)
    fixed.save(out)
    report = {"database": None if source is None else str(source),
              "landmarks": str(landmarks), "out": str(out),
              **drift_correction_report(db, fixed, names, lm, opt)}
    if plots is not None:
        folder, tpl = Path(plots), db.template
        moved = np.linalg.norm(np.asarray(fixed.shapes, float) - np.asarray(db.shapes, float),
                               axis=-1)[db.present].mean(0)
        paths = [plot_drift_correction(tpl.vertices, tpl.triangles, moved,
                                       folder / "drift_correction.png")]
        eb, ea = correspondence_errors(db), correspondence_errors(fixed)
        if eb is not None:
            paths.append(plot_correspondence_error(
                tpl.vertices, tpl.triangles, eb[db.present].mean(0), ea[db.present].mean(0),
                folder / "correspondence_error.png"))
        report["plots"] = [str(p) for p in paths]
    if json_path is not None:
        write_json(json_path, report)
    return fixed, report


__all__ = ["correspondence_pictures", "write_correspondence_optimization",
           "write_correspondence_report", "write_drift_correction"]
