"""Energies of groupwise correspondence optimisation (thesis chapter 6, appendix A.1).

``E = E_C + w_R E_R`` (eq. 6.1) over a registered database of ``d2`` identities × ``d3``
expressions, each shape ``x_ie`` of ``n`` vertices (mm):

:class:`CompactnessEnergy` (eq. 6.2)
    ``E_C = (1/d2) Σ_a ln(λ⁽²⁾_a + δ2) + (1/d3) Σ_a ln(λ⁽³⁾_a + δ3)`` with ``λ⁽ⁿ⁾`` the
    eigenvalues of the mode covariances ``(1/d3) X_(2)X_(2)ᵀ`` and ``(1/d2) X_(3)X_(3)ᵀ`` of the
    shapes centred on their global mean (recomputed with every change). Its gradient with
    respect to one shape is the eigen-perturbation result of appendix A.1.2 (eqs. A.10, A.13,
    A.19–A.20) with the centring differentiated. Both covariances are contractions of the
    shapes' Gram matrix ``G = X Xᵀ`` (N × N, N = d2·d3), kept uncentred (about a fixed reference,
    the initial mean) with the shapes' sum: a
    change of one shape updates one row and column of ``G`` in ``O(N·n)``, and an evaluation of
    ``E_C`` and its gradient for a candidate shape costs ``O(N·n + (d2 + d3)·n)`` plus two
    Cholesky factorisations of the mode covariances (``Σ ln(λ + δ)`` is a log-determinant, and
    the gradient's eigen-weights ``Σ_a e_a e_aᵀ/(λ_a + δ)`` an inverse) — never a
    recomputation over the whole database.

    :meth:`CompactnessEnergy.pca` is the PCA-MDL baseline (Kotcheff & Taylor 1998, Davies et al.
    2002; the thesis's "PCA opt."): the same log-eigenvalue sum on the covariance of all shapes as
    one mode (the author's tool: all shapes as identities of one expression, ``w_exp = 0``).

:class:`BiLaplacianEnergy` (eq. 6.3, appendix A.1.1)
    ``E_R = (1/n) Σ_k ‖U²(v_k)‖²`` with the uniform umbrella operator applied twice; mesh
    boundary vertices and their 1-ring get no term (as the author's tool).

Each energy is a small object whose ``value_and_gradient`` returns ``(float, (n, 3) array)``.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from ..errors import FacespaceError
from ..geometry.mesh import edges
from ..geometry.parameterization import boundary_loops

#: the thesis's δ2 = δ3 (and the author's MODE_2/3_REGULARIZER)
THESIS_DELTA = 0.01


class CompactnessEnergy:
    """``E_C`` (eq. 6.2) of a complete database, with incremental Gram updates.

    Parameters
    ----------
    shapes : ndarray, shape (d2, d3, n, 3)
        Registered shapes, mm (rigidly aligned: the energy sees coordinates).
    delta : (δ2, δ3)
        Regularisers of the logarithms (thesis: 0.01 each).
    weights : (w2, w3)
        Weights of the two modes (1, 1; PCA-MDL: (1, 0) on a ``(d2·d3, 1)`` layout).
    """

    def __init__(self, shapes: np.ndarray, delta: tuple[float, float] = (THESIS_DELTA,
                                                                         THESIS_DELTA),
                 weights: tuple[float, float] = (1.0, 1.0)):
        x = np.asarray(shapes, np.float64)
        if x.ndim != 4 or x.shape[3] != 3 or min(x.shape[:2]) < 1 or not np.isfinite(x).all():
            raise FacespaceError(f"compactness energy needs finite shapes (d2, d3, n, 3), got "
                                 f"{x.shape}")
        if min(delta) <= 0:
            raise FacespaceError("the regularisers δ must be positive")
        self.d2, self.d3, self.n = x.shape[0], x.shape[1], x.shape[2]
        self.delta = (float(delta[0]), float(delta[1]))
        self.weights = (float(weights[0]), float(weights[1]))
        self.x = np.ascontiguousarray(x.reshape(self.d2 * self.d3, -1))      # (N, p), row i·d3+e
        # the Gram matrix of the shapes about a fixed reference (their initial mean): centring
        # does not depend on it, and small entries keep the centred Gram (a difference of
        # uncentred entries) accurate to rounding of the shapes' spread, not of their size
        self.reference = self.x.mean(0)
        self.y = self.x - self.reference                                     # (N, p)
        self.gram = self.y @ self.y.T
        self.total = self.x.sum(0)                                           # Σ_q x_q
        cube = self.x.reshape(self.d2, self.d3, -1)
        self.identity_sums = cube.sum(1)                                     # Σ_l x_il (d2, p)
        self.expression_sums = cube.sum(0)                                   # Σ_m x_mj (d3, p)

    @classmethod
    def pca(cls, shapes: np.ndarray, delta: float = THESIS_DELTA) -> "CompactnessEnergy":
        """The PCA-MDL energy: all ``d2·d3`` shapes as one mode, ``(1/N) Σ ln(λ + δ)`` of the
        covariance ``X̃ X̃ᵀ`` of all shapes (the author's PCA cost with ``d3 = 1``)."""
        x = np.asarray(shapes, np.float64)
        return cls(x.reshape(-1, 1, *x.shape[2:]), (delta, delta), (1.0, 0.0))

    # -- indexing ---------------------------------------------------------------------------
    def index(self, i: int, e: int = 0) -> int:
        """Row of shape ``(i, e)`` (identity, expression); for a PCA energy ``i`` is the flat
        shape index ``i·d3 + e`` of the original layout."""
        return int(i) * self.d3 + int(e)

    @property
    def n_shapes(self) -> int:
        return self.d2 * self.d3

    def shape(self, q: int) -> np.ndarray:
        """Shape ``q`` (n, 3), mm (a copy)."""
        return self.x[q].reshape(-1, 3).copy()

    # -- the energy -------------------------------------------------------------------------
    def _centred_gram(self, gram: np.ndarray) -> np.ndarray:
        nn = self.n_shapes
        r = gram.sum(1) / nn
        return gram - r[:, None] - r[None, :] + r.sum() / nn

    def _modes(self, k: np.ndarray):
        k4 = k.reshape(self.d2, self.d3, self.d2, self.d3)
        c2 = np.einsum("ijkj->ik", k4) / self.d3
        c3 = np.einsum("ijil->jl", k4) / self.d2
        return c2, c3

    def _terms(self, gram: np.ndarray) -> list[tuple[float, np.ndarray]]:
        """Per mode ``(w/d) Σ_a ln(λ_a + δ)`` and ``(w/d) (C + δI)⁻¹`` (= ``Σ_a w_a e_a e_aᵀ``,
        the eigen-perturbation weights of the gradient): a log-determinant and an inverse by
        one Cholesky factorisation (``Σ_a ln(λ_a + δ) = ln det(C + δI)``), which needs no
        eigenvectors — for PCA-MDL's N × N covariance several times faster than an
        eigen-decomposition. Where rounding leaves ``C + δI`` indefinite, the
        eigen-decomposition with the eigenvalues clipped at 0 is used instead."""
        c2, c3 = self._modes(self._centred_gram(gram))
        out = []
        for c, d, delta, w in ((c2, self.d2, self.delta[0], self.weights[0]),
                               (c3, self.d3, self.delta[1], self.weights[1])):
            a = (c + c.T) / 2 + delta * np.eye(len(c))
            factor, info = lapack.dpotrf(a, lower=1)
            if info == 0:
                logdet = 2.0 * float(np.log(np.diag(factor)).sum())
                inv, info = lapack.dpotri(factor, lower=1)
            if info == 0:
                inv = np.tril(inv) + np.tril(inv, -1).T
            else:
                lam, vec = np.linalg.eigh(a - delta * np.eye(len(c)))
                lam = np.maximum(lam, 0.0) + delta
                logdet, inv = float(np.log(lam).sum()), (vec / lam) @ vec.T
            out.append((w / d * logdet, w / d * inv))
        return out

    def value(self) -> float:
        """``E_C`` of the current shapes."""
        t2, t3 = self._terms(self.gram)
        return t2[0] + t3[0]

    def eigenvalues(self) -> tuple[np.ndarray, np.ndarray]:
        """Eigenvalues of the mode-2 and mode-3 covariances (ascending, clipped at 0), mm²."""
        c2, c3 = self._modes(self._centred_gram(self.gram))
        return tuple(np.maximum(np.linalg.eigvalsh((c + c.T) / 2), 0.0) for c in (c2, c3))

    def _candidate(self, q: int, xq: np.ndarray):
        """Gram matrix, centred rows and total with shape ``q`` replaced by ``xq`` (p,)."""
        yq = xq - self.reference
        row = self.y @ yq
        row[q] = yq @ yq
        gram = self.gram.copy()
        gram[q, :] = row
        gram[:, q] = row
        total = self.total - self.x[q] + xq
        return gram, total

    def value_and_gradient(self, q: int, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``E_C`` and ``∂E_C/∂x_q`` (n, 3) with shape ``q`` replaced by ``x`` (n, 3), mm.

        The gradient (appendix A.1.2): ``Σ_a w_a ∂λ_a/∂x_q`` with
        ``∂λ⁽²⁾_a/∂x_ie = (2/d3)[e_a[i] Σ_s e_a[s] x̃_se − (1/N)(Σ_r e_a[r]) Σ_s e_a[s] Σ_l x̃_sl]``
        (eq. A.19) and the mode-3 analogue (eq. A.20), ``w_a = w/(d (λ_a + δ))``.
        """
        xq = np.asarray(x, np.float64).reshape(-1)
        gram, total = self._candidate(q, xq)
        (v2, k2), (v3, k3) = self._terms(gram)
        nn = self.n_shapes
        mean = total / nn
        i, e = divmod(q, self.d3)
        change = xq - self.x[q]
        # Every term is a weighted sum of stored rows (one matrix-vector product each, no
        # (d, p) temporaries): Σ_s c_s x̃_s = Σ_s c_s x_s − (Σ_s c_s) x̄ + c_q (x_q' − x_q).
        xs = self.x.reshape(self.d2, self.d3, -1)
        grad = np.zeros_like(xq)
        c_mean = 0.0                                    # the coefficient of x̄
        c_change = 0.0                                  # the coefficient of x_q' − x_q
        if self.weights[0]:
            m2 = 2.0 / self.d3 * k2                                        # (d2, d2)
            c_mean -= m2[i].sum()
            c_change += m2[i, i]
            # centring: −(1/N) Σ_s (Σ_r m2[r, s]) Σ_l x̃_sl, Σ_l x̃_sl = Σ_l x_sl − d3 x̄
            s2 = m2.sum(0) / nn
            if self.d3 == 1:            # (PCA-MDL) the identity sums are the shapes: one pass
                grad += (m2[i] - s2) @ xs[:, 0]
            else:
                grad += m2[i] @ xs[:, e]                                   # Σ_s m2[i,s] x̃_se
                grad -= s2 @ self.identity_sums
            c_mean += self.d3 * s2.sum()
            c_change -= s2[i]
        if self.weights[1]:
            m3 = 2.0 / self.d2 * k3                                        # (d3, d3)
            grad += m3[e] @ xs[i]                                          # Σ_j m3[e,j] x̃_ij
            c_mean -= m3[e].sum()
            c_change += m3[e, e]
            s3 = m3.sum(0) / nn
            grad -= s3 @ self.expression_sums                              # Σ_m x̃_mj, mode 3
            c_mean += self.d2 * s3.sum()
            c_change -= s3[e]
        grad += c_mean * mean
        grad += c_change * change
        return v2 + v3, grad.reshape(-1, 3)

    def update(self, q: int, x: np.ndarray) -> None:
        """Replace shape ``q`` by ``x`` (n, 3), mm: one row and column of the Gram matrix."""
        xq = np.asarray(x, np.float64).reshape(-1)
        if xq.shape != self.x[q].shape or not np.isfinite(xq).all():
            raise FacespaceError(f"shape {q}: expected finite ({self.n}, 3) vertices")
        self.gram, self.total = self._candidate(q, xq)
        i, e = divmod(q, self.d3)
        self.identity_sums[i] += xq - self.x[q]
        self.expression_sums[e] += xq - self.x[q]
        self.x[q] = xq
        self.y[q] = xq - self.reference


def umbrella_matrix(triangles: np.ndarray, n: int) -> sp.csr_matrix:
    """The uniform umbrella operator ``S`` (n × n): ``(S x)_j = −x_j + (1/|N(j)|) Σ_{k∈N(j)}
    x_k`` (appendix A.1.1, eq. A.2)."""
    e = edges(np.asarray(triangles))
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    a = ((a + a.T) > 0).astype(np.float64).tocsr()
    deg = np.asarray(a.sum(1)).ravel()
    return (sp.diags(1.0 / np.maximum(deg, 1)) @ a - sp.identity(n)).tocsr()


def mean_value_matrix(triangles: np.ndarray, uv: np.ndarray) -> sp.csr_matrix:
    """The umbrella operator with the mean-value weights of the template's parameters.

    ``(S x)_j = −x_j + Σ_k λ_jk x_k`` with Floater's (2003) mean-value coordinates
    ``λ_jk ∝ (tan(θ⁻/2) + tan(θ⁺/2)) / ‖u_k − u_j‖`` of each vertex in its 1-ring in the UV domain
    (``θ±`` the angles at ``j`` of the two triangles beside the edge ``jk``). They reproduce
    linear functions, so ``S u = 0`` at every interior vertex: the template's own sampling is
    the regular one (the uniform operator of eq. A.2 is zero only on a uniformly sampled mesh and
    pulls every other mesh towards one).

    Parameters
    ----------
    triangles : ndarray, shape (t, 3)
    uv : ndarray, shape (n, 2)
        The template's parameters (fold-free).
    """
    f = np.asarray(triangles)
    u = np.asarray(uv, np.float64)
    n = len(u)
    rows, cols, vals = [], [], []
    for c in range(3):
        j, k, l = f[:, c], f[:, (c + 1) % 3], f[:, (c + 2) % 3]
        a, b = u[k] - u[j], u[l] - u[j]
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        cos = np.clip((a * b).sum(1) / np.maximum(la * lb, 1e-300), -1.0, 1.0)
        half = np.tan(np.arccos(cos) / 2)                       # tan(θ/2) at corner j
        rows += [j, j]
        cols += [k, l]
        vals += [half / np.maximum(la, 1e-300), half / np.maximum(lb, 1e-300)]
    w = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n)).tocsr()
    total = np.asarray(w.sum(1)).ravel()
    return (sp.diags(1.0 / np.where(total > 0, total, 1.0)) @ w - sp.identity(n)).tocsr()


class BiLaplacianEnergy:
    """``E_R = (1/n) ‖R S S x‖²`` (eq. 6.3 / A.3) of one shape, mm².

    Parameters
    ----------
    triangles : ndarray, shape (t, 3)
    n_vertices : int
    exclude : array of int, optional
        Vertices without a term; default the mesh boundary and its 1-ring (the author's tool).
    uv : ndarray, shape (n, 2), optional
        The template's parameters: use the mean-value operator of :func:`mean_value_matrix`
        instead of the uniform one (the ``mean-value`` regulariser; without: the thesis's).
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int, exclude: np.ndarray | None = None,
                 uv: np.ndarray | None = None):
        s = umbrella_matrix(triangles, n_vertices) if uv is None else \
            mean_value_matrix(triangles, uv)
        if exclude is None:
            bnd = np.concatenate([lp for lp in boundary_loops(triangles)] or [np.zeros(0, int)])
            near = (abs(s)[bnd].sum(0) > 0).A1 if len(bnd) else np.zeros(n_vertices, bool)
            exclude = np.flatnonzero(near)
        keep = np.ones(n_vertices, bool)
        keep[np.asarray(exclude, int)] = False
        self.n = n_vertices
        self.operator = (s @ s)[keep].tocsr()                   # rows with a term
        self.transpose = self.operator.T.tocsr()                # (SS)ᵀRᵀ, for the gradient
        self.active = int(keep.sum())

    def value_and_gradient(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """``E_R`` and ``∂E_R/∂x = (2/n) (SS)ᵀRᵀR(SS) x`` (eq. A.4), (n, 3)."""
        x = np.asarray(x, np.float64).reshape(self.n, 3)
        u = self.operator @ x
        return float((u * u).sum()) / self.n, 2.0 / self.n * (self.transpose @ u)


__all__ = ["THESIS_DELTA", "BiLaplacianEnergy", "CompactnessEnergy", "mean_value_matrix",
           "umbrella_matrix"]
