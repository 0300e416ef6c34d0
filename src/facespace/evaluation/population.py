"""Statistics of a registered face database that say how hard it is to model (issue #11 §3):
:func:`population_stats`.

A synthetic population is only a fair test of the methods of the thesis if it is about as hard
as a real database. These numbers compare a database with what the thesis measured on BU-3DFE
(§4.2.2: 86 % compactness with 30 identity components, 85 % with 7 expression components) and
measure what makes a database easy: intensity levels that are scaled copies of the apex, no
identity × expression interaction (an additive model would then do as well as the multilinear
one), and no registration drift.
"""
from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..fitting.evaluation import error_summary
from ..models.additive import AdditiveModel
from ..models.multilinear import MultilinearModel
from ..models.projection import project_reduced
from ..models.quality import compactness

#: Thesis §4.2.2 (BU-3DFE, 100 identities × 25 expressions): mode -> (components, compactness).
THESIS_COMPACTNESS = {"identity": (30, 0.86), "expression": (7, 0.85)}

#: Ground-truth keys of the true correspondence of drifted databases, (I, E, n, 3) mm.
TRUE_SHAPES_KEYS = ("gt_shapes", "shapes")

Progress = Callable[[str, int, int], None] | None


def _check(db: FaceDatabase) -> int:
    """The neutral column of a complete database (else a one-line error)."""
    if not db.is_complete:
        raise FacespaceError(f"population statistics need a complete identity × expression "
                             f"grid ({int((~db.present).sum())} shape(s) missing)")
    if db.neutral_index is None:
        raise FacespaceError("population statistics need a neutral expression")
    return db.neutral_index


def mode_compactness(db: FaceDatabase) -> dict:
    """Compactness of the identity and expression modes, thesis §4.2.2.

    ``C(k) = Σ_{i≤k} λ_i / Σ λ_i`` with ``λ`` the eigenvalues of ``X_(2)X_(2)ᵀ/d3`` (identity)
    and ``X_(3)X_(3)ᵀ/d2`` (expression) of the data tensor centred on the mean shape: the
    eigenvalues a multilinear model stores (:class:`~facespace.models.MultilinearModel`).

    Returns
    -------
    dict
        ``{"identity": {"compactness": [C(1) … C(d2)], "at_30": C(30) or None},
        "expression": {"compactness": [C(1) … C(d3)], "at_7": C(7) or None}}``; ``at_k`` is
        None when the mode has fewer than k entries (a model could not have k components).
        Each mode also has ``thesis_at_k``, the BU-3DFE value.
    """
    model = MultilinearModel.from_database(db, 1, 1)
    out = {}
    for mode, eig in (("identity", model.identity_eigenvalues),
                      ("expression", model.expression_eigenvalues)):
        c = compactness(eig)
        k, thesis = THESIS_COMPACTNESS[mode]
        out[mode] = {"compactness": c, f"at_{k}": c[k - 1] if len(c) >= k else None,
                     f"thesis_at_{k}": thesis}
    return out


def _intensity_columns(db: FaceDatabase) -> dict[str, dict[int, int]]:
    """Expression name -> {intensity level: column} for the non-neutral expressions."""
    cols: dict[str, dict[int, int]] = {}
    for j, (name, k) in enumerate(zip(db.expression_names, db.expression_intensities)):
        if name != "neutral" and k > 0:
            cols.setdefault(name, {})[int(k)] = j
    return cols


def intensity_linearity(db: FaceDatabase) -> dict | None:
    """How far the intensity levels are from scaled copies of the apex.

    For expression ``e`` with levels ``k = 1..K`` (``K`` its highest level, the apex) and
    person ``i``, the relative residual of level ``k < K`` is

        r_ik = ‖(x_k − x_0) − (k/K)(x_K − x_0)‖ / ‖x_K − x_0‖

    with ``x_0`` the person's neutral face (per-shape Euclidean norms over all vertices). It is
    0 when every level is exactly proportional to the apex (``k/K`` of its displacement) and
    grows with onset, saturation and per-person timing of the activations. Level ``K`` (always
    0) is left out; persons whose apex equals their neutral face are skipped.

    Returns
    -------
    dict or None
        ``{"mean": overall mean of r over expressions, people and levels, "per_expression":
        {name: mean r}, "levels": K}``; None when no expression has two or more levels.
    """
    ni = _check(db)
    x0 = db.shapes[:, ni].reshape(db.n_identities, -1).astype(np.float64)
    per, values, levels = {}, [], 0
    for name, cols in _intensity_columns(db).items():
        top = max(cols)
        if top < 2 or len(cols) < 2:
            continue
        levels = max(levels, top)
        apex = db.shapes[:, cols[top]].reshape(len(x0), -1) - x0
        norm = np.linalg.norm(apex, axis=1)
        ok = norm > 0
        r = [np.linalg.norm((db.shapes[ok, j].reshape(int(ok.sum()), -1) - x0[ok])
                            - (k / top) * apex[ok], axis=1) / norm[ok]
             for k, j in sorted(cols.items()) if k < top]
        r = np.concatenate(r)
        if len(r):
            per[name] = float(r.mean())
            values.append(r)
    if not values:
        return None
    return {"mean": float(np.concatenate(values).mean()), "per_expression": per,
            "levels": levels}


def interaction_fraction(db: FaceDatabase) -> dict:
    """The identity × expression share of the expression energy.

    With the expression offsets ``D[i, e] = x[i, e] − x[i, neutral]`` (each shape minus the
    same person's neutral face, (3n,) mm) and their mean over people ``D̄[e] = mean_i D[i, e]``
    (what an additive model — a per-expression mean offset added to each person's neutral —
    predicts),

        interaction = Σ_{i, e} ‖D[i, e] − D̄[e]‖² / Σ_{i, e} ‖D[i, e]‖²

    over all people and non-neutral expressions. It is 0 for a purely additive database (every
    person makes the same displacement) and 1 when the offsets average out. The residual holds
    everything that makes one person's expression differ from the population's: the
    identity-dependent deformation (what a multilinear model captures) *and* per-person
    performance variation (gains, secondary action units, asymmetry, timing), which no
    identity × expression model of the neutral face explains.

    Returns
    -------
    dict
        ``{"overall": interaction, "per_expression": {label: Σ_i ‖D − D̄‖² / Σ_i ‖D‖²}}``
        (0 where an expression has no energy).
    """
    ni = _check(db)
    x0 = db.shapes[:, ni].reshape(db.n_identities, -1).astype(np.float64)
    num = den = 0.0
    per = {}
    for j, label in enumerate(db.expression_labels):
        if j == ni:
            continue
        d = db.shapes[:, j].reshape(len(x0), -1) - x0
        e_all = float((d * d).sum())
        d -= d.mean(0)
        e_res = float((d * d).sum())
        num, den = num + e_res, den + e_all
        per[label] = e_res / e_all if e_all > 0 else 0.0
    return {"overall": num / den if den > 0 else 0.0, "per_expression": per}


def drift(db: FaceDatabase) -> dict | None:
    """Per-vertex distances (mm) between the registered shapes and their true correspondence.

    The true correspondence is ``db.ground_truth["gt_shapes"]`` (or ``["shapes"]``), (I, E, n,
    3) mm, stored by databases whose registration drifts within the surface; the distances of
    all vertices of all present shapes are summarised.

    Returns
    -------
    dict or None
        :func:`~facespace.fitting.evaluation.error_summary` (``median``, ``mean``, ``p90``,
        ``fraction_below_1mm``); None when the database has no true correspondence.
    """
    gt = next((db.ground_truth[k] for k in TRUE_SHAPES_KEYS if k in db.ground_truth), None)
    if gt is None:
        return None
    gt = np.asarray(gt)
    if gt.shape != db.shapes.shape:
        raise FacespaceError(f"true correspondence has shape {gt.shape}, the shapes "
                             f"{db.shapes.shape}")
    d = np.concatenate([np.linalg.norm(db.shapes[i].astype(np.float64) - gt[i], axis=-1)
                        [db.present[i]].ravel() for i in range(db.n_identities)])
    return error_summary(d)


def identity_folds(count: int, folds: int) -> list[np.ndarray]:
    """Identity rows of each leave-identities-out fold: row ``i`` is in fold ``i mod folds``."""
    if not 2 <= folds <= count:
        raise FacespaceError(f"folds must be between 2 and the number of identities ({count}), "
                             f"got {folds}")
    return [np.arange(f, count, folds) for f in range(folds)]


def additive_vs_multilinear(db: FaceDatabase, identity_components: int = 30,
                            expression_components: int = 7, folds: int = 5,
                            progress: Progress = None) -> dict:
    """Held-out-identity reconstruction error of the additive and the multilinear model.

    The identities are split into ``folds`` folds (row ``i`` in fold ``i mod folds``). Per
    fold, both models are learnt from the other identities (all their expressions) and every
    shape of the held-out identities is projected onto each by least squares: the additive
    model (:class:`~facespace.models.additive.AdditiveModel`) by one linear solve, the
    multilinear model (HOSVD, thesis eq. 3.16) by the multi-start bilinear least squares of
    :func:`~facespace.models.projection.project_reduced` (as
    :meth:`~facespace.models.MultilinearModel.project`). The errors are the per-vertex
    Euclidean distances (mm) between each reconstruction and its shape, pooled over all
    vertices, shapes and folds.

    Equal parameter counts: both models get the same identity and expression component
    counts, so both describe a face by ``identity_components + expression_components``
    coefficients — ``min(identity_components, d_train − 1)`` and
    ``min(expression_components, d3 − 1)`` with ``d_train`` the fewest training identities of
    any fold (the centred neutral faces have rank ``d_train − 1``).

    Returns
    -------
    dict
        ``{"additive": summary, "multilinear": summary, "identity_components": m_id,
        "expression_components": m_ex, "folds": folds, "held_out_shapes": count}`` with
        summaries as :func:`~facespace.fitting.evaluation.error_summary` (``median``,
        ``mean``, ``p90``, ``fraction_below_1mm``, mm).
    """
    _check(db)
    groups = identity_folds(db.n_identities, folds)
    d_train = db.n_identities - max(len(g) for g in groups)
    if d_train < 2:
        raise FacespaceError("too few identities for the leave-identities-out comparison")
    m_id = min(identity_components, d_train - 1)
    m_ex = min(expression_components, db.n_expressions - 1)
    if m_id < 1 or m_ex < 1:
        raise FacespaceError("component counts must be at least 1")
    n = db.n_vertices
    errors: dict[str, list[np.ndarray]] = {"additive": [], "multilinear": []}
    for f, test in enumerate(groups):
        train = db.subset(np.setdiff1d(np.arange(db.n_identities), test))
        x = db.shapes[test].reshape(-1, n, 3).astype(np.float64)
        add = AdditiveModel.from_database(train, m_id, m_ex)
        rec = add.reconstruct(*add.project(x))
        errors["additive"].append(np.linalg.norm(rec - x, axis=-1).astype(np.float32).ravel())
        mm = MultilinearModel.from_database(train, m_id, m_ex)
        q, r = mm.projection_basis
        t = (x.reshape(len(x), -1) - mm.mean.reshape(-1)) @ q
        w2, w3 = project_reduced(r, t, m_id, m_ex, mm.expression_mean,
                                 starts=mm.expression_coefficients)
        rec = mm.reconstruct(w2, w3)
        errors["multilinear"].append(np.linalg.norm(rec - x, axis=-1).astype(np.float32)
                                     .ravel())
        if progress:
            progress("additive vs multilinear (folds)", f + 1, len(groups))
    return {"additive": error_summary(np.concatenate(errors["additive"])),
            "multilinear": error_summary(np.concatenate(errors["multilinear"])),
            "identity_components": m_id, "expression_components": m_ex, "folds": folds,
            "held_out_shapes": db.n_identities * db.n_expressions}


def population_stats(db: FaceDatabase, *, identity_components: int = 30,
                     expression_components: int = 7, folds: int = 5, compare: bool = True,
                     progress: Progress = None) -> dict:
    """How hard a registered database is to model, beside the thesis's BU-3DFE numbers.

    Parameters
    ----------
    db : FaceDatabase
        A complete identity × expression database with a neutral expression (mm).
    identity_components, expression_components : int
        Components of both models in the additive-vs-multilinear comparison (thesis: 30, 7).
    folds : int
        Leave-identities-out folds of the comparison (2..identities).
    compare : bool
        Run the comparison (the slowest part: two models per fold).
    progress : callable(stage, done, total), optional

    Returns
    -------
    dict
        JSON-ready, what ``facespace synth stats --json`` writes:

        - ``identity``, ``expression``: ``compactness`` (list of ``C(k)``, k = 1.., thesis
          §4.2.2 definitions), ``at_30`` / ``at_7`` and the thesis's ``thesis_at_30`` (0.86) /
          ``thesis_at_7`` (0.85) (:func:`mode_compactness`);
        - ``intensity_linearity``: ``{mean, per_expression, levels}`` or None
          (:func:`intensity_linearity`);
        - ``interaction_fraction`` (a number) and ``interaction_by_expression``
          (:func:`interaction_fraction`);
        - ``drift_mm``: ``{median, mean, p90, fraction_below_1mm}`` against the stored true
          correspondence, or None (:func:`drift`);
        - ``additive_vs_multilinear``: held-out-identity reconstruction errors
          (:func:`additive_vs_multilinear`), None without ``compare``;
        - ``database``: identities, expressions, intensity levels, vertices; ``seconds``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=6, intensities=2, seed=0)
    >>> s = fs.population_stats(db, identity_components=3, expression_components=4, folds=3)
    >>> s["identity"]["compactness"][-1], len(s["expression"]["compactness"])
    (1.0, 13)
    >>> bool(0 < s["interaction_fraction"] < 1), s["intensity_linearity"]["levels"]
    (True, 2)
    >>> s["additive_vs_multilinear"]["identity_components"]
    3
    """
    t0 = time.perf_counter()
    _check(db)
    out = {"database": {"identities": db.n_identities, "expressions": db.n_expressions,
                        "intensities": int(db.expression_intensities.max(initial=0)),
                        "vertices": db.n_vertices}}
    out.update(mode_compactness(db))
    if progress:
        progress("compactness", 1, 1)
    out["intensity_linearity"] = intensity_linearity(db)
    inter = interaction_fraction(db)
    out["interaction_fraction"] = inter["overall"]
    out["interaction_by_expression"] = inter["per_expression"]
    out["drift_mm"] = drift(db)
    out["additive_vs_multilinear"] = (
        additive_vs_multilinear(db, identity_components, expression_components, folds,
                                progress) if compare else None)
    out["seconds"] = time.perf_counter() - t0
    return out


__all__ = ["THESIS_COMPACTNESS", "additive_vs_multilinear", "drift", "identity_folds",

           "intensity_linearity", "interaction_fraction", "mode_compactness",
           "population_stats"]
