"""What a correspondence optimisation did: model quality, mesh regularity and (where the
database knows it) the true correspondence error, before and after (issue #14's report)."""
from __future__ import annotations

from dataclasses import asdict
from typing import Sequence

import numpy as np

from ..data.database import FaceDatabase
from ..geometry.mesh import edges
from ..models.build import build_model, evaluate_model
from .landmark_drift import DriftCorrectionOptions
from .optimize import CorrespondenceResult


def _summary(d: np.ndarray) -> dict:
    d = np.asarray(d, float).ravel()
    return {"median": float(np.median(d)), "mean": float(d.mean()),
            "p90": float(np.percentile(d, 90))}


def correspondence_errors(db: FaceDatabase) -> np.ndarray | None:
    """Distance of every vertex to where it truly belongs (I, E, n), mm, or None without the
    true correspondence (``ground_truth["gt_shapes"]``)."""
    gt = db.ground_truth.get("gt_shapes")
    if gt is None:
        return None
    return np.linalg.norm(np.asarray(db.shapes, float) - np.asarray(gt, float), axis=-1)


def mesh_regularity(db: FaceDatabase, parameters: np.ndarray | None = None) -> dict:
    """Edge-length coefficient of variation (mean over shapes) and triangles flipped in the
    parameter domain (total over shapes; ``parameters`` (I, E, n, 2), default the template's
    UVs for all)."""
    tpl = db.template
    e = edges(tpl.triangles)
    x = np.asarray(db.shapes, float).reshape(-1, tpl.n_vertices, 3)
    lengths = np.linalg.norm(x[:, e[:, 0]] - x[:, e[:, 1]], axis=2)
    cv = float((lengths.std(1) / lengths.mean(1)).mean())
    flipped = 0
    if parameters is not None:
        t = tpl.triangles

        def signed(uv):
            a, b, c = uv[..., t[:, 0], :], uv[..., t[:, 1], :], uv[..., t[:, 2], :]
            return ((b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1])
                    - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0]))

        ref = np.sign(signed(np.asarray(tpl.uv, float)))
        p = np.asarray(parameters, float).reshape(-1, tpl.n_vertices, 2)
        flipped = int((np.sign(signed(p)) * ref < 0).sum())
    return {"edge_length_cv": cv, "flipped_triangles": flipped}


def correspondence_report(before: FaceDatabase, result: CorrespondenceResult,
                          identity_components: int | None = None,
                          expression_components: int | None = None,
                          quality: bool = True, **evaluate_options) -> dict:
    """The JSON report of ``facespace optimize-correspondence``.

    Keys: ``options``, ``iterations`` (as :class:`CorrespondenceResult`), ``quality``
    (``before`` / ``after``: what ``model evaluate`` writes, for a multilinear model of
    ``identity_components × expression_components``, default 30 × 7 or the data's rank),
    ``mesh_regularity`` (``before`` / ``after``) and, where the database knows its true
    correspondence, ``correspondence_error_mm`` (``before`` / ``after``: median, mean, p90).
    """
    after = result.database
    d2, d3 = before.n_identities, before.n_expressions
    m2 = min(identity_components or 30, d2)
    m3 = min(expression_components or 7, d3)
    rep = {"options": asdict(result.options), "shapes": [d2, d3],
           "iterations": result.iterations}
    if quality:
        rep["quality"] = {name: evaluate_model(build_model(db, "multilinear", m2, m3), db,
                                               **evaluate_options)
                          for name, db in (("before", before), ("after", after))}
    rep["mesh_regularity"] = {"before": mesh_regularity(before),
                              "after": mesh_regularity(after, result.parameters)}
    eb, ea = correspondence_errors(before), correspondence_errors(after)
    if eb is not None:
        rep["correspondence_error_mm"] = {"before": _summary(eb), "after": _summary(ea)}
    return rep


def drift_correction_report(before: FaceDatabase, after: FaceDatabase, names: Sequence[str],
                            landmarks: np.ndarray, options: DriftCorrectionOptions) -> dict:
    """What a landmark-guided drift correction (:func:`~.landmark_drift.correct_drift`) did:
    the landmarks used, how far the vertices moved (mm; ``median``, ``mean``, ``p90`` over the
    present faces' vertices) and, where the database knows its true correspondence, the
    correspondence error before and after (mm), with the options."""
    present = before.present
    moved = np.linalg.norm(np.asarray(after.shapes, float) - np.asarray(before.shapes, float),
                           axis=-1)[present]
    annotated = np.isfinite(np.asarray(landmarks, float)).all(-1)          # (I, E, L)
    rep = {"landmark_names": list(names), "faces": int(present.sum()),
           "annotated_faces": int((annotated.any(-1) & present).sum()),
           "landmarks_per_face": float(annotated[present].sum(-1).mean()),
           "moved_mm": _summary(moved), "options": asdict(options)}
    eb, ea = correspondence_errors(before), correspondence_errors(after)
    if eb is not None:
        rep["correspondence_error_mm"] = {"before": _summary(eb[present]),
                                          "after": _summary(ea[present])}
    return rep


__all__ = ["correspondence_errors", "correspondence_report", "drift_correction_report",
           "mesh_regularity"]
