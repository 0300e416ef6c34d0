"""``facespace demo``: the main job end to end on the embedded face kit (under a minute)."""
from __future__ import annotations

import argparse
import time

from ..reports.demo import run_demo
from ..reports.summaries import model_quality_table
from ._common import console, out, print_table, progress_bar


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
    t0 = time.perf_counter()
    with progress_bar() as update:
        r = run_demo(a.out, a.identities, a.seed, progress=update)
    db, model = r.database, r.model
    print_table(model_quality_table(r.report))
    out.print(f"[bold]facespace demo[/bold]: {db.n_identities} identities × {db.n_expressions} "
              f"expressions × {db.n_vertices} vertices; model {model.n_identity_components} × "
              f"{model.n_expression_components}; {time.perf_counter() - t0:.1f} s")
    for f in r.files:
        out.print(f"  {f}")
    console.print("open the PNGs to look at the faces, the model's variations and its quality.")
    return 0
