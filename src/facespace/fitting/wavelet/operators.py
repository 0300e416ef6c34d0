"""The sparse operators of a model's wavelet space and the colouring of its coefficients
(built once per model and process)."""
from __future__ import annotations

import weakref

import numpy as np
import scipy.sparse as sp

from ...wavelets.colouring import colour_groups, support_colouring


class WaveletOperators:
    """Sparse operators and the colouring of one model's wavelet space (built once per model,
    see :func:`operators`), and the fit's cache of coefficient slices."""

    def __init__(self, model):
        space = model.space
        self.space = space
        grid = space.grid
        self.valid = np.flatnonzero(grid.valid)
        r = space.synthesis                                   # (P, K) csc
        self.synthesis = r
        self.data_rows = r[self.valid].tocsc()                # (V, K)
        u2, self.centres = grid.bilaplacian()
        self.smooth_rows = (u2 @ r).tocsc()                   # (C, K)
        self.level = space.coefficient_level
        self._colours: dict[bool, list[list[np.ndarray]]] = {}
        self._data: dict[int, tuple[np.ndarray, sp.csc_matrix]] = {1: (self.valid,
                                                                       self.data_rows)}
        self.slices: dict = {}                            # coefficient slices of the fit
        self.cache: dict = {}                             # landmark rows, smoothing targets

    def data_points(self, stride: int) -> tuple[np.ndarray, sp.csc_matrix]:
        """Valid grid points on the lattice of ``stride`` and their synthesis rows."""
        if stride not in self._data:
            h, w = self.space.transform.shape
            i, j = self.valid // w, self.valid % w
            pts = self.valid[(i % stride == 0) & (j % stride == 0)]
            self._data[stride] = (pts, self.synthesis[pts].tocsc())
        return self._data[stride]

    def colours(self, regularised: bool) -> list[list[np.ndarray]]:
        """Per level, groups of coefficient indices whose supports (dilated by the reach of the
        bi-Laplacian, two grid points, when ``regularised``) do not overlap: the colouring
        saved with the model, else computed (:func:`~facespace.wavelets.colouring.
        support_colouring`)."""
        if regularised not in self._colours:
            name = "smooth" if regularised else "plain"
            flat = self.space.colours.get(name)
            if flat is None or len(flat) != self.space.size:
                flat = support_colouring(self.synthesis, self.space.transform.shape,
                                         self.level, 2 if regularised else 0)
            self._colours[regularised] = colour_groups(flat, self.level,
                                                       self.space.transform.levels)
        return self._colours[regularised]


_OPERATORS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def operators(model) -> WaveletOperators:
    """The operators of a model's wavelet space, built once per model and process (the cache
    belongs to this module; models stay immutable)."""
    ops = _OPERATORS.get(model)
    if ops is None:
        ops = _OPERATORS[model] = WaveletOperators(model)
    return ops
