"""The thesis author's model files (issue #13, part 3): ``.rmm``, the full text model and the
binary ``.lmm`` — round trips, fits of re-imported models, and malformed files."""
import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import facespace as fs
from facespace.cli.main import main
from facespace.errors import FacespaceError
from facespace.io.tensor_files import read_tensor_model, write_tensor_model
from facespace.io.wavelet_files import read_wavelet_model, write_wavelet_model
from facespace.models.exchange import multilinear_to_file, wavelet_to_file


@pytest.fixture(scope="module")
def mm(tiny_db):
    return fs.build_model(tiny_db, identity_components=3, expression_components=3)


@pytest.fixture(scope="module")
def scan(tiny_db):
    return fs.simulate_scan(tiny_db, identity=1, expression=tiny_db.expression_labels[2], seed=3)


@pytest.fixture(scope="module")
def mwm(tiny_db):
    return fs.build_model(tiny_db, kind="wavelet-multilinear", identity_components=2,
                          expression_components=2)


def test_rmm_round_trip_is_exact_at_17_digits_and_fits_identically(mm, scan, tmp_path):
    p = tmp_path / "m.rmm"
    fs.export_model(mm, p, "rmm", digits=17)
    text = p.read_text()
    assert text.startswith("3 ") and "ModeMean" in text and "NeutralModeMean" in text
    back = fs.import_model(p, mm.template)
    assert np.array_equal(back.vertex_tensor, mm.vertex_tensor)
    assert np.array_equal(back.mean, mm.mean)
    assert np.array_equal(back.identity_mean, mm.identity_mean)
    assert np.array_equal(back.neutral_expression, mm.neutral_expression)
    assert back.training_shape == mm.training_shape
    assert not back.has_training_coefficients
    # the spread of orthonormal HOSVD factors follows from their means
    assert np.allclose(back.identity_std, mm.identity_std, atol=1e-12)
    assert np.allclose(back.expression_std, mm.expression_std, atol=1e-12)
    a = fs.fit(mm, scan.mesh, scan.landmarks)
    b = fs.fit(back, scan.mesh, scan.landmarks)
    assert np.array_equal(a.vertices, b.vertices)
    assert np.array_equal(a.identity, b.identity) and np.array_equal(a.expression, b.expression)
    # saved and loaded as a facespace model, it stays the same model
    back.save(tmp_path / "m2.npz")
    again = fs.load_model(tmp_path / "m2.npz")
    assert again.training_shape == mm.training_shape
    assert np.array_equal(again.reconstruct(), back.reconstruct())


def test_rmm_at_the_authors_token_length_fits_the_same(mm, scan, tmp_path):
    p = tmp_path / "m.rmm"
    fs.export_model(mm, p)                                  # 13 significant digits
    assert max(len(t) for t in p.read_text().split()) <= 19
    back = fs.import_model(p, mm.template)
    rel = np.abs(back.vertex_tensor - mm.vertex_tensor).max() / np.abs(mm.vertex_tensor).max()
    assert rel < 1e-12
    a = fs.fit(mm, scan.mesh, scan.landmarks)
    b = fs.fit(back, scan.mesh, scan.landmarks)
    assert np.abs(a.vertices - b.vertices).max() < 1e-6
    # against the ground truth the two fits are the same fit
    ea = np.linalg.norm(a.vertices - scan.ground_truth, axis=1).mean()
    eb = np.linalg.norm(b.vertices - scan.ground_truth, axis=1).mean()
    assert abs(ea - eb) < 1e-6 and ea < 3.0


def test_full_text_model_imports_with_its_training_coefficients(mm, tmp_path):
    p = tmp_path / "full.txt"
    fs.export_model(mm, p, "full", digits=17)
    f = read_tensor_model(p)
    assert f.kind == "full" and f.u_matrices[0].shape == mm.identity_coefficients.shape
    back = fs.import_model(p, mm.template, neutral_expression=0)
    assert np.array_equal(back.identity_coefficients, mm.identity_coefficients)
    assert np.array_equal(back.expression_coefficients, mm.expression_coefficients)
    assert np.array_equal(back.neutral_expression, mm.expression_coefficients[0])
    assert np.allclose(back.identity_eigenvalues, mm.identity_eigenvalues[:3], rtol=1e-12)
    # an imported .rmm has no rows to write a full model from
    fs.export_model(mm, tmp_path / "m.rmm")
    with pytest.raises(FacespaceError, match="training coefficients"):
        fs.export_model(fs.import_model(tmp_path / "m.rmm", mm.template), tmp_path / "f2.txt",
                        "full")


def test_models_in_metres_and_wrong_templates(mm, tmp_path, kit):
    metres = multilinear_to_file(mm)
    metres = type(metres)(metres.mode_dims, metres.truncated_dims, metres.tensor / 1000,
                          metres.mean / 1000, metres.mode_mean, metres.neutral_mode_mean)
    p = write_tensor_model(tmp_path / "m_metres.rmm", metres, 17)
    with pytest.raises(FacespaceError, match="metres") as e:
        fs.import_model(p, mm.template)
    assert str(p) in str(e.value)
    back = fs.import_model(p, mm.template, units="m")
    assert np.allclose(back.reconstruct(), mm.reconstruct(), atol=1e-9)
    other = fs.Template.from_mesh(trimesh.remesh.subdivide(kit.template.vertices,
                                                           kit.template.triangles))
    with pytest.raises(FacespaceError, match="vertices, the template") as e:
        fs.import_model(p, other, units="m")
    assert str(p) in str(e.value)


RMM_EDITS = [
    (lambda t: t[: len(t) // 2], "unbalanced|holds"),
    (lambda t: t.replace("3 #number of modes", "4 #number of modes", 1), "3-mode"),
    (lambda t: t.replace("ModeMean\n{", "ModeMeen\n{", 1), "ModeMean"),
    (lambda t: t.replace("NeutralModeMean\n{\n", "NeutralModeMean\n{\nnan\n", 1), "NaN|holds"),
    (lambda t: t.replace("Mean\n{\n", "Mean\n{\n1x5\n", 1), "non-number"),
    (lambda t: "\n".join(t.split("\n")[:3]) + "\n", "needs one"),
    (lambda t: t.replace("#mode dimensions", "-1 #mode dimensions", 1), "header|positive"),
    (lambda t: "", "header"),
]


@pytest.mark.parametrize("edit,match", RMM_EDITS)
def test_malformed_rmm_files(mm, tmp_path, edit, match):
    p = tmp_path / "m.rmm"
    fs.export_model(mm, p)
    bad = tmp_path / "bad.rmm"
    bad.write_text(edit(p.read_text()))
    with pytest.raises(FacespaceError, match=match) as e:
        fs.import_model(bad, mm.template)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_rmm_reader_never_crashes(tmp_path, data):
    head = "3\n9 2 2\n9 1 1\nMultilinearModel {" + " 1" * 9 + " }\nModeMean { 0.5 0.5 }\n" \
           "NeutralModeMean { 0.5 0.5 }\nMean {" + " 0" * 9 + " }\n"
    b = bytearray(head.encode())
    for _ in range(data.draw(st.integers(1, 6))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.sampled_from(b"0123456789 {}#-.enaX\n\x00\xff"))
    p = tmp_path / "f.rmm"
    p.write_bytes(bytes(b))
    try:
        f = read_tensor_model(p)
    except FacespaceError as e:
        assert str(p) in str(e)
    else:
        assert np.isfinite(f.tensor).all() and f.tensor.shape == f.truncated_dims


def test_lmm_round_trip_on_the_129_by_193_grid(mwm, tiny_db, scan, tmp_path):
    p = tmp_path / "w.lmm"
    fs.export_model(mwm, p)
    raw = read_wavelet_model(p)
    assert raw.base == (5, 7) and raw.levels == 6 and raw.full == (129, 193)
    head = np.frombuffer(p.read_bytes()[:40], "<u8")
    assert head.tolist() == [5, 7, 6, 129, 193]
    assert abs(raw.synthesis - mwm.space.synthesis).max() == 0
    back = fs.import_model(p, tiny_db.template, reference=mwm.space.reference,
                           global_model=mwm.global_model)
    assert back.space.basis == "linear"
    assert np.array_equal(back.core, np.asarray(mwm.core, float))
    assert np.array_equal(back.mean, np.asarray(mwm.mean, float))
    assert np.array_equal(back.identity_mean, np.asarray(mwm.identity_mean, float))
    assert back.training_shape == mwm.training_shape
    a = fs.fit(mwm, scan.mesh, scan.landmarks)
    b = fs.fit(back, scan.mesh, scan.landmarks)
    assert np.abs(a.vertices - b.vertices).max() < 1e-6
    # written again, byte for byte the same file
    fs.export_model(back, tmp_path / "w2.lmm")
    assert (tmp_path / "w2.lmm").read_bytes() == p.read_bytes()


def test_lmm_without_reference_or_global_model_still_fits(mwm, tiny_db, scan, tmp_path):
    p = fs.export_model(mwm, tmp_path / "w.lmm")
    back = fs.import_model(p, tiny_db.template)
    assert back.global_model is None
    fit = fs.fit(back, scan.mesh, scan.landmarks)
    assert np.median(np.linalg.norm(fit.vertices - scan.ground_truth, axis=1)) < 4.0


def _lmm_bytes(mwm, tmp_path):
    return write_wavelet_model(tmp_path / "w.lmm", wavelet_to_file(mwm)).read_bytes()


@pytest.mark.parametrize("edit,match", [
    (lambda b: b[:len(b) // 2], "truncated"),
    (lambda b: b[:-8], "truncated"),
    (lambda b: b + b"\0" * 8, "bytes after"),
    (lambda b: np.array([5, 7, 6, 129, 190], "<u8").tobytes() + b[40:], "header says"),
    (lambda b: np.array([5, 7, 60, 129, 193], "<u8").tobytes() + b[40:], "implausible"),
    (lambda b: b[:40] + np.array([2 ** 40], "<u8").tobytes() + b[48:], "synthesis weights"),
    (lambda b: b[:-8] + np.array([np.nan]).tobytes(), "NaN"),
])
def test_malformed_lmm_files(mwm, tmp_path, edit, match):
    bad = tmp_path / "bad.lmm"
    bad.write_bytes(edit(_lmm_bytes(mwm, tmp_path)))
    with pytest.raises(FacespaceError, match=match) as e:
        read_wavelet_model(bad)
    assert str(bad) in str(e.value)


def test_lmm_with_a_foreign_synthesis_operator_is_refused(mwm, tiny_db, tmp_path):
    f = wavelet_to_file(mwm)
    syn = f.synthesis.copy()
    syn.data[:10] *= 2
    bad = type(f)(f.base, f.levels, f.full, syn, f.training_shape, f.core,
                  f.singular_values, f.mean, f.mean_weights)
    p = write_wavelet_model(tmp_path / "x.lmm", bad)
    with pytest.raises(FacespaceError, match="lifting basis"):
        fs.import_model(p, tiny_db.template)


def test_model_import_and_export_commands(mm, tiny_db, tmp_path, capsys):
    mm.save(tmp_path / "m.npz")
    tiny_db.save(tmp_path / "db.npz")
    assert main(["model", "export", str(tmp_path / "m.npz"), "--format", "rmm", "--out",
                 str(tmp_path / "m.rmm")]) == 0
    assert main(["model", "import", str(tmp_path / "m.rmm"), "--template",
                 str(tmp_path / "m.npz"), "--out", str(tmp_path / "m2.npz")]) == 0
    back = fs.load_model(tmp_path / "m2.npz")
    assert np.abs(back.reconstruct() - mm.reconstruct()).max() < 1e-8
    # wrong kind for the format, a missing file: one line, exit 2
    capsys.readouterr()
    assert main(["model", "export", str(tmp_path / "m.npz"), "--format", "lmm", "--out",
                 str(tmp_path / "x.lmm")]) == 2
    assert "MultilinearWaveletModel" in capsys.readouterr().err
    assert main(["model", "import", str(tmp_path / "nope.rmm"), "--out",
                 str(tmp_path / "y.npz")]) == 2
    err = capsys.readouterr().err
    assert "nope.rmm" in err and "Traceback" not in err
    assert not (tmp_path / "x.lmm").exists() and not (tmp_path / "y.npz").exists()


def _tiny_lmm(tmp_path):
    """A 3 × 3 grid (base 2 × 2, one refinement) with 2 × 1 components per coefficient."""
    import scipy.sparse as sp

    from facespace.io.wavelet_files import WaveletModelFile
    rng = np.random.default_rng(0)
    k = 9
    syn = sp.random(k, k, density=0.4, random_state=1, format="csc") + sp.identity(k)
    f = WaveletModelFile((2, 2), 2, (3, 3), sp.csc_matrix(syn), (4, 3), rng.normal(size=(k, 3, 2, 1)),
                         rng.random((k, 3)), rng.normal(size=(k, 3)), rng.random((k, 3)))
    return f, write_wavelet_model(tmp_path / "tiny.lmm", f)


def test_tiny_lmm_round_trip(tmp_path):
    f, p = _tiny_lmm(tmp_path)
    g = read_wavelet_model(p)
    assert (g.base, g.levels, g.full, g.training_shape) == ((2, 2), 2, (3, 3), (4, 3))
    assert abs(g.synthesis - f.synthesis).max() == 0
    for name in ("core", "singular_values", "mean", "mean_weights"):
        assert np.array_equal(getattr(g, name), getattr(f, name))


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_lmm_reader_never_crashes(tmp_path, data):
    _, p = _tiny_lmm(tmp_path)
    b = bytearray(p.read_bytes())
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(b) - 1))
        b[i] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        b = b[: data.draw(st.integers(0, len(b)))]
    bad = tmp_path / "bad.lmm"
    bad.write_bytes(bytes(b))
    try:
        f = read_wavelet_model(bad)
    except FacespaceError as e:
        assert str(bad) in str(e)
    else:
        assert np.isfinite(f.core).all() and f.core.shape[0] == f.size
