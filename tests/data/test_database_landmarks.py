"""A database's annotated landmarks read from files listed like its meshes, and
``facespace db correct-drift`` on them (against the synthetic world's true correspondence)."""
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from facespace.cli.main import main
from facespace.data.database import FaceDatabase
from facespace.data.exchange import import_database_landmarks
from facespace.errors import FacespaceError
from facespace.groupwise import DriftCorrectionOptions
from facespace.io import write_landmarks
from facespace.synth import synthesize_population
from facespace.synth.annotation import annotate_database
from tests.io.test_fuzz_readers import _encode, damaged_bytes, damaged_text, fuzz, outcome


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """2 people × 7 drifted faces, their annotations written as one landmark file per face
    and a manifest.csv (the last face left out: unannotated)."""
    root = tmp_path_factory.mktemp("lmdb")
    db = synthesize_population(2, 1, seed=8)
    db.save(root / "db.npz")
    names, lm = annotate_database(db, "all", seed=4)
    rows = ["identity,expression,intensity,path"]
    for i, ident in enumerate(db.identity_ids):
        for j, (e, k) in enumerate(zip(db.expression_names, db.expression_intensities)):
            if (i, j) == (1, 6):
                continue
            p = f"lm/{ident}_{j}.lmk.txt"
            (root / "lm").mkdir(exist_ok=True)
            write_landmarks(root / p, {n: lm[i, j, m] for m, n in enumerate(names)})
            rows.append(f"{ident},{e},{int(k)},{p}")
    (root / "lmks.csv").write_text("\n".join(rows) + "\n")
    return root, db, names, lm


def test_landmarks_read_back_in_template_order(world):
    root, db, names, lm = world
    got_names, got = import_database_landmarks(root / "lmks.csv", db)
    assert got_names == names
    assert np.isnan(got[1, 6]).all()
    ok = np.ones(db.present.shape, bool)
    ok[1, 6] = False
    np.testing.assert_allclose(got[ok], lm[ok], atol=1e-3)


def test_partial_files_unknown_rows_and_names(world, tmp_path):
    root, db, names, lm = world
    write_landmarks(tmp_path / "a.lmk.txt", {"nose_tip": lm[0, 0, names.index("nose_tip")],
                                             "chin": lm[0, 0, names.index("chin")]})
    m = tmp_path / "m.csv"
    m.write_text("identity,expression,intensity,path\n"
                 f"{db.identity_ids[0]},neutral,0,a.lmk.txt\n"
                 f"{db.identity_ids[1]},neutral,0,missing.lmk.txt\n")
    got_names, got = import_database_landmarks(m, db)
    assert set(got_names) == {"nose_tip", "chin"} and np.isfinite(got[0, 0]).all()
    assert np.isnan(got[1]).all()
    m.write_text("identity,expression,intensity,path\nnobody,neutral,0,a.lmk.txt\n")
    with pytest.raises(FacespaceError, match="does not have"):
        import_database_landmarks(m, db)
    m.write_text("identity,expression,intensity,path\n"
                 f"{db.identity_ids[0]},neutral,0,a.lmk.txt\n"
                 f"{db.identity_ids[0]},neutral,0,a.lmk.txt\n")
    with pytest.raises(FacespaceError, match="twice"):
        import_database_landmarks(m, db)
    (tmp_path / "b.lmk.txt").write_text("not_a_landmark 1 2 3\n")
    m.write_text(f"identity,expression,intensity,path\n{db.identity_ids[0]},neutral,0,"
                 "b.lmk.txt\n")
    with pytest.raises(FacespaceError, match="b.lmk.txt.*unknown landmark"):
        import_database_landmarks(m, db)
    write_landmarks(tmp_path / "c.lmk.txt", {"nose_tip": lm[0, 0, names.index("nose_tip")]
                                             / 1000, "chin": lm[0, 0, names.index("chin")]
                                             / 1000})
    m.write_text(f"identity,expression,intensity,path\n{db.identity_ids[0]},neutral,0,"
                 "c.lmk.txt\n")
    with pytest.raises(FacespaceError, match="c.lmk.txt.*millimetres"):
        import_database_landmarks(m, db)
    with pytest.raises(FacespaceError, match="no such file"):
        import_database_landmarks(tmp_path / "nowhere.csv", db)


@fuzz(40)
@given(data=st.data())
def test_damaged_manifest_or_landmark_file_is_one_clear_error(world, data):
    root, db, _, _ = world
    d = Path(tempfile.mkdtemp(dir=root))
    shutil.copytree(root / "lm", d / "lm")
    text = (root / "lmks.csv").read_text()
    m = d / "lmks.csv"
    m.write_text(text)
    victim = m if data.draw(st.booleans(), label="manifest") else d / "lm" / "S001_3.lmk.txt"
    src = victim.read_text()
    if data.draw(st.booleans(), label="text damage"):
        victim.write_bytes(_encode(data.draw(damaged_text(src), label="damaged")))
    else:
        victim.write_bytes(data.draw(damaged_bytes(src.encode()), label="damaged"))
    names = [m.name] + [p.name for p in (d / "lm").iterdir()]
    r = outcome(lambda: import_database_landmarks(m, db), names)
    if r is not None:
        got_names, got = r
        assert got.shape == (db.n_identities, db.n_expressions, len(got_names), 3)
        assert set(got_names) <= set(db.template.landmark_names)


def test_cli_correct_drift_writes_database_report_and_pictures(world, tmp_path):
    root, db, _, _ = world
    out, js, plots = tmp_path / "fixed.npz", tmp_path / "fix.json", tmp_path / "plots"
    assert main(["db", "correct-drift", str(root / "db.npz"), "--landmarks",
                 str(root / "lmks.csv"), "--out", str(out), "--json", str(js),
                 "--plots", str(plots)]) == 0
    rep = json.loads(js.read_text())
    assert rep["faces"] == 14 and rep["annotated_faces"] == 13
    assert rep["landmarks_per_face"] == pytest.approx(86 * 13 / 14)
    c = rep["correspondence_error_mm"]
    assert c["after"]["mean"] < 0.9 * c["before"]["mean"]
    fixed = FaceDatabase.load(out)
    np.testing.assert_array_equal(fixed.shapes[1, 6], db.shapes[1, 6])   # unannotated: kept
    err = np.linalg.norm(fixed.shapes - fixed.true_shapes, axis=-1).mean()
    assert err == pytest.approx(c["after"]["mean"], rel=1e-4)
    for name in ("drift_correction.png", "correspondence_error.png"):
        assert (plots / name).stat().st_size > 10_000
    assert rep["options"]["kernel_mm"] == DriftCorrectionOptions().kernel_mm
    # options reach the library
    assert main(["db", "correct-drift", str(root / "db.npz"), "--landmarks",
                 str(root / "lmks.csv"), "--out", str(tmp_path / "f2.npz"), "--json",
                 str(tmp_path / "f2.json"), "--kernel-mm", "40", "--covariance",
                 "annotation"]) == 0
    rep2 = json.loads((tmp_path / "f2.json").read_text())
    assert rep2["options"]["kernel_mm"] == 40.0 and rep2["options"]["covariance"] == "annotation"
    assert rep2["moved_mm"]["mean"] != pytest.approx(rep["moved_mm"]["mean"])


def test_cli_correct_drift_bad_input_is_one_line(world, tmp_path, capsys):
    root, _, _, _ = world
    rc = main(["db", "correct-drift", str(root / "db.npz"), "--landmarks",
               str(tmp_path / "none.csv"), "--out", str(tmp_path / "x.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "none.csv" in err[0]
    assert not (tmp_path / "x.npz").exists()
