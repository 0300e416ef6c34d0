"""The main job end to end on the embedded face kit (what ``facespace demo`` runs).

A small registered population is synthesised, a multilinear model built from it and
evaluated (compactness, generalisation, specificity; thesis §4.2.2), and figures rendered:
the database, the model and its quality, the expressions of one person, several identities
and the model's variations.

Examples
--------
>>> import facespace as fs                                       # doctest: +SKIP
>>> from facespace.reports.demo import run_demo               # doctest: +SKIP
>>> r = run_demo("facespace-demo")                               # doctest: +SKIP
>>> r.report["identity"]["compactness"][:3]                      # doctest: +SKIP
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..io.atomic import write_json
from ..models import MultilinearModel
from ..models.quality import evaluate_multilinear
from .models import write_variation_pictures
from ..synth.population import synthesize_population
from ..viz.plots import plot_quality
from ..viz.render import Panel, render_panels


@dataclass
class DemoResult:
    """What :func:`run_demo` made: the database, the model, its quality report (the JSON's
    content, with ``seconds``) and the files written (paths)."""

    database: FaceDatabase
    model: MultilinearModel
    report: dict
    files: list = field(default_factory=list)


def run_demo(out: str | os.PathLike, identities: int = 20, seed: int = 0,
             progress: Callable[[str, int, int], None] | None = None) -> DemoResult:
    """Synthesise ``identities`` × 7 faces, build a ≤ 10 × 7 multilinear model, evaluate it
    and write into ``out``: ``database.npz``, ``model.npz``, ``quality.json``,
    ``quality.png``, ``expressions.png``, ``identities.png`` and the variation PNGs.

    Parameters
    ----------
    out : path
        Output folder.
    identities : int
    seed : int
    progress : callable(stage, done, total), optional

    Returns
    -------
    DemoResult
    """
    root = Path(out)
    t0 = time.perf_counter()
    stage = (lambda done, total: progress("synthesising population", done, total)) \
        if progress else None
    db = synthesize_population(identities, 1, seed, progress=stage)
    files = [db.save(root / "database.npz")]
    model = MultilinearModel.from_database(db, min(10, db.n_identities), db.n_expressions)
    files.append(model.save(root / "model.npz"))
    report = evaluate_multilinear(model, db, specificity_samples=2000, curve_samples=300,
                                  curve_points=8, seed=seed, progress=progress)
    report["seconds"] = time.perf_counter() - t0
    files.append(write_json(root / "quality.json", report))
    files.append(plot_quality(report, root / "quality.png"))
    tri = db.template.triangles
    neutral = db.shapes[0, 0]
    files.append(render_panels(
        [Panel(db.shapes[0, j], tri, np.linalg.norm(db.shapes[0, j] - neutral, axis=1), lab)
         for j, lab in enumerate(db.expression_labels)], root / "expressions.png", ncols=4,
        colorbar_label="displacement from neutral [mm]",
        title=f"{db.identity_ids[0]}: the prototypical expressions"))
    k = min(8, db.n_identities)
    files.append(render_panels([Panel(db.shapes[i, 0], tri, title=db.identity_ids[i])
                                for i in range(k)], root / "identities.png", ncols=4,
                               title="synthetic identities (neutral)"))
    files += write_variation_pictures(model, root)
    return DemoResult(db, model, report, files)


__all__ = ["DemoResult", "run_demo"]
