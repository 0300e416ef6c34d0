"""The reports layer: each command's files from one library call."""
import doctest
import json

import numpy as np
import pytest

import facespace as fs
import facespace.reports as reports
from facespace.errors import FacespaceError
from facespace.reports import Pictures, write_model_evaluation, write_variation_pictures


@pytest.fixture(scope="module")
def small():
    db = fs.synthesize_population(identities=4, intensities=1, seed=3)
    return db, fs.build_model(db, identity_components=3, expression_components=3)


def test_model_evaluation_is_written_with_its_picture(small, tmp_path):
    db, model = small
    rep = write_model_evaluation(model, db, tmp_path / "q.json", tmp_path / "plots",
                                 model_file="m.npz", specificity_samples=40, curve_samples=10,
                                 curve_points=2)
    on_disk = json.loads((tmp_path / "q.json").read_text())
    assert on_disk["model_file"] == "m.npz" and on_disk["database_file"] is None
    c = np.array(on_disk["identity"]["compactness"])
    assert np.all(np.diff(c) >= -1e-12) and c[-1] == pytest.approx(1.0)
    assert rep["plots"] == [str(tmp_path / "plots" / "quality.png")]
    assert (tmp_path / "plots" / "quality.png").stat().st_size > 1000


def test_variation_pictures_and_picture_settings(small, tmp_path):
    _, model = small
    paths = write_variation_pictures(model, tmp_path, components=2, sigma=2.0)
    assert sorted(p.name for p in paths) == ["expression_modes.png", "identity_modes.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    with pytest.raises(FacespaceError, match="gif-size"):
        Pictures(gif_size=8)


@pytest.mark.parametrize("name", ["write_model_evaluation", "write_variation_pictures"])
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    tests = [t for t in doctest.DocTestFinder().find(getattr(reports, name), name) if t.examples]
    assert tests, f"{name} has no Examples section"
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    for t in tests:
        runner.run(t)
    assert runner.failures == 0
