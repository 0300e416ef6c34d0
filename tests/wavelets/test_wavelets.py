"""Surface wavelets, the wavelet models and their fitting (issue #5, thesis §3.3 and ch. 5)."""
import numpy as np
import pytest

from facespace.fitting import wavelet as W
from facespace.models.wavelet import (
    LinearWaveletModel,
    MultilinearWaveletModel,
    per_coefficient_hosvd,
)
from facespace.wavelets.grid import SubdivisionGrid
from facespace.wavelets.lifting import WaveletTransform


# -- the transform --------------------------------------------------------------------------------
@pytest.mark.parametrize("basis", ["linear", "cubic"])
def test_lifting_reconstructs_perfectly(basis, rng):
    t = WaveletTransform((5, 7), 4, basis)
    x = rng.normal(size=t.shape + (3,)) * 50
    c = t.forward(x)
    assert np.abs(t.inverse(c) - x).max() < 1e-10
    assert np.abs(t.forward(t.inverse(c)) - c).max() < 1e-10
    # the sparse synthesis operator is the same linear map
    r = t.synthesis_matrix()
    assert np.abs(r @ c.reshape(-1, 3) - x.reshape(-1, 3)).max() < 1e-9


@pytest.mark.parametrize("basis,radius", [("linear", 3), ("cubic", 5)])
def test_coefficient_influence_is_local(basis, radius):
    """A coefficient of level j changes the surface only within ``radius`` steps of its own
    lattice (spacing 2^(J−j)) around it; the wavelets have a vanishing integral."""
    t = WaveletTransform((5, 7), 4, basis)
    r = t.synthesis_matrix()
    h, w = t.shape
    level = t.level.ravel()
    for lev in range(1, t.levels + 1):
        stride = 2 ** (t.levels - lev)
        ks = np.flatnonzero(level == lev)
        ki, kj = ks // w, ks % w
        interior = (ki > 8 * stride) & (ki < h - 1 - 8 * stride) & (kj > 8 * stride) & \
            (kj < w - 1 - 8 * stride)
        for k in ks[interior][:20]:
            col = r[:, [k]].tocoo()
            di = np.abs(col.row // w - k // w)
            dj = np.abs(col.row % w - k % w)
            assert max(di.max(), dj.max()) <= radius * stride
            assert abs(col.data.sum()) < 1e-9               # one vanishing moment
    # changing one coefficient moves nothing outside its column's support
    c = np.zeros(t.shape)
    k = ks[interior][0]
    c.flat[k] = 1.0
    moved = np.flatnonzero(np.abs(t.inverse(c)).ravel() > 0)
    assert set(moved) <= set(r[:, [k]].tocoo().row)


def test_cubic_basis_is_bspline_subdivision():
    """With zero details, one synthesis level is cubic B-spline subdivision (interior)."""
    t = WaveletTransform((9, 9), 1, "cubic")
    rng = np.random.default_rng(0)
    coarse = rng.normal(size=(9, 9))
    c = np.zeros(t.shape)
    c[::2, ::2] = coarse
    f = t.inverse(c)
    # tensor-product masks: even (1, 6, 1)/8, odd (1, 1)/2
    i, j = 8, 8                                   # an even-even interior point (coarse 4, 4)
    m = np.array([1, 6, 1]) / 8
    assert f[i, j] == pytest.approx(m @ coarse[3:6, 3:6] @ m, abs=1e-12)
    assert f[i + 1, j] == pytest.approx(np.array([0.5, 0.5]) @ coarse[4:6, 3:6] @ m, abs=1e-12)


def test_linear_functions_live_on_the_coarsest_level():
    t = WaveletTransform((5, 7), 4, "linear")
    i, j = np.mgrid[0:t.shape[0], 0:t.shape[1]]
    c = t.forward((2.0 * i - 3.0 * j + 1.0).astype(float))
    assert np.abs(c[t.level > 0]).max() < 1e-10


# -- the grid -------------------------------------------------------------------------------------
def test_grid_round_trips(kit, small_db):
    tpl = kit.template
    face = small_db.shapes[2, 3]
    grid = SubdivisionGrid(tpl.uv, tpl.triangles, WaveletTransform().shape,
                           reference=small_db.shapes.mean(axis=(0, 1)))
    g = grid.from_template(face).reshape(-1, 3)
    back = grid.to_template(g)
    # grid -> template -> grid loses < 0.05 mm on the valid grid points
    g2 = grid.fill(grid.to_grid_matrix @ back)
    assert np.linalg.norm(g2 - g, axis=1)[grid.valid].max() < 0.05
    # template -> grid -> template is exact where the grid sees the template
    seen = np.asarray(grid.to_grid_matrix.sum(0)).ravel() > 0
    e = np.linalg.norm(back - face, axis=1)
    assert np.median(e) < 0.01 and np.median(e[seen]) < 0.005
    assert grid.valid.mean() > 0.7
    # grid triangles face the same way as the template
    from facespace.geometry.mesh import vertex_normals
    gn = vertex_normals(g, grid.triangles_grid)[grid.valid]
    tn = grid.to_grid_matrix @ vertex_normals(face, tpl.triangles)
    assert np.median((gn * tn[grid.valid]).sum(1)) > 0.9


# -- models ---------------------------------------------------------------------------------
def test_per_coefficient_hosvd_exact_at_full_rank(rng):
    t = rng.normal(size=(7, 3, 4, 5))
    t -= t.mean(axis=(2, 3), keepdims=True)
    core, u2, u3 = per_coefficient_hosvd(t, 4, 5)
    assert np.abs(np.einsum("kcab,kia,keb->kcie", core, u2, u3) - t).max() < 1e-12
    assert np.allclose(np.einsum("kia,kib->kab", u2, u2), np.eye(4), atol=1e-12)
    core3, _, _ = per_coefficient_hosvd(t, 3, 3)
    assert core3.shape == (7, 3, 3, 3)


@pytest.fixture(scope="module")
def mwm(small_db):
    return MultilinearWaveletModel.from_database(small_db, 3, 3)


def test_mwm_training_coefficients_and_files(mwm, small_db, tmp_path):
    d2, d3 = small_db.n_identities, small_db.n_expressions
    assert mwm.core.shape == (mwm.space.size, 3, 3, 3) and mwm.training_shape == (d2, d3)
    # the mean coefficients reconstruct the mean face (up to the grid's resolution)
    mean_face = small_db.shapes.mean(axis=(0, 1))
    c = mwm.space.decompose(mean_face[None])[0]
    assert np.abs(c - mwm.mean).max() < 1e-4          # float32 coefficient storage
    p = mwm.save(tmp_path / "m.npz")
    back = MultilinearWaveletModel.load(p)
    assert np.allclose(back.core, mwm.core, atol=1e-4) and back.global_model is not None
    from facespace.models import load_model
    assert isinstance(load_model(p), MultilinearWaveletModel)


def test_wavelet_energy_gradient_matches_finite_differences(small_db, rng):
    m = MultilinearWaveletModel.from_database(small_db, 3, 3, levels=2)
    ops = W.operators(m)
    k = m.space.size
    n_valid = len(ops.valid)
    lm_rows = ops.synthesis[:5].tocsc()
    terms = [W.QuadraticTerm(ops.data_rows, rng.normal(size=(n_valid, 3)) * 30,
                             rng.uniform(0, 1, n_valid) / n_valid, 1.0),
             W.QuadraticTerm(lm_rows, rng.normal(size=(5, 3)), np.full(5, 0.2), 0.5),
             W.QuadraticTerm(ops.smooth_rows, np.zeros((len(ops.centres), 3)),
                             np.full(len(ops.centres), 1 / len(ops.centres)), 100.0)]
    obj = W.WaveletObjective(m, terms)
    x = np.concatenate([(m.identity_mean + rng.normal(size=(k, 3)) * 0.1).ravel(),
                        (m.expression_mean + rng.normal(size=(k, 3)) * 0.1).ravel()])
    f, g = obj.value_and_grad(x)
    for i in rng.choice(len(x), 12, replace=False):
        e = np.zeros_like(x)
        e[i] = 1e-4          # central differences: O(h²) truncation, roundoff ~ |f|·1e-16/h
        fd = (obj.value_and_grad(x + e)[0] - obj.value_and_grad(x - e)[0]) / 2e-4
        assert fd == pytest.approx(g[i], rel=1e-4, abs=1e-6)
    # the local (α, β) of a term predict its change along one coefficient exactly
    c = m.coefficient_values(x[:3 * k].reshape(k, 3), x[3 * k:].reshape(k, 3))
    t = terms[0]
    t.start(c)
    idx = np.array([int(ops.valid[0])])
    cols = t.matrix[:, idx]
    alpha, beta = t.local(cols, cols.multiply(cols).tocsc())
    d = rng.normal(size=(1, 3))
    c2 = c.copy()
    c2[idx] += d
    pred = t.value_and_grad(c)[0] - 2 * (beta * d).sum() + alpha[0] * (d ** 2).sum()
    assert t.value_and_grad(c2)[0] == pytest.approx(pred, rel=1e-9)


def test_fit_reproduces_a_training_face(mwm, small_db, kit):
    """A dense, complete, noise-free scan of a training face with exact landmarks is reproduced
    within 0.1 mm per vertex (the embedded global fit's box opened to c = 3: training
    coefficients lie outside the thesis's c = 1)."""
    import trimesh
    tpl = kit.template
    face = small_db.shapes[3, 4]
    dense_v, dense_t = trimesh.remesh.subdivide(*trimesh.remesh.subdivide(face, tpl.triangles))
    lm = {k: face[i] for k, i in zip(tpl.landmark_names, tpl.landmark_indices(
        tpl.landmark_names))}
    opt = W.WaveletFitOptions(global_box=3.0, regularization_weight=0.0)
    r = W.fit_wavelet_to_scan(mwm, dense_v, dense_t, lm, opt)
    e = np.linalg.norm(r.vertices - face, axis=1)
    assert np.median(e) < 0.1
    # the thesis schedule (landmark initialisation, c = 1 then 0.5) fits the surface
    r2 = W.fit_wavelet_to_scan(mwm, dense_v, dense_t, lm,
                               W.WaveletFitOptions(init="landmarks", regularization_weight=0))
    from facespace.fitting.evaluation import surface_errors
    # 0.39 mm on the calibrated world: its identity detail (~6-24 mm features) is finer than
    # this 3-level grid
    assert np.median(surface_errors(r2.vertices, face, tpl.triangles)) < 0.5


def test_fit_with_more_local_components_than_coordinates(small_db, kit):
    """A 5 × 4 wavelet model: each coefficient's local problems have more unknowns than its 3
    coordinates (singular, decided by the box); the fit raised LinAlgError before. It still
    reproduces a training face."""
    import trimesh
    tpl = kit.template
    m = MultilinearWaveletModel.from_database(small_db, 5, 4, levels=3)
    face = small_db.shapes[2, 3]
    dense_v, dense_t = trimesh.remesh.subdivide(face, tpl.triangles)
    lm = {k: face[i] for k, i in zip(tpl.landmark_names, tpl.landmark_indices(
        tpl.landmark_names))}
    r = W.fit_wavelet_to_scan(m, dense_v, dense_t, lm,
                              W.WaveletFitOptions(global_box=3.0, regularization_weight=0.0))
    assert np.median(np.linalg.norm(r.vertices - face, axis=1)) < 0.2


def test_local_multiple_pca(small_db, kit):
    lm_model = LinearWaveletModel.from_database(small_db, per_expression=True, levels=3)
    assert set(lm_model.groups) == set(small_db.expression_names)
    g = lm_model.group_index("happiness_1")
    assert lm_model.groups[g] == "happiness"
    # its mean of a group reconstructs the group's mean face (up to the grid resolution)
    e = small_db.expression_names.index("happiness")
    mean = small_db.shapes[:, e].mean(0)
    assert np.median(np.linalg.norm(lm_model.reconstruct(group=g) - mean, axis=1)) < 0.3
    tpl = kit.template
    face = small_db.shapes[1, e]
    lm = {k: face[i] for k, i in zip(tpl.landmark_names, tpl.landmark_indices(
        tpl.landmark_names))}
    r = W.fit_wavelet_to_scan(lm_model, face, tpl.triangles, lm,
                              W.WaveletFitOptions(group="happiness", box=3.0,
                                                  regularization_weight=0.0))
    assert r.distance_mm["median"] < 0.5        # 0.41 mm measured: detail finer than the grid


def test_sequence_tracking_keeps_identity(mwm, small_db, kit):
    """Frames of one person smoothly going from neutral to happiness: identity from the first
    frame, expression tracked after (w_T = 1 damps abrupt jumps, so the motion is gradual)."""
    import trimesh

    from facespace.fitting.sequence import SequenceFrame
    tpl = kit.template
    frames, truth = [], []
    e = small_db.expression_names.index("happiness")
    for t in np.linspace(0.0, 1.0, 6):
        face = (1 - t) * small_db.shapes[2, 0] + t * small_db.shapes[2, e]
        lm = {k: face[i] for k, i in zip(tpl.landmark_names, tpl.landmark_indices(
            tpl.landmark_names))}
        dense = trimesh.remesh.subdivide(face, tpl.triangles)
        frames.append(SequenceFrame(*dense, lm, str(len(frames))))
        truth.append(face)
    r = W.register_sequence_wavelet(mwm, frames, W.WaveletFitOptions(regularization_weight=0))
    err = np.linalg.norm(r.vertices - np.stack(truth), axis=2)
    assert np.median(err) < 0.5
    # the surface follows the expression: happiness frames differ from the neutral ones
    assert np.median(np.linalg.norm(r.model_vertices[-1] - r.model_vertices[0], axis=1)) > \
        0.7 * np.median(np.linalg.norm(truth[-1] - truth[0], axis=1))
    assert r.identity.shape == (mwm.space.size, 3) and r.expression.shape[0] == 6
