"""evaluate_fit against constructed errors, and evaluate_model's report."""
import numpy as np
import pytest

import facespace as fs


def test_evaluate_fit_measures_known_offsets(small_db):
    gt = small_db.shapes[2, 3].astype(float)
    shift = np.zeros_like(gt)
    shift[:, 0] = 0.7                                  # a uniform 0.7 mm shift
    r = fs.evaluate_fit(gt + shift, gt)
    assert np.isclose(r["vertex_error_mm"]["median"], 0.7)
    assert r["surface_error_mm"]["median"] <= 0.7 + 1e-9
    assert r["vertex_error_mm"]["fraction_below_1mm"] == 1.0
    # scan-to-fit and the oracle
    model = fs.build_model(small_db)                   # full rank: reproduces training shapes
    r2 = fs.evaluate_fit(gt, gt, scan=gt[::3], model=model)
    assert r2["scan_to_fit_mm"]["median"] < 1e-6
    assert r2["oracle_vertex_error_mm"]["median"] < 1e-3
    with pytest.raises(fs.FacespaceError, match="mismatched topologies"):
        fs.evaluate_fit(gt[:-1], gt)
    with pytest.raises(fs.FacespaceError, match="NaN"):
        fs.evaluate_fit(np.full_like(gt, np.nan), gt)


def test_evaluate_model_full_rank_generalises_its_training_data(tiny_db):
    m = fs.build_model(tiny_db)
    r = fs.evaluate_model(m, tiny_db, specificity_samples=100, curve_samples=20,
                          curve_points=3)
    comp = r["identity"]["compactness"]
    assert np.isclose(comp[-1], 1.0) and np.all(np.diff(comp) >= -1e-12)
    assert r["seconds"] > 0
    with pytest.raises(fs.FacespaceError, match="takes multilinear and PCA"):
        fs.evaluate_model(fs.build_model(tiny_db, kind="wavelet-linear", wavelet_levels=3),
                          tiny_db)


def test_evaluate_fit_oracles_of_a_simulated_scan_fit():
    db = fs.synthesize_population(identities=6, intensities=1, seed=0, drift_mm=0)
    model = fs.build_model(db.subset(range(5), range(7)), identity_components=4,
                           expression_components=4)
    scan = fs.simulate_scan(db, 2, "happiness", intensity=1, preset="3dmd", seed=3)
    res = fs.fit(model, scan, scan.landmarks, box_identity=0.5)
    r, err = fs.evaluate_fit(res, scan.ground_truth, model=model, return_errors=True)
    for k in ("oracle_vertex_error_mm", "oracle_box_vertex_error_mm", "oracle_surface_error_mm",
              "oracle_vertex_surface_error_mm"):
        assert set(r[k]) == {"median", "mean", "p90", "fraction_below_1mm"}
    assert r["oracle_box"] == {"box_identity": 0.5, "box_expression": 2.0}   # the fit's box
    # the box is a constraint (here a binding one); the fit (inside it) is no better than the
    # box oracle; the oracles minimise squared errors, so those are ordered exactly
    assert r["oracle_vertex_error_mm"]["median"] < 0.7 * r["oracle_box_vertex_error_mm"]["median"]
    assert (err["oracle vertex"] ** 2).sum() <= (err["oracle box vertex"] ** 2).sum()
    assert (err["oracle box vertex"] ** 2).sum() <= (err["vertex"] ** 2).sum()
    # the surface oracle is closer to the surface than the vertex oracle (and the fit)
    assert r["oracle_surface_error_mm"]["median"] <= r["oracle_vertex_surface_error_mm"]["median"]
    assert (err["oracle surface"] ** 2).sum() <= (err["surface"] ** 2).sum()
    # an explicit box and a preset's box
    r2 = fs.evaluate_fit(res.vertices, scan.ground_truth, model=model, box=(2.0, 2.0))
    assert r2["oracle_box"] == {"box_identity": 2.0, "box_expression": 2.0}
    assert r2["oracle_box_vertex_error_mm"]["mean"] <= r["oracle_box_vertex_error_mm"]["mean"]
    r3 = fs.evaluate_fit(res.vertices, scan.ground_truth, model=fs.build_model(db, kind="pca"))
    assert "oracle_box_vertex_error_mm" not in r3 and "oracle_surface_error_mm" in r3
    with pytest.raises(fs.FacespaceError, match="non-negative"):
        fs.evaluate_fit(res, scan.ground_truth, model=model, box=(-1.0, 1.0))
