"""``facespace synth ...``: synthetic data with ground truth."""
from __future__ import annotations

import argparse
import time

from ..batch.population import landmark_corrected_population, registered_population
from ..errors import FacespaceError
from ..synth.population import PopulationSpec, synthesize_population
from ..synth.recipes import PROTOTYPICAL
from . import scan, sequence, synth_stats
from ._common import console, given, option_flags, progress_bar, simple

#: ``synth population`` flags: fields of :class:`PopulationSpec`.
SPEC_FLAGS = {
    "identity_scale": "scale of the identity weights",
    "identity_df": "degrees of freedom of the Student-t identity weights (heavier tails than "
                   "Gaussian; 'inf' = Gaussian)",
    "style_sd": "per-person log-normal gain of each action unit",
    "asymmetry_sd": "per-person left/right asymmetry",
    "gain_sd": "per-person expression gain, log-normal sd",
    "onset_max": "largest AU onset threshold over the intensity levels (0 and --curve-sd 0 "
                 "--timing-sd 0 give near-proportional levels)",
    "curve_sd": "log-normal sd of each AU's activation exponent",
    "timing_sd": "per-person shift of the levels' intensities",
}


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
    d = PopulationSpec()
    option_flags(pop, PopulationSpec, SPEC_FLAGS)
    pop.add_argument("--no-optional-aus", dest="optional_aus", action="store_false",
                     help="everyone shows every AU of a recipe (no secondary AUs that some omit)")
    pop.add_argument("--detail-mm", type=_floats, default=d.detail_mm,
                     help="RMS (mm) of the identity detail beyond the kit's span at the coarse, "
                     f"medium and fine scale (default {','.join(map(str, d.detail_mm))})")
    pop.add_argument("--drift-mm", type=float, default=d.drift_mm,
                     help="mean registration drift (mm) of every shape within its surface; "
                     "the true correspondence is stored as ground truth (default "
                     f"{d.drift_mm}; 0 = perfect correspondence)")
    pop.add_argument("--registered-by", choices=("drift", "nicp", "landmarks"), default="drift",
                     help="'drift': the true faces slid by --drift-mm (fast); 'nicp': every face "
                     "scanned and registered with our NICP (slow, the real thing); "
                     "'landmarks': the drift, then corrected with each face's annotated "
                     "landmarks")
    pop.add_argument("--scan-preset", default="3dmd",
                     help="scanner of --registered-by nicp (default 3dmd)")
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


def _floats(text: str) -> tuple[float, ...]:
    """``"1.2,0.6,0.25"`` -> ``(1.2, 0.6, 0.25)``."""
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of numbers: {text!r}")


def run_population(a: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    expressions = PROTOTYPICAL if a.expressions is None else a.expressions
    spec = dict(given(a, SPEC_FLAGS), optional_aus=a.optional_aus, detail_mm=a.detail_mm,
                expressions=expressions)
    d = PopulationSpec()
    if len(a.detail_mm) != len(d.detail_iterations):
        raise FacespaceError(f"--detail-mm needs {len(d.detail_iterations)} numbers "
                             "(coarse, medium, fine)")
    with progress_bar() as update:
        if a.registered_by == "nicp":
            db = registered_population(a.identities, a.intensities, a.seed,
                                       preset=a.scan_preset,
                                       progress=simple(update, "scanning and registering"),
                                       **spec)
        elif a.registered_by == "landmarks":
            db = landmark_corrected_population(
                a.identities, a.intensities, a.seed, drift_mm=a.drift_mm,
                progress=simple(update, "correcting the drift at annotated landmarks"), **spec)
        else:
            db = synthesize_population(a.identities, a.intensities, a.seed,
                                       drift_mm=a.drift_mm,
                                       progress=simple(update, "synthesising identities"),
                                       **spec)
    db.save(a.out, compress=a.compress)
    console.print(f"wrote {a.out}: {db.n_identities} identities × {db.n_expressions} "
                  f"expressions × {db.n_vertices} vertices ({time.perf_counter() - t0:.1f} s)")
    return 0
