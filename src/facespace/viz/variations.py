"""Pictures of model variations: ±kσ along components (thesis Figs. 3.1, 3.4), drawn from the
faces :mod:`facespace.models.variations` computes."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .render import Panel, render_panels


def render_variations(path: str | os.PathLike, base: np.ndarray,
                      rows: list[tuple[str, np.ndarray]], triangles: np.ndarray,
                      title: str) -> Path:
    """Two columns (−kσ, +kσ) per component; colour = displacement from ``base`` (mm).

    Parameters
    ----------
    path : path
        PNG, written atomically.
    base : ndarray, shape (n, 3)
    rows : list of (title, ndarray (n, 3))
    triangles : ndarray, shape (t, 3)
    title : str
    """
    panels = [Panel(s, triangles, np.linalg.norm(s - base, axis=1), t) for t, s in rows]
    return render_panels(panels, path, ncols=2, colorbar_label="displacement [mm]", title=title)


__all__ = ["render_variations"]
