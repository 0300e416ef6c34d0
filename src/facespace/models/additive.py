"""The additive face model: PCA of identity plus PCA of expression offsets.

``f(w_id, w_ex) = x̄ + U_id w_id + U_ex w_ex`` (shapes in mm): the identity basis ``U_id`` is the
PCA of the training people's neutral faces, the expression basis ``U_ex`` the PCA of the
expression offsets ``x[i, e] − x[i, neutral]`` (each shape minus the same person's neutral face).
An expression is the same displacement for every person, so the model has no identity ×
expression interaction; it is the linear baseline against which the multilinear model (thesis
eq. 3.16) earns its interaction term (issue #11 §3). Both parts are linear, so the face is
linear in all coefficients together and projection is a linear least-squares problem.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..data.template import Template
from ..errors import FacespaceError
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from ..tensor.tucker import ranks_for_variance
from .multilinear import MultilinearModel, orthonormal_columns
from .projection import reduced_solutions
from .quality import compactness

FORMAT = "facespace-additive-model"
VERSION = 1


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def leading_pca(x: np.ndarray, count: int | Callable[[np.ndarray], int]
                ) -> tuple[np.ndarray, np.ndarray]:
    """The leading principal axes of centred rows ``x`` (d, p) and all eigenvalues.

    Like :func:`facespace.models.pca.pca_basis` (the eigen-decomposition of the smaller Gram
    matrix), but only the axes that are kept are formed (d can be thousands of expression
    offsets). ``count`` is their number, or a function of the eigenvalues that returns it.
    Returns ``(axes (k, p) orthonormal rows, eigenvalues (min(d, p),))`` of the covariance
    ``xᵀx / d`` (mm²), non-increasing; axes of zero variance are zero rows.
    """
    d, p = x.shape
    if d <= p:
        w, v = np.linalg.eigh(x @ x.T)
        order = np.argsort(w)[::-1]
        w = np.maximum(w[order], 0.0)
        k = count(w / d) if callable(count) else count
        v = v[:, order[:k]]
        s = np.sqrt(w[:k])
        ok = s > s.max(initial=0.0) * 1e-10
        axes = np.zeros((k, p))
        axes[ok] = (v[:, ok] / s[ok]).T @ x
    else:
        _, s, vt = np.linalg.svd(x, full_matrices=False)
        w = s ** 2
        k = count(w / d) if callable(count) else count
        axes = vt[:k]
    return axes, w / d


def _counter(name: str, requested: int | None, fraction: float | None, default: int,
             limit: int) -> Callable[[np.ndarray], int]:
    """The component count as a function of the eigenvalues: ``requested``, else enough for
    ``fraction`` of the variance, else ``default``; it must lie in 1..limit."""
    def count(eig: np.ndarray) -> int:
        k = requested
        if k is None:
            k = ranks_for_variance(eig[:limit], fraction) if fraction is not None else default
        if not 1 <= k <= limit:
            raise FacespaceError(f"{name} components must be between 1 and {limit}, got {k}")
        return int(k)
    return count


@dataclass(frozen=True, eq=False)
class AdditiveModel:
    """``f(w_id, w_ex) = x̄ + U_id w_id + U_ex w_ex``, shapes in mm.

    Build with :meth:`from_database`; immutable; :meth:`save` / :meth:`load` one ``.npz``
    (plain arrays, no pickle).

    Attributes
    ----------
    mean : ndarray, shape (n, 3)
        Mean of all training shapes ``x̄`` (mean neutral face plus mean expression offset).
    identity_basis : ndarray, shape (m_id, 3n)
        ``U_id``: orthonormal principal axes (rows) of the training neutral faces.
    expression_basis : ndarray, shape (m_ex, 3n)
        ``U_ex``: orthonormal principal axes (rows) of the expression offsets
        ``x[i, e] − x[i, neutral]`` of all shapes (the neutral's zero offsets included).
    identity_eigenvalues : ndarray, shape (d2,)
        All eigenvalues of the covariance of the neutral faces (mm²); the first ``m_id`` are
        the variances of the identity coefficients.
    expression_eigenvalues : ndarray, shape (r,)
        All eigenvalues of the covariance of the expression offsets (mm², ``r = min(d2·d3,
        3n)``).
    identity_coefficients : ndarray, shape (d2, m_id)
        The training people's identity coefficients (their neutral faces).
    expression_coefficients : ndarray, shape (d3, m_ex)
        Per training expression, the mean over people of its offset's coefficients.
    neutral_expression : ndarray, shape (m_ex,)
        Expression coefficients of the zero offset (the neutral face).
    template : Template
    expression_labels, identity_ids : tuple of str
        Training labels of the rows of ``expression_coefficients`` and
        ``identity_coefficients``.
    """

    mean: np.ndarray
    identity_basis: np.ndarray
    expression_basis: np.ndarray
    identity_eigenvalues: np.ndarray
    expression_eigenvalues: np.ndarray
    identity_coefficients: np.ndarray
    expression_coefficients: np.ndarray
    neutral_expression: np.ndarray
    template: Template
    expression_labels: tuple[str, ...] = ()
    identity_ids: tuple[str, ...] = ()

    def __post_init__(self):
        s = object.__setattr__
        for k in ("mean", "identity_basis", "expression_basis", "identity_eigenvalues",
                  "expression_eigenvalues", "identity_coefficients", "expression_coefficients",
                  "neutral_expression"):
            s(self, k, _ro(getattr(self, k)))
        s(self, "mean", self.mean.reshape(-1, 3))
        s(self, "expression_labels", tuple(map(str, self.expression_labels)))
        s(self, "identity_ids", tuple(map(str, self.identity_ids)))
        p = self.mean.size
        ui, ue = self.identity_basis, self.expression_basis
        if ui.ndim != 2 or ue.ndim != 2 or ui.shape[1] != p or ue.shape[1] != p \
                or self.identity_coefficients.shape[1:] != (len(ui),) \
                or self.expression_coefficients.shape[1:] != (len(ue),) \
                or self.neutral_expression.shape != (len(ue),) \
                or len(self.identity_eigenvalues) < len(ui) \
                or len(self.expression_eigenvalues) < len(ue):
            raise FacespaceError("inconsistent additive model arrays")
        if len(self.mean) != self.template.n_vertices:
            raise FacespaceError("model and template vertex counts differ")

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_database(cls, db: FaceDatabase, identity_components: int | None = None,
                      expression_components: int | None = None, *,
                      identity_variance: float | None = None,
                      expression_variance: float | None = None) -> AdditiveModel:
        """Learn the model from a complete registered database with a neutral expression.

        Parameters
        ----------
        db : FaceDatabase
            ``d2`` identities × ``d3`` expressions (one of them ``neutral``), all present, mm.
        identity_components : int, optional
            ``m_id`` (1..d2 − 1; the neutral faces are centred). Default: enough for
            ``identity_variance``, else d2 − 1.
        expression_components : int, optional
            ``m_ex`` (1..d2·(d3 − 1)). Default: enough for ``expression_variance``, else
            d3 − 1 (one direction per non-neutral expression column).
        identity_variance, expression_variance : float, optional
            Keep this fraction (0..1] of each part's variance instead of a count.

        Returns
        -------
        AdditiveModel

        Examples
        --------
        >>> import facespace as fs
        >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
        >>> m = fs.AdditiveModel.from_database(db, 3, 6)
        >>> (m.n_identity_components, m.n_expression_components)
        (3, 6)
        """
        ni = db.neutral_index
        if ni is None:
            raise FacespaceError("an additive model needs a neutral expression in the database")
        x = db.data_tensor()                                  # (d2, d3, 3n), a new array
        d2, d3, p = x.shape
        if d2 < 2 or d3 < 2:
            raise FacespaceError("an additive model needs at least two identities and two "
                                 "expressions")
        neutral = x[:, ni].copy()
        mean_n = neutral.mean(0)
        neutral -= mean_n
        u_id, eig_id = leading_pca(neutral, _counter("identity", identity_components,
                                                     identity_variance, d2 - 1, d2 - 1))
        c_id = neutral @ u_id.T
        del neutral
        x -= x[:, ni:ni + 1]                                  # expression offsets, in place
        mean_d = x.mean((0, 1))
        x -= mean_d
        limit = min(d2 * (d3 - 1), p)
        flat = x.reshape(-1, p)
        u_ex, eig_ex = leading_pca(flat, _counter("expression", expression_components,
                                                  expression_variance, min(d3 - 1, limit),
                                                  limit))
        c_ex = (flat @ u_ex.T).reshape(d2, d3, -1).mean(0)
        return cls((mean_n + mean_d).reshape(-1, 3), u_id, u_ex, eig_id, eig_ex, c_id, c_ex,
                   c_ex[ni], db.template, db.expression_labels, db.identity_ids)

    # -- properties --------------------------------------------------------------------------
    @property
    def n_identity_components(self) -> int:
        return len(self.identity_basis)

    @property
    def n_expression_components(self) -> int:
        return len(self.expression_basis)

    @property
    def n_components(self) -> int:
        """Coefficients per face, ``m_id + m_ex``."""
        return self.n_identity_components + self.n_expression_components

    @property
    def training_shape(self) -> tuple[int, int]:
        """(d2, d3): identities and expressions of the training data."""
        return (len(self.identity_coefficients), len(self.expression_coefficients))

    @property
    def identity_mean(self) -> np.ndarray:
        """Mean identity coefficients (zero: the neutral faces are centred), (m_id,)."""
        return np.zeros(self.n_identity_components)

    @property
    def expression_mean(self) -> np.ndarray:
        """Mean expression coefficients (zero: the offsets are centred), (m_ex,)."""
        return np.zeros(self.n_expression_components)

    @property
    def identity_std(self) -> np.ndarray:
        """Standard deviation of each identity coefficient over the training people (mm)."""
        return np.sqrt(self.identity_eigenvalues[: self.n_identity_components])

    @property
    def expression_std(self) -> np.ndarray:
        """Standard deviation of each expression coefficient over all training offsets (mm)."""
        return np.sqrt(self.expression_eigenvalues[: self.n_expression_components])

    def compactness(self) -> tuple[list[float], list[float]]:
        """Cumulative explained variance of each part, ``C(k)`` for k = 1..len (thesis §3.2):
        ``(identity, expression)``, each ending at 1."""
        return compactness(self.identity_eigenvalues), compactness(self.expression_eigenvalues)

    @cached_property
    def basis(self) -> np.ndarray:
        """``[U_id; U_ex]`` (m_id + m_ex, 3n): all components as rows (read-only)."""
        b = np.vstack([self.identity_basis, self.expression_basis])
        b.setflags(write=False)
        return b

    @cached_property
    def projection_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, R)`` with ``Q`` (3n, K) orthonormal and ``[U_id; U_ex]ᵀ = Q R`` (K = m_id +
        m_ex; the two bases are not orthogonal to each other). Derived on first use."""
        return orthonormal_columns(self.basis.T)

    # -- evaluation --------------------------------------------------------------------------
    def reconstruct(self, w_id: np.ndarray | None = None, w_ex: np.ndarray | None = None
                    ) -> np.ndarray:
        """Face(s) for coefficients; defaults are the mean (zero) coefficients.

        ``w_id`` (m_id,) or (k, m_id) and ``w_ex`` (m_ex,) or (k, m_ex) give (n, 3) or
        (k, n, 3) mm.
        """
        w_id = self.identity_mean if w_id is None else np.asarray(w_id, float)
        w_ex = self.expression_mean if w_ex is None else np.asarray(w_ex, float)
        single = w_id.ndim == 1 and w_ex.ndim == 1
        w_id, w_ex = np.atleast_2d(w_id), np.atleast_2d(w_ex)
        if w_id.shape[1] != self.n_identity_components \
                or w_ex.shape[1] != self.n_expression_components:
            raise FacespaceError(f"coefficients must have {self.n_identity_components} identity "
                                 f"and {self.n_expression_components} expression entries")
        out = (self.mean.reshape(1, -1) + w_id @ self.identity_basis
               + w_ex @ self.expression_basis).reshape(-1, len(self.mean), 3)
        return out[0] if single else out

    def project(self, shape: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares coefficients of registered shape(s) (n, 3) or (k, n, 3).

        Minimises ``‖x̄ + U_id w_id + U_ex w_ex − x‖²`` jointly over both parts (one linear
        solve in the span of the model, :attr:`projection_basis`). Returns ``(w_id, w_ex)``,
        (m_id,) and (m_ex,) or (k, m_id) and (k, m_ex).
        """
        s = np.asarray(shape, float)
        if s.shape[-2:] != self.mean.shape:
            raise FacespaceError(f"shape must be (n, 3) or (k, n, 3) with n = "
                                 f"{len(self.mean)}, got {s.shape}")
        flat = s.reshape(-1, self.mean.size) - self.mean.reshape(-1)
        q, r = self.projection_basis
        c = reduced_solutions(r, flat @ q)
        if s.ndim == 2:
            c = c[0]
        m = self.n_identity_components
        return c[..., :m], c[..., m:]

    def sample(self, count: int, rng: np.random.Generator | int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian coefficient samples ``w ~ N(0, diag(λ))`` per part: (count, m_id),
        (count, m_ex); :meth:`reconstruct` them."""
        rng = np.random.default_rng(rng)
        return (rng.standard_normal((count, self.n_identity_components)) * self.identity_std,
                rng.standard_normal((count, self.n_expression_components)) * self.expression_std)

    # -- fitting -----------------------------------------------------------------------------
    @cached_property
    def linear_form(self) -> PinnedLinearModel:
        """This model as a multilinear model that the multilinear fit runs unchanged.

        ``f = x̄ + B v`` is written as ``x̄ + M ×2 v ×3 [1]`` with ``M`` (K, 1, 3n), K = m_id +
        m_ex, the one expression coefficient pinned at 1 by the box. The components are scaled
        so that the training spread of ``v`` is ``1/√d2`` per component, as the columns of a
        multilinear model's factor matrix: ``v_j = w_j / (σ_j √d2)``. The multilinear fit's box
        ``±c/√d2`` is then ``|w_j| ≤ c σ_j`` (``c2`` for identity, ``c3`` for expression
        components) and its Gaussian prior ``p·d2·v_j²`` is the Mahalanobis prior ``p (w_j /
        σ_j)²`` with ``p = prior_identity`` for all components. Since ``v ⊗ [1] = v``, each of
        its iterations solves a linear least-squares problem inside the box.
        :meth:`coefficients_of` maps ``v`` back to ``(w_id, w_ex)``.
        """
        d2 = self.training_shape[0]
        scale = self._linear_scale
        comp = self.basis * scale[:, None]                    # (K, 3n)
        n = len(self.mean)
        vertex = np.ascontiguousarray(comp.T.reshape(n, 3, len(comp), 1))
        ident = np.hstack([self.identity_coefficients,
                           np.zeros((d2, self.n_expression_components))]) \
            / np.where(scale > 0, scale, 1.0)
        k = self.n_components
        return PinnedLinearModel(
            self.mean, None, ident, np.ones((1, 1)), np.zeros(k), np.ones(1), np.ones(1),
            np.full(k, 1.0 / d2), np.ones(1), "additive", self.template, ("constant",),
            self.identity_ids,
            vertex_tensor=vertex, n_identity=self.n_identity_components)

    @property
    def _linear_scale(self) -> np.ndarray:
        """``σ_j √d2`` per component of :attr:`linear_form`, (K,) mm."""
        return np.concatenate([self.identity_std, self.expression_std]) \
            * np.sqrt(self.training_shape[0])

    def coefficients_of(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(w_id, w_ex)`` of the coefficients ``v`` (K,) of :attr:`linear_form`."""
        w = np.asarray(v, float) * self._linear_scale
        return w[: self.n_identity_components], w[self.n_identity_components:]

    # -- files -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write one versioned ``.npz`` (plain arrays, no pickle), atomically."""
        return save_npz(path, format=np.array(FORMAT), version=np.array(VERSION),
                        mean=self.mean.reshape(-1), identity_basis=self.identity_basis,
                        expression_basis=self.expression_basis,
                        identity_eigenvalues=self.identity_eigenvalues,
                        expression_eigenvalues=self.expression_eigenvalues,
                        identity_coefficients=self.identity_coefficients,
                        expression_coefficients=self.expression_coefficients,
                        neutral_expression=self.neutral_expression,
                        expression_labels=np.array(self.expression_labels),
                        identity_ids=np.array(self.identity_ids), **self.template.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> AdditiveModel:
        """Read a file written by :meth:`save`."""
        return load_value(path, FORMAT, VERSION, lambda a: cls(
            a["mean"], a["identity_basis"], a["expression_basis"], a["identity_eigenvalues"],
            a["expression_eigenvalues"], a["identity_coefficients"],
            a["expression_coefficients"], a["neutral_expression"], Template.from_arrays(a),
            tuple(a["expression_labels"]), tuple(a["identity_ids"])))


@dataclass(frozen=True, eq=False)
class PinnedLinearModel(MultilinearModel):
    """A linear model ``x̄ + B v`` as a multilinear model with one expression component pinned
    at 1 (see :attr:`AdditiveModel.linear_form`); only the fit uses it.

    Attributes
    ----------
    n_identity : int
        The first ``n_identity`` of the ``K`` components are identity components (box
        ``c2``), the rest expression components (box ``c3``).
    """

    n_identity: int = 0

    def box_bounds(self, c2: float = 1.0, c3: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """``±c/√d2`` per component (``c2`` for the identity, ``c3`` for the expression
        components, i.e. ``|w_j| ≤ c σ_j``) and the pinned constant ``[1, 1]``, stacked
        ``(lower, upper)`` for ``(v, [1])``."""
        k = self.n_identity_components
        half = np.r_[np.full(self.n_identity, c2), np.full(k - self.n_identity, c3)] \
            / np.sqrt(self.training_shape[0])
        return np.r_[-half, 1.0], np.r_[half, 1.0]


__all__ = ["AdditiveModel", "PinnedLinearModel", "leading_pca"]
