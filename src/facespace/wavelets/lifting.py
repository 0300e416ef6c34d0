"""Surface wavelets on a regular subdivision grid, by lifting (Sweldens 1996).

The grid is a tensor-product hierarchy: level 0 is a ``W0 × H0`` lattice (the author's tools use
5 × 7), each level halves the spacing, so level ``J`` has ``2^J (W0 − 1) + 1`` columns and
``2^J (H0 − 1) + 1`` rows. The transform works *in place*: a coefficient of level ``j`` sits at a
grid point of the level-``j`` lattice that is not on the level-``j−1`` lattice; the level-0 points
hold the scaling coefficients. Every lifting step changes one parity class of a 1-D line from
its (at most two) neighbours of the other class,

    x_t ← b · x_t + 2 a · mean(available neighbours),

which is the form of the stencils of Bertram et al. 2004 ("Generalized B-spline
subdivision-surface wavelets for geometry compression", IEEE TVCG 10(3)); on a regular grid the
face/edge/vertex stencils of that paper factor into 1-D steps along the two axes, so each level
is a pass over the rows then over the columns. At a boundary the mean runs over the one
neighbour there is (symmetric extension). Every step is invertible (``b ≠ 0``), so the inverse
transform reconstructs to float precision whatever the boundary or mask.

Bases (synthesis steps per axis, coarse to fine; analysis applies the inverses in reverse):

``linear`` (the author's choice, Brunton et al. 2014)
    ``even ← even − ¼ (d₋ + d₊)`` (update, a = −¼), ``odd ← odd + ½ (s₋ + s₊)`` (predict,
    a = ½): scaling functions are tensor-product hat functions, wavelets have one vanishing
    moment.
``cubic``
    ``even ← even − ⅜ (d₋ + d₊)`` (a = −⅜), ``odd ← odd + ½ (s₋ + s₊)`` (a = ½),
    ``even ← ½ even + ¼ (o₋ + o₊)`` (a = ¼, b = ½): with zero details this is exactly cubic
    B-spline subdivision; ⅜ makes the interior wavelet's integral vanish (derived by summing
    the synthesised samples of a unit detail).

All transforms are linear in the values, cost O(number of grid points) and work on any number of
trailing channels (``(H, W)`` or ``(H, W, 3)`` or ``(H, W, k)``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ..errors import FacespaceError

#: Synthesis steps per axis, coarse to fine: (parity class changed, a, b).
BASES: dict[str, tuple[tuple[str, float, float], ...]] = {
    "linear": (("even", -0.25, 1.0), ("odd", 0.5, 1.0)),
    "cubic": (("even", -0.375, 1.0), ("odd", 0.5, 1.0), ("even", 0.25, 0.5)),
}


@dataclass(frozen=True)
class _Step:
    """One lifting step on flat grid indices: ``x[t] = b x[t] + Σ_i w[:, i] x[nb[:, i]]``."""

    targets: np.ndarray      # (m,)
    neighbours: np.ndarray   # (m, 2)
    weights: np.ndarray      # (m, 2); 0 where a neighbour is missing
    b: float

    def apply(self, x: np.ndarray) -> None:
        w = self.weights.reshape(self.weights.shape + (1,) * (x.ndim - 1))
        x[self.targets] = (self.b * x[self.targets] + w[:, 0] * x[self.neighbours[:, 0]]
                           + w[:, 1] * x[self.neighbours[:, 1]])

    def apply_inverse(self, x: np.ndarray) -> None:
        w = self.weights.reshape(self.weights.shape + (1,) * (x.ndim - 1))
        x[self.targets] = (x[self.targets] - w[:, 0] * x[self.neighbours[:, 0]]
                           - w[:, 1] * x[self.neighbours[:, 1]]) / self.b

    def matrix(self, n: int) -> sp.csr_matrix:
        keep = np.ones(n, bool)
        keep[self.targets] = False
        rows = np.concatenate([np.flatnonzero(keep), self.targets, self.targets, self.targets])
        cols = np.concatenate([np.flatnonzero(keep), self.targets, self.neighbours[:, 0],
                               self.neighbours[:, 1]])
        vals = np.concatenate([np.ones(keep.sum()), np.full(len(self.targets), self.b),
                               self.weights[:, 0], self.weights[:, 1]])
        return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


#: The largest wavelet grid (points) a transform is built for; the thesis's is 129 × 193.
MAX_GRID_POINTS = 2 ** 22


def check_grid(base: tuple[int, int], levels: int) -> None:
    """Raise unless ``base`` (at least 2 × 2) refined ``levels`` (≥ 0) times gives at most
    :data:`MAX_GRID_POINTS` grid points."""
    if len(base) != 2 or min(base) < 2 or levels < 0:
        raise FacespaceError(f"wavelet grid needs a base of at least 2 × 2 points and "
                             f"levels ≥ 0, got {tuple(base)} and {levels}")
    if levels > 12 or max(base) > 4096 or np.prod(grid_shape(base, levels)) > MAX_GRID_POINTS:
        raise FacespaceError(f"wavelet grid of base {tuple(base)} refined {levels} times is "
                             f"larger than the limit of {MAX_GRID_POINTS} points")


def grid_shape(base: tuple[int, int], levels: int) -> tuple[int, int]:
    """``(rows, columns)`` of the finest grid for a base of ``(columns, rows)`` points."""
    w0, h0 = base
    return (2 ** levels * (h0 - 1) + 1, 2 ** levels * (w0 - 1) + 1)


class WaveletTransform:
    """Forward and inverse lifting transform on a ``base`` grid refined ``levels`` times.

    Parameters
    ----------
    base : (columns, rows) of the level-0 lattice, default (5, 7) as the author's tools.
    levels : number of refinements J (the author's tools: 5, giving 129 × 193 points).
    basis : ``"linear"`` or ``"cubic"``.
    """

    def __init__(self, base: tuple[int, int] = (5, 7), levels: int = 5, basis: str = "linear"):
        if basis not in BASES:
            raise FacespaceError(f"unknown wavelet basis {basis!r} (known: {', '.join(BASES)})")
        check_grid(base, levels)
        self.base, self.levels, self.basis = (int(base[0]), int(base[1])), int(levels), basis
        self.shape = grid_shape(self.base, self.levels)
        self.size = self.shape[0] * self.shape[1]
        self._synthesis = self._build_steps()

    # -- structure --------------------------------------------------------------------------
    def _axis_steps(self, stride: int, axis: int) -> list[_Step]:
        """Synthesis steps along ``axis`` (0: down columns, 1: along rows) on the lattice of
        spacing ``stride`` (the fine lattice of this level)."""
        h, w = self.shape
        rows = np.arange(0, h, stride)
        cols = np.arange(0, w, stride)
        line = cols if axis == 1 else rows
        across = rows if axis == 1 else cols
        n_line = len(line)
        pos = np.arange(n_line)

        def flat(i_line, i_across):
            if axis == 1:
                return across[i_across] * w + line[i_line]
            return line[i_line] * w + across[i_across]

        steps = []
        for parity, a, b in BASES[self.basis]:
            t_line = pos[(pos % 2 == 0) if parity == "even" else (pos % 2 == 1)]
            left, right = t_line - 1, t_line + 1
            has_l, has_r = left >= 0, right < n_line
            cnt = has_l.astype(float) + has_r
            wl = np.where(has_l, 2 * a / np.maximum(cnt, 1), 0.0)
            wr = np.where(has_r, 2 * a / np.maximum(cnt, 1), 0.0)
            left, right = np.where(has_l, left, t_line), np.where(has_r, right, t_line)
            ia = np.arange(len(across))
            tt = flat(t_line[None, :], ia[:, None]).ravel()
            nl = flat(left[None, :], ia[:, None]).ravel()
            nr = flat(right[None, :], ia[:, None]).ravel()
            m = len(ia)
            steps.append(_Step(tt, np.stack([nl, nr], 1), np.stack(
                [np.tile(wl, m), np.tile(wr, m)], 1), b))
        return steps

    def _build_steps(self) -> list[_Step]:
        steps = []
        for lev in range(1, self.levels + 1):            # coarse to fine
            stride = 2 ** (self.levels - lev)
            # analysis runs rows (axis 1) then columns (axis 0); synthesis undoes columns first
            steps += self._axis_steps(stride, 0) + self._axis_steps(stride, 1)
        return steps

    @cached_property
    def level(self) -> np.ndarray:
        """Level of each grid point's coefficient, ``(rows, columns)`` int: 0 for the scaling
        coefficients of the base lattice, ``j`` for the wavelets added by refinement ``j``."""
        h, w = self.shape
        i, j = np.mgrid[0:h, 0:w]
        out = np.full((h, w), self.levels, np.int16)
        for lev in range(self.levels - 1, -1, -1):
            s = 2 ** (self.levels - lev)
            out[(i % s == 0) & (j % s == 0)] = lev
        return out

    def lattice_coordinates(self) -> np.ndarray:
        """Per grid point its (row, column) on the lattice of its own level, (rows·cols, 2)."""
        h, w = self.shape
        i, j = np.mgrid[0:h, 0:w]
        s = 2 ** (self.levels - self.level.astype(int))
        return np.stack([(i // s).ravel(), (j // s).ravel()], 1)

    # -- transforms -------------------------------------------------------------------------
    def _check(self, values: np.ndarray) -> np.ndarray:
        v = np.asarray(values, float)
        if v.shape[:2] != self.shape:
            raise FacespaceError(f"grid values have shape {v.shape[:2]}, the transform expects "
                                 f"{self.shape}")
        return v.reshape((self.size,) + v.shape[2:]).copy()

    def forward(self, values: np.ndarray) -> np.ndarray:
        """Grid values ``(rows, cols, ...)`` → coefficients (same shape, in-place layout)."""
        x = self._check(values)
        for st in reversed(self._synthesis):
            st.apply_inverse(x)
        return x.reshape(np.shape(values))

    def inverse(self, coefficients: np.ndarray) -> np.ndarray:
        """Coefficients ``(rows, cols, ...)`` → grid values (same shape)."""
        x = self._check(coefficients)
        for st in self._synthesis:
            st.apply(x)
        return x.reshape(np.shape(coefficients))

    def synthesis_matrix(self) -> sp.csc_matrix:
        """The inverse transform as a sparse ``(points, coefficients)`` matrix: column ``k`` is
        the basis function of coefficient ``k`` sampled on the grid (its support is the
        column's pattern)."""
        n = self.size
        r = sp.identity(n, format="csr")
        for st in self._synthesis:
            r = st.matrix(n) @ r
        r = r.tocsc()
        r.eliminate_zeros()
        return r
