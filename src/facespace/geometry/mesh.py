"""Basic triangle-mesh geometry: areas, normals, gradient operator, cotangent Laplacian.

Functions take explicit ``(vertices, triangles)`` arrays (libigl style) and return arrays.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray, unit: bool = True) -> np.ndarray:
    """Face normals, shape (t, 3); unnormalised ones have length twice the triangle area."""
    v = np.asarray(vertices, float)
    t = np.asarray(triangles)
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    if unit:
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Triangle areas in mm², shape (t,)."""
    return 0.5 * np.linalg.norm(triangle_normals(vertices, triangles, unit=False), axis=1)


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit vertex normals with the weighting of Max (1999), shape (n, 3).

    Each incident triangle adds the cross product of the two edges leaving the vertex divided
    by the product of their squared lengths (the author's tools use the same weighting).
    Vertices without triangles get a zero normal.
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles)
    # the corner cross products of a triangle are all equal (twice its area times its normal);
    # only the weights 1 / (|e1|² |e2|²) differ per corner
    e01, e12, e20 = v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 1]], v[t[:, 0]] - v[t[:, 2]]
    cr = np.cross(e01, -e20)
    l01, l12, l20 = (e01 * e01).sum(1), (e12 * e12).sum(1), (e20 * e20).sum(1)
    w = 1.0 / np.maximum(np.concatenate([l01 * l20, l12 * l01, l20 * l12]), 1e-300)
    idx = t.T.ravel()                                     # corners 0, 1, 2 of all triangles
    out = np.stack([np.bincount(idx, np.tile(cr[:, d], 3) * w, minlength=len(v))
                    for d in range(3)], axis=1)
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    return np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)


def gradient_operator(vertices: np.ndarray, triangles: np.ndarray) -> sp.csr_matrix:
    """Per-triangle gradient of piecewise-linear functions, sparse (3t, n).

    Row ``3k + d`` gives the d-th component of the (constant) gradient on triangle ``k`` of the
    linear interpolant of a per-vertex scalar field.
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles)
    e = np.stack([v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]], axis=2)  # (t, 3, 2)
    ete = np.einsum("tdi,tdj->tij", e, e)
    pinv = np.linalg.solve(ete, e.transpose(0, 2, 1))  # (t, 2, 3): grads of phi_1, phi_2
    g = np.concatenate([-pinv.sum(1, keepdims=True), pinv], axis=1)  # (t, 3 corners, 3 dims)
    nt = len(t)
    rows = (3 * np.arange(nt)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1)
    cols = np.broadcast_to(t[:, :, None], (nt, 3, 3))
    return sp.csr_matrix((g.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * nt, len(v)))


def cotangent_laplacian(vertices: np.ndarray, triangles: np.ndarray) -> sp.csr_matrix:
    """Positive semi-definite cotangent Laplacian ``G^T diag(area) G``, sparse (n, n)."""
    g = gradient_operator(vertices, triangles)
    w = np.repeat(triangle_areas(vertices, triangles), 3)
    return (g.T @ sp.diags(w) @ g).tocsr()


def edges(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges, sorted pairs, shape (e, 2)."""
    t = np.asarray(triangles)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0)


def boundary_vertex_mask(n_vertices: int, triangles: np.ndarray | None) -> np.ndarray:
    """Vertices on an edge used by exactly one triangle (a mesh's border and its holes'),
    boolean (n,); all False for a point cloud (no triangles)."""
    mask = np.zeros(n_vertices, bool)
    if triangles is None or len(triangles) == 0:
        return mask
    t = np.asarray(triangles, np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    u, c = np.unique(e[:, 0] * np.int64(n_vertices) + e[:, 1], return_counts=True)
    once = u[c == 1]
    mask[once // n_vertices] = True
    mask[once % n_vertices] = True
    return mask


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """Ordered boundary loops (edges used by one triangle) of an oriented manifold mesh."""
    t = np.asarray(triangles)
    e = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    _, inv, counts = np.unique(np.sort(e, axis=1), axis=0, return_inverse=True,
                               return_counts=True)
    nxt = {int(a): int(b) for a, b in e[counts[inv.ravel()] == 1]}
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int32))
    return loops
