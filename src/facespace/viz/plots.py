"""Plots written headless to PNG: model quality (thesis Fig. 4.5), cumulative errors (Fig.
4.9), confusion matrices (Table 4.4), compactness beside reference values (§4.2.2)."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..geometry.rigid import similarity_from_points
from ..io.atomic import atomic_path
from .render import Panel, _figure, render_mesh, render_panels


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


def cumulative_curve(d: np.ndarray, max_mm: float = 5.0, steps: int = 101
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Thresholds (mm) and the fraction of errors below each (cumulative error curve)."""
    x = np.linspace(0, max_mm, steps)
    d = np.sort(np.asarray(d)[np.isfinite(d)])
    return x, np.searchsorted(d, x, side="right") / max(len(d), 1)


def plot_cumulative_errors(curves: dict, path: str | os.PathLike, max_mm: float = 5.0,
                           xlabel: str = "error [mm]") -> Path:
    """Cumulative curves of per-vertex values (fraction of vertices below each value, thesis
    Figs. 4.9, 4.11): ``curves`` maps a label to values (mm); ``xlabel`` names them."""
    fig = _figure(6, 4)
    ax = fig.add_subplot(1, 1, 1)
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


def plot_confusion_matrix(path: str | os.PathLike, matrix: np.ndarray, classes: Sequence[str],
                          title: str | None = None) -> Path:
    """Write a confusion matrix (percent, rows = true class) as a PNG with the numbers."""
    m = np.asarray(matrix, float)
    c = len(classes)
    fig = Figure(figsize=(1.2 + 0.9 * c, 1.0 + 0.8 * c), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    im = ax.imshow(np.nan_to_num(m), cmap="Blues", vmin=0, vmax=100)
    for i in range(c):
        for j in range(c):
            txt = "–" if np.isnan(m[i, j]) else f"{m[i, j]:.1f}"
            ax.text(j, i, txt, ha="center", va="center", fontsize=9,
                    color="white" if np.nan_to_num(m[i, j]) > 60 else "black",
                    fontweight="bold" if i == j else "normal")
    ax.set_xticks(range(c), list(classes), rotation=30, ha="right")
    ax.set_yticks(range(c), list(classes))
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    if title:
        ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="%")
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_compactness_references(curves: dict, references: dict, path: str | os.PathLike,
                                title: str | None = None) -> Path:
    """Compactness curves per mode beside reference values (one panel per mode).

    Parameters
    ----------
    curves : dict
        Mode name (e.g. ``"identity"``) -> cumulative variance fractions ``C(k)``, k = 1..
    references : dict
        Mode name -> ``(k, C, label)``: a reference value drawn as a marker (e.g. the thesis's
        86 % at 30 identity components), with this curve's own value at ``k`` marked beside it.
    path : path
        PNG, written atomically.
    title : str, optional
    """
    fig = _figure(5.2 * len(curves), 4)
    for i, (mode, c) in enumerate(curves.items()):
        ax = fig.add_subplot(1, len(curves), i + 1)
        c = 100 * np.asarray(c, float)
        k_all = np.arange(1, len(c) + 1)
        ax.plot(k_all, c, "o-", ms=3, label="this database")
        if mode in references:
            k, ref, label = references[mode]
            ax.plot([k], [100 * ref], "r*", ms=13, label=f"{label}: {100 * ref:.0f} % at {k}")
            if len(c) >= k:
                ax.plot([k], [c[k - 1]], "kD", ms=6, mfc="none",
                        label=f"this database: {c[k - 1]:.1f} % at {k}")
            ax.axvline(k, color="0.6", lw=0.8, ls="--")
            ax.set_xlim(0, max(len(c), k) + 1)
        ax.set(xlabel="# components", ylabel="compactness [%]", ylim=(0, 102),
               title=f"{mode} mode")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def plot_population_stats(report: dict, faces: np.ndarray, triangles: np.ndarray,
                          labels: Sequence[str], person: str, folder: str | Path) -> list[Path]:
    """The pictures of a population report (``facespace synth stats --plots``).

    Parameters
    ----------
    report : dict
        A :func:`facespace.population_stats` report: the modes' ``compactness`` lists and their
        ``thesis_at_30`` / ``thesis_at_7`` values, ``database`` sizes.
    faces : ndarray, shape (E, n, 3)
        One person's shapes (mm), every expression.
    triangles : ndarray, shape (t, 3)
    labels : sequence of str, length E
        Expression labels of ``faces``.
    person : str
        The person's id (title).
    folder : path-like
        Where ``compactness.png`` (both modes beside the thesis's values) and
        ``expressions.png`` (the person's expressions) are written.

    Returns
    -------
    list of Path
    """
    folder = Path(folder)
    curves = {m: report[m]["compactness"] for m in ("identity", "expression")}
    refs = {m: (k, report[m][f"thesis_at_{k}"], "thesis (BU-3DFE)")
            for m, k in (("identity", 30), ("expression", 7))}
    d = report["database"]
    paths = [plot_compactness_references(
        curves, refs, folder / "compactness.png",
        f"compactness of {d['identities']} identities × {d['expressions']} expressions")]
    panels = [Panel(f, triangles, title=lab) for f, lab in zip(faces, labels)]
    paths.append(render_panels(panels, folder / "expressions.png",
                               ncols=math.ceil(math.sqrt(len(panels))), panel_size=1.7,
                               title=f"identity {person}: all {len(panels)} expressions"))
    return paths


def plot_sequence_evaluation(arrays: dict, stem: str | Path, vertices: np.ndarray,
                             triangles: np.ndarray, sequences: int) -> list[str]:
    """The pictures of ``evaluate-sequences`` from its pooled arrays (``_arrays`` of
    :func:`facespace.evaluation.sequences.evaluate_sequences`): cumulative vertex errors,
    consecutive-frame movement beside the ground truth's (Fig. 4.11), and the per-vertex
    median error drawn on the template (``vertices`` (n, 3), ``triangles``; skipped when the
    registrations have another vertex count). Returns the PNG paths."""
    stem = Path(stem)
    err = arrays["vertex_error"]
    paths = [plot_cumulative_errors({"vertex error to ground truth": err.ravel()},
                                    f"{stem}_vertex_errors.png")]
    curves = {"registration": arrays["movement"]}
    if arrays.get("ground_truth_movement") is not None:
        curves["ground truth"] = arrays["ground_truth_movement"]
    paths.append(plot_cumulative_errors(curves, f"{stem}_movement.png", max_mm=2.0,
                                        xlabel="consecutive-frame movement [mm]"))
    med = np.median(err, axis=0)
    if med.shape == (len(vertices),):
        paths.append(render_mesh(f"{stem}_median_error.png", vertices, triangles, values=med,
                                 title=f"per-vertex median error, {sequences} sequences",
                                 colorbar_label="vertex error [mm]", vmin=0.0,
                                 vmax=max(2.0, float(med.max()))))
    return [str(p) for p in paths]


def plot_fit_evaluation(curves: dict, ground_truth: np.ndarray, triangles: np.ndarray,
                        reference: np.ndarray, folder: str | os.PathLike, stem: str
                        ) -> list[Path]:
    """The pictures of ``facespace evaluate-fit``: cumulative error curves of every error
    kind in ``curves`` and a per-vertex error heatmap on the ground truth, turned face-on by a
    rigid fit to ``reference`` (n, 3) where it has the same vertex count (mm throughout).
    Returns the PNG paths ``<folder>/<stem>_cumulative.png`` and ``<stem>_heatmap.png``."""
    gt = np.asarray(ground_truth, float)
    ref = np.asarray(reference, float)
    frontal = (similarity_from_points(gt, ref, scale=False).apply(gt) if ref.shape == gt.shape
               else gt)
    folder = Path(folder)
    ve = np.asarray(curves["vertex"], float)
    return [plot_cumulative_errors(curves, folder / f"{stem}_cumulative.png"),
            render_mesh(folder / f"{stem}_heatmap.png", frontal, triangles, values=ve,
                        title="per-vertex error", colorbar_label="vertex error [mm]",
                        vmin=0.0, vmax=max(3.0, float(np.quantile(ve, 0.95))))]


def plot_batch_errors(median_error: np.ndarray, vertex_errors: np.ndarray,
                      vertices: np.ndarray, triangles: np.ndarray, fits: int,
                      folder: str | os.PathLike) -> list[Path]:
    """The pictures of ``facespace fit-batch``: the per-vertex median error over ``fits`` fits
    on the template (``median_error_heatmap.png``) and the cumulative curve of all vertex errors
    (``cumulative_errors.png``), mm."""
    folder = Path(folder)
    med = np.asarray(median_error, float)
    return [render_mesh(folder / "median_error_heatmap.png", vertices, triangles, values=med,
                        title=f"per-vertex median error over {fits} fits",
                        colorbar_label="vertex error [mm]", vmin=0.0,
                        vmax=max(2.0, float(med.max()))),
            plot_cumulative_errors({"vertex error (all fits)": vertex_errors},
                                   folder / "cumulative_errors.png")]
