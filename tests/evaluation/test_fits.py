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
