"""``facespace optimize-correspondence``: groupwise correspondence optimisation (chapter 6)."""
from __future__ import annotations

import argparse
import os

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from ..data.database import FaceDatabase
from ..groupwise.noise import SCALES
from ..groupwise.optimize import REGULARIZERS, CorrespondenceOptions
from ..groupwise.parametrization import MAPPINGS
from ..reports.groupwise import write_correspondence_optimization
from ..reports.summaries import correspondence_lines
from ._common import UNSET, console, given

_D = CorrespondenceOptions()
#: The flags that override the preset's options (``dest`` names = option fields).
OPTION_FLAGS = ("iterations", "method", "regularization_weight", "compactness_weight",
                "regularizer", "mapping", "scaled_parameters", "lazy_bounds", "runs_per_shape",
                "evaluations_per_run", "parallel_shapes", "seed")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "optimize-correspondence", help="groupwise correspondence optimisation (MM-MDL, §6)",
        description="Re-parametrise every shape of a complete registered database within its "
        "own surface so that the multilinear model becomes compact (E = E_C + w_R E_R, thesis "
        "eqs. 6.1-6.3; --method pca: PCA-MDL), shape by shape in a random order, with rigid "
        "re-alignments, the mouth boundary's 1-ring fixed and the outer boundary's 1-ring moving "
        "at most 20 mm. Writes the optimised database (same template; true correspondence kept).")
    p.add_argument("database")
    p.add_argument("--out", required=True, help="optimised database (.npz)")
    p.add_argument("--iterations", type=int, default=UNSET,
                   help=f"default {_D.iterations}")
    p.add_argument("--method", choices=["multilinear", "pca"], default=UNSET,
                   help=f"default {_D.method}")
    p.add_argument("--regularization-weight", type=float, default=UNSET,
                   help=f"w_R (default {_D.regularization_weight:g}, chosen on validation "
                   "people; the thesis's 0.5 with --preset thesis)")
    p.add_argument("--compactness-weight", type=float, default=UNSET,
                   help="w_C (default 1; 0: E_R alone, the thesis's §6.2.2 ablation)")
    p.add_argument("--preset", choices=["facespace", "thesis"], default="facespace",
                   help="thesis: the thesis's exact TPS map, uniform bi-Laplacian with w_R = "
                   "0.5 and raw UV variables (flags given explicitly still win)")
    p.add_argument("--regularizer", choices=list(REGULARIZERS), default=UNSET,
                   help="E_R: bi-Laplacian of the shape with uniform weights (bilaplacian, the "
                   "thesis's: uniform sampling is regular) or the template's mean-value weights "
                   "(mean-value, the default: the template's sampling is regular), of its "
                   "difference from "
                   "the mean of the others (mean-shape) or of its move from the registration "
                   "(displacement: smooth re-parametrisations)")
    p.add_argument("--mapping", choices=list(MAPPINGS), default=UNSET,
                   help="surface map of the parameters: mesh (default: the registered mesh, "
                   "piecewise linear), tps (the thesis's exact thin-plate spline), grid (the TPS "
                   "sampled on a grid, bicubic)")
    p.add_argument("--unscaled-parameters", dest="scaled_parameters", action="store_false",
                   default=UNSET,
                   help="the solver's variables in raw UV units (the thesis) instead of mm")
    p.add_argument("--always-bounded", dest="lazy_bounds", action="store_false",
                   default=UNSET,
                   help="every L-BFGS-B run within its box (the thesis); by default a run goes "
                   "without it first and is repeated within it only where it left the box")
    p.add_argument("--runs-per-shape", type=int, default=UNSET,
                   help=f"L-BFGS-B runs per shape and iteration (default {_D.runs_per_shape})")
    p.add_argument("--evaluations-per-run", type=int, default=UNSET,
                   help=f"default {_D.evaluations_per_run}")
    p.add_argument("--parallel-shapes", type=int, default=UNSET, metavar="K",
                   help="optimise K shapes at once against the same snapshot of the others, on "
                   "K dask.distributed worker processes (a deviation from the thesis's strict "
                   "shape-wise order; the result depends on K and the seed only)")
    p.add_argument("--scheduler", help="with --parallel-shapes: a dask scheduler address "
                   "(default: a local cluster)")
    p.add_argument("--checkpoint", help="folder: the state after every shape (state.npz)")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    p.add_argument("--json", help="report (iterations, quality before/after, mesh "
                   "regularity, true correspondence error)")
    p.add_argument("--plots", help="folder for PNGs")
    p.add_argument("--identity-components", type=int,
                   help="model size of the quality report (default 30 or the data's rank)")
    p.add_argument("--expression-components", type=int,
                   help="model size of the quality report (default 7 or the data's rank)")
    p.add_argument("--specificity-samples", type=int, default=10000)
    p.add_argument("--seed", type=int, default=UNSET, help=f"default {_D.seed}")
    p.add_argument("--parameter-noise", type=float, metavar="F",
                   help="thesis §6.2.3: start from the template's parameters disturbed by "
                   "Gaussian noise of F × the mean 3-D edge length (0.25, 0.75 in the thesis; "
                   "the mouth 1-ring kept) within the database's own surfaces; the database as "
                   "given (or its stored true correspondence) is then the truth the report "
                   "scores against")
    p.add_argument("--noise-scale", choices=list(SCALES), default="3d",
                   help="with --parameter-noise: 3d (F × the mean 3-D edge, converted per "
                   "vertex; the thesis's) or parameter (F × the mean parameter edge everywhere)")
    p.add_argument("--noise-seed", type=int, default=0, help="with --parameter-noise")
    p.set_defaults(func=run, incremental=True)


def run(a: argparse.Namespace) -> int:
    db = FaceDatabase.load(a.database)
    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("shape {task.completed}/{task.total}"), TimeElapsedColumn(),
                  console=console, disable=os.environ.get("FACESPACE_QUIET") == "1") as bar:
        task = bar.add_task("optimising", total=db.n_identities * db.n_expressions)

        def progress(it, its, shape, shapes, energy):
            bar.update(task, description=f"iteration {it}/{its}  E = {energy:.4f}",
                       completed=shape, total=shapes)

        res, rep = write_correspondence_optimization(
            db, a.out, CorrespondenceOptions.from_preset(a.preset, **given(a, OPTION_FLAGS)),
            json_path=a.json, plots=a.plots, parameter_noise=a.parameter_noise,
            noise_seed=a.noise_seed, noise_scale=a.noise_scale, source=a.database,
            scheduler=a.scheduler, checkpoint=a.checkpoint, resume=a.resume,
            progress=progress, identity_components=a.identity_components,
            expression_components=a.expression_components,
            specificity_samples=a.specificity_samples)
    first, *rest = correspondence_lines(res.iterations, rep)
    console.print(f"wrote {a.out}: {first}")
    for line in rest:
        console.print(line)
    if a.json:
        console.print(f"wrote {a.json}")
    return 0
