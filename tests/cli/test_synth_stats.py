"""``facespace synth stats`` and ``model build --kind additive`` from the command line."""
import json

import numpy as np
import pytest

import facespace as fs
from facespace.cli.main import main
from facespace.synth.population import PopulationSpec


def test_synth_stats_writes_json_and_plots(tmp_path):
    db = tmp_path / "world.npz"
    assert main(["synth", "population", "--identities", "6", "--intensities", "2", "--seed",
                 "0", "--out", str(db)]) == 0
    js, plots = tmp_path / "stats.json", tmp_path / "plots"
    assert main(["synth", "stats", str(db), "--json", str(js), "--plots", str(plots),
                 "--identity-components", "3", "--expression-components", "4",
                 "--folds", "3", "--identity", "S001"]) == 0
    r = json.loads(js.read_text())
    lib = fs.population_stats(fs.load_database(db), identity_components=3,
                              expression_components=4, folds=3)
    assert r["identity"]["compactness"] == pytest.approx(lib["identity"]["compactness"])
    assert r["interaction_fraction"] == pytest.approx(lib["interaction_fraction"])
    assert r["intensity_linearity"]["mean"] == pytest.approx(lib["intensity_linearity"]["mean"])
    # the default world drifts: the report measures it against the stored true correspondence
    assert 1.5 < r["drift_mm"]["mean"] < 2.5 and r["identity"]["at_30"] is None
    assert r["additive_vs_multilinear"]["additive"]["median"] == pytest.approx(
        lib["additive_vs_multilinear"]["additive"]["median"])
    for name in ("compactness.png", "expressions.png"):
        assert (plots / name).stat().st_size > 10_000
    assert sorted(r["plots"]) == sorted(str(plots / n) for n in ("compactness.png",
                                                                  "expressions.png"))
    # without the comparison
    assert main(["synth", "stats", str(db), "--json", str(tmp_path / "s2.json"),
                 "--no-comparison"]) == 0
    assert json.loads((tmp_path / "s2.json").read_text())["additive_vs_multilinear"] is None


def test_model_build_additive(tmp_path):
    db = tmp_path / "db.npz"
    fs.synthesize_population(identities=5, intensities=1, seed=2).save(db)
    out = tmp_path / "add.npz"
    assert main(["model", "build", str(db), "--kind", "additive", "--identity-components",
                 "4", "--expression-components", "6", "--out", str(out)]) == 0
    m = fs.load_model(out)
    assert isinstance(m, fs.AdditiveModel)
    assert (m.n_identity_components, m.n_expression_components) == (4, 6)
    ref = fs.build_model(fs.load_database(db), kind="additive", identity_components=4,
                         expression_components=6)
    assert np.allclose(m.expression_basis, ref.expression_basis)


def test_population_registered_by_landmarks_drifts_less(tmp_path):
    """``--registered-by landmarks``: the drift corrected at annotated landmarks, measured by
    ``synth stats`` against the stored true correspondence."""
    for kind in ("drift", "landmarks"):
        assert main(["synth", "population", "--identities", "2", "--intensities", "1",
                     "--seed", "3", "--registered-by", kind,
                     "--out", str(tmp_path / f"{kind}.npz")]) == 0
        assert main(["synth", "stats", str(tmp_path / f"{kind}.npz"), "--json",
                     str(tmp_path / f"{kind}.json"), "--no-comparison",
                     "--identity-components", "1", "--expression-components", "2"]) == 0
    drift, fixed = (json.loads((tmp_path / f"{k}.json").read_text())["drift_mm"]
                    for k in ("drift", "landmarks"))
    assert fixed["mean"] < 0.9 * drift["mean"]
    assert str(fs.load_database(tmp_path / "landmarks.npz").ground_truth["registered_by"]) \
        == "landmarks"


def test_population_spec_flags_reach_the_library(tmp_path):
    """The ``PopulationSpec`` flags (declared from the dataclass) land in the spec the
    database records; flags not given keep the library's defaults."""
    out = tmp_path / "p.npz"
    assert main(["synth", "population", "--identities", "1", "--intensities", "1", "--seed",
                 "2", "--style-sd", "0", "--identity-df", "inf", "--onset-max", "0.1",
                 "--out", str(out)]) == 0
    spec = json.loads(str(fs.load_database(out).ground_truth["population_spec"]))
    assert spec["style_sd"] == 0 and spec["onset_max"] == 0.1
    assert spec["identity_df"] == float("inf")
    assert spec["gain_sd"] == PopulationSpec().gain_sd
