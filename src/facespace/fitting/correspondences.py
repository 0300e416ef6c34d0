"""Correspondences between a template/model surface and a scan (kd-tree built once per scan)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import FacespaceError
from ..geometry.mesh import boundary_vertex_mask, vertex_normals
from ..geometry.proximity import point_cloud_normals


@dataclass
class Correspondences:
    """Per query point: whether it is valid, its projected target, the scan point index and the
    point-to-point distance (mm)."""

    valid: np.ndarray
    targets: np.ndarray
    index: np.ndarray
    distance: np.ndarray


class ScanSurface:
    """A scan prepared for correspondence search: kd-tree, unit normals, boundary mask.

    Built once per scan; every iteration of a fit only queries it.

    Parameters
    ----------
    vertices : ndarray, shape (m, 3), mm
    triangles : ndarray, shape (t, 3), optional
        Without triangles (a point cloud) normals come from PCA of 12 neighbours and there is
        no boundary.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray | None = None):
        self.vertices = np.asarray(vertices, float)
        if len(self.vertices) < 10:
            raise FacespaceError(f"scan has only {len(self.vertices)} points")
        self.triangles = None if triangles is None or len(triangles) == 0 else \
            np.asarray(triangles)
        if self.triangles is not None:
            self.normals = vertex_normals(self.vertices, self.triangles)
            bad = np.linalg.norm(self.normals, axis=1) == 0
            if bad.any():
                self.normals[bad] = point_cloud_normals(self.vertices)[bad]
        else:
            self.normals = point_cloud_normals(self.vertices)
        self.boundary = boundary_vertex_mask(len(self.vertices), self.triangles)
        self.tree = cKDTree(self.vertices)

    def correspond(self, points: np.ndarray, normals: np.ndarray | None = None,
                   max_distance: float = 10.0, max_angle_deg: float = 45.0,
                   reject_boundary: bool = True) -> Correspondences:
        """Nearest scan points of ``points`` with point-to-plane projected targets.

        A pair is rejected if the point-to-point distance exceeds ``max_distance`` mm, the angle
        between the normals exceeds ``max_angle_deg`` (cosine clamped to [0, 1], so opposite
        normals count as 90°, as in the author's tools), or the scan point is on the scan's
        boundary. The target is the foot of the query point on the scan point's tangent plane.
        """
        p = np.asarray(points, float)
        # threads pay off only for big queries (starting them costs ~0.5 ms)
        dist, idx = self.tree.query(p, workers=-1 if len(p) > 20000 else 1)
        q, nq = self.vertices[idx], self.normals[idx]
        valid = dist <= max_distance
        if normals is not None:
            cos = np.clip((np.asarray(normals) * nq).sum(1), 0.0, 1.0)
            valid &= cos >= np.cos(np.radians(max_angle_deg))
        if reject_boundary:
            valid &= ~self.boundary[idx]
        targets = p + ((q - p) * nq).sum(1, keepdims=True) * nq
        return Correspondences(valid, targets, idx, dist)
