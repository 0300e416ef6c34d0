"""Correspondence noise in the parameter domain (thesis §6.2.3).

The thesis tests the optimisation from a disturbed start: every vertex's parameter is moved by
Gaussian noise of standard deviation ``f`` times the mean edge length of the parameter domain
(f = 0.25 and 0.75; the mouth boundary and its 1-ring stay), and each shape is re-sampled at the
disturbed parameters within its own surface. A parameter that falls off the template's chart
(beyond its outer boundary or into a hole) is drawn again, so every vertex stays on its surface. The shapes stay on their surfaces; only which
surface point each vertex stands for changes, so the database keeps (or gains) its true
correspondence and the optimisation can be scored against it.
"""
from __future__ import annotations

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..geometry.mesh import edges
from .optimize import ring
from .parametrization import MeshMapping

_REDRAWS = 20


def mean_parameter_edge(template) -> float:
    """Mean edge length of the template's parameter domain (UV units)."""
    e = edges(template.triangles)
    uv = np.asarray(template.uv, np.float64)
    return float(np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1).mean())


def perturb_parameters(db: FaceDatabase, factor: float, seed: int = 0) -> FaceDatabase:
    """The database re-sampled at noisy parameters (thesis §6.2.3).

    Parameters
    ----------
    db : FaceDatabase
        Registered shapes (mm); a template with UVs (and a mouth loop, whose 1-ring is kept).
    factor : float
        ``f``: the noise's standard deviation in mean parameter-edge lengths (thesis: 0.25,
        0.75).
    seed : int

    Returns
    -------
    FaceDatabase
        Same template, names and present cells; ``ground_truth["gt_shapes"]`` is the input's
        true correspondence, or the input shapes themselves when it has none (the reference of
        :func:`facespace.groupwise.report.correspondence_errors`).

    Examples
    --------
    >>> import numpy as np, facespace as fs
    >>> from facespace.groupwise.noise import perturb_parameters
    >>> db = fs.synthesize_population(identities=2, intensities=1, seed=2).subset([0, 1], [0])
    >>> noisy = perturb_parameters(db, 0.25, seed=1)
    >>> d = np.linalg.norm(noisy.shapes - db.shapes, axis=-1)
    >>> 0.1 < float(d.mean()) < 1.5
    True
    """
    if factor < 0 or not np.isfinite(factor):
        raise FacespaceError(f"the noise factor must be a finite number ≥ 0, got {factor}")
    tpl = db.template
    if tpl.uv is None or len(tpl.uv) != tpl.n_vertices:
        raise FacespaceError("parameter noise needs a template with UV parameters")
    n = tpl.n_vertices
    shapes = np.asarray(db.shapes, np.float64)
    flat = shapes.reshape(-1, n, 3)
    uv = np.asarray(tpl.uv, np.float64)
    moving = np.ones(n, bool)
    if "mouth" in tpl.boundary_loops:
        moving[ring(tpl.triangles, n, tpl.boundary_loops["mouth"])] = False
    sigma = factor * mean_parameter_edge(tpl)
    rng = np.random.default_rng(seed)
    mapping = MeshMapping(uv, tpl.triangles, flat)
    out = np.empty_like(flat)
    for q in range(len(flat)):
        alpha = uv.copy()
        todo = np.flatnonzero(moving)
        for _ in range(_REDRAWS):               # parameters off the chart are drawn again
            alpha[todo] = uv[todo] + rng.normal(scale=sigma, size=(len(todo), 2))
            _, lam = mapping.locate(alpha[todo])
            inside = (lam >= -1e-9).all(1) & (lam.sum(1) <= 1 + 1e-9)
            todo = todo[~inside]
            if not len(todo):
                break
        alpha[todo] = uv[todo]                  # (rare) still off the chart: left in place
        out[q] = mapping.points(q, alpha)
    truth = db.ground_truth.get("gt_shapes")
    gt = {**db.ground_truth, "gt_shapes": np.asarray(shapes if truth is None else truth,
                                                     np.float32)}
    return FaceDatabase(out.reshape(shapes.shape).astype(np.float32), db.present,
                        db.identity_ids, db.expression_names, db.expression_intensities, tpl, gt)


__all__ = ["mean_parameter_edge", "perturb_parameters"]
