"""``facespace evaluate-models``: localised versus global models on noisy, asymmetric and
occluded scans (thesis §5.3)."""
from __future__ import annotations

import argparse

from ..data.database import FaceDatabase
from ..models import load_model
from ..reports.fits import write_model_comparison
from ._common import console


def add_parser(sub) -> None:
    p = sub.add_parser(
        "evaluate-models", help="compare wavelet and global models on hard scans (thesis §5.3)",
        description="Fit the multilinear wavelet model (w_R = 0 and 100), the global "
        "multilinear model and local multiple PCA to simulated scans of unseen people with "
        "noise, holes and fine detail, one-sided expressions, and four occlusions; write "
        "per-vertex median error maps (Fig. 5.5), cumulative errors in the characteristic "
        "regions (Fig. 5.6) and in the non-occluded regions (Fig. 5.8) as PNGs, and a JSON table. "
        "Finished conditions are kept in --out, so an interrupted run resumes.")
    p.add_argument("--database", required=True, help="registered training database (.npz)")
    p.add_argument("--mwm", help="multilinear wavelet model file (default: built from "
                   "--database; its embedded global model is the GMM)")
    p.add_argument("--lmpca", help="local multiple PCA model file (default: built)")
    p.add_argument("--test-database", help="database of unseen people (default: synthesised, "
                   "with one-sided expressions for the asymmetric condition)")
    p.add_argument("--test-identities", type=int, default=10)
    p.add_argument("--test-seed", type=int, default=777)
    p.add_argument("--scans", type=int, default=20, help="scans per condition (default 20)")
    p.add_argument("--conditions", nargs="+", default=None,
                   help="subset of: noisy asymmetric hand-mouth hand-eye glasses hair")
    p.add_argument("--preset", default="3dmd")
    p.add_argument("--detail-mm", type=float, default=0.3,
                   help="RMS of the fine skin detail on the test faces (default 0.3 mm)")
    p.add_argument("--workers", type=int, default=1, help="processes (default 1)")
    p.add_argument("--out", required=True, help="folder for the PNGs")
    p.add_argument("--json", required=True)
    p.set_defaults(func=run_evaluate_models, incremental=True)


def _settings(a: argparse.Namespace) -> str:
    return (f"{a.database}|{a.mwm}|{a.lmpca}|{a.test_database}|{a.test_identities}|"
            f"{a.test_seed}|{a.preset}|{a.detail_mm}")


def run_evaluate_models(a: argparse.Namespace) -> int:
    report = write_model_comparison(
        FaceDatabase.load(a.database), a.out, a.json, database_file=str(a.database),
        mwm=load_model(a.mwm, kinds=("wavelet-multilinear",)) if a.mwm else None,
        lmpca=load_model(a.lmpca, kinds=("wavelet-linear",)) if a.lmpca else None,
        test_database=FaceDatabase.load(a.test_database) if a.test_database else None,
        test_identities=a.test_identities, test_seed=a.test_seed, scans=a.scans,
        conditions=a.conditions, preset=a.preset, detail_mm=a.detail_mm, workers=a.workers,
        settings=_settings(a), log=console.print)
    console.print(f"wrote {a.json} and {len(report['plots'])} plots in {a.out} "
                  f"({report['seconds']:.0f} s)")
    return 0
