"""Database scans: the true surface (gt_shapes) is what is scanned."""
import numpy as np
from scipy.spatial import cKDTree

from facespace.data.database import FaceDatabase
from facespace.synth.scans import simulate_scan


def test_gt_shapes_are_scanned(small_db):
    # a hand-made "drifted" database: stored shapes moved 4 mm forward, true surface kept
    true = np.asarray(small_db.shapes, np.float32)     # small_db: true correspondence
    drifted = true + np.array([0.0, 0.0, 4.0], np.float32)
    gt = dict(small_db.ground_truth)
    gt["gt_shapes"] = true
    db = FaceDatabase(drifted, small_db.present, small_db.identity_ids,
                      small_db.expression_names, small_db.expression_intensities,
                      small_db.template, ground_truth=gt)
    s = simulate_scan(db, 1, "happiness", 1, seed=3, pose=False, outliers=False)
    j = db.expression_index("happiness_1")
    assert np.allclose(s.ground_truth, true[1, j], atol=1e-4)
    d, _ = cKDTree(s.vertices).query(true[1, j])
    d_drift, _ = cKDTree(s.vertices).query(drifted[1, j])
    assert np.median(d) < 1.0 < np.median(d_drift)
    # without gt_shapes the stored shapes are scanned
    no_gt = {k: v for k, v in gt.items() if k != "gt_shapes"}
    plain_db = FaceDatabase(drifted, small_db.present, small_db.identity_ids,
                            small_db.expression_names, small_db.expression_intensities,
                            small_db.template, ground_truth=no_gt)
    plain = simulate_scan(plain_db, 1, "happiness", 1, seed=3, pose=False, outliers=False)
    assert np.allclose(plain.ground_truth, drifted[1, j], atol=1e-4)
