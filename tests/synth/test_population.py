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
    true = gt.get("gt_shapes", db.shapes)         # small_db is in true correspondence
    for i in range(db.n_identities):
        kit_face = kit.face(gt["identity_coefficients"][i]) + gt["identity_detail"][i]
        assert np.abs(true[i, 0] - kit_face).max() < 1e-3
    idx = db.template.landmark_indices(list(gt["landmark_names"]))
    assert np.array_equal(gt["landmarks"], true[:, :, idx])       # landmarks of the true faces
    # recipe blendshapes are active, others are not; weights in [0, 1]
    w = gt["expression_weights"]
    names = tuple(gt["blendshape_names"])
    smile = names.index("mouthSmile_L")
    assert (w[:, db.expression_index("happiness_1"), smile] > 0.2).all()   # log-normal AU gains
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
    assert w.shape == (2, 13, 53)


def test_intensity_levels_are_not_scaled_apexes():
    """Each AU has its own activation curve: level k is not k/K × the apex."""
    db = synthesize_population(12, 4, seed=21, drift_mm=0)
    w = db.ground_truth["expression_weights"]
    ratios = []
    for e in ("happiness", "surprise", "anger", "sadness"):
        j1, j4 = db.expression_index(f"{e}_1"), db.expression_index(f"{e}_4")
        on = w[:, j4] > 0.05
        ratios.append(w[:, j1][on] / w[:, j4][on])
    r = np.concatenate(ratios)
    assert (r < 0.01).mean() > 0.15           # some AUs still off at level 1 (onset)
    assert (r > 0.3).mean() > 0.05            # others already further on than 1/4
    assert np.std(r) > 0.12                   # proportional levels would give r = 0.25 always
    mono = synthesize_population(6, 4, seed=21, drift_mm=0, capture_sd=0)
    wm = mono.ground_truth["expression_weights"]
    for k in range(1, 4):                     # without capture jitter the curves are monotone
        j, jn = mono.expression_index(f"fear_{k}"), mono.expression_index(f"fear_{k + 1}")
        assert (wm[:, j] <= wm[:, jn] + 1e-12).all()
    # with every curve switched off, levels are proportional again
    lin = synthesize_population(3, 4, seed=21, drift_mm=0, onset_max=0, curve_sd=0,
                                timing_sd=0, style_sd=0.0, saturation_spread=0,
                                capture_sd=0)
    wl = lin.ground_truth["expression_weights"]
    j1, j4 = lin.expression_index("fear_1"), lin.expression_index("fear_4")
    ok = (wl[:, j4] > 0) & (wl[:, j4] < 1)
    assert np.allclose(wl[:, j1][ok], 0.25 * wl[:, j4][ok])


def test_optional_action_units_follow_their_probabilities():
    from facespace.synth.recipes import OPTIONAL
    db = synthesize_population(60, 1, seed=4, drift_mm=0, detail_mm=(0, 0, 0))
    w = db.ground_truth["expression_weights"]
    names = tuple(db.ground_truth["blendshape_names"])
    for expr, au, blend in (("happiness", "eyeSquint", "eyeSquint_L"),
                            ("surprise", "jawOpen", "jawOpen")):
        shown = w[:, db.expression_index(f"{expr}_1"), names.index(blend)] > 0
        p = OPTIONAL[expr][au]
        assert abs(shown.mean() - p) < 3 * np.sqrt(p * (1 - p) / 60) + 0.02
    # core AUs are always shown
    assert (w[:, db.expression_index("happiness_1"), names.index("mouthSmile_L")] > 0).all()


def test_identity_weights_have_heavy_tails():
    from facespace.synth.population import PopulationSpec, identity_weights
    rng = np.random.default_rng(0)
    z = np.concatenate([identity_weights(PopulationSpec(), rng, 100, 100) for _ in range(300)])
    assert abs(z.var() - 1) < 0.15                           # unit variance, like the kit
    kurt = ((z - z.mean()) ** 4).mean() / z.var() ** 2
    assert kurt > 4.0                                         # Gaussian: 3; t(5): 9
    g = np.concatenate([identity_weights(PopulationSpec(identity_df=np.inf), rng, 100, 100)
                        for _ in range(300)])
    assert abs(((g - g.mean()) ** 4).mean() / g.var() ** 2 - 3) < 0.3


def test_identity_detail_is_beyond_the_kit_span(kit):
    db = synthesize_population(3, 1, seed=2, drift_mm=0)
    gt = db.ground_truth
    tpl = db.template
    boundary = np.concatenate(list(tpl.boundary_loops.values()))
    for i in range(3):
        d = gt["identity_detail"][i]
        assert np.abs(d[boundary]).max() < 1e-9                # the face joins the head
        rms = np.sqrt((d ** 2).sum(1).mean())
        assert 0.5 < rms < 2.5                                  # mm
        # the best kit-identity approximation of the true neutral misses the detail
        x = (db.shapes[i, 0] - tpl.vertices).ravel()
        m = kit.identity_modes.reshape(len(kit.identity_modes), -1).astype(float)
        coef, *_ = np.linalg.lstsq(m.T, x, rcond=None)
        resid = np.linalg.norm((x - m.T @ coef).reshape(-1, 3), axis=1)
        assert np.sqrt((resid ** 2).mean()) > 0.5 * rms


def test_drift_slides_vertices_within_the_true_surface():
    from facespace.geometry.proximity import MeshProximity
    db = synthesize_population(2, 1, seed=3, drift_mm=1.5)
    true = db.ground_truth["gt_shapes"]
    tpl = db.template
    d = np.linalg.norm(db.shapes - true, axis=3)
    assert abs(d[:, 0].mean() - 1.5) < 0.3                   # mean drift of the neutrals, mm
    for i, e in ((0, 0), (1, 4)):
        dist, _, _ = MeshProximity(true[i, e].astype(float), tpl.triangles, k=32).query(
            db.shapes[i, e].astype(float))
        assert np.percentile(dist, 99) < 0.02 and dist.max() < 0.2   # on the true surface
    mouth = tpl.boundary_loops["mouth"]
    assert d[:, :, mouth].max() < 1e-4                       # the mouth boundary stays put
    outer = tpl.boundary_loops["outer"]
    # larger at the outer boundary (3x in the field; points that would leave the domain slide
    # less, measured 1.38x the median)
    assert d[:, :, outer].mean() > 1.25 * np.median(d)
    # shapes of one person drift differently (not one rigid re-labelling)
    assert np.linalg.norm(db.shapes[0, 1] - true[0, 1] - (db.shapes[0, 2] - true[0, 2]),
                          axis=1).mean() > 0.5
    # no drift: the true faces are the shapes and no copy is stored
    clean = synthesize_population(2, 1, seed=3, drift_mm=0)
    assert "gt_shapes" not in clean.ground_truth
    assert np.array_equal(clean.shapes, true)


def test_person_basis_rebuilds_the_true_faces():
    from facespace.synth.population import person_basis
    db = synthesize_population(2, 2, seed=8)
    gt = db.ground_truth
    for i in range(2):
        neutral, used, deltas = person_basis(db, i)
        faces = neutral[None] + np.tensordot(gt["expression_weights"][i][:, used], deltas, 1)
        assert np.abs(faces - gt["gt_shapes"][i]).max() < 1e-3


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
