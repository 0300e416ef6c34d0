"""``facespace demo``: the main job end to end on the embedded face kit (under a minute)."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..models import MultilinearModel
from ..models.quality import evaluate_multilinear
from ..synth.population import synthesize_population
from ..viz.plots import plot_quality
from ..viz.render import Panel, render_panels
from ._common import console, out, progress_bar, simple, write_json
from .model import print_quality, show_model


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="synthesise a population, build and evaluate a "
                       "multilinear model, render figures",
                       description="On the embedded face kit: synthesise a small registered "
                       "population, build a multilinear model, evaluate compactness, "
                       "generalization and specificity, and render figures.")
    p.add_argument("--out", default="facespace-demo", help="output folder (default "
                   "./facespace-demo)")
    p.add_argument("--identities", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    root = Path(a.out)
    t0 = time.perf_counter()
    files = []
    with progress_bar() as update:
        db = synthesize_population(a.identities, 1, a.seed,
                                   progress=simple(update, "synthesising population"))
        files.append(db.save(root / "database.npz"))
        m2 = min(10, db.n_identities)
        model = MultilinearModel.from_database(db, m2, db.n_expressions)
        files.append(model.save(root / "model.npz"))
        report = evaluate_multilinear(model, db, specificity_samples=2000, curve_samples=300,
                                      curve_points=8, seed=a.seed, progress=update)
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
    files += show_model(model, root)
    print_quality(report)
    out.print(f"[bold]facespace demo[/bold]: {db.n_identities} identities × {db.n_expressions} "
              f"expressions × {db.n_vertices} vertices; model {model.n_identity_components} × "
              f"{model.n_expression_components}; {time.perf_counter() - t0:.1f} s")
    for f in files:
        out.print(f"  {f}")
    console.print("open the PNGs to look at the faces, the model's variations and its quality.")
    return 0
