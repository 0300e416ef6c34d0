"""The fitting engine: scan preparation from every input type, option presets, dispatch on the
model, warnings, and alignment — against ground truth."""
import warnings

import numpy as np
import pytest

import facespace as fs
from facespace.fitting.engine import fit_options
from facespace.fitting.scan import PreparedScan, prepare_scan


@pytest.fixture(scope="module")
def world(small_db):
    model = fs.build_model(small_db, identity_components=6, expression_components=6)
    scan = fs.simulate_scan(small_db, 3, "happiness_1", seed=11)
    return small_db, model, scan


def test_every_scan_input_gives_the_same_prepared_scan(world, tmp_path):
    _, _, scan = world
    p = fs.write_mesh(tmp_path / "s.ply", scan.vertices, scan.triangles)
    inputs = [scan, scan.mesh, (scan.vertices, scan.triangles), str(p), p, fs.read_mesh(p)]
    ref = prepare_scan(scan)
    assert isinstance(ref, PreparedScan) and ref.landmarks      # a simulated scan's own
    for x in inputs:
        s = prepare_scan(x)
        assert np.allclose(s.surface.vertices, ref.surface.vertices)
        assert len(s.surface.triangles) == len(ref.surface.triangles)
    assert prepare_scan(p).name == str(p)
    assert prepare_scan(scan.vertices).surface.triangles is None          # a point cloud
    with pytest.raises(fs.FacespaceError, match="cannot use a dict as a scan"):
        prepare_scan({"a": 1})
    with pytest.raises(fs.FacespaceError, match="NaN"):
        prepare_scan(np.full((50, 3), np.nan))


def test_presets_and_overrides():
    m = fs.default_model()
    d, t = fit_options(m), fit_options(m, "thesis")
    assert d.landmark_weight_later == 0.2 and d.tangential_weight == 0.1 and d.joint_pose
    assert (d.landmark_covariance, d.landmark_model_sd_mm) == ("annotation", 2.0)
    assert (d.landmark_reference_count, t.landmark_reference_count) == (18, 0)
    assert t.landmark_covariance == "isotropic"
    assert (d.box_identity, d.prior_identity) == (2.0, 0.1)
    assert (t.box_identity, t.prior_identity) == (1.0, 0.0)
    assert t.landmark_weight_later == 0.0 and t.tangential_weight is None and not t.joint_pose
    assert fit_options(m, "thesis", box_identity=3.0).box_identity == 3.0
    with pytest.raises(fs.FacespaceError, match="unknown preset"):
        fit_options(m, "fast")


def test_fit_matches_the_ground_truth_and_reports_once(world):
    db, model, scan = world
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = fs.fit(model, scan.mesh, scan.landmarks)
    assert isinstance(r, fs.FitResult) and r.kind == "multilinear"
    e = fs.evaluate_fit(r, scan.ground_truth)
    assert e["vertex_error_mm"]["median"] < 1.6 and e["surface_error_mm"]["median"] < 0.6
    # residuals are the fit-to-scan distances the summary reports
    assert np.isclose(np.median(r.residuals), r.distance_mm["median"])
    assert len({str(w.message) for w in caught}) == len(caught)         # each warning once
    js = r.to_json()
    assert js["identity_coefficients"] == list(r.identity) and js["seconds"] == r.seconds
    # model frame and scan frame agree through the pose
    assert np.allclose(r.scan_to_model.apply(r.vertices), r.model_vertices, atol=1e-6)


def test_fit_landmarks_from_a_file_and_missing_landmarks(world, tmp_path):
    _, model, scan = world
    lm = fs.write_landmarks(tmp_path / "s.lmk.txt", scan.landmarks)
    r = fs.fit(model, scan.mesh, lm)
    assert r.distance_mm["median"] < 1.2     # measured 1.04: identity detail, new scanner
    with pytest.raises(fs.FacespaceError, match="no landmarks given"):
        fs.fit(model, scan.mesh, {})


def test_align_recovers_the_pose(world):
    db, model, scan = world
    face = db.shapes[3, db.expression_index("happiness_1")]        # model frame
    a = fs.align(model, scan.mesh, scan.landmarks, reference=face)
    # the ground truth (scan frame) goes back onto the database face
    err = np.linalg.norm(a.scan_to_model.apply(scan.ground_truth) - face, axis=1)
    assert np.median(err) < 0.3
    assert a.to_json()["icp"]["iterations"] > 0


def test_register_nicp_against_ground_truth(world):
    _, model, scan = world
    r = fs.register(model, scan)
    e = fs.evaluate_fit(r.vertices, scan)
    assert e["surface_error_mm"]["median"] < 0.3
    with pytest.raises(fs.FacespaceError, match="unknown option"):
        fs.register(model, scan, stifness=(1.0,))


def test_fit_dispatches_an_additive_model(small_db):
    m = fs.build_model(small_db, kind="additive", identity_components=7, expression_components=6)
    scan = fs.simulate_scan(small_db, identity=2, expression="happiness", seed=1)
    r = fs.fit(m, scan, box_identity=3.0, box_expression=3.0)
    assert r.kind == "additive" and r.identity.shape == (7,) and r.expression.shape == (6,)
    assert fit_options(m).box_identity == 2.0 and fit_options(m, "thesis").tangential_weight \
        is None
    # the fitted face is the model's face of the reported coefficients, inside the ±3σ box
    assert np.allclose(m.reconstruct(r.identity, r.expression), r.model_vertices, atol=1e-6)
    assert np.all(np.abs(r.identity) <= 3.0 * m.identity_std + 1e-9)
    assert np.all(np.abs(r.expression) <= 3.0 * m.expression_std + 1e-9)
    # about as close to the true shape as the model's own least-squares projection of it
    truth = r.scan_to_model.apply(np.asarray(scan.ground_truth, float))
    oracle = np.median(np.linalg.norm(m.reconstruct(*m.project(truth)) - truth, axis=1))
    e = fs.evaluate_fit(r, scan)
    assert e["vertex_error_mm"]["median"] < 1.5 * oracle + 0.2
    assert e["surface_error_mm"]["median"] < 0.6
