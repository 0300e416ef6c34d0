"""Energy terms of the wavelet fit (thesis eqs. 5.3-5.8): quadratic in the coefficient values,
each returning value and gradient."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...models.wavelet import MultilinearWaveletModel


@dataclass
class QuadraticTerm:
    """``weight · Σ_r ρ_r ‖(A c)_r − b_r‖²`` over coefficient values ``c`` (K, 3).

    ``A`` (rows, K) sparse csc acts alike on the three coordinates; ``ρ`` are row weights
    (already normalised, e.g. ``1/Σ b_j`` for eq. 5.4). Keeps the residual ``b − A c`` of the
    current ``c`` for the coefficient-wise solver.
    """

    matrix: sp.csc_matrix
    target: np.ndarray
    row_weights: np.ndarray
    weight: float = 1.0
    name: str = "term"
    residual: np.ndarray | None = None
    cache_key: str | None = None          # set for matrices that live as long as the model

    def value_and_grad(self, c: np.ndarray) -> tuple[float, np.ndarray]:
        res = self.matrix @ c - self.target
        wr = self.weight * self.row_weights[:, None] * res
        return float((wr * res).sum()), 2.0 * (self.matrix.T @ wr)

    def start(self, c: np.ndarray) -> None:
        self.residual = self.target - self.matrix @ c

    def local(self, cols: sp.csc_matrix, cols_sq: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        """``(α, β)`` of the columns: ``E(c + δ) = E − 2 Σ β·δ + Σ α ‖δ‖²`` per column."""
        rw = self.weight * self.row_weights
        return cols_sq.T @ rw, cols.T @ (rw[:, None] * self.residual)

    def update(self, cols: sp.csc_matrix, delta: np.ndarray) -> None:
        self.residual -= cols @ delta


def term_slice(term: QuadraticTerm, idx: np.ndarray, cache: dict) -> tuple:
    """Columns ``idx`` of the term's matrix and their squares (cached per colour)."""
    key = None if term.cache_key is None else (term.cache_key, int(idx[0]), len(idx))
    hit = cache.get(key) if key is not None else None
    if hit is None:
        cols = term.matrix[:, idx]
        hit = (cols, cols.multiply(cols).tocsc())
        if key is not None:
            cache[key] = hit
    return hit


@dataclass
class WaveletObjective:
    """The energy as a function of all per-coefficient parameters ``x = (w2 (K, m2), w3 (K,
    m3))`` flattened, with the analytic gradient (for L-BFGS-B and for tests)."""

    model: MultilinearWaveletModel
    terms: list

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        m = self.model
        k, m2 = m.mean.shape[0], m.n_identity_components
        w2 = x[: k * m2].reshape(k, m2)
        w3 = x[k * m2:].reshape(k, -1)
        c = m.coefficient_values(w2, w3)
        val, g = 0.0, np.zeros_like(c)
        for t in self.terms:
            v, gt = t.value_and_grad(c)
            val += v
            g += gt
        g2 = np.einsum("kcab,kc,kb->ka", m.core, g, w3)
        g3 = np.einsum("kcab,kc,ka->kb", m.core, g, w2)
        return val, np.concatenate([g2.ravel(), g3.ravel()])
