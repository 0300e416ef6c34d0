"""What a finished job tells a person: tables and one-line summaries of the library's reports
(what the ``facespace`` commands print after writing their files).

Every function takes the value the job returned and gives plain strings: a :class:`Table`
(title, column names, rows of cells) or lines. The command line only renders them.
"""
from __future__ import annotations

from typing import Mapping, NamedTuple, Sequence

from ..errors import FacespaceError
from ..evaluation.population import THESIS_COMPACTNESS
from ..evaluation.sequences import ORACLE_FACTOR


class Table(NamedTuple):
    """A table to print: ``title``, ``columns`` (names) and ``rows`` (cells, strings)."""

    title: str
    columns: tuple[str, ...]
    rows: list[tuple[str, ...]]


def _status(record: Mapping) -> str:
    return "skipped" if record.get("skipped") else "ok" if record["ok"] else "FAILED"


def batch_table(records: Sequence[Mapping], title: str) -> Table:
    """The records of a batch (:func:`facespace.batch.run_batch`): item, status, seconds and
    the result's numbers or the error, sorted by item."""
    rows = []
    for r in sorted(records, key=lambda r: r["key"]):
        note = r.get("error", "")
        if r.get("result"):
            note = ", ".join(f"{k} {v:.3f}" for k, v in r["result"].items()
                             if isinstance(v, float))
        rows.append((r["key"], _status(r), f"{r['seconds']:.2f}", note))
    return Table(f"{title}: {len(records)} items", ("item", "status", "seconds", "notes"), rows)


def sequence_batch_table(summary: Mapping) -> Table:
    """The registrations of :func:`facespace.batch.register_batch`: status, seconds, median
    scan distance and (where ground truth is known) median vertex error, else the error."""
    recs = summary["records"]
    rows = []
    for r in recs:
        res = r.get("result") or {}
        dist = f"{res['distance_median_mm']:.2f}" if "distance_median_mm" in res else ""
        err = f"{res['vertex_error_median_mm']:.2f}" \
            if res.get("vertex_error_median_mm") is not None else r.get("error", "")
        rows.append((r["key"], _status(r), f"{r['seconds']:.1f}", dist, err))
    return Table(f"register-batch: {len(recs)} registrations",
                 ("item", "status", "seconds", "scan dist. mm", "vertex err. mm"), rows)


def sequence_batch_lines(summary: Mapping) -> list[str]:
    """One line per variant of :func:`facespace.batch.register_batch`'s summary: how many
    registrations ran and how many registered successfully
    (:func:`~facespace.evaluation.sequences.evaluate_registration`'s rule)."""
    return [f"{v}: {pv['ok']}/{pv['sequences']} ran, {pv['registered']} registered "
            f"successfully (median vertex error ≤ {ORACLE_FACTOR:g} × the model oracle's, where "
            "ground truth is known)" for v, pv in summary["variants"].items()]


def raise_for_failures(failed: int, total: int, source, details) -> None:
    """A batch with failed items ends as a user error naming its manifest ``source``; the
    finished items are kept, and ``details`` (the summary file or work folder) says which
    failed and why.

    Raises
    ------
    FacespaceError
        When ``failed`` > 0.
    """
    if failed:
        raise FacespaceError(f"{failed} of {total} items failed (see the table above and "
                             f"{details}); the others are done and kept", source)


def sequence_evaluation_line(summary: Mapping, success_mm: float) -> str:
    """One line from the ``summary`` of
    :func:`~facespace.evaluation.sequences.evaluate_sequences`: vertex error, oracle,
    registered fractions, temporal coherence and landmark errors."""
    s = summary
    msg = (f"{s['sequences']} sequences: vertex error median {s['vertex_error_mm']['median']:.2f}"
           f" mm ({100 * s['vertex_error_mm']['fraction_below_1mm']:.0f} % < 1 mm)")
    if "oracle_vertex_error_mm" in s:
        msg += f", oracle median {s['oracle_vertex_error_mm']['median']:.2f} mm"
    msg += (f", registered {100 * s['registered_fraction']:.0f} % (≤ {success_mm:g} mm: "
            f"{100 * s['registered_fraction_absolute']:.0f} %), consecutive-frame movement "
            f"< 1 mm {100 * s['consecutive_frame_movement_mm']['fraction_below_1mm']:.1f} %")
    if "landmark_error_mm" in s:
        msg += (f", landmarks median {s['landmark_error_mm']['median']:.2f} mm, success "
                f"{100 * s['landmark_error_mm']['success_rate']:.0f} %")
    return msg


def fit_evaluation_line(report: Mapping) -> str:
    """One line from :func:`~facespace.evaluation.fits.evaluate_fit`'s report: vertex and
    surface errors and, with a model, its oracles."""
    v = report["vertex_error_mm"]
    line = (f"vertex error median {v['median']:.3f} mm, {100 * v['fraction_below_1mm']:.1f} % "
            f"below 1 mm; surface error median {report['surface_error_mm']['median']:.3f} mm")
    if "oracle_vertex_error_mm" in report:
        line += f"; oracle median {report['oracle_vertex_error_mm']['median']:.3f} mm"
        if "oracle_box_vertex_error_mm" in report:
            line += f" (in the box {report['oracle_box_vertex_error_mm']['median']:.3f} mm)"
        line += (f", surface oracle median {report['oracle_surface_error_mm']['median']:.3f} "
                 "mm")
    return line


def landmark_prediction_line(report: Mapping, threshold_mm: float) -> str:
    """One line from :func:`facespace.landmarks.prediction.predict_landmarks_folder`'s report:
    frames, seconds and, where ground truth is known, the error and the success rate."""
    n, secs = report["n_frames"], report["seconds"]
    line = (f"{n} frames: landmarks in {secs['total']:.2f} s "
            f"({secs['total'] / n:.3f} s/frame, reading {secs['reading']:.2f} s)")
    if "landmark_error_mm" in report:
        line += (f"; error median {report['landmark_error_mm']['median']:.2f} mm, "
                 f"{100 * report['success_rate']:.0f} % of frames with all landmarks within "
                 f"{threshold_mm:g} mm")
    return line


def drift_correction_line(report: Mapping) -> str:
    """One line of a drift correction's report (``facespace db correct-drift``)."""
    line = (f"wrote {report['out']}: {report['annotated_faces']} of {report['faces']} faces "
            f"annotated ({report['landmarks_per_face']:.0f} landmarks each), vertices moved "
            f"{report['moved_mm']['median']:.2f} mm (median)")
    c = report.get("correspondence_error_mm")
    if c:
        line += (f"; correspondence error {c['before']['mean']:.3f} → "
                 f"{c['after']['mean']:.3f} mm (mean)")
    return line


def correspondence_lines(iterations: Sequence[Mapping], report: Mapping | None = None) -> list[str]:
    """Lines from a correspondence optimisation: the iterations and energies
    (:class:`~facespace.groupwise.optimize.CorrespondenceResult` ``.iterations``) and, from
    :func:`facespace.reports.write_correspondence_report`'s report where the truth is known,
    the true correspondence error before and after."""
    e0, e1 = iterations[0]["energy"], iterations[-1]["energy"]
    lines = [f"{len(iterations) - 1} iterations, E {e0:.4f} → {e1:.4f}"]
    if report and "correspondence_error_mm" in report:
        c = report["correspondence_error_mm"]
        lines.append(f"true correspondence error median {c['before']['median']:.3f} → "
                     f"{c['after']['median']:.3f} mm")
    return lines


def _quality_cells(q: Mapping, k: int) -> tuple[str, str, str]:
    g, s = q["generalization_mm"], q["specificity_mm"]
    return (f"{100 * q['compactness'][k - 1]:.1f} %", f"{g['mean']:.3f} ± {g['std']:.3f}",
            f"{s['mean']:.3f} ± {s['std']:.3f}")


def model_quality_table(report: Mapping) -> Table:
    """Compactness, generalisation and specificity at the model's size, per mode, from
    :func:`facespace.reports.write_model_evaluation`'s report (a PCA model's: one row)."""
    if "pca" in report:
        k = report["model"]["components"]
        return Table("model quality (mm)",
                     ("components", "compactness", "generalization", "specificity"),
                     [(str(k), *_quality_cells(report["pca"], k))])
    rows = []
    for mode in ("identity", "expression"):
        k = report["model"][f"{mode}_components"]
        rows.append((mode, str(k), *_quality_cells(report[mode], k)))
    return Table("model quality (mm)",
                 ("mode", "components", "compactness", "generalization", "specificity"), rows)


def population_table(report: Mapping) -> Table:
    """:func:`facespace.reports.write_population_stats`'s report beside the thesis's BU-3DFE
    compactness (thesis §4.2.2)."""
    def pct(v):
        return "–" if v is None else f"{100 * v:.1f} %"

    rows = [(f"{mode} compactness at {k}", pct(report[mode][f"at_{k}"]), pct(ref))
            for mode, (k, ref) in THESIS_COMPACTNESS.items()]
    lin, dr = report["intensity_linearity"], report["drift_mm"]
    rows += [("intensity linearity (0 = proportional)",
              "–" if lin is None else f"{lin['mean']:.3f}", ""),
             ("interaction fraction", f"{report['interaction_fraction']:.3f}", ""),
             ("drift median / p90", "–" if dr is None else
              f"{dr['median']:.2f} / {dr['p90']:.2f} mm", "")]
    c = report["additive_vs_multilinear"]
    if c is not None:
        rows += [(f"held-out {kind} error median / mean ({c['identity_components']} × "
                  f"{c['expression_components']})",
                  f"{c[kind]['median']:.3f} / {c[kind]['mean']:.3f} mm", "")
                 for kind in ("additive", "multilinear")]
    return Table("population statistics", ("measure", "this database", "thesis (BU-3DFE)"),
                 rows)


__all__ = ["Table", "batch_table", "correspondence_lines", "drift_correction_line",
           "fit_evaluation_line",
           "landmark_prediction_line",
           "model_quality_table", "population_table", "raise_for_failures",
           "sequence_batch_lines", "sequence_batch_table", "sequence_evaluation_line"]
