"""Rigid alignment of a scan to a model's mean face or to a reference mesh: :func:`align`."""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import FacespaceError, about
from ..geometry.rigid import ICPResult, RigidTransform, icp_point_to_plane
from ..io.meshes import read_mesh
from .engine import input_name, landmarks_for, prepare_scan
from .static import align_scan_to_model, align_to_reference

#: Template regions that expressions move least: the ICP uses only these.
RIGID_REGIONS = ("forehead", "nose", "left_eye", "right_eye")


@dataclass
class AlignResult:
    """A scan aligned to a model.

    Attributes
    ----------
    scan_to_model : RigidTransform
        Maps scan coordinates into the model frame.
    vertices : ndarray, shape (m, 3)
        The scan in model coordinates (mm).
    triangles : ndarray or None
        The scan's triangles.
    landmarks_used : tuple of str
    icp : ICPResult or None
    warnings : list of str
    """

    scan_to_model: RigidTransform
    vertices: np.ndarray
    triangles: np.ndarray | None
    landmarks_used: tuple
    icp: ICPResult | None = None
    warnings: list = field(default_factory=list)

    def to_json(self) -> dict:
        """What ``facespace align --json`` writes."""
        icp = self.icp
        return {"scan_to_model": self.scan_to_model.as_dict(),
                "landmarks_used": list(self.landmarks_used),
                "icp": None if icp is None else {
                    "iterations": icp.iterations, "rms_mm": icp.rms_mm,
                    "inlier_fraction": icp.inlier_fraction, "converged": icp.converged},
                "warnings": list(self.warnings)}


def align(model, scan: Any, landmarks: Any = None, *, names: list[str] | None = None,
          scale: bool = False, reference: Any = None, icp_iterations: int | None = None,
          trim: float = 0.9) -> AlignResult:
    """Rigidly (or with ``scale``, similarly) align a scan to a model.

    Procrustes from named landmarks (default: the template's rigid set), then trimmed
    point-to-plane ICP of the model's rigid regions (forehead, nose, eyes) against the scan.

    Parameters
    ----------
    model : a model with a template (MultilinearModel, PCA or wavelet model)
    scan : path, Mesh, simulated scan, (vertices, triangles) or ndarray
        Millimetres, any pose.
    landmarks : dict or path, optional
        In scan coordinates (default: the scan's own).
    names : list of str, optional
        Landmarks of the Procrustes step.
    scale : bool
        Also estimate a scale.
    reference : path, Mesh or ndarray (n, 3), optional
        Align to this mesh in template topology (e.g. an earlier registration of the same
        person) instead of the model's mean face.
    icp_iterations : int, optional
        Default 30 with a reference, 0 against the mean face (whose shape differs).
    trim : float
        ICP inlier fraction.

    Returns
    -------
    AlignResult
    """
    prepared = prepare_scan(scan)
    lm = landmarks_for(model.template, landmarks, prepared)
    source = input_name(landmarks, prepared)
    with about(source):
        return _align(model, prepared, lm, reference, names, scale, icp_iterations, trim,
                      source)


def _align(model, prepared, lm, reference, names, scale, icp_iterations, trim,
           source) -> AlignResult:
    surf = prepared.surface
    tpl = model.template
    if reference is not None:
        ref_name = str(reference) if isinstance(reference, (str, os.PathLike)) else None
        mean = np.asarray(read_mesh(reference).vertices if ref_name else
                          getattr(reference, "vertices", reference), float)
        if mean.shape != (tpl.n_vertices, 3):
            raise FacespaceError(f"reference has {len(mean)} vertices, the template "
                                 f"{tpl.n_vertices}", ref_name)
        pose, used, notes = align_to_reference(mean, tpl, surf, lm, names, scale)
    else:
        pose, used, notes = align_scan_to_model(model, surf, lm, names, scale)
        mean = model.reconstruct()
    if icp_iterations is None:
        icp_iterations = 30 if reference is not None else 0
    rigid = np.zeros(tpl.n_vertices, bool)
    for r in RIGID_REGIONS:
        if r in tpl.region_names:
            rigid |= tpl.region_mask(r)
    if not rigid.any():
        rigid[:] = True
    icp = None
    if icp_iterations > 0:
        # the model's rigid region moves onto the scan (scan points beyond the face, e.g. the
        # neck, never pull); the scan -> model pose is the inverse of that motion
        icp = icp_point_to_plane(pose.inverse().apply(mean[rigid]), surf.vertices,
                                 surf.normals, max_iterations=icp_iterations, trim=trim,
                                 tree=surf.tree)
        pose = pose.compose(icp.transform.inverse())
    for n in prepared.notes:                     # about the scan
        warnings.warn(f"{prepared.name}: {n}" if prepared.name else n, stacklevel=2)
    for n in notes:                              # about the landmarks (dropped, contradictory)
        warnings.warn(f"{source}: {n}" if source else n, stacklevel=2)
    notes = list(prepared.notes) + list(notes)
    return AlignResult(pose, pose.apply(surf.vertices), surf.triangles, tuple(used), icp, notes)


__all__ = ["AlignResult", "RIGID_REGIONS", "align"]
