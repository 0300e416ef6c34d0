"""Landmark-guided drift correction: against the synthetic world's true correspondence."""
import dataclasses

import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.geometry import vertex_normals
from facespace.geometry.proximity import MeshProximity
from facespace.groupwise import DriftCorrectionOptions, correct_drift, drift_field
from facespace.synth import synthesize_population
from facespace.synth.annotation import annotate_database


@pytest.fixture(scope="module")
def drifted():
    """3 people × 7 faces with the calibrated world's registration drift (2 mm mean)."""
    return synthesize_population(3, 1, seed=8)


def _errors(db):
    return np.linalg.norm(db.shapes - db.true_shapes, axis=-1)


def test_annotations_are_the_true_landmarks_plus_documented_noise(drifted):
    names, exact = annotate_database(drifted, "all", seed=1, noise_scale=0)
    idx = drifted.template.landmark_indices(names)
    assert exact.shape == (3, 7, len(names), 3) and len(names) == 86
    np.testing.assert_allclose(exact, drifted.true_shapes[:, :, idx], atol=1e-4)
    _, noisy = annotate_database(drifted, "all", seed=1)
    off = np.linalg.norm(noisy - exact, axis=-1)
    assert 0.5 < np.median(off) < 3.0                    # the documented sds, mm
    names18, lm18 = annotate_database(drifted, "named", seed=1)
    assert len(names18) == 18 and lm18.shape == (3, 7, 18, 3)
    with pytest.raises(FacespaceError):
        annotate_database(drifted, "all", noise_scale=-1)


def test_annotations_of_missing_faces_are_nan(drifted):
    present = drifted.present.copy()
    present[1, 2] = False
    db = dataclasses.replace(drifted, present=present)
    _, lm = annotate_database(db, "named", seed=2)
    assert np.isnan(lm[1, 2]).all() and np.isfinite(lm[0, 2]).all()


def test_correction_removes_drift_and_keeps_surfaces(drifted):
    names, lm = annotate_database(drifted, "all", seed=3)
    fixed = correct_drift(drifted, names, lm)
    before, after = _errors(drifted), _errors(fixed)
    # annotated with the documented noise: a fifth of the drift or more goes (validation: ~25 %)
    assert after.mean() < 0.85 * before.mean()
    assert np.median(after) < 0.85 * np.median(before)
    # at the landmarks themselves the registration now sits near the annotations
    idx = drifted.template.landmark_indices(names)
    assert np.median(_errors(fixed)[:, :, idx]) < 0.8 * np.median(before[:, :, idx])
    # only the correspondence moved: every corrected vertex is on the registered surface
    tri = drifted.template.triangles
    for i, e in [(0, 0), (2, 5)]:
        d, _, _ = MeshProximity(drifted.shapes[i, e].astype(float), tri, k=64).query(
            fixed.shapes[i, e].astype(float))
        assert np.max(d) < 1e-3
    assert fixed.shapes.dtype == drifted.shapes.dtype
    assert fixed.ground_truth["gt_shapes"] is drifted.ground_truth["gt_shapes"]


def test_exact_landmarks_remove_more_than_noisy_ones(drifted):
    names, exact = annotate_database(drifted, "all", seed=3, noise_scale=0)
    _, noisy = annotate_database(drifted, "all", seed=3)
    e_exact = _errors(correct_drift(drifted, names, exact)).mean()
    e_noisy = _errors(correct_drift(drifted, names, noisy)).mean()
    assert e_exact < e_noisy < _errors(drifted).mean()


def test_no_drift_no_move():
    db = synthesize_population(1, 1, seed=8, drift_mm=0)
    names, exact = annotate_database(db, "all", seed=1, noise_scale=0)
    fixed = correct_drift(db, names, exact)
    assert np.abs(fixed.shapes - db.shapes).max() < 1e-3


def test_field_is_tangential_and_follows_the_landmarks(drifted):
    tpl = drifted.template
    names, exact = annotate_database(drifted, "all", seed=3, noise_scale=0)
    x = drifted.shapes[0, 3].astype(float)
    f = drift_field(x, tpl, names, exact[0, 3])
    nrm = vertex_normals(x, tpl.triangles)
    assert np.abs((f * nrm).sum(1)).max() < 1e-9
    idx = tpl.landmark_indices(names)
    true_drift = (x - drifted.true_shapes[0, 3])[idx]
    true_drift -= (true_drift * nrm[idx]).sum(1, keepdims=True) * nrm[idx]
    # the posterior mean at the landmarks points the way of the drift there
    cos = (f[idx] * true_drift).sum(1) / np.maximum(
        np.linalg.norm(f[idx], axis=1) * np.linalg.norm(true_drift, axis=1), 1e-12)
    assert np.median(cos) > 0.8


def test_unannotated_and_outlying_landmarks_are_ignored(drifted):
    tpl = drifted.template
    names, lm = annotate_database(drifted, "named", seed=3)
    x = drifted.shapes[1, 1].astype(float)
    assert not np.any(drift_field(x, tpl, names, np.full((len(names), 3), np.nan)))
    base = drift_field(x, tpl, names, lm[1, 1])
    bad = lm[1, 1].copy()
    bad[4] += 50.0                                      # an annotation 50 mm off
    np.testing.assert_allclose(drift_field(x, tpl, names, bad), drift_field(
        x, tpl, names[:4] + names[5:], np.delete(lm[1, 1], 4, axis=0)), atol=1e-9)
    assert np.abs(base).max() > 0.1


def test_isotropic_covariance_and_bad_options(drifted):
    names, lm = annotate_database(drifted, "named", seed=3)
    iso = correct_drift(drifted.subset([0], [0, 1]), names, lm[:1, :2],
                        DriftCorrectionOptions(covariance="isotropic"))
    assert _errors(iso).mean() < _errors(drifted.subset([0], [0, 1])).mean()
    with pytest.raises(FacespaceError):
        DriftCorrectionOptions(kernel_mm=0)
    with pytest.raises(FacespaceError):
        DriftCorrectionOptions(covariance="full")
    with pytest.raises(FacespaceError, match="shape"):
        correct_drift(drifted, names, lm[:, :, :5])
