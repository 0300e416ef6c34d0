"""Energy terms of model fits: small objects that return value and gradient.

A term maps the stacked coefficients ``x = (w2, w3)`` of a multilinear model to an energy. The
data and landmark terms of thesis eqs. 4.2-4.3 are both *averaged point-target terms* (the
author's tools average the data term over valid vertices and the landmark term over landmarks):

    E(x) = (1/k) Σ_i ‖f_i(x) − y_i‖²

over selected model vertices ``i`` with fixed targets ``y_i``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class MultilinearRows:
    """The rows of a multilinear model for a subset of vertices: ``f_S(w2, w3)``, mm.

    Holds the sub-tensor vertex-major, :attr:`v` (k, 3, m2·m3) C-contiguous (a view of the
    model's :attr:`~facespace.models.MultilinearModel.vertex_tensor` for all vertices, else one
    contiguous gather), so that the points are one matrix-vector product ``mean + V z`` with
    ``z = w2 ⊗ w3`` and the quadratic forms of :func:`plane_quadratic` gather whole vertices.
    Owned by a fit (never cached in a model).

    Parameters
    ----------
    mean : ndarray, shape (n, 3)
        Mean face, mm.
    tensor : ndarray, shape (m2, m3, 3n)
        The model tensor, mm (a model's ``tensor``, a view of its vertex-major tensor, is
        re-viewed without a copy; any other layout is copied once).
    vertices : ndarray of int, shape (k,)
        The vertex subset.
    gram : ndarray, shape (m2·m3, m2·m3), optional
        ``M Mᵀ`` over *all* vertices, mm² (used only when ``vertices`` are all of them).
    """

    def __init__(self, mean: np.ndarray, tensor: np.ndarray, vertices: np.ndarray,
                 gram: np.ndarray | None = None):
        t = np.asarray(tensor)
        m2, m3, p = t.shape
        vt = np.moveaxis(t, 2, 0).reshape(p // 3, 3, m2 * m3)      # a view for a model's
        vertices = np.asarray(vertices, dtype=np.intp).reshape(-1)
        n = len(vt)
        full = len(vertices) == n and np.array_equal(vertices, np.arange(n))
        self.vertices = vertices
        self.mean = np.asarray(mean, float).reshape(n, 3)[vertices].reshape(-1)
        self.v = np.ascontiguousarray(vt if full else vt[vertices])
        self.m2, self.m3, self.p = m2, m3, 3 * len(vertices)
        self._gram = gram if full else None
        self._masked = None        # (mask, Gram matrix) of the last masked_gram call

    @classmethod
    def of_model(cls, model, vertices: np.ndarray) -> "MultilinearRows":
        """The rows of a :class:`~facespace.models.MultilinearModel` for ``vertices`` (k,),
        with the model's stored Gram matrix when they are all of its vertices."""
        return cls(model.mean, model.tensor, vertices, model.gram)

    def restrict(self, mask: np.ndarray) -> "MultilinearRows":
        """The rows of a boolean subset ``mask`` (k,) of this one's vertices."""
        mask = np.asarray(mask, bool)
        out = object.__new__(MultilinearRows)
        out.vertices = self.vertices[mask]
        out.mean = self.mean.reshape(-1, 3)[mask].reshape(-1)
        out.v = self.v[mask]
        out.m2, out.m3, out.p = self.m2, self.m3, 3 * len(out.vertices)
        out._gram = out._masked = None
        return out

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x[: self.m2], x[self.m2:]

    def vertex_major(self) -> np.ndarray:
        """The rows as one (3k, m2·m3) matrix, row ``3i + d`` for coordinate ``d`` of vertex
        ``i`` (a view, no copy)."""
        return self.v.reshape(self.p, -1)

    def flat(self) -> np.ndarray:
        """The rows as one (m2·m3, 3k) matrix (a transposed view, no copy)."""
        return self.vertex_major().T

    def gram(self) -> np.ndarray:
        """``M Mᵀ`` over all of these rows, (m2·m3, m2·m3) mm², computed once per rows."""
        if self._gram is None:
            mv = self.vertex_major()
            self._gram = mv.T @ mv
        return self._gram

    def masked_gram(self, mask: np.ndarray) -> np.ndarray:
        """``M Mᵀ`` over the rows of the vertices in ``mask`` (k,), (m2·m3, m2·m3) mm², read-only.

        Updated from the previous call's matrix by the vertices that entered or left the mask
        (the valid correspondences change little between the iterations of a fit), else the
        full Gram matrix minus the left-out vertices' part, or the product of the kept rows,
        whichever touches fewer rows.
        """
        mask = np.asarray(mask, bool)
        K = self.m2 * self.m3
        n_in = int(np.count_nonzero(mask))
        cost = {"direct": n_in, "complement": len(mask) - n_in}
        prev = getattr(self, "_masked", None)
        if prev is not None and len(prev[0]) == len(mask):
            added, removed = mask & ~prev[0], prev[0] & ~mask
            cost["update"] = int(np.count_nonzero(added) + np.count_nonzero(removed))
        how = min(cost, key=cost.get)
        if how == "update":
            ma, mr = self.v[added].reshape(-1, K), self.v[removed].reshape(-1, K)
            g = prev[1] + ma.T @ ma - mr.T @ mr
        elif how == "complement":
            mo = self.v[~mask].reshape(-1, K)
            g = self.gram() - mo.T @ mo if len(mo) else self.gram()
        else:
            mv = self.v[mask].reshape(-1, K)
            g = mv.T @ mv
        if g is not self.gram():
            g.setflags(write=False)
        self._masked = (mask.copy(), g)
        return g

    def normal_rows(self, mask: np.ndarray, normals: np.ndarray) -> np.ndarray:
        """``n_iᵀ M_i`` for the vertices in ``mask`` (k,): (m2·m3, k') (k' = mask.sum();
        a transposed view) for unit normals (k', 3)."""
        return _normal_jacobian(self, np.asarray(mask, bool), np.asarray(normals, float)).T

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flattened points (3k,) mm and ``z = w2 ⊗ w3`` (m2·m3,), reused by the gradient."""
        w2, w3 = self.split(x)
        z = np.outer(w2, w3).reshape(-1)
        return self.mean + self.vertex_major() @ z, z

    def points(self, x: np.ndarray) -> np.ndarray:
        return self.evaluate(x)[0].reshape(-1, 3)

    def pullback(self, x: np.ndarray, z: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Gradient w.r.t. ``x`` of ``gᵀ f(x)`` for a gradient ``g`` (3k,) w.r.t. the points
        (``z`` from :meth:`evaluate`, unused: the chain rule needs only ``x``)."""
        w2, w3 = self.split(x)
        gz = (g @ self.vertex_major()).reshape(self.m2, self.m3)
        return np.concatenate([gz @ w3, gz.T @ w2])


def _normal_jacobian(rows: MultilinearRows, mask: np.ndarray, normals: np.ndarray
                     ) -> np.ndarray:
    """``n_iᵀ M_i`` (k', m2·m3) for the k' vertices of ``mask`` (k,) and their normals (k', 3):
    one pass over all rows with zero normals off the mask when most are in it (cheaper than
    gathering the rows first), else over the gathered rows."""
    idx = np.flatnonzero(mask)
    if len(idx) < 0.3 * len(mask):
        return np.einsum("idk,id->ik", rows.v[idx], normals)
    n_full = np.zeros((len(mask), 3))
    n_full[idx] = normals
    jn = np.einsum("idk,id->ik", rows.v, n_full)
    return jn if len(idx) == len(mask) else jn[idx]


def plane_quadratic(rows: MultilinearRows, mask: np.ndarray, points: np.ndarray,
                    normals: np.ndarray | None, projected: np.ndarray | None,
                    tangential_weight: float = 0.1, pose: bool = False
                    ) -> tuple[np.ndarray, np.ndarray, float]:
    """Point-to-plane energy summed over the rows in ``mask``, as a quadratic form.

    ``E(u) = Σ_i [(n_iᵀ(f_i − q_i(ξ)))² + τ ‖f_i − p_i(ξ)‖²] = uᵀAu − 2bᵀu + c`` with
    ``f_i = x̄_i + M_i z``, ``z = w2 ⊗ w3`` and, with ``pose``, ``u = (z, ξ)``: the targets move
    by the linearised rigid motion ``y + ω × y + t``, ``ξ = (ω, t)`` (rad, mm); else ``u = z``.
    With ``normals=None`` it is the point-target energy ``Σ_i ‖f_i − q_i(ξ)‖²`` (τ = 1).

    Parameters
    ----------
    rows : MultilinearRows
        The model rows of k vertices.
    mask : ndarray of bool, shape (k,)
        The rows that take part (k' of them).
    points, normals, projected : ndarray, shape (k', 3)
        Scan points ``q_i`` (mm), their unit normals ``n_i`` and the projected targets ``p_i``
        (mm).
    tangential_weight : float
        ``τ``, the pull towards the projected targets.
    pose : bool
        Add the six rigid unknowns.

    Returns
    -------
    a : ndarray, shape (K, K)
        ``K = m2·m3 (+ 6 with pose)``, mm².
    b : ndarray, shape (K,)
    c : float
    """
    mask = np.asarray(mask, bool)
    idx = np.flatnonzero(mask)
    k, K = len(mask), rows.m2 * rows.m3
    nu = K + 6 * pose
    a, b, c = np.zeros((nu, nu)), np.zeros(nu), 0.0
    mean = rows.mean.reshape(-1, 3)[idx]
    points = np.asarray(points, float).reshape(-1, 3)
    if normals is not None:
        n = np.asarray(normals, float).reshape(-1, 3)
        jn = _normal_jacobian(rows, mask, n)                            # (k', K)
        r0 = ((mean - points) * n).sum(1)
        # one product with jn for its right-hand sides: r0 and, with pose, -n_iᵀ P(q_i)
        if pose:
            jq = np.hstack([np.cross(points, n), n])                   # n_iᵀ P(q_i), (k', 6)
            cross = np.vstack([r0, -jq.T]) @ jn                         # (7, K)
        else:
            cross = (r0 @ jn)[None]
        a[:K, :K] = jn.T @ jn
        b[:K] = -cross[0]
        c += float(r0 @ r0)
        if pose:
            a[:K, K:] = cross[1:].T
            a[K:, :K] = cross[1:]
            a[K:, K:] = jq.T @ jq
            b[K:] = jq.T @ r0
        tau, target = float(tangential_weight), projected
    else:
        tau, target = 1.0, points
    if tau > 0:
        target = np.asarray(target, float).reshape(-1, 3)
        d0 = mean - target                                              # (k', 3)
        pp = _pose_jacobian(target) if pose else np.zeros((len(idx), 3, 0))
        # Σ_i M_iᵀ [d0_i, P(p_i)]: one product, over all rows with zeros off the mask (no
        # gather) when most are in it
        rhs = np.concatenate([d0[:, :, None], pp], axis=2).transpose(2, 0, 1)   # (1 (+6), k', 3)
        if len(idx) >= 0.3 * k:
            full = np.zeros((len(rhs), k, 3))
            full[:, idx] = rhs
            cross = full.reshape(len(rhs), -1) @ rows.vertex_major()       # (1 (+6), K)
        else:
            cross = rhs.reshape(len(rhs), -1) @ rows.v[idx].reshape(-1, K)
        a[:K, :K] += tau * rows.masked_gram(mask)
        b[:K] -= tau * cross[0]
        c += tau * float((d0 * d0).sum())
        if pose:
            ppf = pp.reshape(-1, 6)
            a[:K, K:] -= tau * cross[1:].T
            a[K:, :K] -= tau * cross[1:]
            a[K:, K:] += tau * (ppf.T @ ppf)
            b[K:] += tau * (ppf.T @ d0.reshape(-1))
    return a, b, c


@dataclass
class Objective:
    """A weighted sum of terms, callable as ``f(x) -> (value, gradient)``."""

    terms: list
    weight: float = 1.0

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        return self.value_and_grad(x)

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        total, grad = 0.0, np.zeros_like(x)
        for t in self.terms:
            if t.weight == 0:
                continue
            v, g = t.value_and_grad(x)
            total += v
            grad += g
        return self.weight * total, self.weight * grad

    def values(self, x: np.ndarray) -> dict[str, float]:
        return {t.name: t.value_and_grad(x)[0] for t in self.terms}


class BilinearQuadraticTerm:
    """A quadratic energy of the model points, stored in the bilinear coordinates.

    For fixed correspondences both data terms are quadratic in the model points, and the points
    are linear in ``z = w2 ⊗ w3``; so ``E = (zᵀAz − 2bᵀz + c)/k`` with a ``(m2·m3)²`` matrix
    ``A`` assembled once per correspondence update (one matrix product). Each evaluation then
    costs ``O((m2·m3)²)`` instead of ``O(n·m2·m3)``, so L-BFGS-B can run to convergence.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: float, k: int, m2: int, m3: int,
                 weight: float = 1.0, name: str = "data"):
        self.a, self.b, self.c, self.k = a, b, c, max(k, 1)
        self.m2, self.m3, self.weight, self.name = m2, m3, weight, name

    @classmethod
    def point_plane(cls, rows: MultilinearRows, mask: np.ndarray, points: np.ndarray,
                    normals: np.ndarray | None, projected: np.ndarray | None,
                    tangential_weight: float = 0.1, weight: float = 1.0, name: str = "data"
                    ) -> "BilinearQuadraticTerm":
        """The point-to-plane energy ``(1/k) Σ_i [((f_i − q_i)·n_i)² + τ ‖f_i − p_i‖²]`` (Chen &
        Medioni 1992, plus a pull ``τ`` to the projected targets) over the rows selected by
        ``mask`` (k,), scan data (k', 3) mm; ``normals=None``: the point-target energy
        ``(1/k') Σ ‖f_i − q_i‖²`` (:func:`plane_quadratic`)."""
        a, b, c = plane_quadratic(rows, mask, points, normals, projected, tangential_weight)
        return cls(a, b, c, int(np.count_nonzero(mask)), rows.m2, rows.m3, weight, name)

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        w2, w3 = x[: self.m2], x[self.m2:]
        z = np.outer(w2, w3).ravel()
        az = self.a @ z
        val = (z @ az - 2 * self.b @ z + self.c) / self.k
        gz = (2.0 / self.k) * (az - self.b).reshape(self.m2, self.m3)
        return self.weight * float(val), self.weight * np.concatenate([gz @ w3, gz.T @ w2])


def _pose_jacobian(y: np.ndarray) -> np.ndarray:
    """Derivative of ``y + ω × y + t`` w.r.t. ``(ω, t)`` at 0, per point: (k, 3, 6)."""
    k = len(y)
    p = np.zeros((k, 3, 6))
    # ω × y = -[y]× ω
    p[:, 0, 1], p[:, 0, 2] = y[:, 2], -y[:, 1]
    p[:, 1, 0], p[:, 1, 2] = -y[:, 2], y[:, 0]
    p[:, 2, 0], p[:, 2, 1] = y[:, 1], -y[:, 0]
    p[:, :, 3:] = np.eye(3)
    return p


class JointPoseQuadraticTerm:
    """:class:`BilinearQuadraticTerm` with a small rigid motion of the targets as 6 more unknowns.

    The targets move as ``y + ω × y + t`` (linearised rotation ``ω`` and translation ``t``), so
    pose and shape are optimised together instead of alternately; the energy stays quadratic in
    ``(w2 ⊗ w3, ω, t)``. ``x = (w2, w3, ω, t)``. With ``normals=None`` it is a point-target term
    ``(1/k) Σ ‖f_i − y_i(ω, t)‖²`` (used for landmarks).
    """

    def __init__(self, rows: MultilinearRows, mask: np.ndarray, points: np.ndarray,
                 normals: np.ndarray | None, projected: np.ndarray | None,
                 tangential_weight: float = 0.1, weight: float = 1.0, name: str = "data"):
        self.a, self.b, self.c = plane_quadratic(rows, mask, points, normals, projected,
                                                 tangential_weight, pose=True)
        self.k = max(int(np.count_nonzero(mask)), 1)
        self.m2, self.m3, self.weight, self.name = rows.m2, rows.m3, weight, name

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        m2, m3 = self.m2, self.m3
        w2, w3, xi = x[:m2], x[m2:m2 + m3], x[m2 + m3:]
        u = np.concatenate([np.outer(w2, w3).ravel(), xi])
        au = self.a @ u
        val = (u @ au - 2 * self.b @ u + self.c) / self.k
        gu = (2.0 / self.k) * (au - self.b)
        gz = gu[: m2 * m3].reshape(m2, m3)
        g = np.concatenate([gz @ w3, gz.T @ w2, gu[m2 * m3:]])
        return self.weight * float(val), self.weight * g


@dataclass
class GaussianPriorTerm:
    """``weight · Σ_j p_j (x_j − μ_j)²``: a Gaussian (Tikhonov) prior on the leading coefficients.

    With ``p_j = d`` for a mode with ``d`` training subjects, ``(x_j − μ_j)·√d`` is the
    coefficient in units of its training standard deviation (the factor matrices of a HOSVD
    have orthonormal columns), so this is the Mahalanobis prior of a probabilistic multilinear
    model (Bolkart & Wuhrer 2015, multilinear wavelets; Brunton et al. 2014, review §3). Entries
    of ``x`` beyond ``len(mean)`` (pose unknowns) are unpenalised.
    """

    mean: np.ndarray
    precision: np.ndarray
    weight: float = 1.0
    name: str = "prior"

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        k = len(self.mean)
        r = x[:k] - self.mean
        pr = self.precision * r
        g = np.zeros_like(x)
        g[:k] = 2.0 * pr
        return self.weight * float(r @ pr), self.weight * g


class QuadraticForm:
    """Several quadratic terms merged into one: ``E(x) = uᵀAu − 2bᵀu + c + Σ_j p_j (x_j − μ_j)²``.

    ``x = (w2, w3)`` or ``(w2, w3, ω, t)``, ``u = (w2 ⊗ w3)`` or ``(w2 ⊗ w3, ω, t)``: the sum
    of :class:`BilinearQuadraticTerm` / :class:`JointPoseQuadraticTerm` energies (weights and
    ``1/k`` folded into ``A, b, c``) and of :class:`GaussianPriorTerm` priors, so that one
    evaluation is one (m2·m3 + 6)² matrix-vector product, whatever the number of terms.

    Parameters
    ----------
    a : ndarray, shape (K, K)
        ``K = m2·m3`` or ``m2·m3 + 6``.
    b : ndarray, shape (K,)
    c : float
    m2, m3 : int
    prior_mean, prior_precision : ndarray, shape (m2 + m3,), optional
        ``μ`` and ``p`` of the prior on the coefficients (none if omitted).
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: float, m2: int, m3: int,
                 prior_mean: np.ndarray | None = None,
                 prior_precision: np.ndarray | None = None, name: str = "merged"):
        self.a, self.b, self.c = np.asarray(a, float), np.asarray(b, float), float(c)
        self.m2, self.m3, self.name, self.weight = m2, m3, name, 1.0
        self.n_pose = len(self.b) - m2 * m3
        n = m2 + m3
        self.prior_mean = np.zeros(n) if prior_mean is None else np.asarray(prior_mean, float)
        self.prior_precision = (np.zeros(n) if prior_precision is None
                                else np.asarray(prior_precision, float))
        self._prior = bool(self.prior_precision.any())

    @classmethod
    def merge(cls, terms: list, m2: int, m3: int) -> "QuadraticForm":
        """The sum of ``terms`` (:class:`BilinearQuadraticTerm`, :class:`JointPoseQuadraticTerm`,
        :class:`GaussianPriorTerm` on the m2 + m3 coefficients); with any pose term the form has
        the six pose unknowns (shape-only terms do not depend on them)."""
        K = m2 * m3
        quad = [t for t in terms if not isinstance(t, GaussianPriorTerm) and t.weight != 0]
        nu = max([len(t.b) for t in quad], default=K)
        a, b, c = np.zeros((nu, nu)), np.zeros(nu), 0.0
        for t in quad:
            s = t.weight / t.k
            m = len(t.b)
            a[:m, :m] += s * t.a
            b[:m] += s * t.b
            c += s * t.c
        # Σ_t p_t (x − μ_t)² = P (x − μ̄)² + const with P = Σ p_t, μ̄ = Σ p_t μ_t / P
        n = m2 + m3
        prec, pm, pmm = np.zeros(n), np.zeros(n), np.zeros(n)
        for t in terms:
            if isinstance(t, GaussianPriorTerm) and t.weight != 0:
                p = t.weight * np.asarray(t.precision, float)
                prec += p
                pm += p * t.mean
                pmm += p * t.mean ** 2
        on = prec > 0
        mean = np.where(on, pm / np.where(on, prec, 1.0), 0.0)
        c += float((pmm - prec * mean ** 2).sum())
        return cls(a, b, c, m2, m3, mean, prec)

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        m2, m3, K = self.m2, self.m3, self.m2 * self.m3
        n = m2 + m3
        w2, w3 = x[:m2], x[m2:n]
        u = np.empty(len(self.b))
        np.multiply(w2[:, None], w3[None, :], out=u[:K].reshape(m2, m3))
        u[K:] = x[n:n + self.n_pose]
        hu = self.a @ u - self.b                     # half the gradient w.r.t. u
        val = float(u @ (hu - self.b)) + self.c       # uᵀAu − 2bᵀu + c
        gz = hu[:K].reshape(m2, m3)
        g = np.empty(len(x))
        g[:m2] = gz @ w3
        g[m2:n] = w2 @ gz
        g[n:] = hu[K:]
        if self._prior:
            r = x[:n] - self.prior_mean
            pr = self.prior_precision * r
            val += float(r @ pr)
            g[:n] += pr
        g *= 2.0
        return val, g

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        return self.value_and_grad(x)

    def gauss_newton_diagonal(self, x: np.ndarray) -> np.ndarray:
        """Diagonal of the Gauss-Newton Hessian ``2 Jᵀ A J + 2 diag(p)`` at ``x`` (J = ∂u/∂x),
        the curvature of each unknown with the others fixed (a coordinate is exactly quadratic
        in this form: the diagonal of the true Hessian too); shape (len(x),)."""
        m2, m3, K = self.m2, self.m3, self.m2 * self.m3
        w2, w3 = x[:m2], x[m2:m2 + m3]
        a4 = self.a[:K, :K].reshape(m2, m3, m2, m3)
        d = np.concatenate([np.einsum("abac,b,c->a", a4, w3, w3),
                            np.einsum("abcb,a,c->b", a4, w2, w2),
                            np.diagonal(self.a)[K:]])
        d[:m2 + m3] += self.prior_precision
        return 2.0 * d
