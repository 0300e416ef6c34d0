"""Aligning a sequence's first frame to the landmark model's mean face (spin images + RANSAC +
trimmed ICP, thesis Fig. 4.3)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..errors import FacespaceError
from ..geometry.rigid import RigidTransform, icp_point_to_plane
from ..geometry.spin_images import spin_image_alignments
from .model import LandmarkModel


def mean_face_points(model: LandmarkModel, count: int) -> np.ndarray:
    """An even subsample of about ``count`` points of the model's mean face (k, 3), mm: what the
    first frame's ICP moves onto the scan."""
    return model.mean_face[::max(1, len(model.mean_face) // max(count, 1))]


def align_first_frame(v: np.ndarray, t: np.ndarray, normals: np.ndarray, tree: cKDTree,
                      model: LandmarkModel, face_src: np.ndarray,
                      initial_pose: RigidTransform | None, seed: int, icp_iterations: int,
                      estimate_scale: bool, restarts: int = 1, hypotheses: int = 1,
                      trim: float = 0.8, spin_icp_iterations: int = 10,
                      margin_mm: float = 0.2, fallback_restarts: int = 6) -> RigidTransform:
    """Model → scan pose of the first frame: spin images + RANSAC, then ICP (thesis Fig. 4.3).

    ICP moves the whole (subsampled) mean face onto the scan, trimmed (``trim``); the rigid
    motion first, then, optionally, with a uniform scale as well (the scale is unstable far
    from the optimum). With ``restarts`` > 1 or ``hypotheses`` > 1 (facespace), the spin-image
    alignment (:func:`~facespace.geometry.spin_images.spin_image_alignments`) runs with the
    seeds ``seed … seed + restarts − 1``, each giving up to ``hypotheses`` alternatives; every
    alternative is refined so, and the one whose ``trim`` closest mean-face points lie nearest
    the scan (mean distance) wins if it beats the first seed's best by more than ``margin_mm``
    (a single RANSAC run sometimes matched a face upside down, 0.5-0.7 mm worse; a face of
    another shape than the mean's fits every nearby pose about equally well, and the small
    differences then say nothing).
    ``spin_icp_iterations`` bounds the ICP inside each spin-image alignment (scan samples onto
    the mean face), before the mean face's own ICP. Where every seed fails (RANSAC finds no
    consistent subset, or too little overlap after the spin-image stage's ICP), up to
    ``fallback_restarts`` further seeds are tried,
    one at a time until one succeeds (facespace; one validation first frame in 72 failed all
    three seeds and aligned with the fourth).
    """
    if initial_pose is not None:
        starts = [initial_pose]
    else:
        starts, problem = [], ""
        n_seeds = max(1, int(restarts))
        for k in range(n_seeds + max(0, int(fallback_restarts))):
            if k >= n_seeds and starts:
                break
            try:
                starts += [h for h, _ in spin_image_alignments(
                    v, t, model.mean_face, model.triangles, seed=seed + k,
                    hypotheses=hypotheses, icp_iterations=spin_icp_iterations)]
            except FacespaceError as e:
                problem = problem or e.problem
        if not starts:
            raise FacespaceError(f"frame 0: the initial alignment by spin images failed "
                                 f"({problem})")
    best, best_score = None, np.inf
    for start in starts:
        to_scan = start.inverse()
        if icp_iterations > 0:
            try:
                to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                             max_iterations=icp_iterations, trim=trim,
                                             max_distance=10.0, tree=tree).transform
                if estimate_scale:
                    to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                                 max_iterations=icp_iterations, trim=trim,
                                                 max_distance=5.0, tree=tree,
                                                 estimate_scale=True).transform
            except FacespaceError:
                continue
        if len(starts) == 1:
            return to_scan
        dist, _ = tree.query(to_scan.apply(face_src))
        score = float(np.sort(dist)[:max(1, int(trim * len(dist)))].mean())
        if best is None:
            best, best_score, first_score = to_scan, score, score
        elif score < best_score and score < first_score - margin_mm:
            best, best_score = to_scan, score
    if best is None:
        raise FacespaceError("frame 0: the initial alignment failed (ICP found no overlap "
                             "with the mean face)")
    return best


def rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the axis-angle vector ``w`` (rad), Rodrigues' formula."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * kx @ kx
