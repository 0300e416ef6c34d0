"""The linear (PCA) face model, thesis eq. 3.3: ``f = x̄ + U w``."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.template import Template
from ..errors import FacespaceError
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from ..tensor.tucker import ranks_for_variance

FORMAT = "facespace-pca-model"
VERSION = 1


def pca_basis(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axes and eigenvalues of centred rows ``x`` (d, p), via the smaller Gram matrix.

    Returns ``(components (r, p) orthonormal rows, eigenvalues (r,))`` of the covariance
    ``D = xᵀx / d`` (eq. 3.2), non-increasing, ``r = min(d, p)``.
    """
    d, p = x.shape
    if d <= p:
        w, v = np.linalg.eigh(x @ x.T)
        order = np.argsort(w)[::-1]
        w, v = np.maximum(w[order], 0.0), v[:, order]
        s = np.sqrt(w)
        comp = np.zeros((d, p))
        ok = s > s.max(initial=0.0) * 1e-10
        comp[ok] = (v[:, ok] / s[ok]).T @ x
    else:
        _, s, comp = np.linalg.svd(x, full_matrices=False)
        w = s ** 2
    return comp, w / d


@dataclass(frozen=True, eq=False)
class PCAModel:
    """Linear statistical face model (thesis eq. 3.3), shapes in mm.

    Attributes
    ----------
    mean : ndarray, shape (n, 3)
    components : ndarray, shape (m, 3n)
        Orthonormal principal axes ``u_a`` as rows.
    eigenvalues : ndarray, shape (r,)
        All eigenvalues of the data covariance (mm²), for compactness; the first ``m`` are the
        variances of the kept components.
    template : Template
    n_samples : int
        Training shapes ``d``.
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray
    template: Template
    n_samples: int

    def __post_init__(self):
        for k in ("mean", "components", "eigenvalues"):
            a = np.array(getattr(self, k), float)
            a.setflags(write=False)
            object.__setattr__(self, k, a)
        object.__setattr__(self, "mean", self.mean.reshape(-1, 3))
        if self.components.shape[1] != self.mean.size:
            raise FacespaceError("inconsistent PCA model arrays")

    @classmethod
    def from_shapes(cls, shapes: np.ndarray, template: Template, n_components: int | None = None,
                    variance: float | None = None) -> "PCAModel":
        """Learn from registered shapes (d, n, 3); keep ``n_components`` or a ``variance``
        fraction (default: all components with non-zero variance)."""
        x = np.asarray(shapes, float).reshape(len(shapes), -1)
        if len(x) < 2:
            raise FacespaceError("a PCA model needs at least two shapes")
        mean = x.mean(0)
        comp, eig = pca_basis(x - mean)
        rank = int((eig > eig[0] * 1e-12).sum()) if eig[0] > 0 else 1
        if n_components is None:
            n_components = ranks_for_variance(eig[:rank], variance) if variance else rank
        if not 1 <= n_components <= len(eig):
            raise FacespaceError(f"components must be between 1 and {len(eig)}")
        return cls(mean, comp[:n_components], eig, template, len(x))

    @property
    def n_components(self) -> int:
        return len(self.components)

    @property
    def std(self) -> np.ndarray:
        """Standard deviation of each kept component (mm), (m,)."""
        return np.sqrt(self.eigenvalues[: self.n_components])

    def compactness(self) -> np.ndarray:
        """Cumulative explained variance ``C(m)`` for m = 1..rank."""
        e = self.eigenvalues[self.eigenvalues > self.eigenvalues[0] * 1e-12]
        return np.cumsum(e) / e.sum()

    def reconstruct(self, w: np.ndarray) -> np.ndarray:
        """Face(s) ``x̄ + U w`` for ``w`` (m,) or (k, m): (n, 3) or (k, n, 3)."""
        w = np.asarray(w, float)
        out = self.mean.reshape(-1) + w @ self.components[: w.shape[-1]]
        return out.reshape(w.shape[:-1] + (-1, 3))

    def project(self, shape: np.ndarray) -> np.ndarray:
        """Coefficients of registered shape(s) (n, 3) or (k, n, 3): ``Uᵀ(x − x̄)``."""
        s = np.asarray(shape, float)
        flat = s.reshape(s.shape[:-2] + (-1,)) - self.mean.reshape(-1)
        return flat @ self.components.T

    def sample(self, count: int, rng: np.random.Generator | int | None = None) -> np.ndarray:
        """Gaussian coefficient samples ``w ~ N(0, diag(λ))``, (count, m)."""
        rng = np.random.default_rng(rng)
        return rng.standard_normal((count, self.n_components)) * self.std

    def save(self, path: str | os.PathLike) -> Path:
        return save_npz(path, format=np.array(FORMAT), version=np.array(VERSION),
                        mean=self.mean.reshape(-1), components=self.components,
                        eigenvalues=self.eigenvalues, n_samples=np.array(self.n_samples),
                        **self.template.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PCAModel":
        return load_value(path, FORMAT, VERSION, lambda a: cls(
            a["mean"], a["components"], a["eigenvalues"], Template.from_arrays(a),
            int(a["n_samples"])))
