"""Command line of the wavelet models (issue #5): build, fit, evaluate-fit, evaluate-models,
register-sequence, bad input."""
import json

import numpy as np
import pytest

from facespace.cli.main import main


@pytest.fixture(scope="module")
def wav(tmp_path_factory, small_db):
    d = tmp_path_factory.mktemp("acc5")
    small_db.save(d / "db.npz")
    assert main(["model", "build", str(d / "db.npz"), "--kind", "wavelet-multilinear",
                 "--out", str(d / "mwm.npz")]) == 0
    assert main(["synth", "scan", "--database", str(d / "db.npz"), "--identity", "5",
                 "--expression", "happiness", "--intensity", "1", "--preset", "3dmd", "--seed",
                 "7", "--out", str(d / "scan.ply"), "--landmarks-out", str(d / "scan.lmk.txt"),
                 "--ground-truth-out", str(d / "gt.ply")]) == 0
    return d


def test_wavelet_fit_and_evaluate(wav):
    d = wav
    assert main(["fit", str(d / "mwm.npz"), str(d / "scan.ply"), "--landmarks",
                 str(d / "scan.lmk.txt"), "--out", str(d / "fit.ply"), "--json",
                 str(d / "fit.json")]) == 0
    rep = json.loads((d / "fit.json").read_text())
    assert rep["kind"] == "wavelet-multilinear" and rep["seconds"] > 0
    assert main(["evaluate-fit", str(d / "fit.ply"), "--ground-truth", str(d / "gt.ply"),
                 "--json", str(d / "eval.json")]) == 0
    e = json.loads((d / "eval.json").read_text())
    # a training person, 3dmd noise: close to the true surface
    assert e["surface_error_mm"]["median"] < 0.3
    assert e["vertex_error_mm"]["median"] < 1.5


def test_local_multiple_pca_and_model_comparison(wav, tmp_path):
    d = wav
    assert main(["model", "build", str(d / "db.npz"), "--kind", "local-multiple-pca",
                 "--wavelet-levels", "4", "--out", str(tmp_path / "lmpca.npz")]) == 0
    assert main(["fit", str(tmp_path / "lmpca.npz"), str(d / "scan.ply"), "--landmarks",
                 str(d / "scan.lmk.txt"), "--expression-group", "happiness", "--out",
                 str(tmp_path / "fit.ply")]) == 0
    assert main(["evaluate-models", "--database", str(d / "db.npz"), "--mwm", str(d / "mwm.npz"),
                 "--lmpca", str(tmp_path / "lmpca.npz"), "--test-identities", "2", "--scans", "1",
                 "--conditions", "noisy", "hand-eye", "--out", str(tmp_path / "ev"), "--json",
                 str(tmp_path / "ev.json")]) == 0
    rep = json.loads((tmp_path / "ev.json").read_text())
    assert set(rep["conditions"]) == {"noisy", "hand-eye"}
    for cond in rep["conditions"].values():
        assert set(cond) == {"LMPCA", "GMM", "MWM w_R=0", "MWM w_R=100"}
        for t in cond.values():
            assert 0.3 < t["surface_error_mm"]["fraction_below_1mm"] <= 1.0
    assert set(rep["summary"]) == set(rep["models"])
    assert all((tmp_path / "ev" / f"{c}_{k}.png").exists() for c in ("noisy", "hand-eye")
               for k in ("median_error", "cumulative"))
    # finished conditions are kept: a second run resumes from them and reports the same
    assert (tmp_path / "ev" / ".noisy_errors.npz").exists()
    assert main(["evaluate-models", "--database", str(d / "db.npz"), "--mwm", str(d / "mwm.npz"),
                 "--lmpca", str(tmp_path / "lmpca.npz"), "--test-identities", "2", "--scans", "1",
                 "--conditions", "noisy", "hand-eye", "--out", str(tmp_path / "ev"), "--json",
                 str(tmp_path / "ev2.json")]) == 0
    rep2 = json.loads((tmp_path / "ev2.json").read_text())
    assert rep2["conditions"] == rep["conditions"] and rep2["seconds"] < rep["seconds"]


def test_wavelet_sequence_registration(wav, tmp_path):
    d = wav
    seq = tmp_path / "seq"
    assert main(["synth", "sequence", "--database", str(d / "db.npz"), "--identity", "2",
                 "--expression", "surprise", "--frames", "4", "--preset", "di3d", "--seed", "3",
                 "--out", str(seq)]) == 0
    assert main(["register-sequence", str(d / "mwm.npz"), str(seq), "--landmarks",
                 str(seq / "simulated_landmarks"), "--out", str(tmp_path / "reg"), "--json",
                 str(tmp_path / "reg.json")]) == 0
    rep = json.loads((tmp_path / "reg.json").read_text())
    assert rep["variant"] == "wavelet" and rep["frames"] == 4 and rep["seconds_per_frame"] > 0
    assert main(["evaluate-sequences", str(tmp_path / "reg"), "--ground-truth", str(seq),
                 "--json", str(tmp_path / "ev.json")]) == 0
    ev = json.loads((tmp_path / "ev.json").read_text())
    assert ev["summary"]["vertex_error_mm"]["median"] < 2.0


def test_wavelet_bad_input(wav, tmp_path, capsys):
    d = wav
    (tmp_path / "none.lmk.txt").write_text("")
    assert main(["fit", str(d / "mwm.npz"), str(d / "scan.ply"), "--landmarks",
                 str(tmp_path / "none.lmk.txt"), "--out", str(tmp_path / "f.ply")]) == 2
    err = capsys.readouterr().err
    assert "error" in err and "Traceback" not in err
    # a global model's option given to a wavelet model's fit: an error naming it, no output
    assert main(["fit", str(d / "mwm.npz"), str(d / "scan.ply"), "--landmarks",
                 str(d / "scan.lmk.txt"), "--box-identity", "3", "--out",
                 str(tmp_path / "g.ply")]) == 2
    err = capsys.readouterr().err
    assert "box_identity" in err and "WaveletFitOptions" in err and "Traceback" not in err
    assert not (tmp_path / "g.ply").exists()
    assert main(["model", "build", str(d / "db.npz"), "--kind", "wavelet-multilinear",
                 "--wavelet-levels", "-1", "--out", str(tmp_path / "m.npz")]) == 2
    assert not (tmp_path / "m.npz").exists()
    np.testing.assert_equal(main(["evaluate-models", "--database", str(d / "db.npz"),
                                  "--conditions", "rain", "--out", str(tmp_path),
                                  "--json", str(tmp_path / "x.json")]), 2)
