"""A small tensor-algebra core: unfold, fold and mode products (Kolda & Bader 2009).

Modes are numbered from 0 in code (the thesis numbers them from 1: its mode 2, identity, is
axis 1 here when the tensor is laid out ``(3n, d2, d3)``).
"""
from __future__ import annotations

import numpy as np


def unfold(tensor: np.ndarray, mode: int) -> np.ndarray:
    """Mode-``mode`` unfolding: the mode fibres as columns, shape (d_mode, prod(others))."""
    return np.moveaxis(tensor, mode, 0).reshape(tensor.shape[mode], -1)


def fold(matrix: np.ndarray, mode: int, shape: tuple[int, ...]) -> np.ndarray:
    """Inverse of :func:`unfold` for a tensor of the given ``shape``."""
    full = (shape[mode],) + tuple(s for i, s in enumerate(shape) if i != mode)
    return np.moveaxis(matrix.reshape(full), 0, mode)


def mode_dot(tensor: np.ndarray, matrix: np.ndarray, mode: int) -> np.ndarray:
    """n-mode product ``tensor ×_mode matrix`` (thesis eq. 3.8); ``matrix`` is (m, d_mode).

    A vector (d_mode,) contracts the mode away.
    """
    m = np.asarray(matrix)
    out = np.tensordot(m, tensor, axes=([m.ndim - 1], [mode]))
    return out if m.ndim == 1 else np.moveaxis(out, 0, mode)


def multi_mode_dot(tensor: np.ndarray, matrices, modes) -> np.ndarray:
    """Successive mode products with several matrices (order irrelevant, eq. 3.9)."""
    out = tensor
    # contract vectors last-mode-first so that remaining mode numbers stay valid
    for mat, mode in sorted(zip(matrices, modes), key=lambda p: -p[1]):
        out = mode_dot(out, mat, mode)
    return out
