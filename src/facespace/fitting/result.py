"""The result of a static fit, the same type for every model kind."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..geometry.rigid import RigidTransform


def options_dict(options) -> dict:
    """An option dataclass as a JSON-ready dict (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(options).items()}


@dataclass
class FitResult:
    """A model fitted to one scan.

    Attributes
    ----------
    identity, expression : ndarray
        Coefficients. Global multilinear models: (m2,) and (m3,). Multilinear wavelet models:
        per wavelet coefficient (K, m2) and (K, m3); linear wavelet models (K, 3) and (K, 0).
    vertices : ndarray, shape (n, 3)
        The fitted face in template topology, in the scan's frame (mm).
    model_vertices : ndarray, shape (n, 3)
        The same face in the model's frame (mm).
    scan_to_model : RigidTransform
        The pose: maps scan coordinates into the model frame.
    iterations, evaluations : int
        Correspondence iterations and objective evaluations (0 where the fit has none).
    seconds : float
        Wall time (s): with :func:`facespace.fit`, scan preparation (validation, kd-tree,
        normals) plus fit; reading a file is not counted (``timings`` has all three).
    valid_fraction : float
        Fraction of model points matched to the scan in the last iteration.
    distance_mm : dict
        Summary of ``residuals`` (median, mean, p90, fraction_below_1mm).
    landmarks_used : tuple of str
        Landmarks of the initial alignment.
    warnings : list of str
        What the fit noticed about its input (also issued as Python warnings).
    residuals : ndarray, shape (n,)
        Distance of every fitted vertex to the nearest scan point (mm).
    kind : str
        The model kind (``"multilinear"``, ``"wavelet-multilinear"``, ``"wavelet-linear"``).
    preset : str
        ``"default"`` or ``"thesis"``.
    options : dict
        The options the fit ran with.
    timings : dict
        Seconds per stage, where the fit measures them.
    """

    identity: np.ndarray
    expression: np.ndarray
    vertices: np.ndarray
    model_vertices: np.ndarray
    scan_to_model: RigidTransform
    iterations: int
    evaluations: int
    seconds: float
    valid_fraction: float
    distance_mm: dict = field(default_factory=dict)
    landmarks_used: tuple[str, ...] = ()
    warnings: list = field(default_factory=list)
    residuals: np.ndarray | None = None
    kind: str = "multilinear"
    preset: str = "default"
    options: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    evaluations_per_call: list = field(default_factory=list)

    @property
    def model_to_scan(self) -> RigidTransform:
        """The inverse pose: model frame -> scan frame."""
        return self.scan_to_model.inverse()

    def report(self) -> dict:
        """The fit's JSON report without the ``model``/``scan`` names (see :meth:`to_json`)."""
        rep = {"kind": self.kind, "preset": self.preset}
        if self.kind == "multilinear":
            rep["identity_coefficients"] = np.asarray(self.identity).tolist()
            rep["expression_coefficients"] = np.asarray(self.expression).tolist()
        rep.update({"scan_to_model": self.scan_to_model.as_dict(),
                    "model_to_scan": self.model_to_scan.as_dict(),
                    "iterations": self.iterations, "evaluations": self.evaluations,
                    "evaluations_per_call": list(self.evaluations_per_call),
                    "seconds": self.seconds, "valid_fraction": self.valid_fraction,
                    "distance_to_scan_mm": self.distance_mm,
                    "landmarks_used": list(self.landmarks_used), "warnings": list(self.warnings),
                    "options": self.options, "timings": self.timings})
        return rep

    def to_json(self, model: str | None = None, scan: str | None = None) -> dict:
        """Exactly what ``facespace fit --json`` writes.

        Parameters
        ----------
        model, scan : str, optional
            Names (paths) of the model and the scan to record.
        """
        return {"model": None if model is None else str(model),
                "scan": None if scan is None else str(scan), **self.report()}
