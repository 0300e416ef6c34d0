import json

import numpy as np
import pytest

from facespace.cli.main import main


@pytest.fixture(scope="module")
def acc(tmp_path_factory, small_db):
    d = tmp_path_factory.mktemp("acc3")
    small_db.save(d / "db.npz")
    assert main(["model", "build", str(d / "db.npz"), "--identity-components", "6",
                 "--expression-components", "5", "--out", str(d / "mm.npz")]) == 0
    assert main(["synth", "scan", "--database", str(d / "db.npz"), "--identity", "5",
                 "--expression", "happiness", "--intensity", "1", "--preset", "3dmd", "--seed",
                 "7", "--out", str(d / "scan.ply"), "--landmarks-out", str(d / "scan.lmk.txt"),
                 "--ground-truth-out", str(d / "gt.ply"), "--png", str(d / "scan.png")]) == 0
    return d


def test_scan_png_and_mp68(acc, tmp_path):
    assert (acc / "scan.png").stat().st_size > 10_000
    assert main(["synth", "scan", "--database", str(acc / "db.npz"), "--identity", "2",
                 "--preset", "kinect", "--seed", "3", "--landmark-set", "mp68", "--out",
                 str(tmp_path / "k.ply"), "--landmarks-out", str(tmp_path / "k.lmk.txt")]) == 0
    from facespace.io import read_landmarks
    lm = read_landmarks(tmp_path / "k.lmk.txt")
    pose = json.loads((tmp_path / "k.pose.json").read_text())
    assert set(lm) | set(pose["occluded_landmarks"]) == {f"mp68_{k:02d}" for k in range(68)}
    assert pose["landmark_set"] == "mp68" and len(lm) > 40


def test_scan_fit_evaluate(acc):
    d = acc
    assert main(["fit", str(d / "mm.npz"), str(d / "scan.ply"), "--landmarks",
                 str(d / "scan.lmk.txt"), "--out", str(d / "fit.ply"), "--json",
                 str(d / "fit.json")]) == 0
    rep = json.loads((d / "fit.json").read_text())
    assert {"identity_coefficients", "expression_coefficients", "model_to_scan", "iterations",
            "seconds", "distance_to_scan_mm"} <= set(rep)
    assert main(["evaluate-fit", str(d / "fit.ply"), "--ground-truth", str(d / "gt.ply"),
                 "--scan", str(d / "scan.ply"), "--model", str(d / "mm.npz"), "--json",
                 str(d / "eval.json"), "--fit-json", str(d / "fit.json")]) == 0
    e = json.loads((d / "eval.json").read_text())
    for key in ("vertex_error_mm", "surface_error_mm", "scan_to_fit_mm", "oracle_vertex_error_mm",
                "oracle_box_vertex_error_mm", "oracle_surface_error_mm",
                "oracle_vertex_surface_error_mm"):
        assert {"median", "mean", "p90", "fraction_below_1mm"} <= set(e[key])
    assert e["oracle_vertex_error_mm"]["median"] < e["vertex_error_mm"]["median"] < 3.0
    assert e["oracle_box"] == {"box_identity": rep["options"]["box_identity"],
                               "box_expression": rep["options"]["box_expression"]}
    # the surface oracle minimises squared distances, so medians may cross slightly
    assert e["oracle_surface_error_mm"]["median"] <= \
        1.05 * e["oracle_vertex_surface_error_mm"]["median"]
    assert (d / "eval_cumulative.png").exists() and (d / "eval_heatmap.png").exists()
    pose = json.loads((d / "scan.pose.json").read_text())
    assert pose["preset"] == "3dmd" and "model_to_scan" in pose


def test_default_model_fit_and_align(acc):
    d = acc
    assert main(["fit", "default", str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt"),
                 "--out", str(d / "fit-default.ply")]) == 0
    assert main(["align", str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt"),
                 "--out", str(d / "aligned.ply"), "--json", str(d / "align.json")]) == 0
    from facespace.geometry.rigid import RigidTransform
    est = RigidTransform.from_dict(json.loads((d / "align.json").read_text())["scan_to_model"])
    true = RigidTransform.from_dict(json.loads((d / "scan.pose.json").read_text())
                                    ["model_to_scan"])
    err = est.compose(true)             # model -> scan -> model: near the identity
    # issue #11: with the pose applied before rasterising, region losses and along-surface
    # landmark noise this alignment (to the default model's mean face, not to this person)
    # measured 4.20° / 6.96 mm (3.86° / 6.44 mm with exact landmarks: the bias is the face
    # difference, not the annotation noise); the old scanner passed < 4° / 6 mm. With the
    # default model retrained on the calibrated world: 5.28°
    assert err.angle_degrees() < 6.5 and np.linalg.norm(err.translation) < 9.0
    # against the same face (the ground truth in model coordinates) ICP is accurate
    from facespace.io import read_mesh, write_mesh
    gt = read_mesh(d / "gt.ply")
    write_mesh(d / "gt_model.ply", true.inverse().apply(gt.vertices), gt.triangles)
    assert main(["align", str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt"),
                 "--reference", str(d / "gt_model.ply"), "--out", str(d / "aligned2.ply"),
                 "--json", str(d / "align2.json")]) == 0
    est = RigidTransform.from_dict(json.loads((d / "align2.json").read_text())["scan_to_model"])
    err = est.compose(true)
    assert err.angle_degrees() < 0.3 and np.linalg.norm(err.translation) < 0.5


def test_fit_batch_resumes(acc):
    d = acc
    (d / "fits.csv").write_text("id,scan,landmarks,ground_truth\na,scan.ply,scan.lmk.txt,"
                                "gt.ply\n")
    assert main(["fit-batch", str(d / "mm.npz"), str(d / "fits.csv"), "--out",
                 str(d / "batch"), "--workers", "1"]) == 0
    first = (d / "batch" / "a.json").stat().st_mtime_ns
    assert main(["fit-batch", str(d / "mm.npz"), str(d / "fits.csv"), "--out",
                 str(d / "batch"), "--workers", "1"]) == 0
    assert (d / "batch" / "a.json").stat().st_mtime_ns == first       # skipped, not redone
    s = json.loads((d / "batch" / "summary.json").read_text())
    assert s["ok"] == 1 and s["skipped"] == 1
    assert (d / "batch" / "median_error_heatmap.png").exists()


def test_register_single_scan(acc):
    from facespace.io import read_mesh
    d = acc
    assert main(["register", str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt"),
                 "--out", str(d / "reg.ply")]) == 0
    reg, gt = read_mesh(d / "reg.ply"), read_mesh(d / "gt.ply")
    assert reg.vertices.shape == gt.vertices.shape
    from facespace.fitting.evaluation import surface_errors
    assert np.median(surface_errors(reg.vertices, gt.vertices, gt.triangles)) < 0.5


def test_fit_rejects_metres(acc, tmp_path):
    from facespace.io import read_mesh, write_mesh
    m = read_mesh(acc / "scan.ply")
    write_mesh(tmp_path / "m.ply", m.vertices / 1000, m.triangles)
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "facespace", "fit", str(acc / "mm.npz"),
                        str(tmp_path / "m.ply"), "--landmarks", str(acc / "scan.lmk.txt"),
                        "--out", str(tmp_path / "f.ply")], capture_output=True, text=True)
    assert r.returncode == 2 and "metres" in r.stderr and "Traceback" not in r.stderr


def test_scan_from_coefficients(tmp_path, kit):
    import json as _json
    spec = {"identity": [0.5, -1.0, 0.3], "blendshapes": {"jawOpen": 0.4}}
    (tmp_path / "c.json").write_text(_json.dumps(spec))
    assert main(["synth", "scan", "--coefficients", str(tmp_path / "c.json"), "--preset",
                 "di3d", "--no-pose", "--out", str(tmp_path / "s.off"), "--ground-truth-out",
                 str(tmp_path / "g.ply")]) == 0
    from facespace.io import read_mesh
    g = read_mesh(tmp_path / "g.ply").vertices
    neutral = kit.face(np.array(spec["identity"]))
    chin = kit.template.landmarks["chin"]
    assert g[chin, 1] < neutral[chin, 1] - 5            # the jaw is open
    assert len(read_mesh(tmp_path / "s.off").vertices) > 20_000


def test_register_manifest_builds_a_database(acc):
    from facespace.data import FaceDatabase
    d = acc
    assert main(["synth", "scan", "--database", str(d / "db.npz"), "--identity", "2",
                 "--expression", "neutral", "--seed", "3", "--out", str(d / "n2.ply"),
                 "--landmarks-out", str(d / "n2.lmk.txt")]) == 0
    (d / "reg.csv").write_text("scan,landmarks,identity,expression,intensity\n"
                               "scan.ply,scan.lmk.txt,S005,happiness,1\n"
                               "n2.ply,n2.lmk.txt,S002,neutral,0\n")
    assert main(["register", str(d / "reg.csv"), "--out", str(d / "regdb.npz"),
                 "--workers", "1"]) == 0
    db = FaceDatabase.load(d / "regdb.npz")
    assert db.identity_ids == ("S005", "S002")
    assert db.expression_labels == ("happiness_1", "neutral")
    assert db.present.sum() == 2 and not db.present[0, 1]


def test_fit_landmark_covariance_flags(acc, tmp_path):
    """`--landmark-covariance isotropic --landmark-model-sd 1.5` reach the fit (recorded in
    the report's options); the default is the annotation covariance; a bad choice is a
    one-line usage error."""
    d = acc
    base = ["fit", str(d / "mm.npz"), str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt")]
    assert main(base + ["--landmark-covariance", "isotropic", "--landmark-model-sd", "1.5",
                        "--out", str(tmp_path / "f.ply"), "--json", str(tmp_path / "f.json")]) == 0
    opts = json.loads((tmp_path / "f.json").read_text())["options"]
    assert (opts["landmark_covariance"], opts["landmark_model_sd_mm"]) == ("isotropic", 1.5)
    assert main(base + ["--out", str(tmp_path / "g.ply"), "--json", str(tmp_path / "g.json")]) == 0
    assert json.loads((tmp_path / "g.json").read_text())["options"]["landmark_covariance"] == \
        "annotation"
    with pytest.raises(SystemExit):
        main(base + ["--landmark-covariance", "diagonal", "--out", str(tmp_path / "g.ply")])
