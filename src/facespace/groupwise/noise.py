"""Correspondence noise in the parameter domain (thesis §6.2.3).

The thesis tests the optimisation from a disturbed start: every vertex's parameter is moved by
Gaussian noise of standard deviation ``f`` times the average 3-D edge length (f = 0.25 and 0.75;
the mouth boundary and its 1-ring stay), which on a chart as unevenly stretched as the kit's
(nostrils and eyelids compressed) is converted to each vertex's parameter units by its local
edge ratio. A parameter that falls off the template's chart (beyond its outer boundary or into a
hole) is drawn again, so every vertex stays on its surface. :func:`parameter_noise` gives those
parameters — the optimisation's start (``initial_parameters``) while each shape's surface map
stays that of its clean registration, as the thesis disturbs "the parameter values of each
shape"; :func:`perturb_parameters` re-samples each shape there, so the noisy meshes become the
registration (a harder test: the maps are then built from folded meshes). Only which surface
point each vertex stands for changes, so the database keeps (or gains) its true correspondence
and the optimisation can be scored against it.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..geometry.mesh import edges
from .optimize import local_mm_per_uv, ring
from .parametrization import MeshMapping

_REDRAWS = 20


SCALES = ("3d", "parameter")


def mean_parameter_edge(template) -> float:
    """Mean edge length of the template's parameter domain (UV units)."""
    e = edges(template.triangles)
    uv = np.asarray(template.uv, np.float64)
    return float(np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1).mean())


def parameter_noise(db: FaceDatabase, factor: float, seed: int = 0,
                    scale: str = "3d") -> np.ndarray:
    """Disturbed parameters of every shape (thesis §6.2.3).

    Parameters
    ----------
    db : FaceDatabase
        Registered shapes (mm); a template with UVs (and a mouth loop, whose 1-ring is kept).
    factor : float
        ``f`` (thesis: 0.25, 0.75).
    seed : int
    scale : {"3d", "parameter"}
        ``"3d"`` (the thesis's): the standard deviation is ``f`` × the mean 3-D edge length of
        the template (mm), converted to each vertex's parameter units by its local edge ratio
        (:func:`~facespace.groupwise.optimize.local_mm_per_uv`), so every vertex moves about
        as far on its surface wherever the chart is stretched or compressed; ``"parameter"``:
        ``f`` × the mean parameter edge for every vertex (then vertices in compressed parts of
        the chart, the nostrils and eyelids of the kit's, move by centimetres).

    Returns
    -------
    ndarray, shape (I, E, n, 2)
        The template's UVs plus Gaussian noise, per shape; a draw off the template's chart is
        drawn again (up to 20 times, then left at the template's UV). The starting point of
        :func:`facespace.groupwise.optimize_correspondence` (``initial_parameters``) in the
        thesis's experiment, where the shapes' surfaces stay and only the parametrisation is
        disturbed.
    """
    if factor < 0 or not np.isfinite(factor):
        raise FacespaceError(f"the noise factor must be a finite number ≥ 0, got {factor}")
    tpl = db.template
    if tpl.uv is None or len(tpl.uv) != tpl.n_vertices:
        raise FacespaceError("parameter noise needs a template with UV parameters")
    n = tpl.n_vertices
    uv = np.asarray(tpl.uv, np.float64)
    moving = np.ones(n, bool)
    if "mouth" in tpl.boundary_loops:
        moving[ring(tpl.triangles, n, tpl.boundary_loops["mouth"])] = False
    if scale not in SCALES:
        raise FacespaceError(f"unknown noise scale {scale!r} (known: {', '.join(SCALES)})")
    if scale == "parameter":
        sigma = np.full(n, factor * mean_parameter_edge(tpl))
    else:
        e = edges(tpl.triangles)
        edge_mm = np.linalg.norm(tpl.vertices[e[:, 0]] - tpl.vertices[e[:, 1]], axis=1).mean()
        sigma = factor * edge_mm / local_mm_per_uv(tpl)
    rng = np.random.default_rng(seed)
    chart = MeshMapping(uv, tpl.triangles, np.zeros((1, n, 3)))
    count = db.n_identities * db.n_expressions
    out = np.tile(uv, (count, 1, 1))
    for q in range(count):
        alpha = out[q]
        todo = np.flatnonzero(moving)
        for _ in range(_REDRAWS):               # parameters off the chart are drawn again
            alpha[todo] = uv[todo] + rng.normal(size=(len(todo), 2)) * sigma[todo, None]
            _, lam = chart.locate(alpha[todo])
            inside = (lam >= -1e-9).all(1) & (lam.sum(1) <= 1 + 1e-9)
            todo = todo[~inside]
            if not len(todo):
                break
        alpha[todo] = uv[todo]                  # (rare) still off the chart: left in place
    return out.reshape(db.n_identities, db.n_expressions, n, 2)


def perturb_parameters(db: FaceDatabase, factor: float, seed: int = 0,
                       scale: str = "3d") -> FaceDatabase:
    """The database re-sampled at noisy parameters (:func:`parameter_noise`).

    Unlike the thesis's experiment, the noisy vertices become the registration: its meshes
    (and so every surface map built from them) are the noisy ones.

    Parameters
    ----------
    db : FaceDatabase
        Registered shapes (mm); a template with UVs (and a mouth loop, whose 1-ring is kept).
    factor : float
        ``f`` (see :func:`parameter_noise`).
    seed : int
    scale : {"3d", "parameter"}
        See :func:`parameter_noise`.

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
    return resample(db, parameter_noise(db, factor, seed, scale), truth=True)


def resample(db: FaceDatabase, parameters: np.ndarray, truth: bool = False) -> FaceDatabase:
    """Every shape of ``db`` re-sampled within its own registered surface (the piecewise-linear
    map of its mesh) at ``parameters`` (I, E, n, 2) in the template's UV domain.

    With ``truth``, ``ground_truth["gt_shapes"]`` is ``db``'s true correspondence, or ``db``'s
    shapes themselves when it has none (:func:`with_truth`).
    """
    tpl = db.template
    shapes = np.asarray(db.shapes, np.float64)
    flat = shapes.reshape(-1, tpl.n_vertices, 3)
    a = np.asarray(parameters, np.float64).reshape(len(flat), tpl.n_vertices, 2)
    mapping = MeshMapping(np.asarray(tpl.uv, np.float64), tpl.triangles, flat)
    out = np.stack([mapping.points(q, a[q]) for q in range(len(flat))])
    return FaceDatabase(out.reshape(shapes.shape).astype(np.float32), db.present,
                        db.identity_ids, db.expression_names, db.expression_intensities, tpl,
                        with_truth(db) if truth else db.ground_truth)


def with_truth(db: FaceDatabase) -> dict:
    """``db``'s ground truth with ``gt_shapes``: its own, or the shapes themselves."""
    truth = db.ground_truth.get("gt_shapes")
    return {**db.ground_truth, "gt_shapes": np.asarray(db.shapes if truth is None else truth,
                                                       np.float32)}


class NoisyStart(NamedTuple):
    """The thesis's §6.2.3 experiment set up (:func:`noisy_start`)."""

    #: The database to optimise: the given surfaces, with their true correspondence stored.
    database: FaceDatabase
    #: The disturbed start parameters, shape (I, E, n, 2), UV units.
    initial_parameters: np.ndarray
    #: The database re-sampled at those parameters: the "before" of the report.
    before: FaceDatabase


def noisy_start(db: FaceDatabase, factor: float, seed: int = 0,
                scale: str = "3d") -> NoisyStart:
    """Thesis §6.2.3 set up: the optimisation starts from disturbed parameters within the
    database's own surfaces, and the database as given (or its stored true correspondence) is
    the truth the result is scored against.

    Parameters
    ----------
    db : FaceDatabase
        A complete registered database (mm) whose template has UVs.
    factor, seed, scale
        As :func:`parameter_noise`.

    Returns
    -------
    NoisyStart
        ``database`` (pass to :func:`~facespace.groupwise.optimize.optimize_correspondence`),
        ``initial_parameters`` (its ``initial_parameters``) and ``before`` (the start as
        meshes, for :func:`facespace.reports.write_correspondence_report`).

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.groupwise.noise import noisy_start
    >>> db = fs.synthesize_population(identities=2, intensities=1, seed=2).subset([0, 1], [0])
    >>> start = noisy_start(db, 0.25, seed=1)
    >>> start.initial_parameters.shape == (2, 1, db.template.n_vertices, 2)
    True
    >>> "gt_shapes" in start.before.ground_truth
    True
    """
    truthful = FaceDatabase(db.shapes, db.present, db.identity_ids, db.expression_names,
                            db.expression_intensities, db.template, with_truth(db))
    initial = parameter_noise(truthful, factor, seed, scale)
    return NoisyStart(truthful, initial, resample(truthful, initial))


__all__ = ["SCALES", "NoisyStart", "mean_parameter_edge", "noisy_start", "parameter_noise",
           "perturb_parameters", "resample", "with_truth"]
