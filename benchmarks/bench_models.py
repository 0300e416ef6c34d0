#!/usr/bin/env python
"""Benchmark: multilinear model building and specificity on a BU-3DFE-sized database.

Prints a table. Targets (issue #2): build a 30 × 7 model from 100 identities × 25 expressions ×
6706 vertices in ≤ 10 s and ≤ 4 GB peak memory; the same decomposition with TensorLy's
``partial_tucker`` in the same run (same error, time ratio); specificity with 10 000 samples
≤ 30 s; the full quality evaluation of Fig. 4.5 as ``facespace model evaluate`` runs it
(compactness, generalisation and specificity curves of both modes; issue #10: ≤ 2 min).
Usage: ``python benchmarks/bench_models.py [--identities 100] [--intensities 4]
[--only build|specificity|quality]``. The database is synthesised once and cached in
``benchmarks/.cache``.
"""
from __future__ import annotations

import argparse
import os
import platform
import time
import tracemalloc
from pathlib import Path

import numpy as np

from facespace.data import FaceDatabase
from facespace.models import MultilinearModel
from facespace.models.quality import evaluate_multilinear, multilinear_specificity
from facespace.synth import synthesize_population

from _cache import CACHE, world_key  # noqa: E402


def timed(fn, *args, trace: bool = True, **kw):
    """``(result, seconds, peak traced bytes)``; ``trace=False`` times without tracemalloc
    (which slows numpy's many small allocations by about 10 %) and gives no peak."""
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1] if trace else None
    if trace:
        tracemalloc.stop()
    return out, dt, peak


def rel_error(x, approx):
    return float(np.linalg.norm(x - approx) / np.linalg.norm(x))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identities", type=int, default=100)
    ap.add_argument("--intensities", type=int, default=4)
    ap.add_argument("--samples", type=int, default=10000)
    ap.add_argument("--only", choices=["build", "specificity", "quality"],
                    help="run one group of rows (default: all)")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes of the Fig. 4.5 evaluation (`model evaluate --workers`)")
    a = ap.parse_args()
    run = {g: a.only in (None, g) for g in ("build", "specificity", "quality")}
    cache = CACHE / f"world-{world_key()}" / f"db_{a.identities}_{a.intensities}.npz"
    cache.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    if cache.exists():
        db = FaceDatabase.load(cache)
    else:
        db, dt, _ = timed(synthesize_population, a.identities, a.intensities, 0)
        rows.append(("synthesise population (deformation transfer)", dt, None, ""))
        db.save(cache)
    d2, d3, n = db.n_identities, db.n_expressions, db.n_vertices
    m, dt, peak = timed(MultilinearModel.from_database, db, 30, 7, method="hosvd")
    if run["build"]:
        x = db.data_tensor()
        xc = x - x.mean((0, 1))
        e_hosvd = rel_error(xc, np.einsum("ia,jb,abp->ijp", m.identity_coefficients,
                                          m.expression_coefficients, m.tensor))
        rows.append(("build 30x7 model, HOSVD (facespace)", dt, peak,
                     f"rel. error {e_hosvd:.6f}"))
        mh, dt, peak = timed(MultilinearModel.from_database, db, 30, 7, method="hooi")
        e_hooi = rel_error(xc, np.einsum("ia,jb,abp->ijp", mh.identity_coefficients,
                                         mh.expression_coefficients, mh.tensor))
        rows.append(("build 30x7 model, HOOI (facespace)", dt, peak, f"rel. error {e_hooi:.6f}"))
        t_ours = dt
        try:
            import tensorly as tl
            from tensorly.decomposition import partial_tucker

            tl.set_backend("numpy")
            big = np.ascontiguousarray(xc.transpose(2, 0, 1))     # (3n, d2, d3), thesis layout
            (res, dt, peak) = timed(partial_tucker, big, rank=[30, 7], modes=[1, 2],
                                    init="svd", tol=1e-10)
            core, factors = res[0] if isinstance(res[0], tuple) else res
            rec = tl.tenalg.multi_mode_dot(core, factors, modes=[1, 2])
            e_tl = rel_error(big, rec)
            rows.append(("TensorLy partial_tucker (HOOI), same data", dt, peak,
                         f"rel. error {e_tl:.6f}; facespace HOOI {dt / t_ours:.1f}x faster"))
        except ImportError:
            rows.append(("TensorLy partial_tucker", float("nan"), None, "tensorly not installed"))

    if run["specificity"]:
        (spec, dt, peak) = timed(multilinear_specificity, m, db, a.samples, 0, 8)
        rows.append((f"specificity, {a.samples} samples vs {d2 * d3} shapes", dt, peak,
                     f"{spec['mean']:.3f} ± {spec['std']:.3f} mm"))

    if run["quality"]:
        # the defaults of `facespace model evaluate` (10 000 samples, 12 curve points of
        # 1 000 samples, 8 candidates, seed 0)
        # timed as `facespace model evaluate` runs, without tracemalloc (the forked workers'
        # memory is not traced anyway); the process's peak RSS is printed below the table
        (rep, dt, peak) = timed(evaluate_multilinear, m, db, workers=a.workers, trace=False)
        gi, ge = rep["identity"]["generalization_mm"], rep["expression"]["generalization_mm"]
        rows.append((f"Fig. 4.5 model evaluation (30x7 model, both modes, all curves, "
                     f"{a.workers} worker{'s' if a.workers > 1 else ''})", dt, peak,
                     (f"generalisation {gi['mean']:.3f} (identity, {gi['components']}) / "
                      f"{ge['mean']:.3f} mm (expression, {ge['components']}); "
                      "target ≤ 120 s")))

    import resource
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
    print(f"\nfacespace model benchmark: {d2} identities × {d3} expressions × {n} vertices")
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    print("\n| step | seconds | peak traced memory | notes |\n|---|---:|---:|---|")
    for name, t, pk, note in rows:
        mem = "" if pk is None else f"{pk / 1024 ** 3:.2f} GB"
        print(f"| {name} | {t:.2f} | {mem} | {note} |")
    print(f"\nprocess peak RSS: {rss:.2f} GB")


if __name__ == "__main__":
    main()
