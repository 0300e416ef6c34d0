"""Sequence registrations evaluated against ground truth, written with pictures (what
``facespace evaluate-sequences`` writes; thesis §4.5, Figs. 4.9 and 4.11)."""
from __future__ import annotations

import os
from pathlib import Path

from ..data.kit import default_template
from ..errors import FacespaceError
from ..evaluation.sequences import ORACLE_FACTOR, SUCCESS_MM, evaluate_sequences
from ..io.atomic import write_json
from ..models import load_model
from ..motion.recognition import recognition_tables
from ..viz.plots import plot_sequence_evaluation


def write_sequence_evaluation(registrations, ground_truths, json_path, landmarks=None,
                              success_mm: float = SUCCESS_MM, *, model=None,
                              oracle_factor: float = ORACLE_FACTOR, template=None,
                              train_database=None, extra: dict | None = None) -> dict:
    """:func:`~facespace.evaluation.sequences.evaluate_sequences`, written: the report as JSON
    at ``json_path`` and its pictures beside it (``<json stem>/``: cumulative vertex errors,
    per-vertex error heatmap, consecutive-frame movement;
    :func:`facespace.viz.plots.plot_sequence_evaluation`).

    Parameters
    ----------
    registrations, ground_truths, landmarks, success_mm, model, oracle_factor
        As :func:`~facespace.evaluation.sequences.evaluate_sequences`.
    json_path : path
    template : Template, optional
        The face the heatmap is drawn on (default: the embedded kit's).
    train_database : FaceDatabase or path, optional
        With ``model`` (a model or its file): the report gains ``recognition``, the thesis's
        Table 4.1 expression recognition of the registrations by a recogniser trained on this
        static database (:func:`~facespace.motion.recognition.recognition_tables`).
    extra : dict, optional
        More sections for the report.

    Returns
    -------
    dict
        The report written (``summary``, ``sequences``, ``plots``, ``recognition`` with a
        training database, and ``extra``'s keys).

    Raises
    ------
    FacespaceError
        A training database without a model.
    """
    if train_database is not None and model is None:
        raise FacespaceError("expression recognition needs both a model and a training "
                             "database (--model and --train-database)")
    recognition = None
    if train_database is not None:
        m = load_model(model) if isinstance(model, (str, os.PathLike)) else model
        recognition = recognition_tables(m, train_database, registrations)
    report = evaluate_sequences(registrations, ground_truths, landmarks, success_mm,
                                model=model, oracle_factor=oracle_factor)
    tpl = template or default_template()
    report["plots"] = plot_sequence_evaluation(report.pop("_arrays"),
                                               Path(json_path).with_suffix(""), tpl.vertices,
                                               tpl.triangles, len(report["sequences"]))
    if recognition is not None:
        report["recognition"] = recognition
    report.update(extra or {})
    write_json(json_path, report)
    return report


__all__ = ["write_sequence_evaluation"]
