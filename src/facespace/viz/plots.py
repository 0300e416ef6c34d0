"""Plots of model quality (thesis Fig. 4.5) written headless to PNG."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path
from .render import _figure


def plot_quality(report: dict, path: str | os.PathLike) -> Path:
    """Compactness, generalisation and specificity curves per mode (2 × 3 panels)."""
    fig = _figure(12, 7)
    for row, mode in enumerate(("identity", "expression")):
        r = report[mode]
        c = np.asarray(r["compactness"]) * 100
        ax = fig.add_subplot(2, 3, 3 * row + 1)
        ax.plot(np.arange(1, len(c) + 1), c, "o-", ms=3)
        ax.set_ylim(0, 102)
        ax.set_ylabel(f"{mode}\ncompactness [%]")
        for col, key, label in ((2, "generalization_curve_mm", "generalization"),
                                (3, "specificity_curve_mm", "specificity")):
            cur = r[key]
            ax2 = fig.add_subplot(2, 3, 3 * row + col)
            ax2.errorbar(cur["components"], cur["mean"], yerr=cur["std"], fmt="o-", ms=3,
                         capsize=2)
            ax2.set_ylabel(f"{label} error [mm]")
            ax2.set_ylim(bottom=0)
            ax2.grid(alpha=0.3)
            ax2.set_xlabel("# components")
        ax.grid(alpha=0.3)
        ax.set_xlabel("# components")
    m = report.get("model", {})
    fig.suptitle(f"multilinear model quality ({m.get('identity_components')} identity × "
                 f"{m.get('expression_components')} expression components, "
                 f"{m.get('method', '')})")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_pca_quality(report: dict, path: str | os.PathLike) -> Path:
    """Compactness and generalisation curves of a PCA model (2 panels)."""
    r = report["pca"]
    fig = _figure(9, 3.6)
    ax = fig.add_subplot(1, 2, 1)
    c = np.asarray(r["compactness"]) * 100
    ax.plot(np.arange(1, len(c) + 1), c, "o-", ms=3)
    ax.set(ylim=(0, 102), xlabel="# components", ylabel="compactness [%]")
    ax.grid(alpha=0.3)
    ax2 = fig.add_subplot(1, 2, 2)
    g = r["generalization_curve_mm"]
    ax2.errorbar(g["components"], g["mean"], yerr=g["std"], fmt="o-", ms=3, capsize=2)
    ax2.set(xlabel="# components", ylabel="generalization error [mm]")
    ax2.set_ylim(bottom=0)
    ax2.grid(alpha=0.3)
    s = r["specificity_mm"]
    fig.suptitle(f"PCA model quality (specificity {s['mean']:.2f} ± {s['std']:.2f} mm)")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_cumulative_errors(curves: dict, path: str | os.PathLike, max_mm: float = 5.0,
                           xlabel: str = "error [mm]") -> Path:
    """Cumulative curves of per-vertex values (fraction of vertices below each value, thesis
    Figs. 4.9, 4.11): ``curves`` maps a label to values (mm); ``xlabel`` names them."""
    fig = _figure(6, 4)
    ax = fig.add_subplot(1, 1, 1)
    from ..fitting.evaluation import cumulative_curve
    for name, d in curves.items():
        x, frac = cumulative_curve(d, max_mm, 201)
        ax.plot(x, 100 * frac, label=name)
    ax.set(xlabel=xlabel, ylabel="vertices below [%]", xlim=(0, max_mm), ylim=(0, 100))
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path
