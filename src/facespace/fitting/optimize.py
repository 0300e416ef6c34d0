"""One optimiser wrapper for all fits: L-BFGS-B with box bounds (scipy.optimize)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.optimize import minimize


@dataclass
class OptimizeResult:
    x: np.ndarray
    value: float
    iterations: int
    evaluations: int
    message: str
    success: bool


def minimize_lbfgsb(fun: Callable[[np.ndarray], tuple[float, np.ndarray]], x0: np.ndarray,
                    bounds: tuple[np.ndarray, np.ndarray] | None = None, max_evaluations: int = 50,
                    factr: float = 1e3, pgtol: float = 1e-3, maxcor: int = 10) -> OptimizeResult:
    """Minimise ``fun`` (returning value and gradient) with L-BFGS-B.

    ``factr`` is in units of machine epsilon, as in the Fortran code and the author's tools
    (factr 1000 = ftol 2.2e-13); ``pgtol`` bounds the projected gradient.
    """
    b = None if bounds is None else list(zip(bounds[0], bounds[1]))
    x0 = np.asarray(x0, float)
    if bounds is not None:
        x0 = np.clip(x0, bounds[0], bounds[1])
    r = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=b,
                 options={"maxfun": max_evaluations, "ftol": factr * np.finfo(float).eps,
                          "gtol": pgtol, "maxcor": maxcor})
    return OptimizeResult(r.x, float(r.fun), int(r.nit), int(r.nfev), str(r.message),
                          bool(r.success))
