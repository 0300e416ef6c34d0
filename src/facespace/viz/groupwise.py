"""Pictures of a correspondence optimisation (thesis Figs. 6.3, 6.6, 6.8)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path
from .render import Panel, _figure, render_panels


def _save(fig, path) -> Path:
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_quality_comparison(before: dict, after: dict, path: str | os.PathLike,
                            labels: tuple[str, str] = ("before", "after")) -> Path:
    """Compactness, generalisation and specificity before and after, both modes (2 × 3)."""
    fig = _figure(12, 7)
    for row, mode in enumerate(("identity", "expression")):
        for col, key, label in ((1, "compactness", "compactness [%]"),
                                (2, "generalization_curve_mm", "generalization [mm]"),
                                (3, "specificity_curve_mm", "specificity [mm]")):
            ax = fig.add_subplot(2, 3, 3 * row + col)
            for rep, name in zip((before, after), labels):
                r = rep[mode]
                if key == "compactness":
                    c = np.asarray(r[key]) * 100
                    ax.plot(np.arange(1, len(c) + 1), c, "o-", ms=3, label=name)
                else:
                    ax.plot(r[key]["components"], r[key]["mean"], "o-", ms=3, label=name)
            ax.set(xlabel="# components", ylabel=f"{mode}\n{label}" if col == 1 else label)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle("model quality before and after correspondence optimisation")
    fig.tight_layout()
    return _save(fig, path)


def plot_energy(iterations: list, path: str | os.PathLike) -> Path:
    """Energy, compactness and regularisation energy per iteration; where the entries have
    ``correspondence_error_mm``, its mean on a second axis (mm)."""
    known = bool(iterations) and all("correspondence_error_mm" in r for r in iterations)
    fig = _figure(7 if known else 6, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    it = [r["iteration"] for r in iterations]
    for key, label in (("energy", "E"), ("compactness_energy", "E_C"),
                       ("regularization_energy", "E_R")):
        ax.plot(it, [r[key] for r in iterations], "o-", ms=3, label=label)
    ax.set(xlabel="iteration", ylabel="energy")
    ax.grid(alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if known:
        ax2 = ax.twinx()
        line, = ax2.plot(it, [r["correspondence_error_mm"]["mean"] for r in iterations], "s--",
                         ms=3, color="k", label="true correspondence error (mean)")
        ax2.set_ylabel("correspondence error [mm]")
        handles, labels = handles + [line], labels + [line.get_label()]
    ax.legend(handles, labels, fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_correspondence_error(vertices: np.ndarray, triangles: np.ndarray, before: np.ndarray,
                              after: np.ndarray, path: str | os.PathLike) -> Path:
    """A face coloured by its vertices' true correspondence error before / after (mm)."""
    vmax = float(np.percentile(np.concatenate([before, after]), 98))
    return render_panels([Panel(vertices, triangles, before, "before"),
                          Panel(vertices, triangles, after, "after")], path, vmin=0.0,
                         vmax=max(vmax, 1e-3), colorbar_label="correspondence error [mm]",
                         title="distance of each vertex to where it belongs")


def plot_parameter_lines(uv: np.ndarray, parameters: np.ndarray, triangles: np.ndarray,
                         path: str | os.PathLike) -> Path:
    """One shape's parameter mesh before (the template's UVs) and after (Fig. 6.3)."""
    fig = _figure(10, 5)
    for k, (p, name) in enumerate(((uv, "initial parameters"), (parameters, "optimised"))):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.triplot(p[:, 0], p[:, 1], triangles, lw=0.2, color="k")
        ax.set_aspect("equal")
        ax.set_title(name)
        ax.set_axis_off()
    fig.tight_layout()
    return _save(fig, path)


def plot_drift_correction(vertices: np.ndarray, triangles: np.ndarray, moved: np.ndarray,
                          path: str | os.PathLike) -> Path:
    """A face coloured by how far a drift correction moved its vertices on average (mm)."""
    vmax = float(np.percentile(moved, 98))
    return render_panels([Panel(vertices, triangles, moved, "mean move")], path, vmin=0.0,
                         vmax=max(vmax, 1e-3), colorbar_label="vertex moved within the "
                         "surface [mm]", title="drift removed at the annotated landmarks")


__all__ = ["plot_correspondence_error", "plot_drift_correction", "plot_energy",
           "plot_parameter_lines",
           "plot_quality_comparison"]
