#!/usr/bin/env python
"""Build the package's default multilinear model (``facespace fit default ...``).

Reproducible: a synthetic BU-3DFE-sized population of the embedded kit (100 identities ×
(neutral + 6 expressions × 4 intensities), seed 2016) with the calibrated world's registration
drift, a 30 × 7 HOSVD model as chosen in the thesis (§4.2.2), stored with an int16-quantised
tensor in ``src/facespace/data/kit/default_model.npz``. Run from the repository root.
``--registered-by landmarks`` first corrects each registration with its 86 annotated
landmarks (``facespace.batch.landmark_corrected_population``; about 5 minutes): measured on
validation and test people such a model fits no better (BENCHMARKS.md), so it is not the one
shipped.

``--convert`` rewrites the shipped file in the current model file format instead (e.g. version
2: the tensor vertex-major with its Gram matrix) without rebuilding: the quantised tensor
survives the round trip exactly, so the model's numbers stay bit-identical (a rebuild agrees
only to rounding, ~1e-9 mm, as BLAS summation orders differ between machines).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

root = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(root / "src"))

from facespace.models import MultilinearModel  # noqa: E402
from facespace.batch import landmark_corrected_population  # noqa: E402
from facespace.synth import synthesize_population  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--convert", action="store_true",
                    help="rewrite the shipped model in the current file format, no rebuild")
    ap.add_argument("--registered-by", choices=("drift", "landmarks"), default="drift",
                    help="training data: the drifted registrations (default) or the drift "
                    "corrected at annotated landmarks")
    a = ap.parse_args()
    out = root / "src/facespace/data/kit/default_model.npz"
    if a.convert:
        model = MultilinearModel.load(out)
    else:
        db = (landmark_corrected_population(100, 4, seed=2016)
              if a.registered_by == "landmarks" else synthesize_population(100, 4, seed=2016))
        model = MultilinearModel.from_database(db, 30, 7)
    model.save(out, quantize=True)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
