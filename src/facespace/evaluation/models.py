"""Comparing face models by fitting them to scans with known ground truth (thesis §5.3).

Conditions (each a set of simulated scans of *unseen* people, ground truth known):

``noisy``
    scanner noise, holes, dropouts and outliers of the preset, plus fine skin detail that no
    model was trained on (§5.3.1, Figs. 5.5–5.6);
``asymmetric``
    the same, with one-sided expressions (``happiness-left`` …) that the symmetric training
    expressions do not contain (Fig. 5.4, top);
``hand-mouth``, ``hand-eye``, ``glasses``, ``hair``
    the four Bosphorus-style occlusions (§5.3.2, Fig. 5.8), errors measured only in the
    non-occluded region of each type.

Models: the multilinear wavelet model fitted with ``w_R = 0`` and ``w_R = 100`` (MWM), its
embedded global multilinear model (GMM, same training data) and local multiple PCA (LMPCA,
one linear wavelet model per expression, the scan's expression model used).

Errors per vertex (mm): *surface error*, the distance of a fitted vertex to the true surface
(the thesis measures the distance to the scan, which here is noise-free); *vertex error*, the
distance to the true corresponding vertex. Region of a condition: the template vertices the
scanner saw (true surface within 2 mm of a scan point) minus the occluded template regions;
the *characteristic regions* (Fig. 5.6) are the eyes, nose and mouth.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from ..fitting.evaluation import error_summary
from ..fitting.static import fit_multilinear_to_scan
from ..fitting.wavelet import fit_wavelet_to_scan
from ..geometry.proximity import MeshProximity
from ..synth.scanner import ScanOptions, simulate_scan

CONDITIONS = ("noisy", "asymmetric", "hand-mouth", "hand-eye", "glasses", "hair")
MODELS = ("LMPCA", "GMM", "MWM w_R=0", "MWM w_R=100")
CHARACTERISTIC = ("right_eye", "left_eye", "nose", "mouth")
#: Template regions an occluder covers (hand-eye: the eye of the side the scanner saw less).
OCCLUDED_REGIONS = {"hand-mouth": ("mouth", "chin"), "glasses": ("right_eye", "left_eye"),
                    "hair": ("forehead",), "hand-eye": ()}
ASYMMETRIC = ("happiness-left", "happiness-right", "surprise-left", "surprise-right",
              "anger-left", "sadness-right")


@dataclass(frozen=True)
class TestScan:
    """One scan of a condition with its ground truth and evaluation mask."""

    condition: str
    vertices: np.ndarray
    triangles: np.ndarray
    landmarks: dict
    truth: np.ndarray          # (n, 3) true face in the scan frame, template topology
    expression: str            # database expression name (for LMPCA)
    mask: np.ndarray           # (n,) bool: vertices evaluated


def region_union(template, names) -> np.ndarray | None:
    """Vertex mask (n,) of the named regions the template has; None if it has none of them
    (a template of one's own without region labels: region-based reports say so)."""
    have = [r for r in names if r in template.region_names]
    if not have:
        return None
    return np.any([template.region_mask(r) for r in have], axis=0)


#: what region-based reports say for a template without the regions
NO_REGIONS = "the template has no region labels for the characteristic regions"


def make_test_scans(test_db, condition: str, count: int, seed: int, preset: str = "3dmd",
                    detail_mm: float = 0.3) -> list[TestScan]:
    """``count`` scans of a condition from a database of unseen people (its expressions are
    drawn at random, one-sided ones for ``asymmetric``)."""

    rng = np.random.default_rng(seed)
    tpl = test_db.template
    gt = test_db.ground_truth
    names = test_db.expression_names
    if condition == "asymmetric":
        cols = [e for e, n in enumerate(names) if "-" in n]
    else:
        cols = [e for e, n in enumerate(names) if "-" not in n]
    out = []
    for k in range(count):
        i = int(rng.integers(test_db.n_identities))
        e = int(cols[rng.integers(len(cols))])
        occ = condition if condition not in ("noisy", "asymmetric") else None
        opts = ScanOptions(preset=preset, seed=int(seed * 1000 + k), occlusion=occ,
                           detail_mm=detail_mm)
        w_id = gt["identity_coefficients"][i] if "identity_coefficients" in gt else None
        w_ex = gt["expression_weights"][i, e] if "expression_weights" in gt else None
        s = simulate_scan(test_db.true_shapes[i, e], w_id, w_ex, opts, template=tpl)
        seen = cKDTree(s.vertices).query(s.ground_truth)[0] < 2.0
        mask = seen.copy()
        regions = list(OCCLUDED_REGIONS.get(condition, ()))
        if condition == "hand-eye":
            vis = {r: seen[tpl.region_mask(r)].mean() for r in ("left_eye", "right_eye")
                   if r in tpl.region_names}
            regions = [min(vis, key=vis.get)] if vis else []
        occluded = region_union(tpl, regions)
        if occluded is not None:
            mask &= ~occluded
        out.append(TestScan(condition, s.vertices, s.triangles, dict(s.landmarks), s.ground_truth,
                            names[e].split("-")[0], mask))
    return out


def fit_models(models: dict, scan: TestScan) -> dict[str, tuple[np.ndarray, float]]:
    """Fit every model to a scan: name -> (fitted vertices in the scan frame, seconds)."""
    out = {}
    for name, (model, kind, opt) in models.items():
        t0 = time.perf_counter()
        if kind == "global":
            r = fit_multilinear_to_scan(model, scan.vertices, scan.triangles, scan.landmarks)
        else:
            o = opt if kind != "lmpca" else replace(opt, group=scan.expression)
            r = fit_wavelet_to_scan(model, scan.vertices, scan.triangles, scan.landmarks, o)
        out[name] = (r.vertices, time.perf_counter() - t0)
    return out


def scan_errors(scan: TestScan, fits: dict, triangles: np.ndarray) -> dict:
    """Per-model per-vertex surface and vertex errors (n,) for one scan (NaN outside the
    scan's evaluation mask)."""
    prox = MeshProximity(scan.truth, triangles)
    out = {}
    for name, (v, sec) in fits.items():
        s = prox.query(v)[0]
        e = np.linalg.norm(v - scan.truth, axis=1)
        s[~scan.mask] = np.nan
        e[~scan.mask] = np.nan
        out[name] = {"surface": s, "vertex": e, "seconds": sec}
    return out


def _nanmedian(a: np.ndarray) -> np.ndarray:
    """Column medians ignoring NaN; NaN for all-NaN columns (no warning)."""
    out = np.full(a.shape[1], np.nan)
    ok = np.isfinite(a).any(0)
    out[ok] = np.nanmedian(a[:, ok], axis=0)
    return out


def summarise(errors: list[dict], template) -> dict:
    """The table of one condition: per model, error summaries over all evaluated vertices,
    in the characteristic regions, and of the per-vertex median map (thesis Fig. 5.5)."""
    char = region_union(template, CHARACTERISTIC)
    out = {}
    for name in errors[0]:
        s = np.stack([e[name]["surface"] for e in errors])       # (scans, n)
        v = np.stack([e[name]["vertex"] for e in errors])
        med = _nanmedian(s)
        seen = np.isfinite(med)
        out[name] = {
            "surface_error_mm": error_summary(s.ravel()),
            "vertex_error_mm": error_summary(v.ravel()),
            "characteristic_regions_surface_error_mm": error_summary(s[:, char].ravel())
            if char is not None else NO_REGIONS,
            "median_map_fraction_below_1mm": float((med[seen] < 1.0).mean()),
            "seconds_median": float(np.median([e[name]["seconds"] for e in errors])),
        }
    return out
