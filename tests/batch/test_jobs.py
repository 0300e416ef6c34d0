"""Batches with every model kind and forwarded options (issue #10 §6): fit-batch and
register-batch with a multilinear wavelet model, resumable."""
import json

import numpy as np
import pytest

import facespace as fs
from facespace.cli.main import main


@pytest.fixture(scope="module")
def batch_dir(tmp_path_factory, small_db):
    d = tmp_path_factory.mktemp("batches")
    small_db.save(d / "db.npz")
    mwm = fs.build_model(small_db, kind="wavelet-multilinear", wavelet_levels=4)
    mwm.save(d / "mwm.npz")
    rows = ["id,scan,landmarks,ground_truth"]
    for k, (ident, expr) in enumerate([(1, "happiness_1"), (3, "surprise_1"), (5, "anger_1")]):
        s = fs.simulate_scan(small_db, ident, expr, seed=20 + k)
        fs.write_mesh(d / f"s{k}.ply", s.vertices, s.triangles)
        fs.write_landmarks(d / f"s{k}.lmk.txt", s.landmarks)
        fs.write_mesh(d / f"g{k}.ply", s.ground_truth, small_db.template.triangles)
        rows.append(f"scan{k},s{k}.ply,s{k}.lmk.txt,g{k}.ply")
    (d / "scans.csv").write_text("\n".join(rows) + "\n")
    fs.simulate_sequence(small_db, 2, "surprise", frames=4, seed=9).write(d / "seq")
    (d / "seqs.csv").write_text("sequence\nseq\n")
    return d


def test_fit_batch_with_a_wavelet_model_forwards_options_and_resumes(batch_dir):
    d = batch_dir
    args = ["fit-batch", str(d / "mwm.npz"), str(d / "scans.csv"), "--out", str(d / "fb"),
            "--workers", "1", "--regularization-weight", "0", "--wavelet-box", "0.7"]
    assert main(args) == 0
    reps = [json.loads((d / "fb" / f"scan{k}.json").read_text()) for k in range(3)]
    for r in reps:
        assert r["kind"] == "wavelet-multilinear" and r["preset"] == "default"
        assert r["options"]["regularization_weight"] == 0.0 and r["options"]["box"] == 0.7
        assert r["vertex_error_mm"]["median"] < 2.5           # against the ground truth
    first = (d / "fb" / "scan0.ply").read_bytes()
    assert main(args) == 0                                     # resumes: all skipped
    s = json.loads((d / "fb" / "summary.json").read_text())
    assert s["skipped"] == 3 and s["ok"] == 3
    assert (d / "fb" / "scan0.ply").read_bytes() == first
    assert (d / "fb" / "median_error_heatmap.png").exists()


def test_fit_batch_thesis_preset_and_bad_option(batch_dir, tmp_path):
    d = batch_dir
    r = fs.fit_batch("default", d / "scans.csv", tmp_path / "fb", workers=1, preset="thesis",
                     box_identity=2.0)
    assert r["ok"] == 3
    js = json.loads((tmp_path / "fb" / "scan1.json").read_text())
    assert js["preset"] == "thesis" and js["options"]["box_identity"] == 2.0
    assert js["options"]["landmark_weight_later"] == 0.0
    with pytest.raises(fs.FacespaceError, match="unknown option"):
        fs.fit_batch("default", d / "scans.csv", tmp_path / "fb2", workers=1, bogus=1)


def test_register_batch_with_a_wavelet_model_forwards_the_temporal_weight(batch_dir):
    d = batch_dir
    args = ["register-batch", str(d / "mwm.npz"), str(d / "seqs.csv"), "--out", str(d / "rb"),
            "--workers", "1", "--temporal-weight", "2.5"]
    assert main(args) == 0
    rep = json.loads((d / "rb" / "seq" / "registration.json").read_text())
    assert rep["kind"] == "wavelet-multilinear" and rep["options"]["temporal_weight"] == 2.5
    assert len(rep["frame_names"]) == 4
    assert main(args) == 0                                     # resumed
    s = json.loads((d / "rb" / "summary.json").read_text())
    assert s["records"][0]["skipped"]
    # a global-model option the wavelet registration does not have is an error, not ignored
    assert main(["register-batch", str(d / "mwm.npz"), str(d / "seqs.csv"), "--out",
                 str(d / "rb2"), "--fixed-poses"]) == 2


def test_register_batch_global_model_options(batch_dir):
    d = batch_dir
    assert main(["register-batch", "default", str(d / "seqs.csv"), "--out", str(d / "rbg"),
                 "--workers", "1", "--preset", "thesis", "--coarse-iterations", "1",
                 "--fine-iterations", "1", "--variants", "base", "combined"]) == 0
    for v in ("base", "combined"):
        rep = json.loads((d / "rbg" / "seq" / v / "registration.json").read_text())
        assert rep["preset"] == "thesis" and rep["variant"] == v
        assert rep["options"]["temporal_weight"] == 1e4 and rep["options"]["refine_poses"] is False
        assert rep["options"]["coarse_iterations"] == 1
    s = json.loads((d / "rbg" / "summary.json").read_text())
    assert s["variants"]["base"]["ok"] == 1
    assert np.isfinite(s["records"][0]["result"]["vertex_error_median_mm"])


def test_manifest_ids_cannot_escape_the_output_folder(batch_dir, tmp_path):
    d = batch_dir
    (tmp_path / "bad.csv").write_text(f"id,scan,landmarks\n../../escape,{d / 's0.ply'},"
                                      f"{d / 's0.lmk.txt'}\n")
    assert main(["fit-batch", "default", str(tmp_path / "bad.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    assert not (tmp_path.parent / "escape.json").exists()
