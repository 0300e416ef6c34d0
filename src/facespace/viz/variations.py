"""Pictures of model variations: ±kσ along the first components (thesis Figs. 3.1, 3.4)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..models.multilinear import MultilinearModel
from ..models.pca import PCAModel
from .render import Panel, render_panels


def _panels(base: np.ndarray, shapes: list[tuple[str, np.ndarray]], triangles) -> list[Panel]:
    return [Panel(s, triangles, np.linalg.norm(s - base, axis=1), title)
            for title, s in shapes]


def render_multilinear_variations(model: MultilinearModel, out_dir: str | os.PathLike,
                                  components: int = 3, sigma: float = 3.0) -> list[Path]:
    """Write ``identity_modes.png`` and ``expression_modes.png`` into ``out_dir``.

    Identity variations are shown at the neutral expression coefficient, expression
    variations at the mean identity; colour = displacement from that base face (mm).
    """
    out_dir = Path(out_dir)
    tri = model.template.triangles
    paths = []
    w2m, w3n = model.identity_mean, model.neutral_expression
    for mode, m, std in (("identity", model.n_identity_components, model.identity_std),
                         ("expression", model.n_expression_components, model.expression_std)):
        base = model.reconstruct(w2m, w3n)
        rows = []
        # components by training spread: with the global-mean centring of eq. 3.15 one
        # component per mode is nearly constant over the training data (its std ~ 0, it
        # carries the mode means), so ±kσ along it shows nothing
        for c in np.argsort(-std, kind="stable")[:min(components, m)]:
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
