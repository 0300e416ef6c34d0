"""The additive model (neutral PCA + PCA of expression offsets): exact on additive data, files,
registry, description and the linear form the fit runs on."""
import numpy as np
import pytest

import facespace as fs
from facespace.models import model_kind
from facespace.models.additive import AdditiveModel
from facespace.models.build import describe_model


def additive_db(db: fs.FaceDatabase) -> fs.FaceDatabase:
    """Each person's neutral face plus the population's mean offset of each expression."""
    x = db.shapes.astype(np.float64)
    n = db.neutral_index
    offsets = (x - x[:, n:n + 1]).mean(0)
    return fs.FaceDatabase(x[:, n:n + 1] + offsets[None], db.present, db.identity_ids,
                           db.expression_names, db.expression_intensities, db.template)


@pytest.fixture(scope="module")
def pop():
    return fs.synthesize_population(identities=6, intensities=2, seed=0)


def test_reconstructs_an_additive_database_exactly(pop):
    db = additive_db(pop)
    d2, d3 = db.n_identities, db.n_expressions
    m = AdditiveModel.from_database(db, d2 - 1, d3 - 1)
    x = db.shapes
    # training coefficients give back every training shape
    rec = m.reconstruct(np.repeat(m.identity_coefficients, d3, 0),
                        np.tile(m.expression_coefficients, (d2, 1))).reshape(x.shape)
    assert np.abs(rec - x).max() < 1e-8
    # least-squares projection is exact on shapes in the span, for one or many shapes
    wi, we = m.project(x[2, 5])
    assert wi.shape == (d2 - 1,) and we.shape == (d3 - 1,)
    assert np.abs(m.reconstruct(wi, we) - x[2, 5]).max() < 1e-8
    wi, we = m.project(x.reshape(-1, *x.shape[2:]))
    assert np.abs(m.reconstruct(wi, we).reshape(x.shape) - x).max() < 1e-8
    # neutral: the coefficients of the zero offset
    assert np.allclose(m.neutral_expression, m.expression_coefficients[db.neutral_index])
    # additive data has one offset per expression column: d3 - 1 directions hold everything
    ci, ce = m.compactness()
    assert ce[d3 - 2] == pytest.approx(1.0, abs=1e-9) and ci[-1] == 1.0


def test_compactness_and_variances(pop):
    m = AdditiveModel.from_database(pop, 4, 7)
    ci, ce = m.compactness()
    for c in (ci, ce):
        assert np.all(np.diff(c) >= -1e-12) and c[-1] == 1.0
    # the identity eigenvalues are the variances of the training identity coefficients
    assert np.allclose(m.identity_coefficients.var(0), m.identity_std ** 2)
    assert np.allclose(m.identity_coefficients.mean(0), 0, atol=1e-9)
    # orthonormal bases
    for b in (m.identity_basis, m.expression_basis):
        assert np.allclose(b @ b.T, np.eye(len(b)), atol=1e-9)
    # a real population is not additive: the offsets need more than d3 - 1 directions
    assert m.compactness()[1][pop.n_expressions - 2] < 1 - 1e-6
    # kept-variance truncation
    mv = AdditiveModel.from_database(pop, identity_variance=0.9, expression_variance=0.95)
    assert ci[mv.n_identity_components - 1] >= 0.9 > (ci[mv.n_identity_components - 2]
                                                       if mv.n_identity_components > 1 else 0)
    assert ce[mv.n_expression_components - 1] >= 0.95


def test_errors(pop):
    with pytest.raises(fs.FacespaceError, match="identity components must be between 1 and 5"):
        AdditiveModel.from_database(pop, 6, 3)
    no_neutral = pop.subset(expressions=range(1, pop.n_expressions))
    with pytest.raises(fs.FacespaceError, match="neutral"):
        AdditiveModel.from_database(no_neutral, 2, 2)
    m = AdditiveModel.from_database(pop, 3, 3)
    with pytest.raises(fs.FacespaceError, match="coefficients must have 3 identity"):
        m.reconstruct(np.zeros(2), np.zeros(3))


def test_save_load_registry_and_description(pop, tmp_path):
    m = fs.build_model(pop, kind="additive", identity_components=4, expression_components=6)
    assert isinstance(m, AdditiveModel) and model_kind(m) == "additive"
    p = m.save(tmp_path / "add.npz")
    for loaded in (AdditiveModel.load(p), fs.load_model(p)):
        assert isinstance(loaded, AdditiveModel)
        for k in ("mean", "identity_basis", "expression_basis", "identity_eigenvalues",
                  "expression_eigenvalues", "identity_coefficients", "expression_coefficients",
                  "neutral_expression"):
            assert np.array_equal(getattr(loaded, k), getattr(m, k)), k
        assert loaded.expression_labels == pop.expression_labels
        assert loaded.identity_ids == pop.identity_ids
        assert loaded.template.same_topology(pop.template)
    with pytest.raises(fs.FacespaceError, match="is a additive model"):
        fs.load_model(p, kinds=("multilinear",))
    ci, ce = m.compactness()
    text = describe_model(m)
    assert text.startswith("additive model, 4 identity + 6 expression components")
    assert f"{100 * ci[3]:.1f} % identity" in text and f"{100 * ce[5]:.1f} % expression" in text


def test_linear_form_is_the_same_model(pop):
    m = AdditiveModel.from_database(pop, 4, 5)
    lf = m.linear_form
    rng = np.random.default_rng(0)
    v = rng.standard_normal(m.n_components) * 0.3
    wi, we = m.coefficients_of(v)
    assert np.abs(lf.reconstruct(v, [1.0]) - m.reconstruct(wi, we)).max() < 1e-9
    lo, hi = lf.box_bounds(1.0, 2.0)
    # the box is ±c σ per component, the constant pinned at 1
    wlo, _ = m.coefficients_of(lo[:-1])
    whi_i, whi_e = m.coefficients_of(hi[:-1])
    assert np.allclose(whi_i, m.identity_std) and np.allclose(whi_e, 2 * m.expression_std)
    assert np.allclose(wlo, -m.identity_std) and lo[-1] == hi[-1] == 1.0
