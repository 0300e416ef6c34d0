"""FaceDatabase: registered faces, identity x expression, in template topology."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import FacespaceError
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from ..io.validate import MIN_FULL_FACE_EXTENT_MM, unit_problem
from .template import Template

FORMAT = "facespace-face-database"
VERSION = 1


def expression_label(name: str, intensity: int) -> str:
    """``"neutral"`` for intensity 0, else ``"<name>_<intensity>"``."""
    return name if intensity == 0 else f"{name}_{intensity}"


@dataclass(frozen=True, eq=False)
class FaceDatabase:
    """Registered, spatially aligned faces of ``I`` identities in ``E`` expressions.

    Attributes
    ----------
    shapes : ndarray, shape (I, E, n, 3)
        Vertex positions in mm, in template topology. Entries where ``present`` is False are
        undefined (stored as NaN).
    present : ndarray of bool, shape (I, E)
        Which shapes exist.
    identity_ids : tuple of str, length I
    expression_names : tuple of str, length E
        E.g. ``neutral``, ``happiness``.
    expression_intensities : ndarray of int, shape (E,)
        0 for neutral, 1..4 for BU-3DFE-style intensity levels.
    template : Template
    ground_truth : dict str -> ndarray
        Optional generating values of synthetic data (coefficients, landmark positions).

    Examples
    --------
    >>> db = FaceDatabase.load("db.npz")                  # doctest: +SKIP
    >>> db.shapes.shape, db.expression_labels[:2]         # doctest: +SKIP
    ((30, 7, 6706, 3), ('neutral', 'anger_1'))
    """

    shapes: np.ndarray
    present: np.ndarray
    identity_ids: tuple[str, ...]
    expression_names: tuple[str, ...]
    expression_intensities: np.ndarray
    template: Template
    ground_truth: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self):
        set_ = object.__setattr__
        shapes = np.asarray(self.shapes)
        if shapes.dtype not in (np.float32, np.float64):
            shapes = shapes.astype(np.float64)
        set_(self, "shapes", shapes)
        set_(self, "present", np.asarray(self.present, dtype=bool))
        set_(self, "identity_ids", tuple(map(str, self.identity_ids)))
        set_(self, "expression_names", tuple(map(str, self.expression_names)))
        set_(self, "expression_intensities",
             np.asarray(self.expression_intensities, dtype=np.int64))
        set_(self, "ground_truth", dict(self.ground_truth))
        if shapes.ndim != 4 or shapes.shape[3] != 3:
            raise FacespaceError(f"database shapes must be (I, E, n, 3), got {shapes.shape}")
        I, E, n, _ = shapes.shape  # noqa: E741
        if self.present.shape != (I, E):
            raise FacespaceError(f"present mask must be {(I, E)}, got {self.present.shape}")
        if len(self.identity_ids) != I or len(self.expression_names) != E \
                or self.expression_intensities.shape != (E,):
            raise FacespaceError("identity ids / expression labels do not match the shapes array")
        if n != self.template.n_vertices:
            raise FacespaceError(f"shapes have {n} vertices but the template has "
                                 f"{self.template.n_vertices}")
        if not np.isfinite(shapes[self.present]).all():
            raise FacespaceError("database has NaN or infinite coordinates in present shapes")
        if self.present.any():
            first = shapes[self.present][0]
            problem = unit_problem(float(np.ptp(first, axis=0).max()), MIN_FULL_FACE_EXTENT_MM)
            if problem:
                raise FacespaceError(f"database shapes: {problem}")
        if len(set(self.expression_labels)) != E:
            raise FacespaceError("expression labels (name + intensity) are not unique")
        if len(set(self.identity_ids)) != I:
            raise FacespaceError("identity ids are not unique")
        true = self.ground_truth.get("gt_shapes")
        if true is not None and (np.shape(true) != shapes.shape
                                 or not np.isfinite(np.asarray(true)[self.present]).all()):
            raise FacespaceError(f"ground-truth shapes (true correspondence) must be finite "
                                 f"with the shapes' shape {shapes.shape}, got {np.shape(true)}")
        shapes.setflags(write=False)
        self.present.setflags(write=False)

    # -- views -----------------------------------------------------------------------------
    @property
    def n_identities(self) -> int:
        return self.shapes.shape[0]

    @property
    def n_expressions(self) -> int:
        return self.shapes.shape[1]

    @property
    def n_vertices(self) -> int:
        return self.shapes.shape[2]

    @property
    def expression_labels(self) -> tuple[str, ...]:
        """One label per expression column, e.g. ``neutral``, ``happiness_2``."""
        return tuple(expression_label(n, int(k))
                     for n, k in zip(self.expression_names, self.expression_intensities))

    @property
    def true_shapes(self) -> np.ndarray:
        """The faces in true correspondence, (I, E, n, 3) mm: ``ground_truth["gt_shapes"]``
        where the stored shapes are drifted registrations (synthetic worlds, issue #11), else
        the shapes themselves. What a scanner sees and what errors are measured against."""
        gt = self.ground_truth.get("gt_shapes")
        return self.shapes if gt is None else np.asarray(gt)

    @property
    def is_complete(self) -> bool:
        return bool(self.present.all())

    @property
    def neutral_index(self) -> int | None:
        """Column of the expression named ``neutral``, or None."""
        return self.expression_names.index("neutral") if "neutral" in self.expression_names \
            else None

    def expression_index(self, label: str) -> int:
        """Column of an expression label (``happiness_2``) or a unique name (``neutral``)."""
        labels = self.expression_labels
        if label in labels:
            return labels.index(label)
        hits = [j for j, n in enumerate(self.expression_names) if n == label]
        if len(hits) == 1:
            return hits[0]
        raise FacespaceError(f"unknown or ambiguous expression {label!r} "
                             f"(have: {', '.join(labels)})")

    def identity_index(self, ident: str | int) -> int:
        """Row of an identity id (or an integer row)."""
        if isinstance(ident, (int, np.integer)):
            if not 0 <= ident < self.n_identities:
                raise FacespaceError(f"identity {ident} out of range 0..{self.n_identities - 1}")
            return int(ident)
        if ident in self.identity_ids:
            return self.identity_ids.index(ident)
        raise FacespaceError(f"unknown identity {ident!r}")

    def subset(self, identities: Sequence[int] | None = None,
               expressions: Sequence[int] | None = None) -> "FaceDatabase":
        """A new database with the given identity rows and expression columns."""
        ii = np.arange(self.n_identities) if identities is None else np.asarray(identities)
        ee = np.arange(self.n_expressions) if expressions is None else np.asarray(expressions)
        gt = {}
        for k, v in self.ground_truth.items():
            if v.ndim >= 2 and v.shape[:2] == self.present.shape:
                gt[k] = v[np.ix_(ii, ee)]
            elif v.ndim >= 1 and v.shape[0] == self.n_identities:
                gt[k] = v[ii]
            elif v.ndim == 0:
                gt[k] = v                                    # scalars: seed, spec, drift
        return FaceDatabase(self.shapes[np.ix_(ii, ee)], self.present[np.ix_(ii, ee)],
                            [self.identity_ids[i] for i in ii],
                            [self.expression_names[j] for j in ee],
                            self.expression_intensities[ee], self.template, gt)

    def data_tensor(self, dtype=np.float64) -> np.ndarray:
        """Shapes as an array (I, E, 3n); raises if shapes are missing."""
        if not self.is_complete:
            miss = int((~self.present).sum())
            raise FacespaceError(f"database has {miss} missing shape(s); a multilinear model "
                                 "needs a complete identity x expression grid")
        return self.shapes.reshape(self.n_identities, self.n_expressions, -1).astype(dtype)

    # -- files -----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike, compress: bool = False) -> Path:
        """Write the database to one ``.npz`` file (plain arrays, no pickle), atomically."""
        arrays = dict(
            format=np.array(FORMAT), version=np.array(VERSION),
            shapes=self.shapes, present=self.present,
            identity_ids=np.array(self.identity_ids),
            expression_names=np.array(self.expression_names),
            expression_intensities=self.expression_intensities,
            **self.template.to_arrays(),
            **{f"gt_{k}": np.asarray(v) for k, v in self.ground_truth.items()},
        )
        return save_npz(path, compress=compress, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FaceDatabase":
        """Read a database written by :meth:`save`."""
        path = Path(path)
        return load_value(path, FORMAT, VERSION, lambda a: cls(
            a["shapes"], a["present"], a["identity_ids"], a["expression_names"],
            a["expression_intensities"], Template.from_arrays(a),
            {k[3:]: v for k, v in a.items() if k.startswith("gt_")}),
            nonfinite=("shapes", "gt_"))

