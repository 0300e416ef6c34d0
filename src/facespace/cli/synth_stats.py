"""``facespace synth stats``: how hard a registered database is to model, beside the thesis's
BU-3DFE numbers (issue #11 §3; :func:`facespace.population_stats`)."""
from __future__ import annotations

import argparse

from ..data.database import FaceDatabase
from ..reports.population import write_population_stats
from ..reports.summaries import population_table
from ._common import console, print_table, progress_bar


def add_parser(sub) -> None:
    p = sub.add_parser("stats", help="population statistics of a database (calibration)",
                       description="Compactness of the identity and expression modes (thesis "
                       "§4.2.2) beside the thesis's BU-3DFE values (86 %% at 30, 85 %% at 7), "
                       "how proportional the intensity levels are, the identity × expression "
                       "interaction, the drift from the true correspondence (when stored) and "
                       "the held-out-identity reconstruction error of an additive and a "
                       "multilinear model with equal component counts.")
    p.add_argument("database")
    p.add_argument("--json", required=True, help="output JSON report")
    p.add_argument("--plots", help="folder for compactness.png and expressions.png")
    p.add_argument("--identity-components", type=int, default=30,
                   help="identity components of both models in the comparison (default 30)")
    p.add_argument("--expression-components", type=int, default=7,
                   help="expression components of both models in the comparison (default 7)")
    p.add_argument("--folds", type=int, default=5,
                   help="leave-identities-out folds of the comparison (default 5)")
    p.add_argument("--no-comparison", action="store_true",
                   help="skip the additive vs multilinear comparison (the slow part)")
    p.add_argument("--identity", default="0",
                   help="identity (row or id) of the expression strip (default row 0)")
    p.set_defaults(func=run_stats)


def run_stats(a: argparse.Namespace) -> int:
    with progress_bar() as update:
        r = write_population_stats(FaceDatabase.load(a.database), a.json, a.plots,
                                   identity=a.identity, database_file=str(a.database),
                                   progress=update, identity_components=a.identity_components,
                                   expression_components=a.expression_components,
                                   folds=a.folds, compare=not a.no_comparison)
    print_table(population_table(r))
    console.print(f"wrote {a.json}" + (f" and {', '.join(r['plots'])}" if a.plots else "")
                  + f" ({r['seconds']:.1f} s)")
    return 0
