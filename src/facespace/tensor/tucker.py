"""Tucker2 decompositions of a data tensor by HOSVD and HOOI (thesis section 3.4).

The data tensor is stored as ``(d2, d3, p)`` in memory: identities × expressions × coordinates
(``p = 3n``), the thesis's ``X ∈ R^{3n × d2 × d3}`` with mode 1 moved last, which keeps each
face contiguous. Only mode-2 and mode-3 factors are computed (Tucker2: mode 1 is not reduced).
Factors come from eigen-decompositions of the small Gram matrices ``X_(k) X_(k)^T``
(d2 × d2 and d3 × d3), so a 100 × 25 × 20 118 database never needs an SVD of a
20 118-column unfolding.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core import mode_dot


@dataclass(frozen=True)
class Tucker2:
    """Result of a Tucker2 decomposition ``X ≈ M ×2 U2 ×3 U3``.

    Attributes
    ----------
    core : ndarray, shape (m2, m3, p)
        The multilinear model tensor ``M`` (core multiplied by the identity in mode 1).
    u2 : ndarray, shape (d2, m2)
        Orthonormal identity factor; row ``i`` is identity ``i``'s coefficients.
    u3 : ndarray, shape (d3, m3)
        Orthonormal expression factor.
    eig2, eig3 : ndarray
        All eigenvalues of the mode Gram matrices ``X_(2)X_(2)^T``, ``X_(3)X_(3)^T``
        (non-increasing; squared mode singular values).
    iterations : int
        HOOI sweeps (0 for HOSVD).
    """

    core: np.ndarray
    u2: np.ndarray
    u3: np.ndarray
    eig2: np.ndarray
    eig3: np.ndarray
    iterations: int = 0

    def reconstruct(self) -> np.ndarray:
        """The approximation ``M ×2 U2 ×3 U3``, shape (d2, d3, p)."""
        return np.einsum("ia,jb,abp->ijp", self.u2, self.u3, self.core, optimize=True)


def _top_eigvecs(gram: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    w, v = np.linalg.eigh(gram)
    order = np.argsort(w)[::-1]
    w, v = np.maximum(w[order], 0.0), v[:, order]
    # deterministic signs: largest-magnitude entry of each column positive
    s = np.sign(v[np.abs(v).argmax(0), np.arange(v.shape[1])])
    s[s == 0] = 1
    return w, v[:, :m] * s[:m]


def gram_mode2(x: np.ndarray) -> np.ndarray:
    """``X_(2) X_(2)^T`` for data laid out (d2, d3, p)."""
    a = x.reshape(x.shape[0], -1)
    return a @ a.T


def gram_mode3(x: np.ndarray) -> np.ndarray:
    """``X_(3) X_(3)^T`` for data laid out (d2, d3, p), summed over identities."""
    g = np.zeros((x.shape[1], x.shape[1]))
    for s in x:
        g += s @ s.T
    return g


def ranks_for_variance(eig: np.ndarray, fraction: float) -> int:
    """Smallest number of components whose compactness reaches ``fraction`` (0..1]."""
    c = np.cumsum(eig) / max(eig.sum(), 1e-300)
    return int(min(np.searchsorted(c, fraction - 1e-12) + 1, len(eig)))


def hosvd(x: np.ndarray, m2: int, m3: int) -> Tucker2:
    """Truncated HOSVD of a (d2, d3, p) tensor (De Lathauwer et al. 2000; thesis eq. 3.15).

    Parameters
    ----------
    x : ndarray, shape (d2, d3, p)
        Centred data.
    m2, m3 : int
        Kept identity and expression components.
    """
    eig2, u2 = _top_eigvecs(gram_mode2(x), m2)
    eig3, u3 = _top_eigvecs(gram_mode3(x), m3)
    core = np.einsum("ia,jb,ijp->abp", u2, u3, x, optimize=True)
    return Tucker2(core, u2, u3, eig2, eig3, 0)


def hooi(x: np.ndarray, m2: int, m3: int, max_iter: int = 50, tol: float = 1e-10,
         init: Tucker2 | None = None) -> Tucker2:
    """Higher-order orthogonal iteration, initialised by HOSVD (thesis section 3.4).

    Alternately sets ``U3`` to the leading eigenvectors of the mode-3 Gram matrix of
    ``X ×2 U2^T`` and ``U2`` to those of the mode-2 Gram matrix of ``X ×3 U3^T``, until the
    relative change of the captured energy ``‖M‖²`` falls below ``tol``. The approximation
    error is never larger than that of HOSVD.
    """
    t = init or hosvd(x, m2, m3)
    u2, u3 = t.u2, t.u3
    prev = float((t.core ** 2).sum())
    it = 0
    for it in range(1, max_iter + 1):
        y2 = mode_dot(x, u2.T, 0)                    # (m2, d3, p)
        _, u3 = _top_eigvecs(gram_mode3(y2), m3)
        y3 = mode_dot(x, u3.T, 1)                    # (d2, m3, p)
        _, u2 = _top_eigvecs(gram_mode2(y3), m2)
        core = np.einsum("ia,ibp->abp", u2, y3, optimize=True)
        energy = float((core ** 2).sum())
        if abs(energy - prev) <= tol * max(energy, 1e-300):
            break
        prev = energy
    return Tucker2(core, u2, u3, t.eig2, t.eig3, it)
