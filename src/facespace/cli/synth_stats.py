"""``facespace synth stats``: how hard a registered database is to model, beside the thesis's
BU-3DFE numbers (issue #11 §3; :func:`facespace.population_stats`)."""
from __future__ import annotations

import argparse

from rich.table import Table

from ..data.database import FaceDatabase
from ..evaluation.population import THESIS_COMPACTNESS
from ..reports.population import write_population_stats
from ._common import console, out, progress_bar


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


def print_stats(r: dict) -> None:
    t = Table(title="population statistics")
    t.add_column("measure")
    t.add_column("this database", justify="right")
    t.add_column("thesis (BU-3DFE)", justify="right")

    def pct(v):
        return "–" if v is None else f"{100 * v:.1f} %"

    for mode, (k, ref) in THESIS_COMPACTNESS.items():
        t.add_row(f"{mode} compactness at {k}", pct(r[mode][f"at_{k}"]), pct(ref))
    lin = r["intensity_linearity"]
    t.add_row("intensity linearity (0 = proportional)",
              "–" if lin is None else f"{lin['mean']:.3f}", "")
    t.add_row("interaction fraction", f"{r['interaction_fraction']:.3f}", "")
    dr = r["drift_mm"]
    t.add_row("drift median / p90", "–" if dr is None else
              f"{dr['median']:.2f} / {dr['p90']:.2f} mm", "")
    c = r["additive_vs_multilinear"]
    if c is not None:
        for kind in ("additive", "multilinear"):
            t.add_row(f"held-out {kind} error median / mean ({c['identity_components']} × "
                      f"{c['expression_components']})",
                      f"{c[kind]['median']:.3f} / {c[kind]['mean']:.3f} mm", "")
    out.print(t)


def run_stats(a: argparse.Namespace) -> int:
    with progress_bar() as update:
        r = write_population_stats(FaceDatabase.load(a.database), a.json, a.plots,
                                   identity=a.identity, database_file=str(a.database),
                                   progress=update, identity_components=a.identity_components,
                                   expression_components=a.expression_components,
                                   folds=a.folds, compare=not a.no_comparison)
    print_stats(r)
    console.print(f"wrote {a.json}" + (f" and {', '.join(r['plots'])}" if a.plots else "")
                  + f" ({r['seconds']:.1f} s)")
    return 0
