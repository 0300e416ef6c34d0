"""Quality measures of statistical face models: compactness, generalisation, specificity.

Thesis section 3.2 (linear models) and section 4.2.2 (their multilinear extension, Fig. 4.5):

* **compactness** ``C(k) = Σ_{i≤k} λ_i / Σ λ_i`` per mode, with ``λ`` the eigenvalues of
  ``X_(2)X_(2)ᵀ/d3`` (identity) or ``X_(3)X_(3)ᵀ/d2`` (expression);
* **generalisation**: leave one identity (or one expression) out, learn on the rest, reconstruct
  every excluded shape by least-squares projection, and pool the per-vertex Euclidean errors
  (mean ± sd, mm);
* **specificity**: draw Gaussian coefficient samples (default 10 000), reconstruct them and take,
  per sample, the minimum over the training shapes of the mean per-vertex distance (mean ± sd
  over samples, mm).

For the identity-mode curves the expression components are fixed at the model's ``m3`` and vice
versa, as in the thesis (which fixed 7 and 30). The scalar values are those of the evaluated
model's own ``(m2, m3)`` and decomposition method; the curves use truncated HOSVD, whose nested
factors let every curve point of one leave-out fold share one decomposition and one QR.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..data.database import FaceDatabase
from ..tensor.tucker import hooi, hosvd
from .multilinear import MultilinearModel, bilinear_least_squares, orthonormal_columns
from .pca import PCAModel, pca_basis

Progress = Callable[[str, int, int], None] | None


@dataclass
class _Moments:
    """Running mean and standard deviation of pooled values."""

    n: int = 0
    s: float = 0.0
    ss: float = 0.0

    def add(self, v: np.ndarray) -> None:
        self.n += v.size
        self.s += float(v.sum())
        self.ss += float((v.astype(np.float64) ** 2).sum())

    def result(self) -> dict[str, float]:
        if self.n == 0:
            return {"mean": float("nan"), "std": float("nan")}
        m = self.s / self.n
        return {"mean": m, "std": float(np.sqrt(max(self.ss / self.n - m * m, 0.0)))}


def vertex_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-vertex Euclidean distances of flattened shapes (..., 3n) -> (..., n), mm."""
    d = a - b
    d *= d
    return np.sqrt(d[..., 0::3] + d[..., 1::3] + d[..., 2::3])


def default_curve_points(d: int, count: int = 12) -> list[int]:
    """Component counts 1..d, all of them up to ``count``, else ``count`` spread values."""
    if d <= count:
        return list(range(1, d + 1))
    return sorted(set(np.unique(np.round(np.geomspace(1, d, count)).astype(int)).tolist()))


# -- specificity ------------------------------------------------------------------------------
def specificity_errors(coords: np.ndarray, basis: np.ndarray, mean: np.ndarray,
                       training: np.ndarray, candidates: int | None = 8,
                       batch: int = 128) -> np.ndarray:
    """Minimum mean vertex distance of each sample to the training shapes, (S,) mm.

    Parameters
    ----------
    coords : ndarray, shape (S, K)
        Samples as coordinates in the orthonormal ``basis`` (p, K) around ``mean`` (p,).
    training : ndarray, shape (N, p)
        Flattened training shapes.
    candidates : int or None
        The exact mean vertex distance is computed for the ``candidates`` training shapes
        nearest to a sample in RMS distance (found cheaply in the K-dimensional basis, since
        ``‖s − t‖² = ‖c − a‖² + ‖r‖²`` for a training shape ``t = mean + basis·a + r``).
        ``None`` compares with every training shape (brute force).
    """
    tc = training - mean
    a = tc @ basis                                                   # (N, K)
    resid2 = np.maximum((tc * tc).sum(1) - (a * a).sum(1), 0.0)
    k = len(training) if candidates is None else min(candidates, len(training))
    out = np.empty(len(coords))
    tr32 = training.astype(np.float32)
    for s0 in range(0, len(coords), batch):
        c = coords[s0:s0 + batch]
        d2 = (c * c).sum(1)[:, None] + (a * a).sum(1)[None] - 2 * c @ a.T + resid2[None]
        cand = (np.argpartition(d2, k - 1, axis=1)[:, :k] if k < len(training)
                else np.broadcast_to(np.arange(k), d2.shape))
        samples = (mean + c @ basis.T).astype(np.float32)             # (b, p)
        dist = vertex_distances(samples[:, None, :], tr32[cand]).mean(-1)  # (b, k)
        out[s0:s0 + batch] = dist.min(1)
    return out


def _summary(errors: np.ndarray) -> dict[str, float]:
    return {"mean": float(errors.mean()), "std": float(errors.std())}


# -- multilinear -------------------------------------------------------------------------------
def _mode_layout(x: np.ndarray, mode: str) -> np.ndarray:
    """Data (d2, d3, p) with the evaluated mode first."""
    return x if mode == "identity" else x.transpose(1, 0, 2)


def _reduced_projection_errors(q, r, mu, shapes, wa0, wb0, acc: _Moments, starts=None):
    """Project shapes (J, p) with the bilinear model ``mu + q r (wa ⊗ wb)``; pool errors.

    ``starts``: candidate ``wb`` vectors (the training coefficients of the fixed mode).
    """
    t = (shapes - mu) @ q
    z = np.empty_like(t)
    for j in range(len(shapes)):
        wa, wb = bilinear_least_squares(r, t[j], wa0, wb0, iterations=50, tol=1e-10,
                                        starts=starts)
        z[j] = r @ np.outer(wa, wb).ravel()
    acc.add(vertex_distances(mu + z @ q.T, shapes))


def multilinear_generalization(db: FaceDatabase, mode: str, fixed_components: int,
                               components: Sequence[int], scalar_components: int | None = None,
                               method: str = "hosvd", progress: Progress = None) -> dict:
    """Leave-one-identity-out (``mode='identity'``) or leave-one-expression-out generalisation.

    Parameters
    ----------
    mode : {'identity', 'expression'}
    fixed_components : int
        Components of the other mode (thesis: 7 expression or 30 identity components).
    components : sequence of int
        Curve points: component counts of the evaluated mode (capped at ``d − 1``).
    scalar_components : int, optional
        Component count of the reported scalar, computed with ``method``.

    Returns
    -------
    dict with ``curve`` ({components, mean, std}) and, if requested, ``scalar``
    ({mean, std, components}); errors in mm.
    """
    x = _mode_layout(db.data_tensor(), mode)
    da, db_, p = x.shape
    ksc = None if scalar_components is None else min(scalar_components, da - 1)
    ks = {min(int(k), da - 1) for k in components if k >= 1}
    if ksc is not None and method == "hosvd":
        ks.add(ksc)                     # the scalar is then a point of the curve
    ks = sorted(ks)
    kmax = max(ks)
    mb = min(fixed_components, db_)
    accs = {k: _Moments() for k in ks}
    sc_acc = accs[ksc] if ksc is not None and method == "hosvd" else _Moments()
    for i in range(da):
        keep = np.r_[0:i, i + 1:da]
        xt = x[keep]
        mu = xt.mean((0, 1))
        xc = xt - mu
        t = hosvd(xc, kmax, mb)
        q, r = orthonormal_columns(t.core.reshape(kmax * mb, p).T)
        for k in ks:
            n = k * mb
            _reduced_projection_errors(q[:, :n], r[:n, :n], mu, x[i], t.u2[:, :k].mean(0),
                                       t.u3.mean(0), accs[k], t.u3)
        if ksc is not None and method != "hosvd":
            ts = (hooi if method == "hooi" else hosvd)(xc, ksc, mb)
            qs, rs = orthonormal_columns(ts.core.reshape(ksc * mb, p).T)
            _reduced_projection_errors(qs, rs, mu, x[i], ts.u2.mean(0), ts.u3.mean(0), sc_acc,
                                       ts.u3)
        if progress:
            progress(f"generalization ({mode})", i + 1, da)
    res = {"curve": {"components": ks, **{key: [accs[k].result()[key] for k in ks]
                                          for key in ("mean", "std")}}}
    if ksc is not None:
        res["scalar"] = {**sc_acc.result(), "components": ksc}
    return res


def multilinear_specificity_curve(db: FaceDatabase, mode: str, fixed_components: int,
                                  components: Sequence[int], samples: int = 1000,
                                  seed: int = 0, candidates: int | None = 8) -> dict:
    """Specificity of truncated HOSVD models learned on all of ``db`` per component count."""
    x = _mode_layout(db.data_tensor(), mode)
    da, db_, p = x.shape
    mu = x.mean((0, 1))
    ks = sorted({min(int(k), da) for k in components if k >= 1})
    kmax, mb = max(ks), min(fixed_components, db_)
    t = hosvd(x - mu, kmax, mb)
    q, r = orthonormal_columns(t.core.reshape(kmax * mb, p).T)
    train = x.reshape(-1, p)
    rng = np.random.default_rng(seed)
    means, stds = [], []
    for k in ks:
        ua = t.u2[:, :k]
        wa = ua.mean(0) + rng.standard_normal((samples, k)) * ua.std(0)
        wb = t.u3.mean(0) + rng.standard_normal((samples, mb)) * t.u3.std(0)
        n = k * mb
        coords = (wa[:, :, None] * wb[:, None, :]).reshape(samples, n) @ r[:n, :n].T
        e = specificity_errors(coords, q[:, :n], mu, train, candidates)
        means.append(float(e.mean()))
        stds.append(float(e.std()))
    return {"components": ks, "mean": means, "std": stds}


def multilinear_specificity(model: MultilinearModel, db: FaceDatabase, samples: int = 10000,
                            seed: int = 0, candidates: int | None = 8) -> dict:
    """Specificity of ``model`` against the shapes of ``db`` (mean ± sd over samples, mm)."""
    w2, w3 = model.sample(samples, seed)
    q, r = model._qr()
    k = (w2[:, :, None] * w3[:, None, :]).reshape(samples, -1)
    e = specificity_errors(k @ r.T, q, model.mean.reshape(-1),
                           db.data_tensor().reshape(-1, 3 * db.n_vertices), candidates)
    return {**_summary(e), "samples": samples}


def compactness(eigenvalues: np.ndarray) -> list[float]:
    """Cumulative explained variance for k = 1..len, ending at 1."""
    e = np.maximum(np.asarray(eigenvalues, float), 0.0)
    c = np.cumsum(e) / e.sum()
    c[-1] = 1.0
    return c.tolist()


def evaluate_multilinear(model: MultilinearModel, db: FaceDatabase, *,
                         specificity_samples: int = 10000, curve_samples: int = 1000,
                         curve_points: int = 12, seed: int = 0, candidates: int | None = 8,
                         progress: Progress = None) -> dict:
    """All quality measures of a multilinear model on its training database (Fig. 4.5).

    Returns a JSON-ready dict with, per mode ``identity`` and ``expression``: ``compactness``
    (cumulative list ending at 1), ``generalization_mm`` and ``specificity_mm`` ({mean, std} at
    the model's components), and curves ``generalization_curve_mm``, ``specificity_curve_mm``.
    """
    d2, d3 = db.n_identities, db.n_expressions
    m2, m3 = model.n_identity_components, model.n_expression_components
    spec = multilinear_specificity(model, db, specificity_samples, seed, candidates)
    if progress:
        progress("specificity", 1, 1)
    out = {"model": {"identity_components": m2, "expression_components": m3,
                     "method": model.method, "training_identities": model.training_shape[0],
                     "training_expressions": model.training_shape[1]},
           "database": {"identities": d2, "expressions": d3, "vertices": db.n_vertices}}
    x = db.data_tensor()
    xc = x - x.mean((0, 1))
    spectra = hosvd(xc, 1, 1)
    eig2, eig3 = spectra.eig2, spectra.eig3
    for mode, d, m, fixed, eig in (("identity", d2, m2, m3, eig2),
                                   ("expression", d3, m3, m2, eig3)):
        gen = multilinear_generalization(db, mode, fixed, default_curve_points(d - 1, curve_points),
                                         scalar_components=m, method=model.method,
                                         progress=progress)
        sc = multilinear_specificity_curve(db, mode, fixed, default_curve_points(d, curve_points),
                                           curve_samples, seed, candidates)
        if progress:
            progress(f"specificity curve ({mode})", 1, 1)
        out[mode] = {
            "compactness": compactness(eig),
            "generalization_mm": gen["scalar"],
            "specificity_mm": dict(spec),
            "generalization_curve_mm": gen["curve"],
            "specificity_curve_mm": sc,
            "fixed_other_components": fixed,
        }
    return out


# -- PCA -----------------------------------------------------------------------------------------
def pca_generalization(shapes: np.ndarray, n_components: int) -> dict[str, float]:
    """Leave-one-out generalisation of a PCA model with ``n_components`` (mean ± sd, mm)."""
    x = np.asarray(shapes, float).reshape(len(shapes), -1)
    acc = _Moments()
    for i in range(len(x)):
        rest = np.delete(x, i, axis=0)
        mu = rest.mean(0)
        comp, _ = pca_basis(rest - mu)
        u = comp[: min(n_components, len(rest) - 1)]
        acc.add(vertex_distances(mu + ((x[i] - mu) @ u.T) @ u, x[i]))
    return acc.result()


def pca_specificity(model: PCAModel, shapes: np.ndarray, samples: int = 10000, seed: int = 0,
                    candidates: int | None = 8) -> dict[str, float]:
    """Specificity of a PCA model against training ``shapes`` (d, n, 3)."""
    x = np.asarray(shapes, float).reshape(len(shapes), -1)
    e = specificity_errors(model.sample(samples, seed), model.components.T,
                           model.mean.reshape(-1), x, candidates)
    return _summary(e)


def evaluate_pca(model: PCAModel, shapes: np.ndarray, *, specificity_samples: int = 10000,
                 seed: int = 0, candidates: int | None = 8, curve_points: int = 12) -> dict:
    """Compactness, leave-one-out generalisation and specificity of a PCA model (section 3.2).

    ``shapes`` (d, n, 3) are the training shapes. Returns a JSON-ready dict under ``pca``.
    """
    x = np.asarray(shapes, float)
    m = model.n_components
    ks = default_curve_points(min(len(x) - 2, model.n_components) or 1, curve_points)
    curve = [pca_generalization(x, k) for k in ks]
    return {"model": {"kind": "pca", "components": m, "training_shapes": model.n_samples},
            "pca": {"compactness": model.compactness().tolist(),
                    "generalization_mm": {**pca_generalization(x, m),
                                          "components": min(m, len(x) - 2)},
                    "specificity_mm": {**pca_specificity(model, x, specificity_samples, seed,
                                                         candidates),
                                       "samples": specificity_samples},
                    "generalization_curve_mm": {"components": ks,
                                                "mean": [c["mean"] for c in curve],
                                                "std": [c["std"] for c in curve]}}}
