"""Building and evaluating any model kind from a database: :func:`build_model`,
:func:`evaluate_model`."""
from __future__ import annotations

import time
from typing import Callable

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from .additive import AdditiveModel
from .multilinear import MultilinearModel
from .pca import PCAModel
from .quality import evaluate_multilinear, evaluate_pca
from .wavelet import LinearWaveletModel, MultilinearWaveletModel

KINDS = ("multilinear", "pca", "additive", "wavelet-multilinear", "wavelet-linear",
         "local-multiple-pca")


def build_model(database: FaceDatabase, kind: str = "multilinear",
                identity_components: int | None = None,
                expression_components: int | None = None, *,
                identity_variance: float | None = None, expression_variance: float | None = None,
                components: int | None = None, variance: float | None = None,
                method: str = "hosvd", max_iter: int = 50, tol: float = 1e-10,
                wavelet_levels: int = 5, wavelet_basis: str = "linear"):
    """Learn a face model from a registered database.

    Parameters
    ----------
    database : FaceDatabase
        Registered shapes (identities × expressions × n vertices × 3, mm).
    kind : str
        One of :data:`KINDS`: ``"multilinear"``, ``"pca"``, ``"additive"``,
        ``"wavelet-multilinear"``, ``"wavelet-linear"``, ``"local-multiple-pca"``:
        multilinear Tucker2 (thesis eq. 3.15), PCA of all shapes (eq. 3.3), additive (PCA of
        the neutral faces plus PCA of the expression offsets, :class:`AdditiveModel`), a
        multilinear model per wavelet coefficient (§5.1), PCA per wavelet coefficient (§3.3),
        or one linear wavelet model per expression (§5.3).
    identity_components, expression_components : int, optional
        m2 and m3 (multilinear: default all; additive: default d2 − 1 and d3 − 1;
        wavelet-multilinear: default 3 each).
    identity_variance, expression_variance : float, optional
        Multilinear and additive: keep this fraction (0..1] of each mode's variance instead of
        a count.
    components, variance : optional
        PCA: component count or kept variance fraction.
    method : {"hosvd", "hooi"}
    max_iter, tol
        HOOI sweeps at most, and its stopping change of the captured energy.
    wavelet_levels : int
        Refinements of the 5 × 7 base grid (5: 129 × 193).
    wavelet_basis : {"linear", "cubic"}

    Returns
    -------
    MultilinearModel, PCAModel, AdditiveModel, MultilinearWaveletModel or LinearWaveletModel

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=3, expression_components=4)
    >>> (m.n_identity_components, m.n_expression_components)
    (3, 4)
    >>> fs.build_model(db, kind="pca", components=5).n_components
    5
    >>> a = fs.build_model(db, kind="additive", identity_components=3, expression_components=6)
    >>> (a.n_identity_components, a.n_expression_components)
    (3, 6)
    """
    if kind not in KINDS:
        raise FacespaceError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")
    if kind == "pca":
        return PCAModel.from_shapes(database.shapes[database.present], database.template,
                                    components, variance)
    if kind == "additive":
        return AdditiveModel.from_database(database, identity_components, expression_components,
                                           identity_variance=identity_variance,
                                           expression_variance=expression_variance)
    if kind == "multilinear":
        return MultilinearModel.from_database(
            database, identity_components, expression_components,
            identity_variance=identity_variance, expression_variance=expression_variance,
            method=method, max_iter=max_iter, tol=tol)
    kw = dict(levels=wavelet_levels, basis=wavelet_basis)
    if kind == "wavelet-multilinear":
        return MultilinearWaveletModel.from_database(database, identity_components or 3,
                                                     expression_components or 3, **kw)
    return LinearWaveletModel.from_database(database, per_expression=kind == "local-multiple-pca",
                                            **kw)


def evaluate_model(model, database: FaceDatabase, *, specificity_samples: int = 10000,
                   curve_samples: int = 1000, curve_points: int = 12, candidates: int | None = 8,
                   seed: int = 0, progress: Callable[[str, int, int], None] | None = None,
                   workers: int = 1) -> dict:
    """Compactness, generalisation and specificity of a model on a database (thesis §4.2.2,
    Fig. 4.5 for multilinear models, §3.2 for PCA).

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    database : FaceDatabase
        In the model's topology (normally its training database).
    specificity_samples : int
        Gaussian samples of the specificity of the model itself.
    curve_samples, curve_points : int
        Samples per point and points per curve of the specificity curves.
    candidates : int or None
        Training shapes compared exactly per specificity sample, nearest by RMS distance
        first (None: all, brute force).
    seed : int
    progress : callable(stage, done, total), optional
    workers : int
        Processes sharing the leave-one-out folds of a multilinear model (forked where the
        platform can; the report does not depend on it).

    Returns
    -------
    dict
        The report ``facespace model evaluate`` writes (without its file names and plots):
        per mode ``compactness``, ``generalization`` and ``specificity`` curves (mm), the
        model's own ``specificity`` and ``seconds``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=3, expression_components=3)
    >>> r = fs.evaluate_model(m, db, specificity_samples=50, curve_samples=20, curve_points=2)
    >>> "identity" in r and "expression" in r and r["seconds"] > 0
    True
    """
    if not model.template.same_topology(database.template):
        raise FacespaceError("database topology differs from the model's (mismatched "
                             "topologies)")
    t0 = time.perf_counter()
    cand = candidates or None
    if isinstance(model, MultilinearModel):
        report = evaluate_multilinear(model, database, specificity_samples=specificity_samples,
                                      curve_samples=curve_samples, curve_points=curve_points,
                                      seed=seed, candidates=cand, progress=progress,
                                      workers=workers)
    elif isinstance(model, PCAModel):
        report = evaluate_pca(model, database.shapes[database.present], seed=seed,
                              specificity_samples=specificity_samples, candidates=cand,
                              curve_points=curve_points)
    else:
        raise FacespaceError(f"model evaluation takes multilinear and PCA models, not a "
                             f"{type(model).__name__}")
    report["seconds"] = time.perf_counter() - t0
    return report


def describe_model(model) -> str:
    """One line on a model: kind and sizes."""
    if isinstance(model, PCAModel):
        return f"PCA model, {model.n_components} components"
    if isinstance(model, AdditiveModel):
        ci, ce = model.compactness()
        mi, me = model.n_identity_components, model.n_expression_components
        return (f"additive model, {mi} identity + {me} expression components (compactness "
                f"{100 * ci[mi - 1]:.1f} % identity, {100 * ce[me - 1]:.1f} % expression)")
    if isinstance(model, MultilinearModel):
        return (f"multilinear model ({model.method}), {model.n_identity_components} identity × "
                f"{model.n_expression_components} expression components")
    if isinstance(model, MultilinearWaveletModel):
        h, w = model.space.transform.shape
        return (f"multilinear wavelet model, {model.space.size} coefficients × "
                f"{model.n_identity_components} × {model.n_expression_components} "
                f"({model.space.basis} basis, {w} × {h} grid)")
    return (f"linear wavelet model{'s' if len(model.groups) > 1 else ''} "
            f"({', '.join(model.groups)}), {model.space.size} coefficients")


__all__ = ["KINDS", "build_model", "describe_model", "evaluate_model"]
