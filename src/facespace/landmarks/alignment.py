"""Aligning a sequence's first frame to the landmark model's mean face (spin images + RANSAC +
trimmed ICP, thesis Fig. 4.3)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import FacespaceError
from ..geometry.rigid import RigidTransform, icp_point_to_plane
from ..geometry.spin_images import align_by_spin_images
from .model import LandmarkModel


def align_first_frame(v: np.ndarray, t: np.ndarray, normals: np.ndarray, tree: cKDTree,
                       model: LandmarkModel, face_src: np.ndarray,
                       initial_pose: RigidTransform | None, seed: int, icp_iterations: int,
                       estimate_scale: bool) -> RigidTransform:
    """Model → scan pose of the first frame: spin images + RANSAC, then ICP (thesis Fig. 4.3).

    ICP moves the whole (subsampled) mean face onto the scan, trimmed; the rigid motion first,
    then, optionally, with a uniform scale as well (the scale is unstable far from the optimum).
    """
    if initial_pose is not None:
        to_model = initial_pose
    else:
        try:
            to_model = align_by_spin_images(v, t, model.mean_face, model.triangles, seed=seed)
        except FacespaceError as e:
            raise FacespaceError(f"frame 0: the initial alignment by spin images failed "
                                 f"({e.problem})") from None
    to_scan = to_model.inverse()
    if icp_iterations > 0:
        try:
            to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                         max_iterations=icp_iterations, trim=0.8,
                                         max_distance=10.0, tree=tree).transform
            if estimate_scale:
                to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                             max_iterations=icp_iterations, trim=0.8,
                                             max_distance=5.0, tree=tree,
                                             estimate_scale=True).transform
        except FacespaceError:
            raise FacespaceError("frame 0: the initial alignment failed (ICP found no overlap "
                                 "with the mean face)") from None
    return to_scan


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the axis-angle vector ``w`` (rad), Rodrigues' formula."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * kx @ kx
