import numpy as np
import pytest
from scipy.spatial import cKDTree

from facespace.errors import FacespaceError
from facespace.geometry.proximity import MeshProximity
from facespace.synth.scanner import simulate_scan


@pytest.fixture(scope="module")
def face(small_db):
    j = small_db.expression_index("surprise_1")
    gt = small_db.ground_truth
    return (small_db.shapes[2, j], gt["identity_coefficients"][2],
            gt["expression_weights"][2, j])


def test_3dmd_scan_is_on_the_surface_with_its_noise(face, small_db):
    s = simulate_scan(*face, preset="3dmd", seed=3, outliers=False, pose=False)
    assert 25_000 < len(s.vertices) < 50_000
    # scan points near the face lie on the true surface within the depth noise (0.15 mm)
    prox = MeshProximity(s.ground_truth, small_db.template.triangles)
    d, _, _ = prox.query(s.vertices)
    on_face = d < 3
    assert np.median(d[on_face]) < 0.2 and np.quantile(d[on_face], 0.9) < 0.45
    # most of the template is covered
    near, _ = cKDTree(s.vertices).query(s.ground_truth)
    assert (near < 2).mean() > 0.7
    assert s.triangles.max() < len(s.vertices)


def test_pose_and_landmarks_ground_truth(face):
    s = simulate_scan(*face, preset="3dmd", seed=4)
    assert s.pose.angle_degrees() <= 15 + 1e-9
    assert np.allclose(s.pose.apply(face[0]), s.ground_truth)
    errs = [np.linalg.norm(s.landmarks[k] - s.true_landmarks[k]) for k in s.landmarks]
    assert 0.5 < np.mean(errs) < 3.0                                  # ~1-2 mm noise
    assert set(s.landmarks) | set(s.occluded_landmarks) == set(s.true_landmarks)


@pytest.mark.parametrize("occ,hidden", [("hand-mouth", "upper_lip_center"),
                                        ("hand-eye", None), ("glasses", None), ("hair", None)])
def test_occlusions_hide_landmarks(face, occ, hidden):
    s = simulate_scan(*face, preset="3dmd", seed=5, occlusion=occ)
    clean = simulate_scan(*face, preset="3dmd", seed=5)
    assert len(s.occluded_landmarks) >= len(clean.occluded_landmarks)
    if hidden:
        assert hidden in s.occluded_landmarks
    if occ == "hand-eye":
        eyes = {"left_eye_outer", "left_eye_inner", "right_eye_outer", "right_eye_inner"}
        assert eyes & set(s.occluded_landmarks)


def test_presets_differ_in_density_and_noise(face, small_db):
    k = simulate_scan(*face, preset="kinect", seed=1, pose=False, outliers=False)
    d3 = simulate_scan(*face, preset="3dmd", seed=1, pose=False, outliers=False)
    assert len(k.vertices) < 0.3 * len(d3.vertices)
    prox = MeshProximity(k.ground_truth, small_db.template.triangles)
    d, _, _ = prox.query(k.vertices)
    assert np.median(d[d < 6]) > 0.5                                  # ~1.5 mm noise
    with pytest.raises(FacespaceError, match="preset"):
        simulate_scan(*face, preset="lidar")
