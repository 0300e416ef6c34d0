"""Localised face models on surface wavelets (thesis §3.3 and chapter 5).

Both models decompose every registered training face into wavelet coefficients on the
subdivision grid of :mod:`facespace.wavelets` and learn one tiny statistical model *per
coefficient* ``k`` (a 3-vector in mm):

:class:`MultilinearWaveletModel` (thesis §5.1, Bolkart & Wuhrer 2015)
    the centred coefficients of all ``d2 × d3`` faces form a ``3 × d2 × d3`` tensor ``C_k``;
    HOSVD keeps ``m2 = m3 = 3`` components (eq. 5.1) and a coefficient is
    ``c_k = c̄_k + M_k ×2 w2,kᵀ ×3 w3,kᵀ`` (eq. 5.2).
:class:`LinearWaveletModel` (Brunton et al. 2014, thesis §3.3)
    PCA per coefficient: ``c_k = c̄_k + U_k r_k`` with the three eigenvectors of the covariance
    ``D_k`` (eqs. 3.5–3.6). With ``groups`` = expressions it is the *local multiple PCA*
    baseline of §5.3: one linear wavelet model per expression.

A face is reconstructed from all coefficients by the inverse wavelet transform (eq. 3.4), then
mapped from the grid to the template topology. Each file also embeds a global multilinear model
of the same training data (thesis eq. 3.15, ``30 × 7`` or the full rank if smaller), used by
the facespace initialisation of a fit (a global fit projected onto the local models). Models
are immutable values with ``save`` / ``load`` (plain ``.npz``, no pickle).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..data.database import FaceDatabase
from ..data.template import Template
from ..errors import FacespaceError
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from ..wavelets.colouring import support_colouring
from ..wavelets.grid import SubdivisionGrid
from ..wavelets.lifting import WaveletTransform, check_grid
from .multilinear import MultilinearModel, _ro

MWM_FORMAT = "facespace-multilinear-wavelet-model"
LWM_FORMAT = "facespace-linear-wavelet-model"
VERSION = 1


@dataclass(frozen=True, eq=False)
class WaveletSpace:
    """The wavelet transform and grid of a template, with the operators fitting needs.

    Parameters
    ----------
    template : Template
    reference : ndarray, shape (n, 3)
        A face in template topology (the training mean) for the grid → template map.
    base, levels, basis : as :class:`~facespace.wavelets.lifting.WaveletTransform`.
    colours : dict, optional
        Saved colourings of the coefficients for the fit (``"plain"``, ``"smooth"``: one
        colour per coefficient), so that a loaded model need not recompute them.
    """

    template: Template
    reference: np.ndarray
    base: tuple[int, int] = (5, 7)
    levels: int = 5
    basis: str = "linear"
    colours: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        check_grid(self.base, self.levels)
        ref = np.asarray(self.reference)
        if ref.shape != (self.template.n_vertices, 3) or not np.isfinite(ref).all():
            raise FacespaceError(f"wavelet space: the reference face must be finite "
                                 f"({self.template.n_vertices}, 3), got {ref.shape}")

    @cached_property
    def transform(self) -> WaveletTransform:
        return WaveletTransform(self.base, self.levels, self.basis)

    @cached_property
    def grid(self) -> SubdivisionGrid:
        return SubdivisionGrid(self.template.uv, self.template.triangles, self.transform.shape,
                               reference=self.reference)

    @property
    def size(self) -> int:
        return self.transform.size

    @cached_property
    def coefficient_level(self) -> np.ndarray:
        """Level of each coefficient (flat grid order), (size,) int."""
        return self.transform.level.ravel().astype(np.int64)

    @cached_property
    def synthesis(self) -> sp.csc_matrix:
        """Grid positions from coefficients, sparse (size, size) (inverse transform)."""
        return self.transform.synthesis_matrix()

    @cached_property
    def landmark_rows(self) -> sp.csr_matrix:
        """Bilinear rows reading every template vertex off the grid, (n, size)."""
        return self.grid.bilinear_matrix

    def to_grid(self, faces: np.ndarray) -> np.ndarray:
        """Template faces (N, n, 3) → complete grids (N, size, 3)."""
        f = np.asarray(faces, float)
        n = self.template.n_vertices
        stacked = f.transpose(1, 0, 2).reshape(n, -1)
        g = self.grid.fill(self.grid.to_grid_matrix @ stacked)
        return g.reshape(self.size, len(f), 3).transpose(1, 0, 2)

    def decompose(self, faces: np.ndarray) -> np.ndarray:
        """Template faces (N, n, 3) → wavelet coefficients (N, size, 3)."""
        g = self.to_grid(faces)
        h, w = self.transform.shape
        stacked = g.transpose(1, 0, 2).reshape(h, w, -1)
        c = self.transform.forward(stacked).reshape(self.size, len(g), 3)
        return c.transpose(1, 0, 2)

    def reconstruct_grid(self, coefficients: np.ndarray) -> np.ndarray:
        """Coefficients (size, 3) → grid positions (size, 3)."""
        h, w = self.transform.shape
        return self.transform.inverse(np.asarray(coefficients, float).reshape(h, w, 3)
                                      ).reshape(-1, 3)

    def to_template(self, grid_positions: np.ndarray) -> np.ndarray:
        return self.grid.to_template(grid_positions)

    def to_arrays(self) -> dict:
        return {"wavelet_base": np.array(self.base), "wavelet_levels": np.array(self.levels),
                "wavelet_basis": np.array(self.basis), "reference": self.reference,
                **{f"colours_{k}": v.astype(np.int16) for k, v in self.colours.items()},
                **self.template.to_arrays()}

    @classmethod
    def from_arrays(cls, a) -> "WaveletSpace":
        colours = {k[len("colours_"):]: np.asarray(a[k], np.int64) for k in a
                   if k.startswith("colours_")}
        return cls(Template.from_arrays(a), _ro(a["reference"]),
                   tuple(int(x) for x in a["wavelet_base"]), int(a["wavelet_levels"]),
                   str(a["wavelet_basis"]), colours)


def _precompute_colours(space: "WaveletSpace") -> None:
    """Colour the coefficients for the fit once, at build time (saved with the model)."""
    level = space.coefficient_level
    for name, reach in (("plain", 0), ("smooth", 2)):
        space.colours[name] = support_colouring(space.synthesis, space.transform.shape, level,
                                                reach)


def _global_model(db: FaceDatabase, components: tuple[int, int]) -> MultilinearModel:
    d2, d3 = db.n_identities, db.n_expressions
    return MultilinearModel.from_database(db, min(components[0], d2), min(components[1], d3))


def _global_arrays(model: MultilinearModel | None) -> dict:
    return {} if model is None else model.to_arrays("global_", quantize=True)


def _load_global(a, template: Template) -> MultilinearModel | None:
    return MultilinearModel.from_arrays(a, "global_", template) if "global_mean" in a else None


def _batched_top_eigvecs(gram: np.ndarray, m: int) -> np.ndarray:
    """Top-``m`` eigenvectors of a batch of symmetric matrices (K, d, d) → (K, d, m)."""
    _, vec = np.linalg.eigh(gram)
    return vec[:, :, ::-1][:, :, :m]


def _left_singular(a: np.ndarray, m: int) -> np.ndarray:
    """Top-``m`` left singular vectors of a batch (K, p, q), through the smaller Gram matrix."""
    k, p, q = a.shape
    if p <= q:
        return _batched_top_eigvecs(np.einsum("kij,klj->kil", a, a), m)
    v = _batched_top_eigvecs(np.einsum("kji,kjl->kil", a, a), m)        # (K, q, m)
    u = np.einsum("kpq,kqm->kpm", a, v)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return np.divide(u, norm, out=np.zeros_like(u), where=norm > 1e-12)


def per_coefficient_hosvd(coefficients: np.ndarray, m2: int, m3: int
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """HOSVD of many centred ``3 × d2 × d3`` tensors at once (thesis eq. 5.1).

    Parameters
    ----------
    coefficients : ndarray, shape (K, 3, d2, d3)
        Centred coefficients ``C_k``.
    m2, m3 : kept components per mode.

    Returns
    -------
    core (K, 3, m2, m3), u2 (K, d2, m2), u3 (K, d3, m3)
        ``C_k ≈ M_k ×2 U2,k ×3 U3,k``, exact when ``m2 = rank`` of mode 2 and ``m3`` of mode 3.
    """
    t = np.asarray(coefficients, np.float64)
    k, _, d2, d3 = t.shape
    u2 = _left_singular(t.transpose(0, 2, 1, 3).reshape(k, d2, 3 * d3), m2)
    u3 = _left_singular(t.transpose(0, 3, 1, 2).reshape(k, d3, 3 * d2), m3)
    return np.einsum("kcie,kia,keb->kcab", t, u2, u3), u2, u3


@dataclass(frozen=True, eq=False)
class MultilinearWaveletModel:
    """One ``3 × m2 × m3`` multilinear model per wavelet coefficient (thesis §5.1).

    Attributes
    ----------
    space : WaveletSpace
    mean : ndarray, shape (K, 3)
        ``c̄_k`` in mm (K = grid points = coefficients).
    core : ndarray, shape (K, 3, m2, m3)
        ``M_k``.
    identity_mean, expression_mean : ndarray, shapes (K, m2), (K, m3)
        Row means of ``U2,k``, ``U3,k``: the centres of the box prior.
    neutral_expression : ndarray, shape (K, m3)
        Row of ``U3,k`` of the neutral expression (the mean if the data has none).
    training_shape : (d2, d3)
    expression_labels, identity_ids : training labels.
    """

    space: WaveletSpace
    mean: np.ndarray
    core: np.ndarray
    identity_mean: np.ndarray
    expression_mean: np.ndarray
    neutral_expression: np.ndarray
    training_shape: tuple[int, int]
    expression_labels: tuple[str, ...] = ()
    identity_ids: tuple[str, ...] = ()
    global_model: MultilinearModel | None = None

    kind = "wavelet-multilinear"

    @property
    def template(self) -> Template:
        return self.space.template

    @property
    def n_identity_components(self) -> int:
        return self.core.shape[2]

    @property
    def n_expression_components(self) -> int:
        return self.core.shape[3]

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_database(cls, db: FaceDatabase, identity_components: int = 3,
                      expression_components: int = 3, *, base: tuple[int, int] = (5, 7),
                      levels: int = 5, basis: str = "linear", chunk: int = 2048,
                      global_components: tuple[int, int] = (30, 7)
                      ) -> "MultilinearWaveletModel":
        """Learn the model from a complete registered database (thesis §5.1).

        Parameters
        ----------
        db : FaceDatabase
            ``d2`` identities × ``d3`` expressions, all present, aligned.
        identity_components, expression_components : ``m2``, ``m3`` (thesis: 3 and 3; at most
            ``min(d2, 3 d3)`` and ``min(d3, 3 d2)``: full rank reconstructs the training
            coefficients exactly).
        base, levels, basis : the wavelet grid (author's tools: 5 × 7, 5 refinements to
            129 × 193, linear).
        global_components : (m2, m3) of the embedded global model.
        """
        x = db.data_tensor()                                     # (d2, d3, 3n)
        d2, d3 = x.shape[:2]
        m2 = int(min(identity_components, d2, 3 * d3))
        m3 = int(min(expression_components, d3, 3 * d2))
        if m2 < 1 or m3 < 1:
            raise FacespaceError("need at least one identity and one expression component")
        faces = x.reshape(d2 * d3, -1, 3)
        space = WaveletSpace(db.template, _ro(faces.mean(0)), tuple(base), int(levels), basis)
        coef = np.empty((space.size, 3, d2, d3), np.float32)
        for s in range(0, len(faces), 256):
            c = space.decompose(faces[s:s + 256])                 # (b, K, 3)
            idx = np.arange(s, min(s + 256, len(faces)))
            coef[:, :, idx // d3, idx % d3] = c.transpose(1, 2, 0)
        mean = coef.mean(axis=(2, 3))
        coef -= mean[:, :, None, None]
        k = space.size
        core = np.empty((k, 3, m2, m3))
        w2m, w3m, neu = np.empty((k, m2)), np.empty((k, m3)), np.empty((k, m3))
        ni = db.neutral_index
        for s in range(0, k, chunk):
            core[s:s + chunk], u2, u3 = per_coefficient_hosvd(coef[s:s + chunk], m2, m3)
            w2m[s:s + chunk], w3m[s:s + chunk] = u2.mean(1), u3.mean(1)
            neu[s:s + chunk] = u3[:, ni] if ni is not None else u3.mean(1)
        model = cls(space, _ro(mean), _ro(core), _ro(w2m), _ro(w3m), _ro(neu), (d2, d3),
                    tuple(db.expression_labels), tuple(db.identity_ids),
                    _global_model(db, global_components))
        _precompute_colours(model.space)
        return model

    # -- evaluation -------------------------------------------------------------------------
    def coefficient_values(self, w2: np.ndarray, w3: np.ndarray,
                           index: np.ndarray | slice = slice(None)) -> np.ndarray:
        """``c_k`` (eq. 5.2) for coefficients ``index``: (k, 3) from w2 (k, m2), w3 (k, m3)."""
        core = self.core[index]
        k, _, m2, m3 = core.shape
        p = (core.reshape(k, 3 * m2, m3) @ np.asarray(w3, float)[:, :, None]).reshape(k, 3, m2)
        return self.mean[index] + (p @ np.asarray(w2, float)[:, :, None])[..., 0]

    def reconstruct(self, w2: np.ndarray | None = None, w3: np.ndarray | None = None
                    ) -> np.ndarray:
        """Face in template topology (n, 3), mm; default the mean coefficients."""
        w2 = self.identity_mean if w2 is None else np.asarray(w2, float)
        w3 = self.expression_mean if w3 is None else np.asarray(w3, float)
        g = self.space.reconstruct_grid(self.coefficient_values(w2, w3))
        return self.space.to_template(g)

    def box_half_widths(self, c2: float, c3: float) -> tuple[float, float]:
        """Half side lengths of the box prior: ``c/√d`` per mode (untruncated d, as the
        author's tools)."""
        d2, d3 = self.training_shape
        return c2 / np.sqrt(d2), c3 / np.sqrt(d3)

    # -- files ------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write one versioned ``.npz`` (float32 arrays, compressed, no pickle), atomically."""
        return save_npz(path, compress=True, format=np.array(MWM_FORMAT),
                        version=np.array(VERSION), mean=self.mean.astype(np.float32),
                        core=self.core.astype(np.float32),
                        identity_mean=self.identity_mean.astype(np.float32),
                        expression_mean=self.expression_mean.astype(np.float32),
                        neutral_expression=self.neutral_expression.astype(np.float32),
                        training_shape=np.array(self.training_shape),
                        expression_labels=np.array(self.expression_labels),
                        identity_ids=np.array(self.identity_ids), **self.space.to_arrays(),
                        **_global_arrays(self.global_model))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MultilinearWaveletModel":
        def build(a):
            space = WaveletSpace.from_arrays(a)
            return cls(space, _ro(a["mean"]), _ro(a["core"]),
                       _ro(a["identity_mean"]), _ro(a["expression_mean"]),
                       _ro(a["neutral_expression"]),
                       tuple(int(x) for x in a["training_shape"]),
                       tuple(str(x) for x in a["expression_labels"]),
                       tuple(str(x) for x in a["identity_ids"]),
                       _load_global(a, space.template))

        return load_value(path, MWM_FORMAT, VERSION, build)


@dataclass(frozen=True, eq=False)
class LinearWaveletModel:
    """PCA per wavelet coefficient (Brunton et al. 2014; thesis eqs. 3.5–3.6), optionally one
    per group of training faces (``groups`` = expressions: the *local multiple PCA* of §5.3).

    Attributes
    ----------
    space : WaveletSpace
    mean : ndarray, shape (G, K, 3)
        ``c̄_k`` per group, mm.
    basis : ndarray, shape (G, K, 3, 3)
        ``U_k``: eigenvectors as columns, eigenvalues non-increasing.
    sigma : ndarray, shape (G, K, 3)
        Standard deviations (square roots of the eigenvalues of ``D_k``), mm.
    groups : tuple of str, length G
    """

    space: WaveletSpace
    mean: np.ndarray
    basis: np.ndarray
    sigma: np.ndarray
    groups: tuple[str, ...] = ("all",)
    global_model: MultilinearModel | None = None

    kind = "wavelet-linear"

    @property
    def template(self) -> Template:
        return self.space.template

    @classmethod
    def from_shapes(cls, faces_by_group: dict[str, np.ndarray], template: Template, *,
                    base: tuple[int, int] = (5, 7), levels: int = 5, basis: str = "linear",
                    global_model: MultilinearModel | None = None) -> "LinearWaveletModel":
        """Learn one linear wavelet model per group from faces (N_g, n, 3) in mm."""
        if not faces_by_group:
            raise FacespaceError("no training faces for the linear wavelet model")
        allf = np.concatenate([np.asarray(f, float) for f in faces_by_group.values()])
        space = WaveletSpace(template, _ro(allf.mean(0)), tuple(base), int(levels), basis)
        means, bases, sigmas = [], [], []
        for name, f in faces_by_group.items():
            c = space.decompose(np.asarray(f, float))            # (N, K, 3)
            mu = c.mean(0)
            d = c - mu
            cov = np.einsum("nki,nkj->kij", d, d) / len(c)       # eq. 3.5
            val, vec = np.linalg.eigh(cov)
            means.append(mu)
            bases.append(vec[:, :, ::-1])
            sigmas.append(np.sqrt(np.maximum(val[:, ::-1], 0)))
        model = cls(space, _ro(np.stack(means)), _ro(np.stack(bases)), _ro(np.stack(sigmas)),
                    tuple(faces_by_group), global_model)
        _precompute_colours(model.space)
        return model

    @classmethod
    def from_database(cls, db: FaceDatabase, per_expression: bool = False, **kw
                      ) -> "LinearWaveletModel":
        """One model over all present faces, or one per expression name (local multiple PCA;
        all intensities of an expression in one group)."""
        if per_expression:
            groups = {}
            for name in dict.fromkeys(db.expression_names):
                cols = [e for e, n in enumerate(db.expression_names) if n == name]
                groups[name] = np.concatenate([db.shapes[:, e][db.present[:, e]] for e in cols])
        else:
            groups = {"all": db.shapes[db.present]}
        kw.setdefault("global_model", _global_model(db, (30, 7)) if db.is_complete else None)
        return cls.from_shapes(groups, db.template, **kw)

    def group_index(self, group: str | None) -> int:
        if group is None:
            return 0
        name = group.rsplit("_", 1)[0] if group not in self.groups else group
        for g in (group, name, name.split("-")[0]):
            if g in self.groups:
                return self.groups.index(g)
        raise FacespaceError(f"no linear wavelet model for expression {group!r} (known: "
                             f"{', '.join(self.groups)})")

    def coefficient_values(self, r: np.ndarray, group: int = 0,
                           index: np.ndarray | slice = slice(None)) -> np.ndarray:
        """``c_k = c̄_k + U_k r_k`` (eq. 3.6) for coefficients ``index``: (k, 3)."""
        return self.mean[group][index] + np.einsum("kij,kj->ki", self.basis[group][index], r)

    def reconstruct(self, r: np.ndarray | None = None, group: int = 0) -> np.ndarray:
        r = np.zeros((self.space.size, 3)) if r is None else np.asarray(r, float)
        g = self.space.reconstruct_grid(self.coefficient_values(r, group))
        return self.space.to_template(g)

    def save(self, path: str | os.PathLike) -> Path:
        return save_npz(path, compress=True, format=np.array(LWM_FORMAT),
                        version=np.array(VERSION), mean=self.mean.astype(np.float32),
                        basis=self.basis.astype(np.float32), sigma=self.sigma.astype(np.float32),
                        groups=np.array(self.groups), **self.space.to_arrays(),
                        **_global_arrays(self.global_model))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LinearWaveletModel":
        def build(a):
            space = WaveletSpace.from_arrays(a)
            return cls(space, _ro(a["mean"]), _ro(a["basis"]), _ro(a["sigma"]),
                       tuple(str(x) for x in a["groups"]), _load_global(a, space.template))

        return load_value(path, LWM_FORMAT, VERSION, build)
