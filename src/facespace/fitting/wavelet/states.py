"""The per-coefficient parameters of a wavelet model fit and their exact small solves
(bilinear per coefficient, eq. 5.2; box-constrained alternation)."""
from __future__ import annotations

import numpy as np

from ...models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from ..qp import box_qp3


class MultilinearState:
    """Per-coefficient parameters of a :class:`MultilinearWaveletModel` fit."""

    def __init__(self, model: MultilinearWaveletModel, w2=None, w3=None):
        self.model = model
        self.w2 = np.array(model.identity_mean if w2 is None else w2, float)
        self.w3 = np.array(model.expression_mean if w3 is None else w3, float)

    def copy(self):
        return MultilinearState(self.model, self.w2, self.w3)

    def values(self, idx=slice(None)) -> np.ndarray:
        return self.model.coefficient_values(self.w2[idx], self.w3[idx], idx)

    def solve(self, idx, target, box, fix_identity=False, alternations=2) -> np.ndarray:
        """Move coefficients ``idx`` to the box-constrained minimiser of ‖c_k − τ_k‖²
        (alternating exact box QPs in w2 and w3); returns the new values (k, 3)."""
        m = self.model
        h2, h3 = m.box_half_widths(*box)
        core, mean = m.core[idx], m.mean[idx]
        base = target - mean
        w2, w3 = self.w2[idx], self.w3[idx]
        # the box never forces a jump: it is widened to contain the current value
        c2, c3 = m.identity_mean[idx], m.expression_mean[idx]
        lo2, hi2 = np.minimum(c2 - h2, w2), np.maximum(c2 + h2, w2)
        lo3, hi3 = np.minimum(c3 - h3, w3), np.maximum(c3 + h3, w3)
        k, _, a2, a3 = core.shape
        flat2 = core.reshape(k, 3 * a2, a3)                         # (k, 3·m2, m3)
        flat3 = core.transpose(0, 1, 3, 2).reshape(k, 3 * a3, a2)   # (k, 3·m3, m2)
        for _ in range(1 if fix_identity else alternations):
            if not fix_identity:
                p = (flat2 @ w3[:, :, None]).reshape(k, 3, a2)       # c − c̄ = P w2
                pt = p.transpose(0, 2, 1)
                w2 = box_qp3(pt @ p, (pt @ base[:, :, None])[..., 0], lo2, hi2, w2)
            q = (flat3 @ w2[:, :, None]).reshape(k, 3, a3)           # c − c̄ = Q w3
            qt = q.transpose(0, 2, 1)
            w3 = box_qp3(qt @ q, (qt @ base[:, :, None])[..., 0], lo3, hi3, w3)
        self.w2[idx], self.w3[idx] = w2, w3
        return mean + (q @ w3[:, :, None])[..., 0]


class LinearState:
    """Per-coefficient PCA coefficients of a :class:`LinearWaveletModel` fit (one group)."""

    def __init__(self, model: LinearWaveletModel, group: int = 0, r=None):
        self.model, self.group = model, group
        self.r = np.zeros((model.space.size, 3)) if r is None else np.array(r, float)

    def copy(self):
        return LinearState(self.model, self.group, self.r)

    def values(self, idx=slice(None)) -> np.ndarray:
        return self.model.coefficient_values(self.r[idx], self.group, idx)

    def solve(self, idx, target, box, fix_identity=False, alternations=1) -> np.ndarray:
        """Orthonormal basis: the box-constrained minimiser is the clipped projection."""
        m, g = self.model, self.group
        r = np.einsum("kij,ki->kj", m.basis[g][idx], target - m.mean[g][idx])
        half = box[0] * m.sigma[g][idx]
        cur = self.r[idx]
        self.r[idx] = np.clip(r, np.minimum(-half, cur), np.maximum(half, cur))
        return self.values(idx)
