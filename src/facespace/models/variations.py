"""Shapes along a model's components (±kσ), largest variation first (thesis Figs. 3.1, 3.4)."""
from __future__ import annotations

import numpy as np

from ..errors import FacespaceError
from .multilinear import MultilinearModel
from .pca import PCAModel
from .quality import component_variances


def shown_components(model: MultilinearModel, mode: str, count: int = 3) -> np.ndarray:
    """The ``count`` components of ``mode`` (``"identity"`` or ``"expression"``) with the largest
    variance of the faces along them (:func:`~facespace.models.quality.component_variances`,
    mm²), largest first. (With the global-mean centring of eq. 3.15 one component per mode is
    nearly constant over the training data and carries the mode means; its variance is ~0.)"""
    var = component_variances(model)[0 if mode == "identity" else 1]
    return np.argsort(-var, kind="stable")[:min(count, len(var))]


def multilinear_variations(model: MultilinearModel, components: int = 3, sigma: float = 3.0
                           ) -> dict[str, tuple[np.ndarray, list[tuple[str, np.ndarray]]]]:
    """Faces at ``±sigma`` training standard deviations along the components of each mode.

    Identity variations are taken at the neutral expression, expression variations at the
    mean identity. Components are those of :func:`shown_components`: the largest variance of
    the faces along them first (the training spread of the coefficients alone is the same for
    most components — the factors are orthonormal —, the variance lives in the core tensor).

    Returns
    -------
    dict
        ``{"identity": (base (n, 3), [(title, face (n, 3)), ...]), "expression": ...}``.
    """
    w2m, w3n = model.identity_mean, model.neutral_expression
    base = model.reconstruct(w2m, w3n)
    out = {}
    for mode, m, std in (("identity", model.n_identity_components, model.identity_std),
                         ("expression", model.n_expression_components, model.expression_std)):
        def face(c: int, s: float) -> np.ndarray:
            w2, w3 = w2m.copy(), w3n.copy()
            (w2 if mode == "identity" else w3)[c] += s * std[c]
            return model.reconstruct(w2, w3)

        rows = [(f"{mode} {c + 1}: {s:+g}σ", face(c, s))
                for c in shown_components(model, mode, components) for s in (-sigma, sigma)]
        out[mode] = (base, rows)
    return out


def pca_variations(model: PCAModel, components: int = 3, sigma: float = 3.0
                   ) -> tuple[np.ndarray, list[tuple[str, np.ndarray]]]:
    """Faces at ``±sigma`` standard deviations along the first principal components (ordered
    by variance already). Returns ``(mean (n, 3), [(title, face (n, 3)), ...])``."""
    rows = []
    for c in range(min(components, model.n_components)):
        for s in (-sigma, sigma):
            w = np.zeros(model.n_components)
            w[c] = s * model.std[c]
            rows.append((f"PC {c + 1}: {s:+g}σ", model.reconstruct(w)))
    return model.mean, rows


def variations(model, components: int = 3, sigma: float = 3.0
               ) -> dict[str, tuple[np.ndarray, list[tuple[str, np.ndarray]]]]:
    """``{name: (base, rows)}`` for any model that has them: a multilinear model's
    ``identity`` and ``expression`` modes, a PCA model's ``pca`` components."""
    if isinstance(model, MultilinearModel):
        return multilinear_variations(model, components, sigma)
    if isinstance(model, PCAModel):
        return {"pca": pca_variations(model, components, sigma)}
    raise FacespaceError(f"variations are drawn for multilinear and PCA models, not a "
                         f"{type(model).__name__}")


__all__ = ["multilinear_variations", "pca_variations", "shown_components", "variations"]
