"""The author's thin-plate-spline files and corrupt-scan collections (issue #13, part 3)."""
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from facespace.errors import FacespaceError
from facespace.geometry.tps import ThinPlateSpline
from facespace.io.tps import read_corrupt_collection, read_tps, write_tps


@pytest.fixture(scope="module")
def spline(kit):
    """The kit template's face as a spline over its texture coordinates (a subsample)."""
    tpl = kit.template
    idx = np.random.default_rng(0).choice(tpl.n_vertices, 400, replace=False)
    return ThinPlateSpline.fit(tpl.uv[idx], tpl.vertices[idx]), tpl, idx


def test_spline_interpolates_and_extrapolates_smoothly(spline):
    tps, tpl, idx = spline
    np.testing.assert_allclose(tps(tpl.uv[idx]), tpl.vertices[idx], atol=1e-6)
    others = np.setdiff1d(np.arange(tpl.n_vertices), idx)
    err = np.linalg.norm(tps(tpl.uv[others]) - tpl.vertices[others], axis=1)
    assert np.median(err) < 1.0                   # mm, between the 400 centres
    # side conditions of the exact interpolant
    assert np.abs(tps.W.sum(0)).max() < 1e-6 * np.abs(tps.W).max() * len(tps.W)


def test_tps_file_round_trip_and_the_authors_precision(spline, tmp_path):
    tps, tpl, idx = spline
    p = write_tps(tmp_path / "a.tps", tps)
    back = read_tps(p)
    for k in ("c", "A", "W", "points"):
        np.testing.assert_array_equal(getattr(back, k), getattr(tps, k))
    # the author's 6 significant digits: the same layout reads, to that precision
    six = re.sub(r"-?\d+\.\d+(e[-+]?\d+)?", lambda m: f"{float(m.group()):.6g}", p.read_text())
    (tmp_path / "six.tps").write_text(six)
    approx = read_tps(tmp_path / "six.tps")
    # 6 digits of the large kernel weights cost a fraction of a millimetre
    assert np.abs(approx(tpl.uv[idx[:50]]) - tpl.vertices[idx[:50]]).max() < 1.0


@pytest.mark.parametrize("edit,match", [
    (lambda s: s.replace("2 #source", "3 #source", 1), "2 → 3"),
    (lambda s: s.replace("W\n{", "X\n{", 1), "lacks the 'W'"),
    (lambda s: s.replace("{\n", "{\nnan ", 1), "NaN|values"),
    (lambda s: s[: len(s) // 2], "block|lacks"),
    (lambda s: "x\ny\nz\n" + s, "dimensions"),
    (lambda s: s.replace("400 #number", "401 #number", 1), "need"),
])
def test_malformed_tps_files(spline, tmp_path, edit, match):
    tps, _, _ = spline
    text = write_tps(tmp_path / "ok.tps", tps).read_text()
    (tmp_path / "bad.tps").write_text(edit(text))
    with pytest.raises(FacespaceError, match=match) as e:
        read_tps(tmp_path / "bad.tps")
    assert "bad.tps" in str(e.value) and "\n" not in str(e.value)


@settings(max_examples=80, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=400))
def test_tps_reader_never_crashes(tmp_path, data):
    p = tmp_path / "f.tps"
    p.write_bytes(b"2 #source dimension\n3 #target dimension\n2 #n\n" + data)
    try:
        t = read_tps(p)
    except FacespaceError as e:
        assert "f.tps" in str(e)
    else:
        assert t.n_points == 2 and np.isfinite(t(np.zeros((1, 2)))).all()


def test_corrupt_collection(tmp_path):
    (tmp_path / "Id_1_Exp1.off").write_text("OFF\n")
    (tmp_path / "CorrFileCollection.txt").write_text("Id_4_Exp2.off Id_4_Exp2_Corr.off "
                                                     "Id_4_Exp2_Corr.tlmk\n")
    [(name, scan, lmk)] = read_corrupt_collection(tmp_path / "CorrFileCollection.txt")
    assert name == "Id_4_Exp2.off" and scan == tmp_path / "Id_4_Exp2_Corr.off"
    assert lmk.name == "Id_4_Exp2_Corr.tlmk"
    for text, match in [("a b\n", "triples"), ("", "no corrupt"),
                        ("Id_1_Exp1.off s.off l.tlmk\n", "exists"),
                        ("x.off s.off l.tlmk x.off t.off m.tlmk\n", "twice")]:
        (tmp_path / "c.txt").write_text(text)
        with pytest.raises(FacespaceError, match=match) as e:
            read_corrupt_collection(tmp_path / "c.txt")
        assert "c.txt" in str(e.value)
    (tmp_path / "c.txt").write_bytes(b"\x00\xff binary")
    with pytest.raises(FacespaceError, match="binary"):
        read_corrupt_collection(tmp_path / "c.txt")
