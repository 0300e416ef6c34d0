"""The multilinear (Tucker2) face model of identity and expression (thesis eqs. 3.15-3.16)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..data.database import FaceDatabase
from ..data.template import Template
from ..errors import FacespaceError
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from ..tensor.tucker import Tucker2, hooi, hosvd, ranks_for_variance

FORMAT = "facespace-multilinear-model"
VERSION = 2      # 2: the tensor stored vertex-major, with its Gram matrix (1: (m2, m3, 3n))


def _ro(a, dtype=np.float64):
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


def _ro_shared(a):
    """``a`` as a read-only C-contiguous float64 array; shared (no copy) when it already is
    one, e.g. a model's own array passed on by ``dataclasses.replace`` or a loaded array."""
    a = np.asarray(a)
    if a.dtype == np.float64 and a.flags.c_contiguous and not a.flags.writeable:
        return a
    return _ro(np.ascontiguousarray(a, np.float64))


def _is_tensor_view(tensor, vertex_tensor) -> bool:
    """Whether ``tensor`` is exactly the (m2, m3, 3n) view of ``vertex_tensor`` (n, 3, m2, m3)
    that :class:`MultilinearModel` exposes as ``tensor``."""
    t, vt = np.asarray(tensor), np.asarray(vertex_tensor)
    if vt.ndim != 4 or t.ndim != 3 or not vt.flags.c_contiguous:
        return False
    n, _, m2, m3 = vt.shape
    view = vt.reshape(3 * n, m2, m3).transpose(1, 2, 0)
    return (t.shape == view.shape and t.strides == view.strides and t.dtype == view.dtype
            and t.__array_interface__["data"][0] == view.__array_interface__["data"][0])


@dataclass(frozen=True, eq=False)
class MultilinearModel:
    """``f(w2, w3) = x̄ + M ×2 w2ᵀ ×3 w3ᵀ`` (thesis eq. 3.16), shapes in mm.

    Build with :meth:`from_database`; immutable; :meth:`save` / :meth:`load` one ``.npz``.

    Attributes
    ----------
    mean : ndarray, shape (n, 3)
        Mean of all training faces ``x̄``.
    tensor : ndarray, shape (m2, m3, 3n)
        The multilinear model ``M`` (core tensor times the identity in mode 1), mm: a read-only
        view of :attr:`vertex_tensor` (not contiguous). Construct with either this or
        ``vertex_tensor``.
    identity_coefficients : ndarray, shape (d2, m2)
        Rows of ``U2``: the training identities in identity space.
    expression_coefficients : ndarray, shape (d3, m3)
        Rows of ``U3``: the training expressions in expression space.
    identity_mean, expression_mean : ndarray, shapes (m2,), (m3,)
        ``w̄2``, ``w̄3``: row means of ``U2``, ``U3`` (thesis section 4.2.1).
    neutral_expression : ndarray, shape (m3,)
        Row of ``U3`` of the neutral expression (``w̄3`` if the data has none).
    identity_eigenvalues, expression_eigenvalues : ndarray, shapes (d2,), (d3,)
        All eigenvalues of ``X_(2)X_(2)ᵀ/d3`` and ``X_(3)X_(3)ᵀ/d2`` (compactness).
    method : str
        ``hosvd`` or ``hooi``.
    template : Template
    expression_labels, identity_ids : tuple of str
        Training labels of the rows of ``U3`` and ``U2``.
    vertex_tensor : ndarray, shape (n, 3, m2, m3)
        ``M`` vertex-major, C-contiguous, mm: the rows of any vertex subset are one contiguous
        gather, and ``vertex_tensor.reshape(3n, m2·m3)`` is ``M_(1)ᵀ`` with column
        ``a·m3 + b`` for ``w2[a]·w3[b]``. Stored in the model file (version 2); computed from
        ``tensor`` when not given.
    gram : ndarray, shape (m2·m3, m2·m3)
        ``M_(1) M_(1)ᵀ`` over all vertices, mm² (the point-to-point part of the fit's quadratic
        forms). Stored in the model file; computed when not given.
    training_size : (d2, d3), optional
        The training data's size when the coefficient rows are unknown (a model imported from
        the author's ``.rmm``, which stores only their means): the coefficient arrays are then
        empty, (0, m2) and (0, m3), and the spread of the coefficients follows from the
        orthonormal columns of HOSVD factors (see :attr:`identity_std`).
    """

    mean: np.ndarray
    tensor: np.ndarray | None
    identity_coefficients: np.ndarray
    expression_coefficients: np.ndarray
    identity_mean: np.ndarray
    expression_mean: np.ndarray
    neutral_expression: np.ndarray
    identity_eigenvalues: np.ndarray
    expression_eigenvalues: np.ndarray
    method: str
    template: Template
    expression_labels: tuple[str, ...] = ()
    identity_ids: tuple[str, ...] = ()
    vertex_tensor: np.ndarray | None = field(default=None, repr=False)
    gram: np.ndarray | None = field(default=None, repr=False)
    training_size: tuple[int, int] | None = None

    def __post_init__(self):
        s = object.__setattr__
        for k in ("mean", "identity_coefficients", "expression_coefficients",
                  "identity_mean", "expression_mean", "neutral_expression",
                  "identity_eigenvalues", "expression_eigenvalues"):
            s(self, k, _ro(getattr(self, k)))
        s(self, "mean", self.mean.reshape(-1, 3))
        s(self, "expression_labels", tuple(map(str, self.expression_labels)))
        s(self, "identity_ids", tuple(map(str, self.identity_ids)))
        vt, gram = self.vertex_tensor, self.gram
        # a given vertex-major tensor (and its Gram matrix) is used unless ``tensor`` is another
        # array than its view (e.g. dataclasses.replace(model, tensor=...)): then both are
        # derived again
        if vt is None or (self.tensor is not None and not _is_tensor_view(self.tensor, vt)):
            if self.tensor is None:
                raise FacespaceError("a multilinear model needs its tensor")
            t = np.asarray(self.tensor, np.float64)
            if t.ndim != 3 or t.shape[2] % 3:
                raise FacespaceError("inconsistent multilinear model arrays")
            vt = np.moveaxis(t, 2, 0).reshape(t.shape[2] // 3, 3, t.shape[0], t.shape[1])
            gram = None
        vt = _ro_shared(vt)
        if vt.ndim != 4 or vt.shape[1] != 3:
            raise FacespaceError("inconsistent multilinear model arrays")
        n, _, m2, m3 = vt.shape
        flat = vt.reshape(3 * n, m2 * m3)
        gram = _ro_shared(flat.T @ flat if gram is None else gram)
        s(self, "vertex_tensor", vt)
        s(self, "gram", gram)
        s(self, "tensor", flat.reshape(3 * n, m2, m3).transpose(1, 2, 0))
        if n != len(self.mean) or self.identity_coefficients.shape[1] != m2 \
                or self.expression_coefficients.shape[1] != m3 or gram.shape != (m2 * m3,) * 2:
            raise FacespaceError("inconsistent multilinear model arrays")
        if len(self.mean) != self.template.n_vertices:
            raise FacespaceError("model and template vertex counts differ")
        rows = (len(self.identity_coefficients), len(self.expression_coefficients))
        if self.training_size is None:
            if min(rows) < 1:
                raise FacespaceError("a multilinear model without training coefficients needs "
                                     "its training size")
        else:
            size = tuple(int(x) for x in self.training_size)
            if len(size) != 2 or min(size) < 1 or (max(rows) and rows != size) \
                    or m2 > size[0] or m3 > size[1]:
                raise FacespaceError("inconsistent multilinear model arrays (training size)")
            s(self, "training_size", size)

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_database(cls, db: FaceDatabase, identity_components: int | None = None,
                      expression_components: int | None = None, *,
                      identity_variance: float | None = None,
                      expression_variance: float | None = None,
                      method: str = "hosvd", max_iter: int = 50,
                      tol: float = 1e-10) -> "MultilinearModel":
        """Learn the model from a complete registered database.

        Parameters
        ----------
        db : FaceDatabase
            ``d2`` identities × ``d3`` expressions, all present.
        identity_components, expression_components : int, optional
            ``m2``, ``m3``. Default: as many as needed for the kept variance, else the full
            rank (``d2``, ``d3``).
        identity_variance, expression_variance : float, optional
            Truncate by kept variance (compactness, 0..1] instead of by count.
        method : {'hosvd', 'hooi'}
            Tucker2 algorithm (HOOI starts from HOSVD).
        """
        x = db.data_tensor()  # (d2, d3, 3n)
        d2, d3 = x.shape[:2]
        mean = x.mean(axis=(0, 1))
        x = x - mean
        return cls._from_centred(x, mean, db.template, identity_components,
                                 expression_components, identity_variance, expression_variance,
                                 method, max_iter, tol, db.neutral_index, db.expression_labels,
                                 db.identity_ids)

    @classmethod
    def _from_centred(cls, x, mean, template, m2, m3, v2, v3, method, max_iter, tol,
                      neutral_index, labels, ids):
        d2, d3 = x.shape[:2]
        if method not in ("hosvd", "hooi"):
            raise FacespaceError(f"unknown decomposition method {method!r} (hosvd or hooi)")
        if v2 is not None or v3 is not None or m2 is None or m3 is None:
            full = hosvd(x, d2, d3)
            if m2 is None:
                m2 = ranks_for_variance(full.eig2, v2) if v2 is not None else d2
            if m3 is None:
                m3 = ranks_for_variance(full.eig3, v3) if v3 is not None else d3
        for name, m, d in (("identity", m2, d2), ("expression", m3, d3)):
            if not 1 <= m <= d:
                raise FacespaceError(f"{name} components must be between 1 and {d}, got {m}")
        t: Tucker2 = hosvd(x, m2, m3)
        if method == "hooi":
            t = hooi(x, m2, m3, max_iter=max_iter, tol=tol, init=t)
        w2m = t.u2.mean(0)
        w3m = t.u3.mean(0)
        neutral = t.u3[neutral_index] if neutral_index is not None else w3m
        return cls(mean.reshape(-1, 3), t.core, t.u2, t.u3, w2m, w3m, neutral, t.eig2 / d3,
                   t.eig3 / d2, method, template, labels, ids)

    # -- properties --------------------------------------------------------------------------
    @property
    def n_identity_components(self) -> int:
        return self.tensor.shape[0]

    @property
    def n_expression_components(self) -> int:
        return self.tensor.shape[1]

    @property
    def training_shape(self) -> tuple[int, int]:
        """(d2, d3): identities and expressions of the training data."""
        if self.training_size is not None:
            return self.training_size
        return (len(self.identity_coefficients), len(self.expression_coefficients))

    @property
    def has_training_coefficients(self) -> bool:
        """Whether the rows of ``U2`` and ``U3`` are known (not for ``.rmm`` imports)."""
        return len(self.identity_coefficients) > 0

    @staticmethod
    def _std(rows: np.ndarray, mean: np.ndarray, d: int) -> np.ndarray:
        if len(rows):
            return rows.std(0)
        # HOSVD/HOOI factors have orthonormal columns: mean of squares 1/d per column
        return np.sqrt(np.maximum(1.0 / d - mean ** 2, 0.0))

    @property
    def identity_std(self) -> np.ndarray:
        """Standard deviation of the training identity coefficients per component, (m2,)
        (without the rows: ``sqrt(1/d2 − w̄2²)``, exact for orthonormal factor columns)."""
        return self._std(self.identity_coefficients, self.identity_mean, self.training_shape[0])

    @property
    def expression_std(self) -> np.ndarray:
        """Standard deviation of the training expression coefficients per component, (m3,)
        (without the rows: ``sqrt(1/d3 − w̄3²)``)."""
        return self._std(self.expression_coefficients, self.expression_mean,
                         self.training_shape[1])

    @property
    def _flat(self) -> np.ndarray:
        """``M_(1)``, (m2·m3, 3n): a transposed view of the vertex-major tensor (no copy)."""
        n = len(self.mean)
        return self.vertex_tensor.reshape(3 * n, -1).T

    # -- evaluation --------------------------------------------------------------------------
    def reconstruct(self, w2: np.ndarray | None = None, w3: np.ndarray | None = None
                    ) -> np.ndarray:
        """Face(s) for coefficients (eq. 3.16); defaults are the mean coefficients.

        ``w2`` (m2,) or (k, m2) and ``w3`` (m3,) or (k, m3) give (n, 3) or (k, n, 3) mm.
        """
        w2 = self.identity_mean if w2 is None else np.asarray(w2, float)
        w3 = self.expression_mean if w3 is None else np.asarray(w3, float)
        single = w2.ndim == 1 and w3.ndim == 1
        w2, w3 = np.atleast_2d(w2), np.atleast_2d(w3)
        n = max(len(w2), len(w3))
        k = (np.broadcast_to(w2, (n, w2.shape[1]))[:, :, None]
             * np.broadcast_to(w3, (n, w3.shape[1]))[:, None, :]).reshape(n, -1)
        out = self.mean.reshape(1, -1) + k @ self._flat
        out = out.reshape(len(out), -1, 3)
        return out[0] if single else out

    def jacobians(self, w2: np.ndarray, w3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Derivatives of the flattened face: ``∂f/∂w2 = M ×3 w3`` (3n, m2) and
        ``∂f/∂w3 = M ×2 w2`` (3n, m3)."""
        vt = self.vertex_tensor.reshape(3 * len(self.mean), self.n_identity_components, -1)
        return vt @ np.asarray(w3, float), np.asarray(w2, float) @ vt

    def project(self, shape: np.ndarray, iterations: int = 100, tol: float = 1e-12
                ) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares coefficients of a registered shape (n, 3) by alternating least squares.

        Each half-step is linear: ``w2`` given ``w3`` and ``w3`` given ``w2``. The problem is
        reduced once to the ``m2·m3``-dimensional span of ``M`` (QR), so iterations are cheap.
        Starts are screened as in :func:`bilinear_least_squares` (mean coefficients, rank-1
        start, the training expressions). Returns ``(w2, w3)``.
        """
        q, r = self.projection_basis
        target = q.T @ (np.asarray(shape, float).reshape(-1) - self.mean.reshape(-1))
        return bilinear_least_squares(r, target, self.identity_mean, self.expression_mean,
                                      iterations, tol,
                                      starts=self.expression_coefficients
                                      if self.has_training_coefficients else None)

    def project_person(self, shapes: np.ndarray, neutral: int = 0, iterations: int = 100,
                       tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
        """Least-squares coefficients of one person's registered faces with a shared identity.

        Minimises ``Σ_e ‖f(w2, w3,e) − x_e‖²`` over one identity ``w2`` and an expression
        ``w3,e`` per face, with the face ``neutral`` held at the model's neutral expression
        ``w3^ne`` — the structure of a sequence registration (thesis §4.3.1: one identity, an
        expression per frame, the neutral frames at ``w3^ne``), which also fixes the bilinear
        scale ``(αw2) ⊗ (w3/α)``. Alternating least squares in the model's reduced span
        (:attr:`projection_basis`), started from the neutral face's identity.

        Parameters
        ----------
        shapes : ndarray, shape (E, n, 3)
            The person's faces in template topology, in the model frame (mm).
        neutral : int
            Index of the neutral face among ``shapes``.
        iterations : int
            Alternations at most.
        tol : float
            Relative decrease of the squared error that ends them.

        Returns
        -------
        w2 : ndarray, shape (m2,)
        w3 : ndarray, shape (E, m3)
            ``w3[neutral]`` is :attr:`neutral_expression`.
        """
        x = np.asarray(shapes, float)
        if x.ndim != 3 or x.shape[1:] != self.mean.shape or not 0 <= neutral < len(x):
            raise FacespaceError(f"project_person needs (E, {len(self.mean)}, 3) shapes and a "
                                 f"neutral index among them, got {x.shape} and {neutral}")
        if not np.isfinite(x).all():
            raise FacespaceError("project_person: the shapes have NaN or infinite coordinates")
        q, r = self.projection_basis
        m2, m3 = self.n_identity_components, self.n_expression_components
        r3 = r.reshape(len(r), m2, m3)
        t = (x.reshape(len(x), -1) - self.mean.reshape(1, -1)) @ q        # (E, K)
        w3 = np.tile(np.asarray(self.neutral_expression, float), (len(x), 1))
        w2 = _lsq(r3 @ w3[neutral], t[neutral])
        free = np.arange(len(x)) != neutral
        prev = np.inf
        for _ in range(max(1, iterations)):
            if free.any():
                w3[free] = np.linalg.lstsq(w2 @ r3, t[free].T, rcond=None)[0].T
            design = np.einsum("kij,ej->eki", r3, w3).reshape(-1, m2)   # (E K, m2)
            w2 = _lsq(design, t.reshape(-1))
            err = float(((design @ w2 - t.reshape(-1)) ** 2).sum())
            if prev - err <= tol * max(prev, 1e-300):
                break
            prev = err
        return w2, w3

    @cached_property
    def projection_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, R)`` with ``Q`` (3n, m2·m3) orthonormal and ``M_(1)ᵀ = Q R``: projections onto
        the model span solve in ``m2·m3`` dimensions. Derived from the model's own arrays on
        first use (the model stays an immutable value)."""
        return orthonormal_columns(self._flat.T)

    def sample(self, count: int, rng: np.random.Generator | int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Gaussian coefficient samples around the mean coefficients with the training spread.

        Returns ``(w2, w3)`` of shapes (count, m2), (count, m3); :meth:`reconstruct` them.
        """
        rng = np.random.default_rng(rng)
        w2 = self.identity_mean + rng.standard_normal((count, self.n_identity_components)) \
            * self.identity_std
        w3 = self.expression_mean + rng.standard_normal((count, self.n_expression_components)) \
            * self.expression_std
        return w2, w3

    def box_bounds(self, c2: float = 1.0, c3: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Box prior of the author's tools: ``w̄ ± c/√d`` per mode (d untruncated), stacked
        ``(lower, upper)`` for ``(w2, w3)``."""
        d2, d3 = self.training_shape
        lo = np.concatenate([self.identity_mean - c2 / np.sqrt(d2),
                             self.expression_mean - c3 / np.sqrt(d3)])
        hi = np.concatenate([self.identity_mean + c2 / np.sqrt(d2),
                             self.expression_mean + c3 / np.sqrt(d3)])
        return lo, hi

    # -- files -------------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "", quantize: bool = False) -> dict[str, np.ndarray]:
        """Plain arrays of the model (names prefixed, for embedding in other files).

        The tensor is stored vertex-major, ``vertex_tensor`` (n, 3, m2, m3) mm, with its Gram
        matrix ``gram`` (m2·m3, m2·m3) mm². ``quantize`` stores the tensor as int16
        (``vertex_tensor_int16``) with one scale per (identity, expression) component pair
        (``tensor_scale``, (m2, m3); relative error below 2e-5, a quarter of the size); the
        Gram matrix is then the one of the dequantised tensor, i.e. of the model that
        :meth:`from_arrays` returns.
        """
        if quantize:
            scale = np.abs(self.vertex_tensor).max(axis=(0, 1)) / 32767.0
            scale[scale == 0] = 1.0
            q = np.round(self.vertex_tensor / scale).astype(np.int16)
            flat = (q * scale).reshape(3 * len(self.mean), -1)
            tensor = {"vertex_tensor_int16": q, "tensor_scale": scale, "gram": flat.T @ flat}
        else:
            tensor = {"vertex_tensor": self.vertex_tensor, "gram": self.gram}
        arrays = dict(
            method=np.array(self.method), mean=self.mean.reshape(-1), **tensor,
            identity_coefficients=self.identity_coefficients,
            expression_coefficients=self.expression_coefficients,
            identity_mean=self.identity_mean, expression_mean=self.expression_mean,
            neutral_expression=self.neutral_expression,
            identity_eigenvalues=self.identity_eigenvalues,
            expression_eigenvalues=self.expression_eigenvalues,
            expression_labels=np.array(self.expression_labels),
            identity_ids=np.array(self.identity_ids))
        if self.training_size is not None:
            arrays["training_size"] = np.array(self.training_size)
        out = {prefix + k: v for k, v in arrays.items()}
        if not prefix:
            out.update(self.template.to_arrays())
        return out

    @classmethod
    def from_arrays(cls, a, prefix: str = "", template: Template | None = None
                    ) -> "MultilinearModel":
        """Inverse of :meth:`to_arrays`; also reads the arrays of version-1 files (tensor
        ``(m2, m3, 3n)`` as ``tensor`` or ``tensor_int16``, no Gram matrix), whose vertex-major
        tensor and Gram matrix are then computed on load."""
        p = prefix
        tensor = vertex = gram = None
        if p + "vertex_tensor_int16" in a:
            q = a[p + "vertex_tensor_int16"]
            vertex = q.reshape(-1, q.shape[2] * q.shape[3]).astype(np.float64)
            vertex *= np.asarray(a[p + "tensor_scale"], np.float64).reshape(-1)
            vertex = vertex.reshape(q.shape)
            vertex.setflags(write=False)            # a new array: the model may keep it
            gram = a[p + "gram"]
        elif p + "vertex_tensor" in a:
            vertex, gram = a[p + "vertex_tensor"], a[p + "gram"]
        elif p + "tensor_int16" in a:
            tensor = a[p + "tensor_int16"].astype(np.float64) * a[p + "tensor_scale"][:, :, None]
        else:
            tensor = a[p + "tensor"]
        return cls(a[p + "mean"], tensor, a[p + "identity_coefficients"],
                   a[p + "expression_coefficients"], a[p + "identity_mean"],
                   a[p + "expression_mean"], a[p + "neutral_expression"],
                   a[p + "identity_eigenvalues"], a[p + "expression_eigenvalues"],
                   str(a[p + "method"]), template or Template.from_arrays(a),
                   tuple(a[p + "expression_labels"]), tuple(a[p + "identity_ids"]),
                   vertex_tensor=vertex, gram=gram,
                   training_size=tuple(int(x) for x in a[p + "training_size"])
                   if p + "training_size" in a else None)

    def save(self, path: str | os.PathLike, quantize: bool = False) -> Path:
        """Write one versioned ``.npz`` (no pickle), atomically (``quantize``: see
        :meth:`to_arrays`; the file is then compressed)."""
        return save_npz(path, compress=quantize, format=np.array(FORMAT),
                        version=np.array(VERSION), **self.to_arrays(quantize=quantize))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MultilinearModel":
        return load_value(path, FORMAT, VERSION, cls.from_arrays)


def _lsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Small least-squares solve by normal equations with a tiny ridge (for speed)."""
    g = a.T @ a
    g.flat[:: len(g) + 1] += 1e-12 * (np.trace(g) + 1e-300)
    return np.linalg.solve(g, a.T @ b)


def _als(r3, t, w2, w3, iterations, tol):
    """Alternating least squares for ``‖r3 ×2 w2 ×3 w3 − t‖²``; returns (w2, w3, error)."""
    prev = np.inf
    err = prev
    for _ in range(iterations):
        w2 = _lsq(r3 @ w3, t)                    # (k, m2) design
        b = w2 @ r3                              # (k, m3)
        w3 = _lsq(b, t)
        err = float(((b @ w3 - t) ** 2).sum())
        if prev - err <= tol * max(prev, 1e-300):
            break
        prev = err
    return w2, w3, err


def bilinear_least_squares(r: np.ndarray, t: np.ndarray, w2: np.ndarray, w3: np.ndarray,
                           iterations: int = 100, tol: float = 1e-12,
                           starts: np.ndarray | None = None, refine: int | None = 6,
                           random_starts: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Minimise ``‖R (w2 ⊗ w3) − t‖²`` over ``(w2, w3)``.

    ``R`` is (k, m2·m3) with column index ``a·m3 + b``. The problem is not convex, so several
    starts are screened with three sweeps of alternating least squares each: the given
    ``(w2, w3)`` (typically the mean coefficients), the best rank-1 approximation of the
    unconstrained solution ``z = R⁺t`` reshaped to (m2, m3) (exact whenever ``t`` is
    representable), each row of ``starts`` if given (m3-vectors, e.g. the training
    expressions) as ``w3``, and ``random_starts`` fixed pseudo-random directions for ``w3``.
    The ``refine`` best after the screen (None: all; the screen can misrank basins, so more
    than one is kept) are refined by alternating least squares, and the best result is
    polished by joint Levenberg-Marquardt steps. The scale ambiguity ``(αw2) ⊗ (w3/α)`` is
    resolved by the ``α`` that brings both vectors closest to the given ``(w2, w3)``.
    Returns ``(w2, w3)``.
    """
    m2, m3 = len(w2), len(w3)
    r3 = r.reshape(len(r), m2, m3)
    w2_0, w3_0 = np.array(w2, float), np.array(w3, float)
    z = np.linalg.lstsq(r, t, rcond=None)[0].reshape(m2, m3)
    u, sv, vt = np.linalg.svd(z)
    cands = [(w2_0, w3_0), (u[:, 0] * np.sqrt(sv[0]), vt[0] * np.sqrt(sv[0]))]
    if starts is not None:
        cands += [(w2_0, np.asarray(s, float)) for s in starts]
    if random_starts:
        v = np.random.default_rng(0).standard_normal((random_starts, m3))
        v *= np.linalg.norm(w3_0) / np.linalg.norm(v, axis=1, keepdims=True)
        cands += [(w2_0, s) for s in v]
    screened = sorted((_als(r3, t, a, b, 3, 0.0) for a, b in cands), key=lambda c: c[2])
    keep = screened[:refine or len(screened)]
    best = min((_als(r3, t, c[0], c[1], iterations, tol) for c in keep), key=lambda c: c[2])
    w2, w3 = _levenberg_marquardt(r3, t, best[0], best[1], best[2], iterations)
    return _balance(w2, w3, w2_0, w3_0)


def _levenberg_marquardt(r3, t, w2, w3, err, iterations, tol=1e-14):
    """Polish a bilinear least-squares solution jointly in ``(w2, w3)``.

    Alternating least squares can crawl through long, flat valleys (e.g. when ``R`` is singular);
    joint damped Gauss-Newton steps converge quadratically there. The scale ambiguity makes
    ``JᵀJ`` singular, which the damping absorbs.
    """
    m2 = len(w2)
    lam = 1e-6
    for _ in range(iterations):
        j2 = r3 @ w3                                               # (k, m2)
        j3 = w2 @ r3                                               # (k, m3)
        res = j3 @ w3 - t
        jac = np.hstack([j2, j3])
        jtj, g = jac.T @ jac, jac.T @ res
        improved = False
        for _ in range(20):
            step = np.linalg.solve(jtj + lam * (np.diag(np.diag(jtj)) + 1e-12 * np.eye(len(g))),
                                   -g)
            n2, n3 = w2 + step[:m2], w3 + step[m2:]
            e = float(((n2 @ r3 @ n3 - t) ** 2).sum())
            if e < err:
                improved = err - e > tol * max(err, 1e-300)
                w2, w3, err, lam = n2, n3, e, max(lam / 10, 1e-12)
                break
            lam *= 10
        if not improved:
            break
    return w2, w3


def _balance(w2, w3, ref2, ref3):
    """Rescale ``(αw2, w3/α)`` (same product) to be closest to ``(ref2, ref3)``."""
    n2, n3 = float(w2 @ w2), float(w3 @ w3)
    if n2 == 0 or n3 == 0:
        return w2, w3
    best, best_a = np.inf, 1.0
    for sign in (1.0, -1.0):
        # f(a) = |a w2 - ref2|^2 + |w3 / a - ref3|^2 for a > 0 (sign applied to both)
        c2, c3 = sign * float(w2 @ ref2), sign * float(w3 @ ref3)
        # f'(a) = 0  <=>  n2 a^4 - c2 a^3 + c3 a - n3 = 0
        roots = np.roots([n2, -c2, 0.0, c3, -n3])
        for a in roots[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)].real:
            f = n2 * a * a - 2 * c2 * a + n3 / (a * a) - 2 * c3 / a
            if f < best:
                best, best_a = f, sign * a
    return w2 * best_a, w3 / best_a


def orthonormal_columns(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Thin QR ``a = q r`` of a tall matrix (p, K), ``r`` upper triangular.

    Uses the Cholesky factor of the small Gram matrix ``aᵀa`` (one GEMM instead of a Householder
    QR; fast when p ≫ K) and falls back to Householder QR when ``a`` is rank deficient. As with
    any QR, the first ``k`` columns of ``q`` span the first ``k`` columns of ``a``.
    """
    g = a.T @ a
    try:
        lower = np.linalg.cholesky(g)
        q = np.linalg.solve(lower, a.T).T
        if np.abs(q.T @ q - np.eye(len(g))).max() < 1e-8:
            return q, lower.T
    except np.linalg.LinAlgError:
        pass
    return np.linalg.qr(a)
