"""Template fitting by optimal-step non-rigid ICP (Amberg, Romdhani & Vetter 2007).

Registers a raw scan into template topology when no model exists yet (the registration used to
build training databases, thesis [114]/[6]). Every template vertex gets an affine 3 × 4
transform ``X_i``; for a stiffness ``α`` the energy

    E(X) = Σ_valid ‖X_i v_i − u_i‖² + α² ‖(M ⊗ G) X‖²_F + β² Σ_landmarks ‖X_l v_l − p_l‖²

(``M`` the edge-vertex incidence matrix, ``G = diag(1, 1, 1, γ)``, ``u_i`` point-to-plane
projected correspondences with the 10 mm / 45° / boundary gates) is minimised exactly by one
sparse linear solve per correspondence update; ``α`` decreases over a schedule, and for each
``α`` the solve is repeated until the template stops moving. The landmark weight falls with
the stiffness.

The normal equations ``A X = B`` (``A = DᵀWD + α² (M ⊗ G)ᵀ(M ⊗ G) + β² D_lᵀD_l``, 4n × 4n) are
symmetric positive definite. Their unknowns are numbered once per template by a fill-reducing
ordering of the template's vertex graph (multiple minimum degree, Liu 1985, as implemented in
SuperLU, renumbered in a postorder of its elimination tree; the four unknowns of a vertex stay
adjacent), and every solve factorises ``A`` in SuperLU's symmetric mode (no column ordering of
its own, diagonal pivots only) — faster than SuperLU's general LU with a per-call COLAMD
ordering and partial pivoting (BENCHMARKS.md), with the same solution to rounding.

References
----------
B. Amberg, S. Romdhani, T. Vetter. Optimal step nonrigid ICP algorithms for surface
registration. CVPR 2007.
J. W. H. Liu. Modification of the minimum-degree algorithm by multiple elimination. ACM TOMS
11(2), 1985.
"""
from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..data.template import Template
from ..errors import FacespaceError
from ..geometry.mesh import edges, vertex_normals
from .correspondences import ScanSurface
from .evaluation import error_summary
from .scan import prepare_surface
from .static import align_to_reference

SOLVERS = ("symmetric", "lu")
#: mean edge length of the embedded kit's template, mm (the resolution the stiffness schedule
#: was tuned at)
KIT_MEAN_EDGE_MM = 2.79

# fill-reducing vertex orderings, keyed by the template's triangle content (see vertex_ordering)
_ORDER_CACHE: OrderedDict[tuple, np.ndarray] = OrderedDict()
_ORDER_CACHE_SIZE = 8
_ORDER_LOCK = threading.Lock()


@dataclass(frozen=True)
class TemplateFitOptions:
    """Parameters of :func:`fit_template_to_scan` (stiffness schedule of Amberg et al.).

    ``solver`` picks the factorisation of each linear system: ``"symmetric"`` (default; a
    fill-reducing vertex ordering computed once per template and SuperLU in symmetric mode, see
    :func:`factorize_spd`) or ``"lu"`` (SuperLU's general LU with its COLAMD ordering and
    partial pivoting on every solve, as before issue #10; about 3 × slower per factorisation,
    same result to rounding).

    ``reference_edge_mm`` makes the stiffness independent of the template's resolution: the
    data term sums over vertices (∝ 1/h² for a mean edge length h) while the stiffness term of a
    smooth deformation sums differences over edges (independent of h), so a template twice as
    fine would be four times less stiff at the same ``α``. Each ``α²`` is multiplied by
    ``(reference_edge_mm / h)²``; the default, the embedded kit's mean edge length, leaves the
    kit's schedule as it is. ``None``: the raw ``α`` of Amberg et al.
    """

    stiffness: tuple[float, ...] = (50.0, 20.0, 5.0, 2.0, 1.0)
    gamma: float = 1.0
    landmark_weight: float = 1.0           # β relative to the stiffness at each step
    max_inner: int = 2
    tol_mm: float = 0.05
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True
    solver: str = "symmetric"
    reference_edge_mm: float | None = KIT_MEAN_EDGE_MM

    def __post_init__(self) -> None:
        if self.reference_edge_mm is not None and not self.reference_edge_mm > 0:
            raise FacespaceError("reference_edge_mm must be positive (or None)")
        if self.solver not in SOLVERS:
            raise FacespaceError(f"unknown template-fit solver {self.solver!r} "
                                 f"(known: {', '.join(SOLVERS)})")


@dataclass
class TemplateFitResult:
    vertices: np.ndarray                   # (n, 3) in the scan frame
    valid_fraction: float
    solves: int
    seconds: float
    distance_mm: dict


def vertex_ordering(triangles: np.ndarray, n_vertices: int) -> np.ndarray:
    """Fill-reducing ordering of a mesh's vertices for its NICP normal equations.

    Multiple minimum degree (SuperLU's ``MMD_AT_PLUS_A``; Liu 1985) of the vertex graph,
    obtained from a factorisation of the graph Laplacian plus the identity (n × n, cheap next
    to the 4n × 4n NICP systems), then renumbered in a postorder of its elimination tree
    (same fill; the factorisation of the NICP systems in this order is ~20 % faster than in
    the raw MMD order). Cached per triangle content and vertex count (module-level, at most 8
    meshes), so every fit to the same template reuses it.

    Parameters
    ----------
    triangles : ndarray of int, shape (t, 3)
        The template's triangles.
    n_vertices : int
        Number of template vertices ``n`` (vertices in no triangle are isolated nodes).

    Returns
    -------
    ndarray of int, shape (n,)
        ``position[i]``: where vertex ``i`` goes in the elimination order (a permutation of
        ``0 … n-1``; read-only, shared by the cache).
    """
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    n = int(n_vertices)
    key = (n, tri.shape, hashlib.blake2b(tri.tobytes(), digest_size=16).hexdigest())
    with _ORDER_LOCK:
        hit = _ORDER_CACHE.get(key)
        if hit is not None:
            _ORDER_CACHE.move_to_end(key)
            return hit
    e = edges(tri) if len(tri) else np.zeros((0, 2), np.int64)
    adj = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    adj = (adj + adj.T).tocsc()
    degree = np.asarray(adj.sum(axis=1)).ravel()
    proxy = (sp.diags(degree + 1.0) - adj).tocsc()      # SPD, same pattern as the vertex graph
    lu = splu(proxy, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    mmd = np.asarray(lu.perm_c, dtype=np.int64)           # vertex -> MMD position
    pe = mmd[e]
    upper = sp.csc_matrix((np.ones(len(e)), (pe.min(axis=1), pe.max(axis=1))), shape=(n, n))
    rank = np.empty(n, np.int64)
    rank[_postorder(_elimination_tree(upper))] = np.arange(n)
    position = rank[mmd]
    position.setflags(write=False)
    with _ORDER_LOCK:
        _ORDER_CACHE[key] = position
        while len(_ORDER_CACHE) > _ORDER_CACHE_SIZE:
            _ORDER_CACHE.popitem(last=False)
    return position


def _elimination_tree(upper: sp.csc_matrix) -> np.ndarray:
    """Elimination tree of a symmetric pattern given by its strict upper triangle (CSC),
    Liu's algorithm with path compression (as ``cs_etree`` in Davis, *Direct Methods for
    Sparse Linear Systems*, 2006); ``parent[j]`` (n,), -1 for roots."""
    n = upper.shape[0]
    indptr, indices = upper.indptr.tolist(), upper.indices.tolist()
    parent, ancestor = [-1] * n, [-1] * n
    for k in range(n):
        for i in indices[indptr[k]:indptr[k + 1]]:
            while i != -1 and i < k:
                nxt = ancestor[i]
                ancestor[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    return np.array(parent, dtype=np.int64)


def _postorder(parent: np.ndarray) -> np.ndarray:
    """Depth-first postorder of a forest (children in increasing order): ``order[k]`` is the
    node numbered ``k`` (n,)."""
    n = len(parent)
    children: list[list[int]] = [[] for _ in range(n)]
    roots = []
    for j, p in enumerate(parent.tolist()):
        (children[p] if p >= 0 else roots).append(j)
    order: list[int] = []
    for r in roots:
        stack = [(r, 0)]
        while stack:
            v, i = stack.pop()
            if i < len(children[v]):
                stack.append((v, i + 1))
                stack.append((children[v][i], 0))
            else:
                order.append(v)
    return np.array(order, dtype=np.int64)


def factorize_spd(a: sp.spmatrix):
    """Factorise a symmetric positive-definite matrix whose unknowns are already ordered.

    SuperLU in symmetric mode: the natural (given) column order, diagonal pivots
    (``diag_pivot_thresh = 0``). The caller supplies a fill-reducing numbering (here the NICP
    unknowns numbered by :func:`vertex_ordering`).

    Parameters
    ----------
    a : sparse matrix, shape (m, m)
        Symmetric positive definite.

    Returns
    -------
    scipy.sparse.linalg.SuperLU
        ``.solve(b)`` solves ``a x = b`` for ``b`` of shape (m,) or (m, k).
    """
    return splu(sp.csc_matrix(a), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                options={"SymmetricMode": True})


def _slots(key: np.ndarray, m: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Indices into a sorted CSC pattern (``key = column · m + row``) of entries (rows, cols)."""
    return np.searchsorted(key, np.asarray(cols, np.int64) * m + np.asarray(rows, np.int64))


class NicpSystem:
    """The normal equations of one NICP fit, assembled on a fixed sparsity pattern.

    ``A(valid, α, β²) = DᵀWD + α² (M ⊗ G)ᵀ(M ⊗ G) + β² D_lᵀD_l`` and
    ``B = DᵀW U + β² D_lᵀ P`` (Amberg et al. 2007), with the 4n affine unknowns of
    the n template vertices numbered vertex-block-wise: unknown ``k`` (0–3) of vertex ``i`` is
    row ``4 position[i] + k``. The pattern (dense 4 × 4 diagonal blocks, the stiffness's
    diagonal off-diagonal blocks) does not depend on the correspondences, so each update only
    refills the values (entries of vertices without a correspondence stay as explicit zeros).

    Parameters
    ----------
    source : ndarray, shape (n, 3), mm
        The undeformed template vertices ``v_i`` (in the scan frame).
    triangles : ndarray of int, shape (t, 3)
        Template triangles (their edges give ``M``).
    gamma : float
        Weight ``γ`` of the translational part in the stiffness term.
    landmark_indices : ndarray of int, shape (l,)
        Template vertices of the landmarks (repeats allowed).
    position : ndarray of int, shape (n,), optional
        Elimination position of each vertex (default: the identity; see
        :func:`vertex_ordering`).
    """

    def __init__(self, source: np.ndarray, triangles: np.ndarray, gamma: float,
                 landmark_indices: np.ndarray, position: np.ndarray | None = None):
        src = np.asarray(source, float)
        n = len(src)
        self.n = n
        self.position = np.arange(n) if position is None else np.asarray(position, np.int64)
        self.vh = np.hstack([src, np.ones((n, 1))])                       # (n, 4)
        self.cols = 4 * self.position[:, None] + np.arange(4)             # (n, 4)
        m = 4 * n
        e = edges(triangles)
        ne = len(e)
        inc = sp.csr_matrix((np.r_[-np.ones(ne), np.ones(ne)],
                             (np.r_[np.arange(ne), np.arange(ne)],
                              np.r_[self.position[e[:, 0]], self.position[e[:, 1]]])),
                            shape=(ne, n))
        mg = sp.kron(inc, sp.diags([1.0, 1.0, 1.0, gamma])).tocsr()      # (4 ne, 4 n)
        stiff = (mg.T @ mg).tocoo()
        # diagonal blocks v_i v_iᵀ: rows cols[i, k], columns cols[i, l]
        self._block_rows = np.repeat(self.cols, 4, axis=1).ravel()        # (16 n,)
        self._block_cols = np.tile(self.cols, (1, 4)).ravel()
        self._block_vals = (self.vh[:, :, None] * self.vh[:, None, :]).ravel()
        pattern = sp.csc_matrix((np.ones(len(stiff.data) + 16 * n),
                                 (np.r_[stiff.row, self._block_rows],
                                  np.r_[stiff.col, self._block_cols])), shape=(m, m))
        pattern.sum_duplicates()
        pattern.sort_indices()
        self._indptr, self._indices = pattern.indptr, pattern.indices
        key = np.repeat(np.arange(m, dtype=np.int64), np.diff(pattern.indptr)) * m \
            + pattern.indices
        self._stiff = np.zeros(len(key))
        np.add.at(self._stiff, _slots(key, m, stiff.row, stiff.col), stiff.data)
        self._block_slot = _slots(key, m, self._block_rows, self._block_cols)
        lm = np.asarray(landmark_indices, np.int64).reshape(-1)
        self._landmarks = np.zeros(len(key))
        blocks = self._block_vals.reshape(n, 16)
        sl = self._block_slot.reshape(n, 16)
        np.add.at(self._landmarks, sl[lm].ravel(), blocks[lm].ravel())
        self.landmark_indices = lm

    def matrix(self, valid: np.ndarray, alpha: float, beta2: float) -> sp.csc_matrix:
        """``A`` for a correspondence mask ``valid`` (n,) bool, stiffness ``α``, landmark
        weight ``β²``; (4n, 4n) CSC, symmetric positive definite when enough vertices are
        valid."""
        data = alpha ** 2 * self._stiff
        if beta2:
            data += beta2 * self._landmarks
        w = np.repeat(np.asarray(valid, float), 16)
        data[self._block_slot] += w * self._block_vals
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(4 * self.n,) * 2)

    def rhs(self, valid: np.ndarray, targets: np.ndarray, beta2: float,
            landmark_points: np.ndarray) -> np.ndarray:
        """``B`` (4n, 3) for targets ``u_i`` (n, 3) mm and landmark positions ``p_l`` (l, 3)
        mm."""
        u = np.where(np.asarray(valid)[:, None], np.asarray(targets, float), 0.0)
        b = np.zeros((4 * self.n, 3))
        b[self.cols.ravel()] = (self.vh[:, :, None] * u[:, None, :]).reshape(-1, 3)
        if beta2 and len(self.landmark_indices):
            lm = self.landmark_indices
            np.add.at(b, self.cols[lm].ravel(), beta2 * (self.vh[lm][:, :, None]
                      * np.asarray(landmark_points, float)[:, None, :]).reshape(-1, 3))
        return b

    def deform(self, x: np.ndarray) -> np.ndarray:
        """The deformed vertices ``X_i v_i`` (n, 3) mm of a solution ``x`` (4n, 3)."""
        return np.einsum("ik,ikc->ic", self.vh, np.asarray(x)[self.cols])


def fit_template_to_scan(template: Template, vertices: np.ndarray,
                         triangles: np.ndarray | None, landmarks: dict[str, np.ndarray],
                         options: TemplateFitOptions | None = None,
                         reference: np.ndarray | None = None,
                         surface: ScanSurface | None = None) -> TemplateFitResult:
    """Deform the template onto a scan by optimal-step non-rigid ICP (Amberg et al. 2007).

    Parameters
    ----------
    template : Template
        Topology (n vertices), landmark indices.
    vertices : ndarray, shape (m, 3), mm
        The scan.
    triangles : ndarray of int, shape (t, 3), optional
        The scan's triangles (``None``: a point cloud).
    landmarks : dict of str to ndarray (3,), mm
        Scan landmarks by template landmark name (and ``mp68_*`` names).
    options : TemplateFitOptions, optional
    reference : ndarray, shape (n, 3), mm, optional
        The starting shape (default: the template's own vertices; e.g. a model's mean face is
        a better start).
    surface : ScanSurface, optional
        The scan already prepared (validated, kd-tree, normals); ``vertices`` and
        ``triangles`` are then ignored.

    Returns
    -------
    TemplateFitResult
        ``vertices`` (n, 3) in template topology in the scan frame (mm); the fraction of
        template vertices with a valid correspondence at the last solve; the number of solves;
        the wall time (s); the distance from the result to the nearest scan points (median,
        mean, p90; mm).
    """
    opt = options or TemplateFitOptions()
    t0 = time.perf_counter()
    surface, _ = prepare_surface(vertices, triangles, surface)
    ref = template.vertices if reference is None else np.asarray(reference, float)
    pose, _, _ = align_to_reference(ref, template, surface, landmarks)
    src = pose.inverse().apply(ref)                       # template in the scan frame
    n = len(src)
    lm_names = [k for k in landmarks if k in template.landmarks or k.startswith("mp68_")]
    lm_idx = template.landmark_indices(lm_names) if lm_names else np.zeros(0, int)
    lm_pts = np.array([landmarks[k] for k in lm_names]).reshape(-1, 3)

    symmetric = opt.solver == "symmetric"
    position = vertex_ordering(template.triangles, n) if symmetric else None
    system = NicpSystem(src, template.triangles, opt.gamma, lm_idx, position)
    use_landmarks = len(lm_idx) > 0 and opt.landmark_weight > 0
    cur = src.copy()
    solves, valid = 0, np.zeros(n, bool)
    scale = 1.0
    if opt.reference_edge_mm is not None:
        e = edges(template.triangles)
        scale = opt.reference_edge_mm / max(float(np.linalg.norm(
            src[e[:, 0]] - src[e[:, 1]], axis=1).mean()), 1e-9)
    for alpha in opt.stiffness:
        beta2 = (opt.landmark_weight * alpha) ** 2 if use_landmarks else 0.0
        alpha = alpha * scale
        for _ in range(opt.max_inner):
            nrm = vertex_normals(cur, template.triangles)
            c = surface.correspond(cur, nrm, opt.max_distance_mm, opt.max_angle_deg,
                                   opt.reject_boundary)
            valid = c.valid
            if valid.sum() < 10:
                raise FacespaceError("template fitting: fewer than 10 template vertices have a "
                                     "scan point within reach")
            a = system.matrix(valid, alpha, beta2)
            rhs = system.rhs(valid, c.targets, beta2, lm_pts)
            lu = factorize_spd(a) if symmetric else splu(a)
            new = system.deform(lu.solve(rhs))
            solves += 1
            moved = np.abs(new - cur).max()
            cur = new
            if moved < opt.tol_mm:
                break
    dist, _ = surface.tree.query(cur, workers=-1)
    return TemplateFitResult(cur, float(valid.mean()), solves, time.perf_counter() - t0,
                             error_summary(dist))
