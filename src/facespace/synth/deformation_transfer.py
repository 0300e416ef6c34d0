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


def _frames(v: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-triangle frames [e1, e2, n/sqrt|n|] as columns, (t, 3, 3)."""
    e1 = v[triangles[:, 1]] - v[triangles[:, 0]]
    e2 = v[triangles[:, 2]] - v[triangles[:, 0]]
    n = np.cross(e1, e2)
    n /= np.sqrt(np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
    return np.stack([e1, e2, n], axis=2)


def deformation_gradients(rest: np.ndarray, deformed: np.ndarray, triangles: np.ndarray,
                          rest_inverse: np.ndarray | None = None) -> np.ndarray:
    """Per-triangle deformation gradients ``Ṽ V⁻¹`` with the fourth-vertex frame, (t, 3, 3).

    ``rest_inverse`` (t, 3, 3), the inverted rest frames, may be passed when many deformations
    of the same rest shape are processed.
    """
    inv = np.linalg.inv(_frames(np.asarray(rest, float), triangles)) if rest_inverse is None \
        else rest_inverse
    return _frames(np.asarray(deformed, float), triangles) @ inv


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
        shift = (np.asarray(source_deformed, float) - source_rest).mean(0)
        return self.apply_gradients(s[None], shift[None])[0]

    def apply_gradients(self, gradients: np.ndarray, mean_displacements: np.ndarray
                        ) -> np.ndarray:
        """Deformed targets for per-triangle deformation gradients (k, t, 3, 3).

        ``mean_displacements`` (k, 3) sets each result's translation. One sparse solve with
        ``3k`` right-hand sides; returns (k, n, 3).
        """
        k = len(gradients)
        b = gradients.transpose(1, 3, 0, 2).reshape(-1, 3 * k)  # row 3t+d, col 3j+c: S_jt[c, d]
        rhs = self._g.T @ (self._w[:, None] * b)
        x = np.empty((len(self.target), 3 * k))
        x[0] = np.tile(self.target[0], k)
        x[1:] = self._lu.solve(np.ascontiguousarray(rhs[1:] - self._pin_column * x[0]))
        x = x.reshape(-1, k, 3).transpose(1, 0, 2)
        shift = np.asarray(mean_displacements) - (x - self.target).mean(1)
        return x + shift[:, None, :]

    def transfer_deltas(self, source_rest: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """Transfer several blendshape deltas at once; returns target deltas, shape (k, n, 3)."""
        grads = np.stack([deformation_gradients(source_rest, source_rest + d, self.triangles)
                          for d in np.asarray(deltas)])
        return self.apply_gradients(grads, np.asarray(deltas).mean(1)) - self.target
