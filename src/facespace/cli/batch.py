"""``facespace fit-batch`` and ``facespace register``: many scans on dask.distributed."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..batch.jobs import fit_batch, register_scans
from ..data.template import Template
from ..errors import FacespaceError
from ..fitting.engine import register_template, registration_start
from ..io import write_mesh
from ..reports.summaries import batch_table, raise_for_failures
from ..viz.plots import plot_batch_errors
from ._common import console, given, print_table, progress_bar, simple
from .fit import FIT_FLAGS, add_fit_options, add_preset_option


def add_parser(sub) -> None:
    b = sub.add_parser("fit-batch", help="fit a model to many scans (dask, resumable)",
                       description="Fit a model (any kind `fit` takes) to every scan of a "
                       "manifest CSV (columns scan,landmarks and optionally id,ground_truth; "
                       "paths relative to the manifest). Finished items are skipped; each "
                       "result is written atomically; a summary table and summary.json close "
                       "the run. Every option of `fit` applies to each scan.")
    b.add_argument("model", help="model file or 'default'")
    b.add_argument("manifest")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--workers", type=int, help="local worker processes (default: cores)")
    b.add_argument("--scheduler", help="address of an existing dask scheduler")
    add_preset_option(b)
    add_fit_options(b)
    b.set_defaults(func=run_fit_batch, incremental=True)

    r = sub.add_parser("register", help="template fitting (non-rigid ICP) of scans",
                       description="Register a scan into template topology by optimal-step "
                       "non-rigid ICP (Amberg et al. 2007), guided by landmarks. With a "
                       "manifest CSV (scan,landmarks,identity,expression,intensity) all scans "
                       "are registered (dask, resumable) into one FaceDatabase.")
    r.add_argument("scan", help="scan mesh, or a manifest .csv for a batch")
    r.add_argument("--landmarks", help="landmarks of a single scan")
    r.add_argument("--template", help="single scan: a template, model or database file (or a "
                   "mesh) of the topology to register into (default: the kit's); a model or "
                   "database starts from its mean face")
    r.add_argument("--out", required=True, help="registered mesh, or database .npz (batch)")
    r.add_argument("--work", help="batch: folder for per-scan results (default: OUT.parts)")
    r.add_argument("--workers", type=int)
    r.add_argument("--scheduler")
    r.set_defaults(func=run_register, incremental=True)


def run_fit_batch(a: argparse.Namespace) -> int:
    with progress_bar() as update:
        s = fit_batch(a.model, a.manifest, a.out, workers=a.workers, scheduler=a.scheduler,
                      preset=a.preset, progress=simple(update, "fitting scans"),
                      **given(a, FIT_FLAGS))
    print_table(batch_table(s["records"], "fit-batch"))
    if s["median_vertex_error"] is not None:
        pngs = plot_batch_errors(s["median_vertex_error"], s["vertex_errors"],
                                 s["template_vertices"], s["triangles"], s["ok"], a.out)
        console.print(f"wrote {pngs[0]} and {pngs[1]}")
    raise_for_failures(s["failed"], len(s["records"]), a.manifest,
                       Path(a.out) / "summary.json")
    return 0


def run_register(a: argparse.Namespace) -> int:
    if not a.scan.lower().endswith(".csv"):
        if not a.landmarks:
            raise FacespaceError("register needs --landmarks for a single scan")
        start = registration_start(a.template)
        r = register_template(start, a.scan, a.landmarks)
        tpl = start if isinstance(start, Template) else start.template
        write_mesh(a.out, r.vertices, tpl.triangles)
        console.print(f"wrote {a.out}: registered in {r.seconds:.1f} s, scan distance "
                      f"median {r.distance_mm['median']:.2f} mm")
        return 0
    with progress_bar() as update:
        res = register_scans(a.scan, a.out, work=a.work, workers=a.workers,
                             scheduler=a.scheduler, progress=simple(update, "registering scans"))
    print_table(batch_table(res["summary"]["records"], "register"))
    console.print(f"wrote {a.out}: {res['present']} registered shapes")
    raise_for_failures(res["summary"]["failed"], len(res["summary"]["records"]), a.scan,
                       Path(a.work or f"{a.out}.parts"))
    return 0
