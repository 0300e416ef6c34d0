"""Colouring of wavelet coefficients whose supports do not overlap (for parallel-safe
coordinate descent: coefficients of one colour can be updated at once)."""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def _dilation(shape: tuple[int, int], reach: int) -> sp.csr_matrix:
    """(P, P) 0/1 matrix joining grid points within ``reach`` rows and columns."""
    h, w = shape
    idx = np.arange(h * w).reshape(h, w)
    rows, cols = [], []
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            src = idx[max(0, -di):h - max(0, di), max(0, -dj):w - max(0, dj)]
            dst = idx[max(0, di):h + min(0, di) or None, max(0, dj):w + min(0, dj) or None]
            rows.append(src.ravel())
            cols.append(dst.ravel())
    return sp.csr_matrix((np.ones(sum(map(len, rows))),
                          (np.concatenate(rows), np.concatenate(cols))), shape=(h * w,) * 2)


def support_colouring(synthesis: sp.spmatrix, shape: tuple[int, int], level: np.ndarray,
                      reach: int = 0) -> np.ndarray:
    """Greedy colouring (in lattice order) of each level's support-overlap graph.

    Parameters
    ----------
    synthesis : sparse matrix, shape (P, K)
        Grid points × coefficients: the support of each coefficient's basis function.
    shape : (h, w)
        The grid (P = h·w).
    level : ndarray of int, shape (K,)
        Each coefficient's level.
    reach : int
        Dilate the supports by this many grid points (2: the reach of a bi-Laplacian).

    Returns
    -------
    ndarray of int, shape (K,)
        A colour per coefficient; within a level, two coefficients of one colour have
        disjoint (dilated) supports.
    """
    pattern = sp.csc_matrix(synthesis, copy=True)
    pattern.data[:] = 1.0
    if reach > 0:
        pattern = (_dilation(shape, reach) @ pattern).tocsc()
        pattern.data[:] = 1.0
    flat = np.zeros(pattern.shape[1], np.int64)
    for lev in np.unique(level):
        members = np.flatnonzero(level == lev)
        p = pattern[:, members]
        graph = (p.T @ p).tocsr()
        colour = np.full(len(members), -1)
        for i in range(len(members)):
            nb = graph.indices[graph.indptr[i]:graph.indptr[i + 1]]
            used = colour[nb]
            taken = set(used[used >= 0].tolist())
            c = 0
            while c in taken:
                c += 1
            colour[i] = c
        flat[members] = colour
    return flat


def colour_groups(colours: np.ndarray, level: np.ndarray, levels: int) -> list[list[np.ndarray]]:
    """Per level 0..levels, the coefficient indices of each colour."""
    out = []
    for lev in range(levels + 1):
        members = np.flatnonzero(level == lev)
        col = colours[members]
        out.append([members[col == c] for c in range(col.max() + 1)] if len(members) else [])
    return out


__all__ = ["colour_groups", "support_colouring"]
