"""A database's population statistics written with pictures (what ``facespace synth stats``
writes; issue #11 §3, thesis §4.2.2)."""
from __future__ import annotations

import os
from typing import Callable

from ..data.database import FaceDatabase
from ..evaluation.population import population_stats
from ..io.atomic import write_json
from ..viz.plots import plot_population_stats


def write_population_stats(db: FaceDatabase, json_path: str | os.PathLike,
                           plots: str | os.PathLike | None = None, *, identity: int | str = 0,
                           database_file: str | None = None,
                           progress: Callable[[str, int, int], None] | None = None,
                           **options) -> dict:
    """:func:`~facespace.evaluation.population.population_stats`, written: the report as
    JSON at ``json_path`` and, with ``plots``, its PNGs there (compactness curves beside the
    thesis's, one person's expressions).

    Parameters
    ----------
    db : FaceDatabase
    json_path, plots : path
    identity : int or str
        Row or id of the person whose expressions the strip shows.
    database_file : str, optional
        Recorded in the report.
    progress : callable(stage, done, total), optional
    **options
        ``identity_components``, ``expression_components``, ``folds``, ``compare``.

    Returns
    -------
    dict
        The report (with ``database_file`` and, with ``plots``, ``plots``).
    """
    row = db.identity_index(int(identity) if str(identity).isdigit() else identity)
    report = population_stats(db, progress=progress, **options)
    report["database_file"] = database_file
    if plots:
        report["plots"] = [str(p) for p in plot_population_stats(
            report, db.shapes[row], db.template.triangles, db.expression_labels,
            db.identity_ids[row], plots)]
    write_json(json_path, report)
    return report


__all__ = ["write_population_stats"]
