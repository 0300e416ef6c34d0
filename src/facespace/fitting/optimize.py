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
                    factr: float = 1e3, pgtol: float = 1e-3, maxcor: int = 10,
                    scale: np.ndarray | None = None) -> OptimizeResult:
    """Minimise ``fun`` (returning value and gradient) with L-BFGS-B.

    ``factr`` is in units of machine epsilon, as in the Fortran code and the author's tools
    (factr 1000 = ftol 2.2e-13); ``pgtol`` bounds the projected gradient w.r.t. ``x``.
    ``scale`` (n,) > 0 runs L-BFGS-B on ``y = scale · x`` (the bounds scaled alike), e.g. the
    square root of the Hessian's diagonal, so that the optimiser sees a problem with unit
    curvatures; ``x`` is returned. The gradient w.r.t. ``y`` is then bounded by
    ``pgtol / max(scale)``, so that each component w.r.t. ``x`` is still below ``pgtol``: the
    scaling changes the path, not how far the optimiser goes.
    """
    x0 = np.asarray(x0, float)
    if bounds is not None:
        x0 = np.clip(x0, bounds[0], bounds[1])
    if scale is None:
        f, y0, b = fun, x0, bounds
    else:
        s = np.asarray(scale, float)

        def f(y):
            v, g = fun(y / s)
            return v, g / s

        y0 = x0 * s
        b = None if bounds is None else (np.asarray(bounds[0]) * s, np.asarray(bounds[1]) * s)
        pgtol = pgtol / float(s.max())
    r = minimize(f, y0, jac=True, method="L-BFGS-B",
                 bounds=None if b is None else list(zip(b[0], b[1])),
                 options={"maxfun": max_evaluations, "ftol": factr * np.finfo(float).eps,
                          "gtol": pgtol, "maxcor": maxcor})
    x = r.x
    if scale is not None:
        x = x / s
        if bounds is not None:           # y / s can leave the box by a rounding error
            x = np.clip(x, bounds[0], bounds[1])
    return OptimizeResult(x, float(r.fun), int(r.nit), int(r.nfev), str(r.message),
                          bool(r.success))
