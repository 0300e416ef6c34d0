"""Label sets of the landmark MRF (thesis Fig. 4.4) and the node/edge potentials of a frame."""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.curvature import curvature_descriptors
from .model import LandmarkModel


def patch_descriptors(v: np.ndarray, t: np.ndarray, tree: cKDTree, centres: np.ndarray,
                       reach_mm: float, smoothing_mm: float) -> np.ndarray:
    """Curvature descriptors (m, 3) of the vertices within ``reach_mm`` of any centre.

    Computed on the sub-mesh within ``reach_mm + smoothing_mm + 3`` mm, so that each needed
    vertex's smoothing ball and one-ring are complete; other rows are NaN.
    """
    out = np.full((len(v), 3), np.nan)
    margin = reach_mm + smoothing_mm + 3.0
    near = tree.query_ball_point(centres, margin)
    keep = np.zeros(len(v), bool)
    for ids in near:
        keep[ids] = True
    tri = t[keep[t].all(1)]
    if len(tri) == 0:
        return out
    used = np.unique(tri)
    remap = -np.ones(len(v), np.int64)
    remap[used] = np.arange(len(used))
    out[used] = curvature_descriptors(v[used], remap[tri], smoothing_mm)
    return out


def subsample_labels(ids: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    if len(ids) <= k:
        return ids
    return np.sort(rng.choice(ids, k, replace=False))


def first_frame_labels(model: LandmarkModel, j: int, prior: np.ndarray, tree: cKDTree,
                  desc: np.ndarray, search_radius_mm: float, prior_radius_mm: float,
                  min_labels: int, max_labels: int, rng: np.random.Generator) -> np.ndarray:
    """Thesis Fig. 4.4, first frame: descriptor within one σ of node ``j``'s Gaussian.

    Candidates lie within ``search_radius_mm`` of the aligned mean landmark ``prior``; when
    fewer than ``min_labels`` are within one σ, the ``min_labels`` best are taken. The vertices
    within ``prior_radius_mm`` of ``prior`` are always added (a landmark whose descriptor on
    scans differs from the training faces keeps its true position among the labels). At most
    ``max_labels`` are kept (random subsample).
    """
    ids = np.asarray(tree.query_ball_point(prior, search_radius_mm), np.int64)
    if len(ids) == 0:
        ids = np.atleast_1d(tree.query(prior, k=min(min_labels, tree.n))[1]).astype(np.int64)
    maha = model.descriptor_mahalanobis(j, desc[ids])
    inside = ids[maha <= 1.0]
    if len(inside) < min_labels:
        order = np.argsort(maha, kind="stable")
        inside = ids[order[:min(min_labels, len(ids))]]
    if prior_radius_mm > 0:
        near = np.linalg.norm(tree.data[ids] - prior, axis=1) <= prior_radius_mm
        inside = np.union1d(inside, ids[near & np.isfinite(maha)])
    return subsample_labels(np.sort(inside), max_labels, rng)


def sphere_labels(centre: np.ndarray, tree: cKDTree, radius_mm: float,
                   max_labels: int) -> np.ndarray:
    """Thesis Fig. 4.4, later frames: all vertices within ``radius_mm`` of the centre."""
    ids = np.asarray(tree.query_ball_point(centre, radius_mm), np.int64)
    if len(ids) == 0:                 # a hole: the nearest few vertices instead
        ids = np.atleast_1d(tree.query(centre, k=min(8, tree.n))[1]).astype(np.int64)
    if len(ids) > max_labels:         # keep the ones nearest to the centre
        d = np.linalg.norm(tree.data[ids] - centre, axis=1)
        ids = ids[np.argsort(d, kind="stable")[:max_labels]]
    return np.sort(ids)


def union_sphere_labels(centres: Sequence[np.ndarray], tree: cKDTree, radius_mm: float,
                         max_labels: int) -> np.ndarray:
    """All vertices within ``radius_mm`` of any of the centres (each (3,)), at most
    ``max_labels`` (those nearest to their closest centre are kept)."""
    if len(centres) == 1:
        return sphere_labels(centres[0], tree, radius_mm, max_labels)
    c = np.stack(centres)
    ids = np.unique(np.concatenate([np.asarray(tree.query_ball_point(x, radius_mm), np.int64)
                                    for x in c]))
    if len(ids) == 0:
        return sphere_labels(c[0], tree, radius_mm, max_labels)
    if len(ids) > max_labels:
        d = np.linalg.norm(tree.data[ids, None] - c[None], axis=2).min(1)
        ids = ids[np.argsort(d, kind="stable")[:max_labels]]
    return np.sort(ids)


def frame_potentials(model: LandmarkModel, labels: list[np.ndarray], pos_model: np.ndarray,
                      desc: np.ndarray, max_mahalanobis: float,
                      prior: np.ndarray | None = None, prior_sigma_mm: float = 2.0,
                      max_prior_mahalanobis: float = 4.0, conditional_edges: bool = False
                      ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Unary (node) and pairwise (spatial edge) log-potentials of one frame.

    The node term is the Gaussian's ``−½ m²`` with the Mahalanobis distance ``m`` truncated at
    ``max_mahalanobis`` (a robust potential: one landmark's unusual descriptor cannot outweigh
    the whole graph); vertices without a descriptor get the truncated value. With a shape
    ``prior`` (L, 3) (the fitted PDM's landmarks, model frame, mm) each node also gets
    ``−½ min(|x − p_j|² / σ², max_prior_mahalanobis²)``, ``σ = prior_sigma_mm``; with
    ``conditional_edges`` the edge Gaussians are centred on the prior's edge vectors
    ``p_b − p_a`` instead of the population means (the learned covariances are kept).
    """
    unary = []
    for j, ids in enumerate(labels):
        m = np.minimum(model.descriptor_mahalanobis(j, desc[ids]), max_mahalanobis)
        u = -0.5 * m * m
        if prior is not None:
            d2 = ((pos_model[ids] - prior[j]) ** 2).sum(1) / prior_sigma_mm ** 2
            u = u - 0.5 * np.minimum(d2, max_prior_mahalanobis ** 2)
        unary.append(u)
    pts = [pos_model[ids] for ids in labels]
    cond = conditional_edges and prior is not None
    pair = [model.edge_log_potential(k, pts[a], pts[b], prior[b] - prior[a] if cond else None)
            for k, (a, b) in enumerate(model.edges)]
    return unary, pair
