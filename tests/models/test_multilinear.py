import dataclasses

import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.io.atomic import save_npz
from facespace.models import MultilinearModel, PCAModel, default_model_path, load_model
from facespace.models.multilinear import FORMAT


def test_full_rank_multilinear_reproduces_training(small_db):
    m = MultilinearModel.from_database(small_db)
    assert (m.n_identity_components, m.n_expression_components) == (8, 7)
    w2 = np.repeat(m.identity_coefficients, 7, 0)
    w3 = np.tile(m.expression_coefficients, (8, 1))
    rec = m.reconstruct(w2, w3).reshape(small_db.shapes.shape)
    assert np.abs(rec - small_db.shapes).max() < 1e-4            # mm (float32 data)
    assert np.allclose(m.identity_mean, m.identity_coefficients.mean(0))
    assert np.allclose(m.neutral_expression, m.expression_coefficients[0])
    assert np.allclose(m.mean.reshape(-1), small_db.data_tensor().mean((0, 1)))
    # projection of a training face at full rank is exact
    w2p, w3p = m.project(small_db.shapes[3, 5])
    assert np.abs(m.reconstruct(w2p, w3p) - small_db.shapes[3, 5]).max() < 1e-4


def test_project_person_shares_one_identity(small_db, rng):
    """A person's faces made by the model (one identity, the neutral face at w3^ne) are
    recovered exactly; the neutral face fixes the bilinear scale."""
    m = MultilinearModel.from_database(small_db, identity_components=5, expression_components=5)
    w2 = m.identity_coefficients[2] + 0.3 * m.identity_std * rng.standard_normal(5)
    w3 = m.expression_coefficients[[0, 3, 5, 6]] + 0.2 * m.expression_std * \
        rng.standard_normal((4, 5))
    w3[1] = m.neutral_expression
    faces = m.reconstruct(w2, w3)
    p2, p3 = m.project_person(faces, neutral=1)
    np.testing.assert_allclose(p2, w2, atol=1e-6)
    np.testing.assert_allclose(p3, w3, atol=1e-6)
    np.testing.assert_array_equal(p3[1], m.neutral_expression)
    # a face off the model: its own expression absorbs what one identity allows
    noisy = faces + rng.normal(0, 0.5, faces.shape)
    q2, q3 = m.project_person(noisy, neutral=1)
    err = np.square(m.reconstruct(q2, q3) - noisy).sum()            # the least-squares energy
    assert err <= np.square(faces - noisy).sum()                     # no worse than the truth
    with pytest.raises(FacespaceError, match="neutral index"):
        m.project_person(faces, neutral=4)
    with pytest.raises(FacespaceError, match="project_person needs"):
        m.project_person(faces[:, :10])
    bad = faces.copy()
    bad[2, 7, 1] = np.nan
    with pytest.raises(FacespaceError, match="NaN or infinite"):
        m.project_person(bad)


def test_truncation_by_variance_and_counts(small_db):
    m = MultilinearModel.from_database(small_db, identity_variance=0.9, expression_variance=0.95)
    c2 = np.cumsum(m.identity_eigenvalues) / m.identity_eigenvalues.sum()
    c3 = np.cumsum(m.expression_eigenvalues) / m.expression_eigenvalues.sum()
    k2, k3 = m.n_identity_components, m.n_expression_components
    assert c2[k2 - 1] >= 0.9 and (k2 == 1 or c2[k2 - 2] < 0.9)
    assert c3[k3 - 1] >= 0.95 and (k3 == 1 or c3[k3 - 2] < 0.95)
    with pytest.raises(FacespaceError, match="between 1 and"):
        MultilinearModel.from_database(small_db, 9, 3)


def test_hooi_model_fits_better_than_hosvd(small_db):
    x = small_db.data_tensor()
    errs = {}
    for method in ("hosvd", "hooi"):
        m = MultilinearModel.from_database(small_db, 3, 2, method=method)
        rec = m.reconstruct(np.repeat(m.identity_coefficients, 7, 0),
                            np.tile(m.expression_coefficients, (8, 1)))
        errs[method] = ((rec.reshape(x.shape) - x) ** 2).sum()
    assert errs["hooi"] <= errs["hosvd"]


def test_jacobians_match_finite_differences(small_db, rng):
    m = MultilinearModel.from_database(small_db, 4, 3)
    w2, w3 = m.sample(1, rng)
    w2, w3 = w2[0], w3[0]
    j2, j3 = m.jacobians(w2, w3)
    h = 1e-6
    for k in range(4):
        e = np.zeros(4)
        e[k] = h
        fd = (m.reconstruct(w2 + e, w3) - m.reconstruct(w2 - e, w3)).reshape(-1) / (2 * h)
        assert np.allclose(fd, j2[:, k], atol=1e-5)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (m.reconstruct(w2, w3 + e) - m.reconstruct(w2, w3 - e)).reshape(-1) / (2 * h)
        assert np.allclose(fd, j3[:, k], atol=1e-5)


def test_box_bounds_and_sampling(small_db):
    m = MultilinearModel.from_database(small_db, 4, 3)
    lo, hi = m.box_bounds(1.0, 1.0)
    assert np.allclose(hi[:4] - lo[:4], 2 / np.sqrt(8)) and np.allclose(hi[4:] - lo[4:],
                                                                         2 / np.sqrt(7))
    w2, w3 = m.sample(20000, 0)
    assert np.allclose(w2.mean(0), m.identity_mean, atol=5 * m.identity_std.max() / 100)
    assert np.allclose(w2.std(0), m.identity_std, rtol=0.05)
    faces = m.reconstruct(w2[:3], w3[:3])
    assert faces.shape == (3, 6706, 3)


def test_model_files_round_trip(small_db, tmp_path):
    m = MultilinearModel.from_database(small_db, 5, 4, method="hooi")
    m.save(tmp_path / "mm.npz")
    m2 = load_model(tmp_path / "mm.npz")
    assert isinstance(m2, MultilinearModel) and m2.method == "hooi"
    assert np.array_equal(m2.tensor, m.tensor) and m2.expression_labels == m.expression_labels
    assert m2.template.same_topology(m.template)
    # no pickle anywhere in the file
    with np.load(tmp_path / "mm.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    p = PCAModel.from_shapes(small_db.shapes[:, 0], small_db.template)
    p.save(tmp_path / "pca.npz")
    p2 = load_model(tmp_path / "pca.npz")
    assert isinstance(p2, PCAModel) and np.array_equal(p2.components, p.components)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(FacespaceError, match="junk.npz"):
        load_model(tmp_path / "junk.npz")
    with pytest.raises(FacespaceError, match="no such file"):
        load_model(tmp_path / "missing.npz")


def test_pca_model(small_db):
    x = small_db.shapes.reshape(-1, 6706, 3)
    p = PCAModel.from_shapes(x, small_db.template)
    flat = x.reshape(len(x), -1).astype(float)
    cov_eig = np.linalg.eigvalsh(np.cov(flat, rowvar=False, bias=True)
                                 if flat.shape[1] < 500 else (flat - flat.mean(0)) @
                                 (flat - flat.mean(0)).T / len(flat))[::-1]
    assert np.allclose(p.eigenvalues[:10], cov_eig[:10], rtol=1e-8)
    w = p.project(x[7])
    assert np.abs(p.reconstruct(w) - x[7]).max() < 1e-3          # full rank: exact
    c = p.compactness()
    assert np.all(np.diff(c) >= -1e-15) and c[-1] == pytest.approx(1.0)
    assert p.sample(5, 0).shape == (5, p.n_components)
    p3 = PCAModel.from_shapes(x, small_db.template, variance=0.9)
    assert c[p3.n_components - 1] >= 0.9


@pytest.fixture(scope="module")
def model(small_db):
    return MultilinearModel.from_database(small_db, 6, 5)


def test_vertex_major_tensor_and_gram(model):
    n = model.template.n_vertices
    vt = model.vertex_tensor
    assert vt.shape == (n, 3, 6, 5) and vt.flags.c_contiguous and not vt.flags.writeable
    # the (m2, m3, 3n) tensor is a view of it: entry [a, b, 3i + d] = vt[i, d, a, b]
    assert np.shares_memory(model.tensor, vt) and model.tensor.shape == (6, 5, 3 * n)
    assert model.tensor[2, 3, 3 * 17 + 1] == vt[17, 1, 2, 3]
    flat = vt.reshape(3 * n, 30)
    assert np.allclose(model.gram, flat.T @ flat, rtol=1e-12, atol=1e-9)
    # faces from the view agree with the contraction of the vertex-major layout
    w2, w3 = model.identity_coefficients[1], model.expression_coefficients[2]
    direct = model.mean + np.einsum("idab,a,b->id", vt, w2, w3)
    assert np.allclose(model.reconstruct(w2, w3), direct, atol=1e-9)


def test_replace_derives_the_layout_again(model):
    same = dataclasses.replace(model, method="hooi")
    assert same.vertex_tensor is model.vertex_tensor and same.gram is model.gram
    scaled = dataclasses.replace(model, tensor=2.0 * model.tensor)
    assert np.allclose(scaled.vertex_tensor, 2.0 * model.vertex_tensor)
    assert np.allclose(scaled.gram, 4.0 * model.gram)
    # another view of the same memory is another tensor too
    flipped = dataclasses.replace(model, tensor=model.tensor[::-1])
    assert np.array_equal(flipped.tensor, model.tensor[::-1])
    assert np.allclose(flipped.gram, model.gram.reshape(6, 5, 6, 5)[::-1, :, ::-1].reshape(30, 30))


@pytest.mark.parametrize("quantize", [False, True])
def test_version_2_files_store_the_layout(model, tmp_path, quantize):
    path = model.save(tmp_path / "m.npz", quantize=quantize)
    with np.load(path) as z:
        assert int(z["version"]) == 2 and "gram" in z.files
        assert ("vertex_tensor_int16" if quantize else "vertex_tensor") in z.files
        assert "tensor" not in z.files and "tensor_int16" not in z.files
    m = load_model(path)
    if quantize:
        assert np.abs(m.tensor - model.tensor).max() <= 2e-5 * np.abs(model.tensor).max()
    else:
        assert np.array_equal(m.vertex_tensor, model.vertex_tensor)
    # the stored Gram matrix is the loaded tensor's
    flat = m.vertex_tensor.reshape(-1, 30)
    assert np.allclose(m.gram, flat.T @ flat, rtol=1e-12, atol=1e-9)
    # and survives a second round trip unchanged
    m2 = load_model(m.save(tmp_path / "m2.npz", quantize=quantize))
    assert np.array_equal(m2.vertex_tensor, m.vertex_tensor)


@pytest.mark.parametrize("quantize", [False, True])
def test_version_1_files_still_load(model, tmp_path, quantize):
    # a version-1 file: tensor (m2, m3, 3n), no vertex-major layout, no Gram matrix
    a = {k: v for k, v in model.to_arrays().items()
         if k not in ("vertex_tensor", "gram")}
    t = np.ascontiguousarray(model.tensor)
    if quantize:
        scale = np.abs(t).max(axis=2) / 32767.0
        a["tensor_int16"] = np.round(t / scale[:, :, None]).astype(np.int16)
        a["tensor_scale"] = scale
        expect = a["tensor_int16"].astype(np.float64) * scale[:, :, None]
    else:
        a["tensor"] = expect = t
    path = save_npz(tmp_path / "v1.npz", format=np.array(FORMAT), version=np.array(1), **a)
    m = load_model(path)
    assert np.array_equal(m.tensor, expect)
    flat = m.vertex_tensor.reshape(-1, 30)
    assert np.allclose(m.gram, flat.T @ flat, rtol=1e-12, atol=1e-9)


def test_shipped_default_model_is_version_2():
    m = load_model("default")
    with np.load(default_model_path()) as z:
        assert int(z["version"]) == 2
    assert m.vertex_tensor.shape == (m.template.n_vertices, 3, 30, 7)
    assert m.gram.shape == (210, 210)
