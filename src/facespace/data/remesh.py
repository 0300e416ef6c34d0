"""A registered database carried into another topology of the same face.

Second topologies are what a user of one's own registered data brings (issue #13); the tests
and ``tools/remesh_database.py`` build them from the kit: the template mesh is remeshed once
(midpoint subdivision, or edge-collapse decimation by libigl), each new vertex gets barycentric
coordinates on the old template (its closest point), and every shape of the database is
carried over with those weights — the same surface point of every face, so the correspondence
stays exact. Landmarks go to the new vertex nearest the old landmark vertex.
"""
from __future__ import annotations

import igl
import numpy as np
import scipy.sparse as sp
import trimesh

from ..errors import FacespaceError
from ..geometry.proximity import MeshProximity
from .database import FaceDatabase
from .template import Template

METHODS = ("subdivide", "decimate")


def _decimate(vertices: np.ndarray, triangles: np.ndarray, faces: int
              ) -> tuple[np.ndarray, np.ndarray]:
    """libigl's edge-collapse decimation (shortest edge first, midpoint placement)."""
    out = igl.decimate(np.asarray(vertices, float), np.asarray(triangles, np.int64), int(faces))
    return np.asarray(out[0], float), np.asarray(out[1], np.int64)


def transfer_matrix(vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray
                    ) -> sp.csr_matrix:
    """Barycentric weights (k, n) of ``points`` (k, 3) at their closest points on the mesh
    ``(vertices (n, 3), triangles)``: ``W @ shape`` carries any face in that topology to the
    points."""
    _, closest, tri = MeshProximity(vertices, triangles).query(points)
    corners = np.asarray(triangles)[tri]
    bary = trimesh.triangles.points_to_barycentric(np.asarray(vertices)[corners], closest)
    bary = np.clip(bary, 0.0, 1.0)
    bary /= bary.sum(1, keepdims=True)
    rows = np.repeat(np.arange(len(points)), 3)
    return sp.csr_matrix((bary.ravel(), (rows, corners.ravel())),
                         shape=(len(points), len(vertices)))


def remesh_database(db: FaceDatabase, method: str = "subdivide", faces: int | None = None
                    ) -> FaceDatabase:
    """The database in a new topology of its template (see the module notes).

    Parameters
    ----------
    db : FaceDatabase
    method : {'subdivide', 'decimate'}
        Midpoint subdivision (4 × the triangles; the old vertices are kept, first) or libigl
        edge-collapse decimation to ``faces`` triangles (default: 60 % of the template's).
    faces : int, optional

    Returns
    -------
    FaceDatabase
        Shapes (and true shapes) carried over, a new template (landmarks at the nearest new
        vertex, UV chart and loops computed from the new topology); the generating coefficients
        of a synthetic database do not apply to it and are dropped.
    """
    tpl = db.template
    if method == "subdivide":
        v, t = trimesh.remesh.subdivide(np.asarray(tpl.vertices, float), tpl.triangles)
    elif method == "decimate":
        faces = int(faces if faces is not None else 0.6 * len(tpl.triangles))
        if not 4 <= faces < len(tpl.triangles):
            raise FacespaceError(f"decimation needs between 4 and {len(tpl.triangles) - 1} "
                                 f"faces, got {faces}")
        v, t = _decimate(tpl.vertices, tpl.triangles, faces)
    else:
        raise FacespaceError(f"unknown remeshing {method!r} (known: {', '.join(METHODS)})")
    w = transfer_matrix(tpl.vertices, tpl.triangles, v)
    nearest = {k: int(np.argmin(np.linalg.norm(v - tpl.vertices[i], axis=1)))
               for k, i in tpl.landmarks.items()}
    new_tpl = Template.from_mesh((w @ tpl.vertices, t), nearest)

    def carry(shapes: np.ndarray) -> np.ndarray:
        s = np.asarray(shapes, np.float64)
        flat = s.reshape(-1, tpl.n_vertices, 3).transpose(1, 0, 2).reshape(tpl.n_vertices, -1)
        out = (w @ flat).reshape(len(v), -1, 3).transpose(1, 0, 2)
        return out.reshape(s.shape[:2] + (len(v), 3)).astype(np.float32)

    gt = {"gt_shapes": carry(db.ground_truth["gt_shapes"])} \
        if "gt_shapes" in db.ground_truth else {}
    return FaceDatabase(carry(np.nan_to_num(db.shapes)), db.present, db.identity_ids,
                        db.expression_names, db.expression_intensities, new_tpl, gt)


__all__ = ["METHODS", "remesh_database", "transfer_matrix"]
