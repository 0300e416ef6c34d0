"""The 4D commands end to end: synth sequence, register-sequence, evaluate-sequences,
register-batch."""
import json
import shutil

import numpy as np
import pytest

from facespace.cli.main import main


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory, small_db):
    d = tmp_path_factory.mktemp("seq")
    small_db.save(d / "db.npz")
    assert main(["synth", "sequence", "--database", str(d / "db.npz"), "--identity", "2",
                 "--expression", "surprise", "--frames", "6", "--preset", "di3d", "--seed", "1",
                 "--out", str(d / "seq")]) == 0
    return d


def test_register_sequence_defaults_to_the_simulated_landmarks(seq_dir):
    """Issue #10's acceptance command names no landmarks: a synthesised sequence folder's
    simulated_landmarks/ are taken, and the result equals the one with them named."""
    d = seq_dir
    common = ["--coarse-iterations", "1", "--fine-iterations", "1"]
    assert main(["register-sequence", "default", str(d / "seq"), "--out", str(d / "r0"),
                 "--json", str(d / "r0.json"), *common]) == 0
    assert main(["register-sequence", "default", str(d / "seq"), "--landmarks",
                 str(d / "seq" / "simulated_landmarks"), "--out", str(d / "r1"), "--json",
                 str(d / "r1.json"), *common]) == 0
    r0, r1 = (json.loads((d / f"r{i}.json").read_text()) for i in (0, 1))
    assert r0["preset"] == "default"
    assert r0["expression_coefficients"] == r1["expression_coefficients"]
    # the landmarks in the pose updates alone (no landmark term in the optimisation): recorded,
    # and a different registration from the one without any landmarks after the initial fits
    assert main(["register-sequence", "default", str(d / "seq"), "--out", str(d / "r2"),
                 "--json", str(d / "r2.json"), "--landmark-weight", "0",
                 "--pose-landmark-weight", "0.3", *common]) == 0
    assert main(["register-sequence", "default", str(d / "seq"), "--out", str(d / "r3"),
                 "--json", str(d / "r3.json"), "--landmark-weight", "0", *common]) == 0
    r2, r3 = (json.loads((d / f"r{i}.json").read_text()) for i in (2, 3))
    assert r2["options"]["pose_landmark_weight"] == 0.3
    assert (r0["options"]["landmark_weight"], r3["options"]["landmark_weight"]) == (0.1, 0.0)
    assert r2["expression_coefficients"] != r3["expression_coefficients"]
    assert r3["expression_coefficients"] != r0["expression_coefficients"]


def test_synth_sequence_layout(seq_dir):
    meta = json.loads((seq_dir / "seq" / "sequence.json").read_text())
    assert meta["format"] == "facespace-sequence" and len(meta["frames"]) == 6
    assert meta["expression"] == "surprise" and 0 < meta["apex_frame"] < 5
    for f in meta["frames"]:
        for k in ("scan", "ground_truth", "landmarks_ground_truth", "landmarks"):
            assert (seq_dir / "seq" / f[k]).exists()


def test_register_and_evaluate_sequence(seq_dir, capsys):
    d = seq_dir
    assert main(["register-sequence", "default", str(d / "seq"), "--landmarks",
                 str(d / "seq" / "simulated_landmarks"), "--out", str(d / "reg"), "--json",
                 str(d / "reg.json"), "--coarse-iterations", "2", "--fine-iterations", "1",
                 "--temporal-weight", "1000"]) == 0
    rep = json.loads((d / "reg.json").read_text())
    assert rep["seconds"] > 0 and rep["frames"] == 6 and rep["variant"] == "combined"
    assert len(rep["expression_coefficients"]) == 6
    assert (d / "reg" / "registration.npz").exists() and (d / "reg" / "frame_0003.ply").exists()
    assert main(["evaluate-sequences", str(d / "reg"), "--ground-truth", str(d / "seq"),
                 "--json", str(d / "eval.json")]) == 0
    ev = json.loads((d / "eval.json").read_text())
    s = ev["summary"]
    for k in ("vertex_error_mm", "consecutive_frame_movement_mm"):
        assert {"median", "fraction_below_1mm"} <= set(s[k])
    assert 0 < s["vertex_error_mm"]["median"] < 2.5
    assert s["registered_fraction"] in (0.0, 1.0)
    # the oracle of the recorded (shipped) model: the floor of the registration's error
    seq0 = ev["sequences"][0]
    assert 0 < s["oracle_vertex_error_mm"]["median"] <= s["vertex_error_mm"]["median"]
    assert seq0["registered"] == (seq0["vertex_error_mm"]["median"]
                                  <= 1.5 * seq0["oracle_vertex_error_mm"]["median"])
    assert "oracle median" in capsys.readouterr().out
    assert len(ev["sequences"]) == 1 and ev["sequences"][0]["frames"] == 6
    for png in ("eval_vertex_errors.png", "eval_movement.png", "eval_median_error.png"):
        assert (d / png).stat().st_size > 1000
    # expression recognition (Table 4.1) by a recogniser trained on the static database
    assert main(["evaluate-sequences", str(d / "reg"), "--ground-truth", str(d / "seq"),
                 "--model", "default", "--train-database", str(d / "db.npz"),
                 "--json", str(d / "eval_rec.json")]) == 0
    rec = json.loads((d / "eval_rec.json").read_text())["recognition"]
    assert sorted(rec) == ["anger/happiness/surprise", "happiness/sadness/surprise"]
    for r in rec.values():
        (row,) = r["sequences"]
        assert row["true"] == "surprise" and row["included"] and r["evaluated"] == 1
        assert r["accuracy"] == (100.0 if row["correct"] else 0.0)
    assert main(["evaluate-sequences", str(d / "reg"), "--ground-truth", str(d / "seq"),
                 "--train-database", str(d / "db.npz"), "--json", str(d / "y.json")]) == 2
    assert "needs both a model and a training database" in capsys.readouterr().err
    assert not (d / "y.json").exists()
    # mismatched folder counts: one-line error, exit 2
    assert main(["evaluate-sequences", str(d / "reg"), "--ground-truth", str(d / "seq"),
                 str(d / "seq"), "--json", str(d / "x.json")]) == 2
    assert "ground-truth folders" in capsys.readouterr().err


def test_register_sequence_bad_input(seq_dir, tmp_path, capsys):
    assert main(["register-sequence", "default", str(tmp_path), "--out", str(tmp_path / "r")]) \
        == 2
    assert "no sequence.json" in capsys.readouterr().err
    # a sequence without landmarks anywhere (no simulated_landmarks/, none named)
    bare = tmp_path / "bare"
    shutil.copytree(seq_dir / "seq", bare, ignore=shutil.ignore_patterns("simulated_landmarks"))
    assert main(["register-sequence", "default", str(bare), "--out", str(tmp_path / "r")]) == 2
    assert "no landmarks" in capsys.readouterr().err


def test_register_batch_resumes(seq_dir, tmp_path):
    man = tmp_path / "sequences.csv"
    man.write_text(f"id,sequence,landmarks\nA,{seq_dir / 'seq'},"
                   f"{seq_dir / 'seq' / 'simulated_landmarks'}\n")
    args = ["register-batch", "default", str(man), "--out", str(tmp_path / "out"),
            "--workers", "1", "--temporal-weight", "1000"]
    assert main(args) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["variants"]["combined"]["ok"] == 1
    before = (tmp_path / "out" / "A" / "registration.json").stat().st_mtime_ns
    assert main(args) == 0                                     # resumed: nothing redone
    assert (tmp_path / "out" / "A" / "registration.json").stat().st_mtime_ns == before
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["records"][0].get("skipped")
    reg = np.load(tmp_path / "out" / "A" / "registration.npz")
    assert reg["expression"].shape[0] == 6
