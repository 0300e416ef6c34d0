import json
import subprocess
import sys

import numpy as np
import pytest

from facespace.cli.main import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "facespace", *map(str, args)],
                          capture_output=True, text=True, env={"FACESPACE_QUIET": "1",
                                                               "MPLBACKEND": "Agg",
                                                               "PATH": "/usr/bin:/bin"})


def test_cli_pipeline(tmp_path):
    db, mm = tmp_path / "acc" / "db.npz", tmp_path / "acc" / "mm.npz"
    assert main(["synth", "population", "--identities", "6", "--intensities", "1", "--seed",
                 "1", "--out", str(db)]) == 0
    assert main(["model", "build", str(db), "--identity-components", "4",
                 "--expression-components", "3", "--method", "hooi", "--out", str(mm)]) == 0
    q = tmp_path / "acc" / "q.json"
    assert main(["model", "evaluate", str(mm), str(db), "--json", str(q), "--plots",
                 str(tmp_path / "acc" / "plots"), "--specificity-samples", "300",
                 "--curve-samples", "50"]) == 0
    r = json.loads(q.read_text())
    for mode in ("identity", "expression"):
        assert r[mode]["compactness"][-1] == 1.0
        assert {"mean", "std"} <= set(r[mode]["generalization_mm"])
        assert {"mean", "std"} <= set(r[mode]["specificity_mm"])
    assert (tmp_path / "acc" / "plots" / "quality.png").stat().st_size > 10_000
    assert main(["model", "show", str(mm), "--out", str(tmp_path / "show")]) == 0
    assert (tmp_path / "show" / "identity_modes.png").exists()
    assert main(["db", "export", str(db), "--out", str(tmp_path / "meshes")]) == 0
    assert main(["db", "import", str(tmp_path / "meshes"), "--out",
                 str(tmp_path / "db2.npz")]) == 0
    from facespace.data import FaceDatabase
    a, b = FaceDatabase.load(db), FaceDatabase.load(tmp_path / "db2.npz")
    assert np.abs(a.shapes - b.shapes).max() < 1e-4
    assert main(["model", "build", str(db), "--kind", "pca", "--variance", "0.95", "--out",
                 str(tmp_path / "pca.npz")]) == 0
    assert main(["model", "evaluate", str(tmp_path / "pca.npz"), str(db), "--json",
                 str(tmp_path / "p.json"), "--plots", str(tmp_path / "pp"),
                 "--specificity-samples", "200"]) == 0
    p = json.loads((tmp_path / "p.json").read_text())["pca"]
    assert p["compactness"][-1] == pytest.approx(1.0) and p["generalization_mm"]["mean"] > 0
    assert (tmp_path / "pp" / "quality.png").exists()


@pytest.mark.parametrize("args,needle", [
    (["model", "build", "missing.npz", "--out", "x.npz"], "missing.npz: no such file"),
    (["db", "import", "nowhere", "--out", "x.npz"], "nowhere: no such file"),
    (["synth", "population", "--intensities", "7", "--out", "x.npz"], "intensities"),
])
def test_cli_user_errors_are_one_line(tmp_path, args, needle):
    r = run_cli(*args)
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_cli_bad_mesh_in_import(tmp_path):
    d = tmp_path / "m"
    d.mkdir()
    (d / "Id_1_Exp1.off").write_text("OFF\n3 1 0\n0 0 0\n")
    r = run_cli("db", "import", d, "--out", tmp_path / "x.npz")
    assert r.returncode == 2 and "Id_1_Exp1.off: truncated" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_help():
    r = run_cli("--help")
    assert r.returncode == 0 and "demo" in r.stdout and "model" in r.stdout
    for sub in (["demo"], ["synth", "population"], ["model", "build"], ["model", "evaluate"],
                ["model", "show"], ["db", "import"], ["db", "export"]):
        assert run_cli(*sub, "--help").returncode == 0
