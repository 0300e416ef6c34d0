"""Pictures of model variations: ±kσ along the first components (thesis Figs. 3.1, 3.4)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..models.multilinear import MultilinearModel
from ..models.pca import PCAModel
from ..models.quality import component_variances
from .render import Panel, render_panels


def _panels(base: np.ndarray, shapes: list[tuple[str, np.ndarray]], triangles) -> list[Panel]:
    return [Panel(s, triangles, np.linalg.norm(s - base, axis=1), title)
            for title, s in shapes]


def shown_components(model: MultilinearModel, mode: str, count: int = 3) -> np.ndarray:
    """The components of ``mode`` ('identity' or 'expression') that
    :func:`render_multilinear_variations` shows: the ``count`` with the largest variance of
    the faces along them (:func:`~facespace.models.quality.component_variances`, mm²), largest
    first. (With the global-mean centring of eq. 3.15 one component per mode is nearly
    constant over the training data and carries the mode means; its variance is ~0.)"""
    var = component_variances(model)[0 if mode == "identity" else 1]
    return np.argsort(-var, kind="stable")[:min(count, len(var))]


def render_multilinear_variations(model: MultilinearModel, out_dir: str | os.PathLike,
                                  components: int = 3, sigma: float = 3.0) -> list[Path]:
    """Write ``identity_modes.png`` and ``expression_modes.png`` into ``out_dir``.

    Shows the ``components`` components of largest variance per mode
    (:func:`shown_components`), largest first, at ``±sigma`` training standard deviations.
    Variations are shown around the face of the mean identity coefficients and the neutral
    expression coefficients; colour = displacement from that base face (mm).
    """
    out_dir = Path(out_dir)
    tri = model.template.triangles
    paths = []
    w2m, w3n = model.identity_mean, model.neutral_expression
    base = model.reconstruct(w2m, w3n)
    for mode, std in (("identity", model.identity_std), ("expression", model.expression_std)):
        rows = []
        for c in shown_components(model, mode, components):
            for s in (-sigma, sigma):
                w2, w3 = w2m.copy(), w3n.copy()
                (w2 if mode == "identity" else w3)[c] += s * std[c]
                rows.append((f"{mode} {c + 1}: {s:+g}σ", model.reconstruct(w2, w3)))
        paths.append(render_panels(_panels(base, rows, tri), out_dir / f"{mode}_modes.png",
                                   ncols=2, colorbar_label="displacement [mm]",
                                   title=f"{mode} mode variations (±{sigma:g}σ)"))
    return paths


def render_pca_variations(model: PCAModel, out_dir: str | os.PathLike, components: int = 3,
                          sigma: float = 3.0) -> list[Path]:
    """Write ``pca_modes.png``: ±kσ along the first principal components."""
    base = model.mean
    rows = []
    for c in range(min(components, model.n_components)):
        for s in (-sigma, sigma):
            w = np.zeros(model.n_components)
            w[c] = s * model.std[c]
            rows.append((f"PC {c + 1}: {s:+g}σ", model.reconstruct(w)))
    return [render_panels(_panels(base, rows, model.template.triangles),
                          Path(out_dir) / "pca_modes.png", ncols=2,
                          colorbar_label="displacement [mm]",
                          title=f"principal components (±{sigma:g}σ)")]
