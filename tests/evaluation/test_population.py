"""Population statistics against hand-made databases whose answers are known."""
import numpy as np
import pytest

import facespace as fs
from facespace.evaluation.population import (
    additive_vs_multilinear,
    drift,
    identity_folds,
    intensity_linearity,
    interaction_fraction,
    mode_compactness,
)


@pytest.fixture(scope="module")
def pop():
    # true correspondence: the drift of a drifted world is tested on its own below
    return fs.synthesize_population(identities=6, intensities=2, seed=0, drift_mm=0)


def _like(db, shapes, ground_truth=None):
    return fs.FaceDatabase(shapes, db.present, db.identity_ids, db.expression_names,
                           db.expression_intensities, db.template, ground_truth or {})


def _apexes(db):
    """Neutral faces (I, n, 3) and each person's apex offset per expression name."""
    x = db.shapes.astype(np.float64)
    n = db.neutral_index
    top = db.expression_intensities.max()
    apex = {name: x[:, j] - x[:, n] for j, (name, k) in
            enumerate(zip(db.expression_names, db.expression_intensities)) if k == top}
    return x[:, n], apex, top


def _levels(db, curve):
    """Level k of each expression is neutral + curve(k / K) × the person's apex offset."""
    neutral, apex, top = _apexes(db)
    out = np.empty(db.shapes.shape)
    for j, (name, k) in enumerate(zip(db.expression_names, db.expression_intensities)):
        out[:, j] = neutral if k == 0 else neutral + curve(k / top) * apex[name]
    return _like(db, out)


def test_report_keys_and_compactness(pop):
    s = fs.population_stats(pop, identity_components=3, expression_components=4, folds=3)
    assert {"identity", "expression", "intensity_linearity", "interaction_fraction",
            "drift_mm", "additive_vs_multilinear", "database", "seconds"} <= set(s)
    for mode, d in (("identity", pop.n_identities), ("expression", pop.n_expressions)):
        c = np.asarray(s[mode]["compactness"])
        assert len(c) == d and c[-1] == 1.0 and np.all(np.diff(c) >= 0)
    # the eigenvalues of the mode unfoldings of the centred data tensor (thesis §4.2.2)
    x = pop.data_tensor()
    x -= x.mean((0, 1))
    eig2 = np.linalg.eigvalsh(x.reshape(pop.n_identities, -1)
                              @ x.reshape(pop.n_identities, -1).T)[::-1]
    assert np.allclose(s["identity"]["compactness"], np.cumsum(eig2) / eig2.sum(), atol=1e-9)
    x3 = x.transpose(1, 0, 2).reshape(pop.n_expressions, -1)
    eig3 = np.linalg.eigvalsh(x3 @ x3.T)[::-1]
    assert np.allclose(s["expression"]["compactness"], np.cumsum(eig3) / eig3.sum(),
                       atol=1e-9)
    assert s["identity"]["at_30"] is None                  # 6 identities: no 30 components
    assert s["expression"]["at_7"] == s["expression"]["compactness"][6]
    assert s["identity"]["thesis_at_30"] == 0.86 and s["expression"]["thesis_at_7"] == 0.85
    assert s["drift_mm"] is None and s["intensity_linearity"]["levels"] == 2
    c = s["additive_vs_multilinear"]
    assert (c["identity_components"], c["expression_components"], c["folds"]) == (3, 4, 3)
    for kind in ("additive", "multilinear"):
        assert 0 < c[kind]["median"] < c[kind]["mean"] * 2 and c[kind]["mean"] < 20
    assert fs.population_stats(pop, compare=False)["additive_vs_multilinear"] is None
    mc = mode_compactness(pop)
    assert mc["identity"]["compactness"] == s["identity"]["compactness"]


def test_intensity_linearity_zero_for_proportional_levels(pop):
    lin = intensity_linearity(_levels(pop, lambda f: f))
    assert lin["mean"] < 1e-12 and lin["levels"] == 2
    assert set(lin["per_expression"]) == {"anger", "disgust", "fear", "happiness", "sadness",
                                          "surprise"}


def test_intensity_linearity_of_a_known_curve(pop):
    # level 1 of 2 at (1/2)² of the apex: residual |1/4 − 1/2| = 1/4 of the apex's norm
    lin = intensity_linearity(_levels(pop, lambda f: f ** 2))
    assert lin["mean"] == pytest.approx(0.25, abs=1e-9)
    assert all(v == pytest.approx(0.25, abs=1e-9) for v in lin["per_expression"].values())
    # the synthetic population's activation curves are not proportional either
    assert 0.05 < intensity_linearity(pop)["mean"] < 1.0


def test_intensity_linearity_needs_two_levels():
    db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    assert intensity_linearity(db) is None


def test_interaction_fraction_zero_for_an_additive_database(pop):
    x = pop.shapes.astype(np.float64)
    n = pop.neutral_index
    additive = x[:, n:n + 1] + (x - x[:, n:n + 1]).mean(0)[None]
    r = interaction_fraction(_like(pop, additive))
    assert r["overall"] < 1e-12 and max(r["per_expression"].values()) < 1e-12
    assert 0 < interaction_fraction(pop)["overall"] < 1


def test_interaction_fraction_of_known_gains(pop):
    # person i performs every expression with gain (1 + a_i), mean a = 0: the residual offset
    # is a_i D_e, so interaction = Σ a_i² / Σ (1 + a_i)²
    x = pop.shapes.astype(np.float64)
    n = pop.neutral_index
    d = (x - x[:, n:n + 1]).mean(0)
    a = np.array([-0.3, -0.1, 0.0, 0.05, 0.15, 0.2])
    shapes = x[:, n:n + 1] + (1 + a)[:, None, None, None] * d[None]
    r = interaction_fraction(_like(pop, shapes))
    assert r["overall"] == pytest.approx((a ** 2).sum() / ((1 + a) ** 2).sum(), rel=1e-9)


def test_drift_against_the_true_correspondence(pop, tmp_path):
    x = pop.shapes.astype(np.float64)
    direction = np.array([0.6, 0.0, 0.8])
    amount = 0.1 * (1 + np.arange(pop.n_identities))         # mm, per identity
    gt = x + amount[:, None, None, None] * direction
    db = _like(pop, x, {"gt_shapes": gt})
    d = drift(db)
    assert d["mean"] == pytest.approx(amount.mean(), abs=1e-9)
    assert d["median"] == pytest.approx(np.median(amount), abs=1e-9)
    assert d["p90"] == pytest.approx(np.quantile(np.repeat(amount, x[0, ..., 0].size), 0.9),
                                     abs=1e-9)
    # the stored file keeps it, and the report carries it
    loaded = fs.load_database(db.save(tmp_path / "drift.npz"))
    s = fs.population_stats(loaded, compare=False)
    assert s["drift_mm"]["mean"] == pytest.approx(amount.mean(), abs=1e-6)
    assert drift(pop) is None
    drifted = fs.synthesize_population(identities=2, intensities=1, seed=0, drift_mm=1.5)
    assert drift(drifted)["mean"] == pytest.approx(1.5, rel=0.2)   # the world's own drift


def test_additive_beats_multilinear_on_an_additive_world(pop):
    # three identity modes and one offset per expression: held-out people are exactly additive
    rng = np.random.default_rng(3)
    x = pop.shapes.astype(np.float64)
    n = pop.neutral_index
    base = x[:, n].mean(0)
    modes = x[:3, n] - base
    ids = 8
    neutral = base + np.tensordot(rng.standard_normal((ids, 3)), modes, 1)
    offsets = (x - x[:, n:n + 1]).mean(0)
    shapes = neutral[:, None] + offsets[None]
    db = fs.FaceDatabase(shapes, np.ones(shapes.shape[:2], bool),
                         [f"p{i}" for i in range(ids)], pop.expression_names,
                         pop.expression_intensities, pop.template)
    c = additive_vs_multilinear(db, identity_components=3, expression_components=12, folds=4)
    assert c["additive"]["mean"] < 1e-6
    assert c["multilinear"]["mean"] > 100 * c["additive"]["mean"]
    assert c["held_out_shapes"] == ids * db.n_expressions


def test_folds_and_errors(pop):
    f = identity_folds(7, 3)
    assert [list(g) for g in f] == [[0, 3, 6], [1, 4], [2, 5]]
    with pytest.raises(fs.FacespaceError, match="folds must be between 2"):
        identity_folds(5, 1)
    missing = fs.FaceDatabase(np.where(np.arange(13)[None, :, None, None] == 3, np.nan,
                                       pop.shapes), pop.present & (np.arange(13) != 3),
                              pop.identity_ids, pop.expression_names,
                              pop.expression_intensities, pop.template)
    with pytest.raises(fs.FacespaceError, match="complete"):
        fs.population_stats(missing)
