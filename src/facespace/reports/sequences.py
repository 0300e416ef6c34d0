"""Sequence registrations evaluated against ground truth, written with pictures (what
``facespace evaluate-sequences`` writes; thesis §4.5, Figs. 4.9 and 4.11)."""
from __future__ import annotations

from pathlib import Path

from ..data.kit import default_template
from ..evaluation.sequences import ORACLE_FACTOR, SUCCESS_MM, evaluate_sequences
from ..io.atomic import write_json
from ..viz.plots import plot_sequence_evaluation


def write_sequence_evaluation(registrations, ground_truths, json_path, landmarks=None,
                              success_mm: float = SUCCESS_MM, *, model=None,
                              oracle_factor: float = ORACLE_FACTOR, template=None,
                              extra: dict | None = None) -> dict:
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
    extra : dict, optional
        More sections for the report (``facespace evaluate-sequences`` adds
        ``recognition``).

    Returns
    -------
    dict
        The report written (``summary``, ``sequences``, ``plots`` and ``extra``'s keys).
    """
    report = evaluate_sequences(registrations, ground_truths, landmarks, success_mm,
                                model=model, oracle_factor=oracle_factor)
    tpl = template or default_template()
    report["plots"] = plot_sequence_evaluation(report.pop("_arrays"),
                                               Path(json_path).with_suffix(""), tpl.vertices,
                                               tpl.triangles, len(report["sequences"]))
    report.update(extra or {})
    write_json(json_path, report)
    return report


__all__ = ["write_sequence_evaluation"]
