"""Pictures of simulated or real scans: where the scanner lost data."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from ..geometry.mesh import vertex_normals
from ..io.atomic import atomic_path
from .render import Panel, _figure, draw_mesh


def render_scan(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray,
                reference_vertices: np.ndarray | None = None,
                reference_triangles: np.ndarray | None = None,
                views: Sequence[str | tuple[float, float]] = ("front", "three-quarter", "left"),
                behind_mm: float = 2.0, title: str | None = None) -> Path:
    """Render a scan so that its holes show: one panel per view.

    Parameters
    ----------
    path : path-like
        PNG to write (atomically).
    vertices : ndarray, shape (m, 3)
        Scan vertices, mm, in a frame where the face looks along +z (e.g. the model frame).
    triangles : ndarray, shape (t, 3)
        Scan triangles.
    reference_vertices, reference_triangles : ndarray, optional
        The true surface (e.g. the ground-truth face), same frame; drawn in red
        ``behind_mm`` behind itself (along its normals), so every hole in the scan shows red.
    views : sequence
        Named views of :func:`facespace.viz.render.view_rotation` or (azimuth°, elevation°).
    behind_mm : float
        How far the reference is pushed back, mm (more than the scan's noise).
    title : str, optional

    Returns
    -------
    Path
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int64)
    values = np.zeros(len(v))
    if reference_vertices is not None and reference_triangles is not None:
        rv = np.asarray(reference_vertices, float)
        rt = np.asarray(reference_triangles, np.int64)
        rv = rv - behind_mm * vertex_normals(rv, rt)
        t = np.vstack([t, rt + len(v)])
        v = np.vstack([v, rv])
        values = np.concatenate([values, np.ones(len(rv))])
    views = list(views)
    size = 3.4
    fig = _figure(len(views) * size, size * 1.2 + (0.3 if title else 0.0))
    for k, view in enumerate(views):
        ax = fig.add_subplot(1, len(views), k + 1)
        draw_mesh(ax, Panel(v, t, values, view if isinstance(view, str) else "", view),
                  cmap="Reds", vmin=-0.6, vmax=1.0)
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


__all__ = ["render_scan"]
