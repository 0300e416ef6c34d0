import json

import numpy as np

from facespace.batch.population import landmark_corrected_population, registered_population
from facespace.data.database import FaceDatabase
from facespace.synth import synthesize_population
from facespace.fitting.evaluation import surface_errors, vertex_errors


def test_nicp_registered_population_keeps_the_true_correspondence():
    """Every face is scanned and registered with NICP: the registrations lie on the true
    surfaces but drift within them, and the true faces are stored for measuring it."""
    db = registered_population(identities=1, intensities=1, seed=0, expressions=("surprise",))
    gt = db.ground_truth
    assert db.shapes.shape == gt["gt_shapes"].shape == (1, 2, 6706, 3)
    assert str(gt["registered_by"]) == "nicp"
    tri = db.template.triangles
    for e in range(2):
        reg, true = db.shapes[0, e].astype(float), gt["gt_shapes"][0, e].astype(float)
        assert np.median(surface_errors(reg, true, tri)) < 0.5          # on the surface, mm
        drift = np.median(vertex_errors(reg, true))
        assert 0.3 < drift < 4.0                                         # but slid within it
    assert (gt["registration_distance_mm"] < 1.5).all()


def test_landmark_corrected_population_has_less_drift_and_records_its_annotations(tmp_path):
    """The same people as the drifted population, the registrations corrected at 86
    annotated landmarks: less correspondence error, the same surfaces, saved and reloaded."""
    drifted = synthesize_population(2, 1, seed=4)
    db = landmark_corrected_population(2, 1, seed=4)
    np.testing.assert_array_equal(db.ground_truth["gt_shapes"], drifted.ground_truth["gt_shapes"])
    before = np.linalg.norm(drifted.shapes - drifted.true_shapes, axis=-1).mean()
    after = np.linalg.norm(db.shapes - db.true_shapes, axis=-1).mean()
    assert after < 0.9 * before
    gt = db.ground_truth
    assert str(gt["registered_by"]) == "landmarks"
    assert gt["annotated_landmarks"].shape == (2, 7, 86, 3)
    assert len(gt["annotated_landmark_names"]) == 86
    assert json.loads(str(gt["population_spec"]))["registered_by"] == "landmarks"
    tri = db.template.triangles
    assert np.median(surface_errors(db.shapes[1, 3].astype(float),
                                    drifted.shapes[1, 3].astype(float), tri)) < 1e-3
    back = FaceDatabase.load(db.save(tmp_path / "db.npz"))
    np.testing.assert_array_equal(back.shapes, db.shapes)
    assert str(back.ground_truth["registered_by"]) == "landmarks"
