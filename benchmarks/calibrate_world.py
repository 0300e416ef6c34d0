"""Calibrate the synthetic world against BU-3DFE (issue #11 §3): thesis §4.2.2 compactness.

The thesis measured, on BU-3DFE with 100 identities × 25 expressions (neutral + 6 × 4 levels),
that 30 identity components hold 86 % and 7 expression components 85 % of the variance of the
multilinear model's modes. This script measures the same two numbers on a **validation**
population (seed ``VALIDATION_SEED``; never the seeds whose numbers BENCHMARKS.md reports) over
a grid of the performance and drift parameters of :class:`facespace.synth.PopulationSpec`, and
prints the table from which the defaults were chosen.

To keep the grid cheap, every person's face basis (deformation transfer) and unit drift
displacements (1 mm mean, shared and per-shape parts, slid within the true surface) are made
once; a grid point re-draws only the blendshape weights and scales the drift linearly (exact for
the weights; first-order for the drift, whose sliding is nearly linear at these amplitudes). The
chosen point is then checked by generating it for real (last table row, ``exact``).

Usage: ``python benchmarks/calibrate_world.py [--identities 100] [--quick]``
"""
from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import replace

import numpy as np

import facespace as fs
from facespace.synth.population import PopulationGenerator, PopulationSpec

VALIDATION_SEED = 555
THESIS = {"identity_at_30": 0.86, "expression_at_7": 0.85}


def compactness_at(shapes: np.ndarray, k_id: int = 30, k_ex: int = 7) -> tuple[float, float]:
    """Thesis §4.2.2 compactness of the mode-2 (identity) and mode-3 (expression) unfoldings of
    the centred data tensor, at ``k_id`` and ``k_ex`` components."""
    I, E = shapes.shape[:2]  # noqa: E741
    x = shapes.reshape(I, E, -1).astype(np.float64)
    x = x - x.mean((0, 1))
    gi = np.einsum("iek,jek->ij", x, x)
    ge = np.einsum("iek,ifk->ef", x, x)
    li = np.sort(np.linalg.eigvalsh(gi))[::-1]
    le = np.sort(np.linalg.eigvalsh(ge))[::-1]
    return float(li[:k_id].sum() / li.sum()), float(le[:k_ex].sum() / le.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--identities", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="a smaller grid")
    ap.add_argument("--defaults-only", action="store_true",
                    help="only the exact rows at the current PopulationSpec defaults (no grid)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    if a.defaults_only:
        d = PopulationSpec()
        exact_rows(a.identities, d.style_sd, d.capture_sd, d.drift_mm, d.drift_shared, {})
        print(f"# the defaults; {time.perf_counter() - t0:.0f} s")
        return
    base = PopulationSpec(identities=a.identities, intensities=4, seed=VALIDATION_SEED)
    gen = PopulationGenerator(base)
    people, d_shared, d_own = [], [], []
    for i in range(a.identities):
        p = gen.person(i)
        true = p.faces(p.weights)
        people.append(p)
        d_shared.append(gen.drifted(i, true, 1.0, 1.0, normalise=False) - true)
        d_own.append(gen.drifted(i, true, 1.0, 0.0, normalise=False) - true)
    d_shared, d_own = np.stack(d_shared), np.stack(d_own)
    print(f"# validation seed {VALIDATION_SEED}, {a.identities} identities x 25 expressions; "
          f"bases and unit drifts in {time.perf_counter() - t0:.0f} s")
    styles = (0.35,) if a.quick else (0.35, 0.5)
    captures = (0.2, 0.4) if a.quick else (0.2, 0.35, 0.5)
    drifts = (0.0, 1.0, 1.5, 2.0)
    shares = (0.0, 0.5)
    print("| style_sd | capture_sd | drift_mm | drift_shared | identity C(30) | "
          "expression C(7) |")
    print("|---|---|---|---|---|---|")
    rows = []
    for style, capture in itertools.product(styles, captures):
        spec = replace(base, style_sd=style, capture_sd=capture)
        true = np.stack([p.faces(gen.performance(i, spec)[2]) for i, p in enumerate(people)])
        for drift, shared in itertools.product(drifts, shares):
            if drift == 0 and shared > 0:
                continue
            dsp = drift * (np.sqrt(shared) * d_shared + np.sqrt(1 - shared) * d_own)
            ci, ce = compactness_at(true + dsp)
            rows.append((style, capture, drift, shared, ci, ce))
            print(f"| {style} | {capture} | {drift} | {shared} | {ci:.3f} | {ce:.3f} |",
                  flush=True)
    # the point closest to the thesis with drift on
    best = min((r for r in rows if r[2] > 0), key=lambda r: abs(r[4] - THESIS["identity_at_30"])
               + abs(r[5] - THESIS["expression_at_7"]))
    spec = dict(style_sd=best[0], capture_sd=best[1], drift_mm=best[2], drift_shared=best[3])
    exact_rows(a.identities, *best[:4], spec)
    print(f"# closest to the thesis (86 % / 85 %): {spec}; "
          f"total {time.perf_counter() - t0:.0f} s")


def exact_rows(identities: int, style: float, capture: float, drift: float, shared: float,
               spec: dict) -> None:
    """Generate the validation population for real with ``spec`` (over the defaults) and print
    its compactness, drifted and true."""
    db = fs.synthesize_population(identities, 4, VALIDATION_SEED, **spec)
    ci, ce = compactness_at(db.shapes)
    print(f"| {style} | {capture} | {drift} | {shared} | {ci:.3f} | {ce:.3f} | exact |")
    if "gt_shapes" in db.ground_truth:
        ci0, ce0 = compactness_at(db.ground_truth["gt_shapes"])
        print(f"| {style} | {capture} | 0 (gt_shapes) | - | {ci0:.3f} | {ce0:.3f} | exact |")


if __name__ == "__main__":
    main()
