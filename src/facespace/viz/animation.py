"""Pictures of face sequences: frame strips (Figs. 4.13-4.15) and animated GIFs."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from ..errors import FacespaceError
from ..io.atomic import atomic_path
from ..io.meshes import write_mesh
from .render import Panel, draw_mesh, render_panels, view_rotation


def evenly_spaced(count_total: int, count: int) -> np.ndarray:
    """``count`` frame indices evenly spaced over ``count_total`` frames, first and last
    included (fewer when there are fewer frames)."""
    return np.unique(np.round(np.linspace(0, count_total - 1, count)).astype(int))


def write_frame_strip(path: str | os.PathLike, frames: np.ndarray, triangles: np.ndarray,
                      count: int = 5, row_labels: Sequence[str] | None = None,
                      title: str | None = None, view: str | tuple[float, float] = "front",
                      panel_size: float = 2.2) -> Path:
    """Render evenly spaced frames of a sequence side by side into one PNG (as Fig. 4.13).

    Parameters
    ----------
    path : path-like
        PNG written atomically.
    frames : ndarray, shape (F, n, 3) or (R, F, n, 3)
        One sequence, or R sequences of equal length drawn as rows (as Figs. 4.14-4.15).
    triangles : ndarray, shape (t, 3)
    count : int
        Frames per row (first and last included).
    row_labels : sequence of str, optional
        One label per row, put in the panel titles.
    """
    f = np.asarray(frames, float)
    if f.ndim == 3:
        f = f[None]
    if f.ndim != 4 or f.shape[-1] != 3 or f.shape[1] == 0:
        raise FacespaceError(f"frames must be (F, n, 3) or (R, F, n, 3), got {f.shape}")
    idx = evenly_spaced(f.shape[1], count)
    labels = list(row_labels) if row_labels is not None else [""] * len(f)
    panels = [Panel(f[r, k], triangles, title=(f"{labels[r]}  " if labels[r] else "")
                    + f"frame {k + 1}/{f.shape[1]}", view=view)
              for r in range(len(f)) for k in idx]
    return render_panels(panels, path, ncols=len(idx), title=title, panel_size=panel_size)


def render_frames(frames: np.ndarray, triangles: np.ndarray, size_px: int = 320,
                  view: str | tuple[float, float] = "front") -> np.ndarray:
    """Render each frame headlessly with a fixed camera; returns RGB images (F, h, w, 3) uint8.

    The camera is shared by all frames (world points stay put on screen), so only the face
    moves.
    """
    f = np.asarray(frames, float)
    if f.ndim != 3 or f.shape[-1] != 3 or len(f) == 0:
        raise FacespaceError(f"frames must be (F, n, 3), got {f.shape}")
    rot = view_rotation(view)
    centres = f.mean(1)                                        # draw_mesh centres each frame
    screen = np.einsum("fnj,ij->fni", f - centres[0], rot)[..., :2]
    lo, hi = screen.min((0, 1)), screen.max((0, 1))
    pad = 0.03 * float((hi - lo).max())
    lo, hi = lo - pad, hi + pad
    side = float((hi - lo).max())
    mid = 0.5 * (lo + hi)
    lo, hi = mid - side / 2, mid + side / 2                    # square window
    shift = ((centres - centres[0]) @ rot.T)[:, :2]
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100)
    canvas = FigureCanvasAgg(fig)
    images = []
    for k in range(len(f)):
        fig.clear()
        ax = fig.add_axes([0, 0, 1, 1])
        draw_mesh(ax, Panel(f[k], triangles, view=view))
        ax.set_xlim(lo[0] - shift[k, 0], hi[0] - shift[k, 0])
        ax.set_ylim(lo[1] - shift[k, 1], hi[1] - shift[k, 1])
        ax.set_aspect("equal", adjustable="box")
        canvas.draw()
        images.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    return np.stack(images)


def write_gif(path: str | os.PathLike, frames: np.ndarray, triangles: np.ndarray,
              fps: float = 12.0, size_px: int = 320, view: str | tuple[float, float] = "front",
              bounce: bool = False) -> Path:
    """Write an animated GIF of a frame sequence (F, n, 3) mm, atomically (Pillow).

    ``bounce`` appends the frames in reverse (a loop that plays forward and back).
    """
    if fps <= 0:
        raise FacespaceError(f"frames per second must be positive, got {fps}")
    images = render_frames(frames, triangles, size_px, view)
    if bounce and len(images) > 2:
        images = np.concatenate([images, images[-2:0:-1]])
    pil = [Image.fromarray(im) for im in images]
    path = Path(path)
    with atomic_path(path, suffix=".gif") as tmp:
        pil[0].save(tmp, format="GIF", save_all=True, append_images=pil[1:],
                    duration=int(round(1000 / fps)), loop=0)
    return path


__all__ = ["evenly_spaced", "render_frames", "write_frame_strip", "write_gif"]


def write_face_sequence(folder: str | Path, frames: np.ndarray, triangles: np.ndarray,
                        display: np.ndarray | None = None, stem: str = "sequence", *,
                        fps: float = 10.0, gif_size: int = 256, strip_frames: int = 8,
                        label: str | None = None, strip: bool = True) -> dict:
    """Write ``frames`` (F, n, 3) mm as ``folder/frame_000.ply`` …, and beside ``folder`` a
    PNG strip ``<stem>.png`` of ``strip_frames`` frames (if ``strip``) and a GIF
    ``<stem>.gif`` (``fps``, ``gif_size`` pixels) of ``display`` (the same frames posed for
    viewing, e.g. in the model frame; default ``frames``).

    Returns
    -------
    dict
        ``meshes_folder``, ``meshes`` (paths), ``strip`` (when written) and ``gif``.
    """
    if strip_frames < 1 or gif_size < 32:
        raise FacespaceError("the strip needs at least 1 frame and the GIF at least 32 pixels "
                             f"(got {strip_frames}, {gif_size})")
    folder = Path(folder)
    display = frames if display is None else display
    meshes = [str(write_mesh(folder / f"frame_{k:03d}.ply", v, triangles))
              for k, v in enumerate(frames)]
    files = {"meshes_folder": str(folder), "meshes": meshes}
    if strip:
        files["strip"] = str(write_frame_strip(folder.parent / f"{stem}.png", display,
                                               triangles, strip_frames, title=label))
    files["gif"] = str(write_gif(folder.parent / f"{stem}.gif", display, triangles, fps,
                                 gif_size))
    return files
