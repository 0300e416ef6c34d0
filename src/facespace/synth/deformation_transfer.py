"""Deformation transfer of blendshapes onto new identities (Sumner & Popović 2004).

Source and target share the template topology, so the triangle correspondence is the identity.
For each source triangle the deformation gradient ``S = Ṽ V⁻¹`` is formed from two edges and the
scaled normal (the "fourth vertex" of Sumner & Popović, eq. 1 of their paper). The deformed
target minimises ``Σ_t A_t ‖J_t(x) − S_t‖²_F`` where ``J_t(x)`` is the gradient of the
piecewise-linear deformation on target triangle ``t`` (the gradient-domain form shown to be
equivalent by Botsch et al. 2006, "Deformation transfer for detail-preserving surface
editing"). The normal equations have the target's cotangent Laplacian as matrix, so one sparse LU
factorisation per identity serves all blendshapes. The Laplacian's null space (translation) is
removed by pinning vertex 0 during the solve; the result is then shifted so that its mean
displacement equals the source's.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..geometry.mesh import gradient_operator, triangle_areas


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray
                          ) -> np.ndarray:
    """Per-triangle deformation gradients ``Ṽ V⁻¹`` with the fourth-vertex frame, (t, 3, 3)."""
    def frame(v):
        e1 = v[triangles[:, 1]] - v[triangles[:, 0]]
        e2 = v[triangles[:, 2]] - v[triangles[:, 0]]
        n = np.cross(e1, e2)
        n /= np.sqrt(np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
        return np.stack([e1, e2, n], axis=2)  # columns
    v0, v1 = frame(np.asarray(rest, float)), frame(np.asarray(deformed, float))
    # S V = Ṽ  <=>  V^T S^T = Ṽ^T
    return np.linalg.solve(v0.transpose(0, 2, 1), v1.transpose(0, 2, 1)).transpose(0, 2, 1)


class DeformationTransfer:
    """Transfer deformations of a source mesh onto one target mesh of the same topology.

    Parameters
    ----------
    target : ndarray, shape (n, 3)
        Rest shape of the target (e.g. an identity's neutral face), mm.
    triangles : ndarray, shape (t, 3)

    Examples
    --------
    >>> dt = DeformationTransfer(identity_neutral, tris)              # doctest: +SKIP
    >>> smile = dt.transfer(generic_neutral, generic_neutral + smile_delta)  # doctest: +SKIP
    """

    def __init__(self, target: np.ndarray, triangles: np.ndarray):
        self.target = np.asarray(target, float)
        self.triangles = np.asarray(triangles)
        self._g = gradient_operator(self.target, self.triangles)
        self._w = np.repeat(triangle_areas(self.target, self.triangles), 3)
        lap = (self._g.T @ sp.diags(self._w) @ self._g).tocsc()
        self._pin_column = lap[1:, 0].toarray()          # coupling of the pinned vertex 0
        self._lu = splu(lap[1:, 1:].tocsc())

    def transfer(self, source_rest: np.ndarray, source_deformed: np.ndarray) -> np.ndarray:
        """Deformed target, shape (n, 3), mm."""
        s = deformation_gradients(source_rest, source_deformed, self.triangles)
        b = s.transpose(0, 2, 1).reshape(-1, 3)  # row 3t+d, column c = S_t[c, d]
        rhs = self._g.T @ (self._w[:, None] * b)
        x = np.empty_like(self.target)
        x[0] = self.target[0]
        x[1:] = self._lu.solve(rhs[1:] - self._pin_column * x[0])
        shift = (np.asarray(source_deformed, float) - source_rest).mean(0) \
            - (x - self.target).mean(0)
        return x + shift

    def transfer_deltas(self, source_rest: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """Transfer several blendshape deltas at once; returns target deltas, shape (k, n, 3)."""
        return np.stack([self.transfer(source_rest, source_rest + d) - self.target
                         for d in np.asarray(deltas)])
