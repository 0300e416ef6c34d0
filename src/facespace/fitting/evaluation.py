"""Errors of fits against ground truth (thesis §4.5.2, Fig. 4.9) and the model oracle."""
from __future__ import annotations

import numpy as np

from ..geometry.proximity import MeshProximity
from ..geometry.rigid import RigidTransform, similarity_from_points
from ..models.multilinear import MultilinearModel


def error_summary(d: np.ndarray) -> dict[str, float]:
    """``median``, ``mean``, ``p90`` and ``fraction_below_1mm`` of distances (mm)."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return {"median": float("nan"), "mean": float("nan"), "p90": float("nan"),
                "fraction_below_1mm": float("nan")}
    return {"median": float(np.median(d)), "mean": float(d.mean()),
            "p90": float(np.quantile(d, 0.9)), "fraction_below_1mm": float((d < 1.0).mean())}


def vertex_errors(fit: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-vertex distances between two shapes in the same topology, (n,) mm."""
    return np.linalg.norm(np.asarray(fit, float) - np.asarray(truth, float), axis=1)


def surface_errors(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distances from points to a triangle surface (exact closest points), (k,) mm."""
    return MeshProximity(vertices, triangles).query(points)[0]


def oracle_projection(model: MultilinearModel, truth: np.ndarray, iterations: int = 50,
                      tol: float = 1e-7) -> tuple[np.ndarray, RigidTransform]:
    """Least-squares projection of a ground-truth shape onto the model after the best rigid
    alignment (alternating rigid Procrustes and projection): the floor of any fit's vertex
    error with that model. Returns the projection in the frame of ``truth`` and the transform
    truth -> model."""
    t = np.asarray(truth, float)
    pose = similarity_from_points(t, model.reconstruct(), scale=False)
    rec, prev = None, np.inf
    for _ in range(iterations):
        w2, w3 = model.project(pose.apply(t))
        rec = model.reconstruct(w2, w3)
        pose = similarity_from_points(t, rec, scale=False)
        err = float(((pose.apply(t) - rec) ** 2).sum())
        if np.isfinite(prev) and prev - err <= tol * prev:
            break
        prev = err
    return pose.inverse().apply(rec), pose
