"""The public API: the names at the top level, their docstring examples, the README's Python
examples, and the layer contract."""
from __future__ import annotations

import doctest
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import facespace as fs

ROOT = Path(__file__).resolve().parents[2]

REQUIRED = ["read_mesh", "write_mesh", "read_landmarks", "write_landmarks", "load_database",
            "import_database", "export_database", "default_template", "default_model",
            "load_model", "synthesize_population", "simulate_scan", "simulate_sequence",
            "build_model", "evaluate_model", "fit", "FitResult", "register",
            "register_sequence", "SequenceResult", "track_landmarks", "evaluate_fit",
            "fit_batch", "register_batch", "population_stats"]


def test_required_names_are_public_and_documented():
    for name in REQUIRED:
        obj = getattr(fs, name)
        assert name in fs.__all__, name
        doc = obj.__doc__ or ""
        assert len(doc.strip()) > 40, f"{name} has no docstring"


WITH_EXAMPLES = [n for n in REQUIRED if n not in ("FitResult", "SequenceResult")] + [
    "import_model", "export_model", "optimize_correspondence"]


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    obj = getattr(fs, name)
    tests = doctest.DocTestFinder().find(obj, name, globs={"fs": fs, "np": np})
    examples = [t for t in tests if t.examples]
    assert examples, f"{name} has no Examples section"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for t in examples:
        runner.run(t)
    assert runner.failures == 0, f"{name}: {runner.failures} failing example lines"


def _readme_python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text[text.index("## Python"):]
    section = section[:section.index("\n## ", 5)]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_readme_python_examples_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    blocks = _readme_python_blocks()
    assert len(blocks) == 2
    env: dict = {}
    exec(compile(blocks[0], "README-fit", "exec"), env)
    err = float(capsys.readouterr().out.strip().splitlines()[-1])
    # vertex error of the fit vs the true correspondence, mm: the model is trained on drifted
    # registrations (mean drift 1.5-2 mm, as real databases), so the fit inherits their drift
    # (measured 2.85 mm on the calibrated world)
    assert 0.2 < err < 4.0
    exec(compile(blocks[1], "README-sequence", "exec"), env)
    assert (tmp_path / "registered" / "registration.json").exists()
    assert env["reg"].vertices.shape[0] == 8


def test_fit_dispatches_and_reports_preset():
    db = fs.synthesize_population(identities=5, intensities=1, seed=3)
    model = fs.build_model(db, identity_components=4, expression_components=4)
    scan = fs.simulate_scan(db, identity=2, expression="surprise", seed=5)
    r = fs.fit(model, scan, preset="thesis")             # the scan brings its landmarks
    js = r.to_json("m.npz", "s.ply")
    assert js["preset"] == "thesis" and js["options"]["landmark_weight_later"] == 0.0
    assert js["options"]["tangential_weight"] is None
    assert r.residuals.shape == (model.template.n_vertices,)
    e = fs.evaluate_fit(r, scan)
    assert set(e) == {"fit", "ground_truth", "vertex_error_mm", "surface_error_mm", "plots"}
    assert e["vertex_error_mm"]["median"] < 3.0
    with pytest.raises(fs.FacespaceError, match="unknown option"):
        fs.fit(model, scan, no_such_option=1)
    with pytest.raises(fs.FacespaceError, match="cannot fit a PCAModel"):
        fs.fit(fs.build_model(db, kind="pca", components=3), scan)


def test_layer_contract_holds():
    exe = shutil.which("lint-imports")
    assert exe is not None, "import-linter is part of the test extras"
    r = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert r.returncode == 0, r.stdout[-2000:]
