"""A correspondence optimisation written: its report as JSON and its pictures (what
``facespace optimize-correspondence --json --plots`` writes; thesis Figs. 6.3, 6.6, 6.8)."""
from __future__ import annotations

import os
from pathlib import Path

from ..data.database import FaceDatabase
from ..groupwise.optimize import CorrespondenceResult
from ..groupwise.report import correspondence_errors, correspondence_report
from ..io.atomic import write_json
from ..viz.groupwise import (
    plot_correspondence_error,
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


__all__ = ["correspondence_pictures", "write_correspondence_report"]
