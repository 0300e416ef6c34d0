"""Headless mesh rendering to PNG (no display, no GPU).

Orthographic view, back-face culling and the painter's algorithm (triangles drawn far to near)
on matplotlib's Agg canvas; Lambert shading with an ambient term. Optional per-vertex scalar
values are shown with a blue → red colour map and a colour bar (thesis Figs. 3.1, 3.4).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.atomic import atomic_path

VIEWS = {"front": (0.0, 0.0), "left": (60.0, 0.0), "right": (-60.0, 0.0),
         "three-quarter": (30.0, 10.0)}
SKIN = np.array([0.85, 0.78, 0.72])


def _figure(width_in, height_in):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def view_rotation(view: str | tuple[float, float]) -> np.ndarray:
    """Rotation (3, 3) for a named view or ``(azimuth°, elevation°)``.

    Azimuth turns the head about +y (positive shows the subject's left side), elevation tilts
    the view from above.
    """
    az, el = VIEWS[view] if isinstance(view, str) else view
    a, e = np.radians(-az), np.radians(el)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return rx @ ry


@dataclass
class Panel:
    """One mesh to draw: vertices (n, 3) mm, triangles (t, 3), optional values (n,)."""

    vertices: np.ndarray
    triangles: np.ndarray
    values: np.ndarray | None = None
    title: str = ""
    view: str | tuple[float, float] = "front"


def draw_mesh(ax, panel: Panel, cmap: str = "jet", vmin: float | None = None,
              vmax: float | None = None, light=(0.35, 0.45, 1.0)):
    """Draw a shaded mesh into a matplotlib axes; returns the ScalarMappable (or None)."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize

    v = np.asarray(panel.vertices, float)
    v = (v - v.mean(0)) @ view_rotation(panel.view).T
    t = np.asarray(panel.triangles)
    p = v[t]                                            # (t, 3, 3)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    ln = np.linalg.norm(n, axis=1)
    front = (n[:, 2] > 0) & (ln > 0)
    p, n, tf = p[front], n[front] / ln[front, None], t[front]
    order = np.argsort(p[:, :, 2].mean(1))              # far first
    p, n, tf = p[order], n[order], tf[order]
    lvec = np.asarray(light, float) / np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.clip(n @ lvec, 0, 1)
    mappable = None
    if panel.values is not None:
        vals = np.asarray(panel.values, float)[tf].mean(1)
        lo = np.nanmin(panel.values) if vmin is None else vmin
        hi = np.nanmax(panel.values) if vmax is None else vmax
        norm = Normalize(lo, hi if hi > lo else lo + 1e-9)
        mappable = ScalarMappable(norm=norm, cmap=colormaps[cmap])
        base = mappable.to_rgba(vals)[:, :3]
        shade = 0.55 + 0.45 * (shade - 0.3) / 0.7
    else:
        base = np.broadcast_to(SKIN, (len(p), 3))
    colors = np.clip(base * shade[:, None], 0, 1)
    pc = PolyCollection(p[:, :, :2], facecolors=colors, edgecolors=colors, linewidths=0.25,
                        antialiased=False)
    ax.add_collection(pc)
    lo_xy, hi_xy = v[:, :2].min(0), v[:, :2].max(0)
    pad = 0.03 * (hi_xy - lo_xy).max()
    ax.set_xlim(lo_xy[0] - pad, hi_xy[0] + pad)
    ax.set_ylim(lo_xy[1] - pad, hi_xy[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")
    if panel.title:
        ax.set_title(panel.title, fontsize=9)
    return mappable


def render_panels(panels: Sequence[Panel], path: str | os.PathLike, ncols: int | None = None,
                  colorbar_label: str | None = None, vmin: float | None = None,
                  vmax: float | None = None, cmap: str = "jet", title: str | None = None,
                  panel_size: float = 2.6) -> Path:
    """Render meshes side by side into one PNG, sharing one colour scale (if values given)."""
    panels = list(panels)
    ncols = ncols or len(panels)
    nrows = -(-len(panels) // ncols)
    with_values = [p.values for p in panels if p.values is not None]
    if with_values:
        vmin = float(min(np.nanmin(x) for x in with_values)) if vmin is None else vmin
        vmax = float(max(np.nanmax(x) for x in with_values)) if vmax is None else vmax
    extra = 0.9 if with_values else 0.0
    fig = _figure(ncols * panel_size + extra, nrows * panel_size * 1.25 + (0.4 if title else 0))
    mappable = None
    for k, panel in enumerate(panels):
        ax = fig.add_subplot(nrows, ncols, k + 1)
        m = draw_mesh(ax, panel, cmap, vmin, vmax)
        mappable = mappable or m
    if title:
        fig.suptitle(title, fontsize=11)
    if mappable is not None:
        fig.subplots_adjust(right=1 - extra / (ncols * panel_size + extra))
        cax = fig.add_axes([1 - 0.8 * extra / (ncols * panel_size + extra), 0.15,
                            0.25 * extra / (ncols * panel_size + extra), 0.7])
        cb = fig.colorbar(mappable, cax=cax)
        if colorbar_label:
            cb.set_label(colorbar_label)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def render_mesh(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray,
                values: np.ndarray | None = None, view: str | tuple[float, float] = "front",
                title: str = "", colorbar_label: str | None = None, **kwargs) -> Path:
    """Render one mesh to a PNG; ``values`` (n,) colour it blue → red with a colour bar."""
    return render_panels([Panel(vertices, triangles, values, title, view)], path,
                         colorbar_label=colorbar_label, panel_size=4.0, **kwargs)
