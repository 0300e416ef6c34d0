"""The thesis author's binary ``.lmm`` multilinear wavelet model files.

Layout (little-endian; every count an 8-byte unsigned integer; facts from the published tools,
``../shared/reference/bolkart-tools-notes.md`` §1.4):

* header, 5 counts: base width (5), base height (7), levels (6: the base lattice and its 5
  refinements), full width (129), full height (193);
* for each of the ``W·H`` coefficients, in full-resolution grid order (column index fastest):
  a count ``K``, ``K`` float64 synthesis weights and ``K`` grid-vertex indices — the column of
  the sparse synthesis operator (grid vertex ``idx`` receives ``weight × coefficient value``);
* then for each coefficient its multilinear model: ``N`` (3), the ``N`` mode dimensions
  ``(3, d2, d3)``, the ``N`` truncated dimensions ``(3, m2, m3)``, the element count ``S`` and
  ``S`` float64 tensor values (``3 × m2 × m3``, first index fastest), the singular values of
  modes 2 and 3 (``m2`` then ``m3`` float64), the coefficient's mean (3 float64) and its mean
  weights (``m2 + m3`` float64).

There is no neutral expression in the format. This module knows grids and tensors, not faces:
:mod:`facespace.models.exchange` turns the values into a model.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import FacespaceError
from .atomic import atomic_path
from .validate import existing_file

#: ``.lmm`` files hold ~25 k small models; larger grids are refused before allocating
MAX_LMM_BYTES = 4 << 30
_U8 = np.dtype("<u8")
_F8 = np.dtype("<f8")


@dataclass(frozen=True)
class WaveletModelFile:
    """The values of a ``.lmm`` file.

    Attributes
    ----------
    base : (width, height) of the level-0 lattice.
    levels : int
        Lattices in the hierarchy (the author's count: base plus refinements, 6 for 129 × 193).
    full : (width, height) of the finest grid.
    synthesis : scipy.sparse.csc_matrix, shape (W·H, W·H)
        Grid positions from coefficient values: column ``c`` holds coefficient ``c``'s weights.
    training_shape : (d2, d3)
    core : ndarray, shape (K, 3, m2, m3)
        Per-coefficient tensors, the file's units.
    singular_values : ndarray, shape (K, m2 + m3)
    mean : ndarray, shape (K, 3)
    mean_weights : ndarray, shape (K, m2 + m3)
        ``(w̄2, w̄3)`` per coefficient.
    """

    base: tuple[int, int]
    levels: int
    full: tuple[int, int]
    synthesis: sp.csc_matrix
    training_shape: tuple[int, int]
    core: np.ndarray
    singular_values: np.ndarray
    mean: np.ndarray
    mean_weights: np.ndarray

    @property
    def size(self) -> int:
        return self.full[0] * self.full[1]


def _record_dtype(m2: int, m3: int) -> np.dtype:
    return np.dtype([("n", _U8), ("dims", _U8, 3), ("trunc", _U8, 3), ("s", _U8),
                     ("tensor", _F8, 3 * m2 * m3), ("sv", _F8, m2 + m3), ("mean", _F8, 3),
                     ("weights", _F8, m2 + m3)])


class _Reader:
    def __init__(self, data: bytes, path: Path):
        self.data, self.pos, self.path = data, 0, path

    def take(self, dtype: np.dtype, count: int, what: str) -> np.ndarray:
        end = self.pos + dtype.itemsize * count
        if count < 0 or end > len(self.data):
            raise FacespaceError(f"truncated: the file ends inside {what} (byte {self.pos})",
                                 self.path)
        out = np.frombuffer(self.data, dtype, count, self.pos)
        self.pos = end
        return out


def read_wavelet_model(path: str | os.PathLike) -> WaveletModelFile:
    """Read a ``.lmm`` file (see the module docstring).

    Raises
    ------
    FacespaceError
        One line naming the file and the problem (truncation, a grid that does not match its
        base, out-of-range indices, component counts that differ between coefficients, NaN).
    """
    path = existing_file(path, ".lmm model", MAX_LMM_BYTES)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise FacespaceError(f"cannot read .lmm model ({e.strerror})", path) from None
    r = _Reader(data, path)
    bw, bh, levels, fw, fh = (int(x) for x in r.take(_U8, 5, "the header"))
    if not (2 <= bw <= 4096 and 2 <= bh <= 4096 and 1 <= levels <= 13):
        raise FacespaceError(f"implausible header: base {bw} × {bh}, {levels} levels", path)
    step = 2 ** (levels - 1)
    if (fw, fh) != (step * (bw - 1) + 1, step * (bh - 1) + 1):
        raise FacespaceError(f"a {bw} × {bh} base over {levels} levels is "
                             f"{step * (bw - 1) + 1} × {step * (bh - 1) + 1}, the header says "
                             f"{fw} × {fh}", path)
    size = fw * fh
    if size > 1 << 22:
        raise FacespaceError(f"a {fw} × {fh} grid is larger than the limit of 2^22 points", path)
    rows, vals, ptr = [], [], np.zeros(size + 1, np.int64)
    for c in range(size):
        k = int(r.take(_U8, 1, f"coefficient {c}'s synthesis count")[0])
        if k > size:
            raise FacespaceError(f"coefficient {c} lists {k} synthesis weights for a grid of "
                                 f"{size} points", path)
        vals.append(r.take(_F8, k, f"coefficient {c}'s synthesis weights"))
        rows.append(r.take(_U8, k, f"coefficient {c}'s synthesis indices"))
        ptr[c + 1] = ptr[c] + k
    idx = np.concatenate(rows) if rows else np.zeros(0, _U8)
    weights = np.concatenate(vals) if vals else np.zeros(0)
    if len(idx) and int(idx.max()) >= size:
        raise FacespaceError(f"a synthesis index {int(idx.max())} is outside the grid of {size} "
                             "points", path)
    if not np.isfinite(weights).all():
        raise FacespaceError("synthesis weights have NaN or infinite values", path)
    synthesis = sp.csc_matrix((weights, idx.astype(np.int64), ptr), shape=(size, size))
    head = r.take(_U8, 8, "the first coefficient model")
    r.pos -= 8 * _U8.itemsize
    n, d1, d2, d3, t1, m2, m3 = (int(x) for x in head[:7])
    if n != 3 or d1 != 3 or t1 != 3 or not (1 <= m2 <= d2 and 1 <= m3 <= d3) \
            or m2 * m3 > 1 << 16:
        raise FacespaceError(f"coefficient 0's model is not 3 × {d2} × {d3} truncated to "
                             f"3 × m2 × m3 (header {[int(x) for x in head]})", path)
    rec = r.take(_record_dtype(m2, m3), size, "the coefficient models")
    want = np.array([3, 3, d2, d3, 3, m2, m3, 3 * m2 * m3], np.uint64)
    got = np.column_stack([rec["n"], rec["dims"], rec["trunc"], rec["s"]])
    bad = np.flatnonzero((got != want).any(1))
    if len(bad):
        raise FacespaceError(f"coefficient {bad[0]}'s model has other dimensions than "
                             f"coefficient 0's ({[int(x) for x in got[bad[0]]]}); facespace "
                             "needs one m2 × m3 for all", path)
    if r.pos != len(data):
        raise FacespaceError(f"{len(data) - r.pos} bytes after the last coefficient model",
                             path)
    for name in ("tensor", "sv", "mean", "weights"):
        if not np.isfinite(rec[name]).all():
            raise FacespaceError(f"coefficient models' {name} have NaN or infinite values",
                                 path)
    core = rec["tensor"].reshape(size, m3, m2, 3).transpose(0, 3, 2, 1)
    return WaveletModelFile((bw, bh), levels, (fw, fh), synthesis, (d2, d3),
                            np.ascontiguousarray(core), rec["sv"].copy(), rec["mean"].copy(),
                            rec["weights"].copy())


def write_wavelet_model(path: str | os.PathLike, model: WaveletModelFile) -> Path:
    """Write ``model`` as a ``.lmm`` file, atomically."""
    size = model.size
    core = np.asarray(model.core, np.float64)
    k, _, m2, m3 = core.shape
    if k != size or model.synthesis.shape != (size, size):
        raise FacespaceError(f"{k} coefficient models for a grid of {size} points")
    syn = sp.csc_matrix(model.synthesis)
    syn.sort_indices()
    parts = [np.array([*model.base, model.levels, *model.full], _U8).tobytes()]
    for c in range(size):
        lo, hi = syn.indptr[c], syn.indptr[c + 1]
        parts += [np.array([hi - lo], _U8).tobytes(), syn.data[lo:hi].astype(_F8).tobytes(),
                  syn.indices[lo:hi].astype(_U8).tobytes()]
    rec = np.zeros(size, _record_dtype(m2, m3))
    rec["n"] = 3
    rec["dims"] = (3, *model.training_shape)
    rec["trunc"] = (3, m2, m3)
    rec["s"] = 3 * m2 * m3
    rec["tensor"] = core.transpose(0, 3, 2, 1).reshape(size, -1)
    rec["sv"] = model.singular_values
    rec["mean"] = model.mean
    rec["weights"] = model.mean_weights
    parts.append(rec.tobytes())
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(b"".join(parts))
    return Path(path)


__all__ = ["WaveletModelFile", "read_wavelet_model", "write_wavelet_model"]
