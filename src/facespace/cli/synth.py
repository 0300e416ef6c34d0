"""``facespace synth ...``: synthetic data with ground truth."""
from __future__ import annotations

import argparse
import time

from ..synth.population import synthesize_population
from ..synth.recipes import PROTOTYPICAL
from . import scan, sequence, synth_stats
from ._common import console, progress_bar, simple


def add_parser(sub) -> None:
    p = sub.add_parser("synth", help="make synthetic data with ground truth")
    s = p.add_subparsers(dest="synth_command", required=True, metavar="COMMAND")
    pop = s.add_parser("population", help="a registered identity × expression database",
                       description="Write a registered database of N identities × (neutral + 6 "
                       "prototypical expressions × K intensity levels), with ground truth. "
                       "--expressions picks other ones, e.g. one-sided 'happiness-left'.")
    pop.add_argument("--identities", type=int, default=30, help="number of people (default 30)")
    pop.add_argument("--intensities", type=int, default=4,
                     help="intensity levels per expression, 1..4 (default 4, as BU-3DFE)")
    pop.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    pop.add_argument("--identity-scale", type=float, default=1.0,
                     help="standard deviation of identity weights (default 1)")
    pop.add_argument("--style-sd", type=float, default=0.15,
                     help="per-person variation of recipe weights (default 0.15)")
    pop.add_argument("--asymmetry-sd", type=float, default=0.08,
                     help="per-person left/right asymmetry (default 0.08)")
    pop.add_argument("--gain-sd", type=float, default=0.12,
                     help="per-person intensity gain, log-normal sd (default 0.12)")
    pop.add_argument("--expressions", type=_expression_list, default=None,
                     help="comma-separated expressions (default: the six prototypical ones; "
                     "one-sided ones are <expression>-left / -right, e.g. happiness-left)")
    pop.add_argument("--compress", action="store_true", help="write a compressed .npz")
    pop.add_argument("--out", required=True, help="output database (.npz)")
    pop.set_defaults(func=run_population)
    scan.add_parser(s)
    sequence.add_synth_parser(s)
    synth_stats.add_parser(s)


def _expression_list(text: str) -> tuple[str, ...]:
    """``"happiness-left, surprise"`` -> ``("happiness-left", "surprise")``."""
    return tuple(x.strip() for x in text.split(",") if x.strip())


def run_population(a: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    expressions = PROTOTYPICAL if a.expressions is None else a.expressions
    with progress_bar() as update:
        db = synthesize_population(a.identities, a.intensities, a.seed,
                                   identity_scale=a.identity_scale, style_sd=a.style_sd,
                                   asymmetry_sd=a.asymmetry_sd, gain_sd=a.gain_sd,
                                   expressions=expressions,
                                   progress=simple(update, "synthesising identities"))
    db.save(a.out, compress=a.compress)
    console.print(f"wrote {a.out}: {db.n_identities} identities × {db.n_expressions} "
                  f"expressions × {db.n_vertices} vertices ({time.perf_counter() - t0:.1f} s)")
    return 0
