"""The multilinear model's stored vertex-major tensor and Gram matrix (file version 2)."""
import dataclasses

import numpy as np
import pytest

from facespace.io.atomic import save_npz
from facespace.models import MultilinearModel, default_model_path, load_model
from facespace.models.multilinear import FORMAT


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
