"""Models written with their pictures: quality reports (thesis §4.2.2) and mode variations
(what ``facespace model evaluate`` and ``model show`` write)."""
from __future__ import annotations

import os
from pathlib import Path

from ..data.database import FaceDatabase
from ..io.atomic import write_json
from ..models.build import evaluate_model
from ..models.variations import variations
from ..viz.plots import plot_pca_quality, plot_quality
from ..viz.variations import render_variations

_TITLES = {"identity": "identity mode variations", "expression": "expression mode variations",
           "pca": "principal components"}


def write_model_evaluation(model, database: FaceDatabase, json_path: str | os.PathLike,
                           plots: str | os.PathLike | None = None, *,
                           model_file: str | None = None, database_file: str | None = None,
                           **options) -> dict:
    """:func:`evaluate_model`, written: the report as JSON at ``json_path`` and, with
    ``plots``, ``plots/quality.png`` (compactness, generalisation and specificity curves).

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    database : FaceDatabase
    json_path : path
    plots : path, optional
        A folder for the PNG.
    model_file, database_file : str, optional
        Recorded in the report (where the two came from).
    **options
        :func:`evaluate_model`'s keywords (``specificity_samples``, ``seed``, ``progress`` …).

    Returns
    -------
    dict
        The report, with ``model_file`` and ``database_file`` and, with ``plots``, ``plots``
        (the PNGs' paths).

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.reports import write_model_evaluation
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=3, expression_components=3)
    >>> r = write_model_evaluation(m, db, "quality.json", "plots", specificity_samples=50,
    ...                            curve_samples=20, curve_points=2)
    >>> r["plots"]
    ['plots/quality.png']
    """
    report = evaluate_model(model, database, **options)
    report["model_file"], report["database_file"] = model_file, database_file
    if plots:
        plot = plot_quality if "identity" in report else plot_pca_quality
        report["plots"] = [str(plot(report, Path(plots) / "quality.png"))]
    write_json(json_path, report)
    return report


def write_variation_pictures(model, out_dir: str | os.PathLike, components: int = 3,
                             sigma: float = 3.0) -> list[Path]:
    """``identity_modes.png`` and ``expression_modes.png`` (multilinear) or ``pca_modes.png``
    in ``out_dir``: ±``sigma`` standard deviations along the ``components`` components with the
    largest variation (:func:`facespace.models.variations.variations`).

    Returns
    -------
    list of Path
        The PNGs written.

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.reports import write_variation_pictures
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=3, expression_components=3)
    >>> [p.name for p in write_variation_pictures(m, "modes", components=2)]
    ['identity_modes.png', 'expression_modes.png']
    """
    out_dir = Path(out_dir)
    return [render_variations(out_dir / f"{name}_modes.png", base, rows, model.template.triangles,
                              f"{_TITLES[name]} (±{sigma:g}σ)")
            for name, (base, rows) in variations(model, components, sigma).items()]


__all__ = ["write_model_evaluation", "write_variation_pictures"]
