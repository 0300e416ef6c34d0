"""The model oracles of fitting.evaluation against ground truth."""
import numpy as np
import pytest

import facespace as fs
from facespace.fitting.evaluation import (
    box_oracle_projection,
    oracle_projection,
    oracle_projections,
    surface_errors,
    surface_oracle_projection,
    vertex_errors,
)
from facespace.geometry.rigid import RigidTransform, rotation_matrix


@pytest.fixture(scope="module")
def world():
    db = fs.synthesize_population(identities=6, intensities=1, seed=0)
    # trained on the first five people: the sixth is unseen
    model = fs.build_model(db.subset(range(5), range(7)), identity_components=4,
                           expression_components=4)
    return db, model


def test_oracles_are_exact_for_a_face_in_the_model_span(world):
    db, _ = world
    full = fs.build_model(db)                          # full rank: every training face
    gt = db.shapes[2, 4].astype(float)
    pose = RigidTransform(rotation_matrix([0.05, -0.1, 0.03]), np.array([4.0, -2.0, 7.0]))
    moved = pose.apply(gt)                             # any pose
    tri = db.template.triangles
    v, p = oracle_projection(full, moved)
    assert vertex_errors(v, moved).max() < 1e-4
    assert np.allclose(p.apply(moved), gt, atol=1e-4)  # the pose is undone
    b, _, _ = box_oracle_projection(full, moved, 3.0, 3.0)      # a box holding the face
    assert vertex_errors(b, moved).max() < 1e-3
    s, _ = surface_oracle_projection(full, moved, tri)
    assert surface_errors(s, moved, tri).max() < 1e-3
    pcs = fs.build_model(db, kind="pca")
    v2, _ = oracle_projection(pcs, moved)
    assert vertex_errors(v2, moved).max() < 1e-4
    many, rot, _ = oracle_projections(full, np.stack([moved, gt]))
    assert vertex_errors(many[0], moved).max() < 1e-4 and vertex_errors(many[1], gt).max() < 1e-4
    assert np.allclose(rot[1], np.eye(3), atol=1e-6)


def test_box_and_surface_oracles_order_on_an_unseen_face(world):
    db, model = world
    gt = db.shapes[5, 4].astype(float)                 # unseen person, happiness
    tri = db.template.triangles
    v, _ = oracle_projection(model, gt)
    ve = vertex_errors(v, gt)
    # the box is a constraint: its projection is never better; a tight box is clearly worse
    b, _, (w2, w3) = box_oracle_projection(model, gt, 1.0, 1.0)
    lo, hi = model.box_bounds(1.0, 1.0)
    w = np.concatenate([w2, w3])
    assert np.all(w >= lo - 1e-9) and np.all(w <= hi + 1e-9)
    be = vertex_errors(b, gt)
    assert (ve ** 2).sum() <= (be ** 2).sum() * (1 + 1e-9)
    t, _, _ = box_oracle_projection(model, gt, 0.1, 0.1)
    assert np.median(vertex_errors(t, gt)) > 1.2 * np.median(be)
    # the surface oracle minimises the squared distances to the surface from the vertex oracle
    s, _ = surface_oracle_projection(model, gt, tri)
    se, vse = surface_errors(s, gt, tri), surface_errors(v, gt, tri)
    assert (se ** 2).sum() < 0.9 * (vse ** 2).sum()
    assert np.median(se) <= np.median(vse)
    # batched and single projections agree
    many, _, _ = oracle_projections(model, gt[None])
    assert np.allclose(many[0], v, atol=1e-6)


def test_oracle_bad_input(world):
    db, model = world
    wav = fs.build_model(db, kind="wavelet-linear", wavelet_levels=3)
    with pytest.raises(fs.FacespaceError, match="multilinear or a PCA"):
        oracle_projection(wav, db.shapes[0, 0])
    with pytest.raises(fs.FacespaceError, match=r"\(F, n, 3\)"):
        oracle_projections(model, db.shapes[0, 0])
