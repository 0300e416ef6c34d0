import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.synth import DeformationTransfer, synthesize_population
from facespace.synth.recipes import RECIPES, expand_recipe


@pytest.mark.parametrize("name", ["mouthSmile_L", "jawOpen", "browInnerUp_R", "eyeBlink_L",
                                  "noseSneer_R"])
def test_transfer_onto_generic_neutral_reproduces_blendshape(kit, name):
    n0 = kit.template.vertices
    delta = kit.expression_modes[kit.expression_index(name)]
    dt = DeformationTransfer(n0, kit.template.triangles)
    out = dt.transfer(n0, n0 + delta)
    assert np.abs(out - (n0 + delta)).max() < 1e-5   # mm


def test_transfer_is_rigid_motion_equivariant(kit, rng):
    """A rotated source deformation maps to the same rotation of the target (up to translation)."""
    from scipy.spatial.transform import Rotation
    n0 = kit.template.vertices
    r = Rotation.from_euler("xyz", [10, -20, 5], degrees=True).as_matrix()
    ident = kit.face(rng.standard_normal(100))
    dt = DeformationTransfer(ident, kit.template.triangles)
    out = dt.transfer(n0, n0 @ r.T)
    expected = ident @ r.T
    off = (out - expected).mean(0)
    assert np.abs(out - expected - off).max() < 1e-6


def test_expressions_differ_across_identities(small_db, kit):
    """Same recipe, different faces: the expression displacement depends on the identity,
    well beyond what the additive kit model (identity-independent deltas) would give."""
    j = small_db.expression_index("happiness_1")
    d = small_db.shapes[:, j] - small_db.shapes[:, 0]               # (I, n, 3)
    w = small_db.ground_truth["expression_weights"][:, j]           # (I, 53)
    additive = np.tensordot(w, kit.expression_modes, 1)             # same weights, kit deltas
    resid = np.linalg.norm(d - additive, axis=2)                    # deformation-transfer effect
    assert np.median(resid.max(1)) > 0.5                            # mm
    rel = np.linalg.norm(d - additive, axis=(1, 2)) / np.linalg.norm(additive, axis=(1, 2))
    assert (rel > 0.02).all()
    # and two people's happiness deltas differ by several mm somewhere
    assert np.linalg.norm(d[0] - d[1], axis=1).max() > 2.0


def test_population_ground_truth(small_db, kit):
    db = small_db
    assert db.shapes.shape == (8, 7, 6706, 3)
    assert db.expression_labels == ("neutral", "anger_1", "disgust_1", "fear_1", "happiness_1",
                                    "sadness_1", "surprise_1")
    gt = db.ground_truth
    for i in range(db.n_identities):
        assert np.abs(db.shapes[i, 0] - kit.face(gt["identity_coefficients"][i])).max() < 1e-3
    idx = db.template.landmark_indices(list(gt["landmark_names"]))
    assert np.array_equal(gt["landmarks"], db.shapes[:, :, idx])
    # recipe blendshapes are active, others are not; weights in [0, 1]
    w = gt["expression_weights"]
    names = tuple(gt["blendshape_names"])
    smile = names.index("mouthSmile_L")
    assert (w[:, db.expression_index("happiness_1"), smile] > 0.4).all()
    assert (w[:, 0] == 0).all() and w.min() >= 0 and w.max() <= 1
    # asymmetry: left and right weights differ per person
    assert not np.allclose(w[:, 4, smile], w[:, 4, names.index("mouthSmile_R")])


def test_population_seeding_and_intensities():
    a = synthesize_population(2, 2, seed=9)
    b = synthesize_population(3, 2, seed=9)
    c = synthesize_population(2, 2, seed=10)
    assert np.array_equal(a.shapes, b.shapes[:2])
    assert not np.allclose(a.shapes, c.shapes)
    assert a.n_expressions == 13
    w = a.ground_truth["expression_weights"]
    j1, j2 = a.expression_index("surprise_1"), a.expression_index("surprise_2")
    unclipped = (w[:, j2] > 0) & (w[:, j2] < 1)
    assert unclipped.sum() > 5
    # level k of K has intensity k / K: level 1 of 2 is half of level 2 (where not clipped)
    assert np.allclose(w[:, j1][unclipped], 0.5 * w[:, j2][unclipped])
    assert (w[:, j1] <= w[:, j2] + 1e-12).all()


def test_population_rejects_bad_parameters():
    with pytest.raises(FacespaceError, match="intensities"):
        synthesize_population(2, 5)
    with pytest.raises(FacespaceError, match="identities"):
        synthesize_population(0, 1)


def test_recipes_cover_all_prototypes(kit):
    assert set(RECIPES) == {"anger", "disgust", "fear", "happiness", "sadness", "surprise"}
    for r in RECIPES.values():
        ex = expand_recipe(r, kit.expression_names)
        assert all(k in kit.expression_names for k in ex)
