"""A small vectorised z-buffer rasteriser used to simulate range scanners.

Triangles are projected by a pinhole camera; every pixel centre covered by a triangle is a
candidate, the nearest candidate per pixel wins, and the exact intersection of the pixel's ray
with the winning triangle's plane gives the 3D point (so depth is exact, not interpolated).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    """Pinhole camera looking along its +z axis.

    ``rotation`` maps world directions into camera coordinates, ``position`` is the camera
    centre in world coordinates (mm). Pixel ``(i, j)`` (row, column) looks along
    ``((j - cx)·pitch/distance, (i - cy)·pitch/distance, 1)`` with image rows going *up* (+y).
    ``pitch`` is the pixel size in mm at ``distance`` mm from the camera.
    """

    rotation: np.ndarray
    position: np.ndarray
    distance: float
    pitch: float
    width: int
    height: int

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        return (np.asarray(points) - self.position) @ self.rotation.T

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points) @ self.rotation + self.position

    def project(self, pc: np.ndarray) -> np.ndarray:
        """Camera-frame points (k, 3) -> continuous pixel coordinates (k, 2) as (col, row)."""
        f = self.distance / self.pitch
        z = np.maximum(pc[:, 2], 1e-6)
        return np.stack([pc[:, 0] / z * f + (self.width - 1) / 2,
                         pc[:, 1] / z * f + (self.height - 1) / 2], axis=1)

    def rays(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Unit ray directions (k, 3) in camera coordinates for pixel centres."""
        f = self.distance / self.pitch
        d = np.stack([(cols - (self.width - 1) / 2) / f, (rows - (self.height - 1) / 2) / f,
                      np.ones(len(cols))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def look_at(target: np.ndarray, azimuth_deg: float, elevation_deg: float, distance: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (world -> camera) and position of a camera ``distance`` mm from ``target``,
    placed in front of a face (+z) turned by ``azimuth`` about +y (positive: from the subject's
    left) and raised by ``elevation``."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    back = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    pos = np.asarray(target, float) + distance * back
    fwd = -back                                            # camera +z
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, fwd)
    right /= np.linalg.norm(right)
    true_up = np.cross(fwd, right)
    # camera axes: x = -right (image columns grow towards world +x for a frontal view),
    # y = up, z = forward
    rot = np.stack([-right, true_up, fwd])
    if np.linalg.det(rot) < 0:
        rot[0] *= -1
    return rot, pos


def rasterize(camera: Camera, vertices: np.ndarray, triangles: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest triangle per pixel.

    Returns ``(rows, cols, triangle)`` of the covered pixels (each pixel once).
    """
    pc = camera.to_camera(vertices)
    uv = camera.project(pc)
    t = np.asarray(triangles)
    tri_uv = uv[t]                                          # (T, 3, 2)
    tri_z = pc[t][:, :, 2]
    ok = (tri_z > 1.0).all(1)
    lo = np.floor(tri_uv.min(1)).astype(np.int64) + 1
    hi = np.floor(tri_uv.max(1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi[:, 0] = np.minimum(hi[:, 0], camera.width - 1)
    hi[:, 1] = np.minimum(hi[:, 1], camera.height - 1)
    w = hi[:, 0] - lo[:, 0] + 1
    h = hi[:, 1] - lo[:, 1] + 1
    ok &= (w > 0) & (h > 0)
    idx = np.nonzero(ok)[0]
    w, h = w[idx], h[idx]
    n = w * h
    tri = np.repeat(idx, n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    cols = lo[tri, 0] + k % np.repeat(w, n)
    rows = lo[tri, 1] + k // np.repeat(w, n)
    a, b, c = tri_uv[tri, 0], tri_uv[tri, 1], tri_uv[tri, 2]
    px = np.stack([cols, rows], axis=1).astype(float)
    v0, v1, v2 = b - a, c - a, px - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
        l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    l0 = 1 - l1 - l2
    eps = -1e-9
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps) & (np.abs(den) > 1e-12)
    tri, rows, cols = tri[inside], rows[inside], cols[inside]
    z = (l0[inside] * tri_z[tri, 0] + l1[inside] * tri_z[tri, 1] + l2[inside] * tri_z[tri, 2])
    pix = rows * camera.width + cols
    order = np.lexsort((z, pix))
    pix_sorted = pix[order]
    first = np.concatenate([[True], pix_sorted[1:] != pix_sorted[:-1]])
    win = order[first]
    return rows[win], cols[win], tri[win]


def ray_hits(camera: Camera, vertices: np.ndarray, triangles: np.ndarray, rows: np.ndarray,
             cols: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ray/plane hits for rasterised pixels.

    Returns ``(depth along the ray (k,), ray directions (k, 3), cosine of incidence (k,))`` in
    camera coordinates; the cosine is negative for back-facing hits.
    """
    pc = camera.to_camera(vertices)
    t = np.asarray(triangles)[tri]
    a, b, c = pc[t[:, 0]], pc[t[:, 1]], pc[t[:, 2]]
    n = np.cross(b - a, c - a)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    d = camera.rays(cols.astype(float), rows.astype(float))
    nd = (n * d).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (n * a).sum(1) / nd
    return depth, d, -nd
