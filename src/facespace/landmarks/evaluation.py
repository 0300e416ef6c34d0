"""Errors of predicted landmarks against the true ones."""
from __future__ import annotations

from typing import Mapping

import numpy as np

from ..errors import FacespaceError


def landmark_errors(predicted: Mapping[str, np.ndarray], truth: Mapping[str, np.ndarray],
                    threshold_mm: float = 5.0) -> dict:
    """Euclidean errors of predicted landmarks against ground truth, mm.

    Parameters
    ----------
    predicted, truth : dict str -> ndarray (3,)
        Landmark positions in the same frame, mm. Only names in both are compared.
    threshold_mm : float
        A frame is a success when every compared landmark is within this distance.

    Returns
    -------
    dict
        ``per_landmark`` (name -> error mm), ``mean``, ``median``, ``max`` (mm), ``success``
        (bool) and ``missing`` (names of ``truth`` without a prediction).
    """
    names = [k for k in truth if k in predicted]
    if not names:
        raise FacespaceError("no landmark names in common between prediction and ground truth")
    err = {k: float(np.linalg.norm(np.asarray(predicted[k], float)
                                   - np.asarray(truth[k], float))) for k in names}
    vals = np.array(list(err.values()))
    return {"per_landmark": err, "mean": float(vals.mean()), "median": float(np.median(vals)),
            "max": float(vals.max()), "success": bool((vals <= threshold_mm).all()),
            "missing": [k for k in truth if k not in predicted]}
