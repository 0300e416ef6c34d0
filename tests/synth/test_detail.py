"""One-sided (asymmetric) expressions and fine skin detail on simulated scans."""
import numpy as np
import pytest
from scipy.spatial import cKDTree

from facespace.cli.main import main
from facespace.errors import FacespaceError
from facespace.geometry.mesh import vertex_normals
from facespace.geometry.proximity import MeshProximity
from facespace.synth import ONE_SIDED, PROTOTYPICAL, RECIPES, recipe_for, synthesize_population
from facespace.synth.recipes import expand_recipe, recipe_blendshapes
from facespace.synth.scanner import simulate_scan


@pytest.fixture(scope="module")
def left_sign(kit):
    """+1 if the subject's left (``_L`` blendshapes) is at template x > 0, else -1."""
    n = kit.template.n_vertices
    d = np.linalg.norm(kit.expression_modes[kit.expression_index("mouthSmile_L")][:n], axis=1)
    x = kit.template.vertices[:, 0]
    return 1.0 if d[x > 0].sum() > d[x < 0].sum() else -1.0


@pytest.fixture(scope="module")
def one_sided_db():
    return synthesize_population(2, 1, seed=3, expressions=("happiness-left", "happiness-right",
                                                            "happiness"))


def test_one_sided_names():
    assert len(ONE_SIDED) == 12 and len(set(ONE_SIDED)) == 12
    assert set(ONE_SIDED) == {f"{e}-{s}" for e in PROTOTYPICAL for s in ("left", "right")}
    assert set(RECIPES) == set(PROTOTYPICAL)          # no duplicated table rows


@pytest.mark.parametrize("name", ONE_SIDED)
def test_one_sided_recipe_keeps_one_half_and_central_shapes(kit, name):
    names = kit.expression_names
    base, side = name.split("-")
    keep, drop = ("_L", "_R") if side == "left" else ("_R", "_L")
    both = expand_recipe(RECIPES[base], names)
    one = recipe_for(name, names)
    expected = {k: w for k, w in both.items() if not k.endswith(drop)}
    assert one == expected
    assert not any(k.endswith(drop) for k in one)
    assert any(k.endswith(keep) for k in one)
    central = [k for k in RECIPES[base] if k in names]     # e.g. jawOpen in happiness
    assert all(one[k] == RECIPES[base][k] for k in central)
    assert recipe_for(base, names) == both


def test_one_sided_needs_no_extra_transfer(kit):
    names = kit.expression_names
    two_sided = set()
    for r in RECIPES.values():
        two_sided |= set(expand_recipe(r, names))
    assert set(recipe_blendshapes(names)) == two_sided


def test_unknown_expression_is_a_one_line_error():
    with pytest.raises(FacespaceError, match="happiness-left") as e:
        recipe_for("happiness-up", ("jawOpen",))
    assert "\n" not in str(e.value) and "surprise-right" in str(e.value)
    with pytest.raises(FacespaceError, match="unknown expression 'smile'"):
        synthesize_population(1, 1, expressions=("happiness", "smile"))


def test_one_sided_population_is_asymmetric(one_sided_db, kit, left_sign):
    db = one_sided_db
    assert db.expression_labels == ("neutral", "happiness-left_1", "happiness-right_1",
                                    "happiness_1")
    x = kit.template.vertices[:, 0] * left_sign          # > 0: subject's left
    v = kit.template.vertices
    _, mirror = cKDTree(v).query(v * [-1, 1, 1])          # the vertex nearest (-x, y, z)
    w = db.ground_truth["expression_weights"]
    names = kit.expression_names
    true = db.ground_truth["gt_shapes"]                  # the faces without registration drift
    for i in range(db.n_identities):
        d_left = np.linalg.norm(true[i, 1] - true[i, 0], axis=1)
        d_right = np.linalg.norm(true[i, 2] - true[i, 0], axis=1)
        assert d_left[x > 5].sum() > 3 * d_left[x < -5].sum()
        assert d_right[x < -5].sum() > 3 * d_right[x > 5].sum()
        # not its own mirror image: displacement magnitudes differ from the mirrored ones
        assert np.abs(d_left - d_left[mirror]).max() > 2.0           # mm
        assert w[i, 1, names.index("mouthSmile_R")] == 0 < w[i, 1, names.index("mouthSmile_L")]
    # the two-sided expression moves both halves
    d_both = np.linalg.norm(db.shapes[0, 3] - db.shapes[0, 0], axis=1)
    assert 0.5 < d_both[x > 5].sum() / d_both[x < -5].sum() < 2.0


def test_cli_population_expressions_and_scan(tmp_path):
    db = tmp_path / "db.npz"
    assert main(["synth", "population", "--identities", "1", "--intensities", "1",
                 "--expressions", "happiness-left, surprise", "--out", str(db)]) == 0
    assert main(["synth", "scan", "--database", str(db), "--identity", "0", "--expression",
                 "happiness-left", "--preset", "kinect", "--out", str(tmp_path / "s.ply")]) == 0
    assert (tmp_path / "s.ply").exists()
    assert main(["synth", "population", "--identities", "1", "--intensities", "1",
                 "--expressions", "happiness-middle", "--out", str(tmp_path / "x.npz")]) == 2


@pytest.fixture(scope="module")
def face(small_db):
    j = small_db.expression_index("happiness_1")
    gt = small_db.ground_truth
    return (small_db.shapes[1, j].astype(float), gt["identity_coefficients"][1],
            gt["expression_weights"][1, j])


def test_detail_is_in_the_ground_truth_and_the_scan(face, kit):
    tri = kit.template.triangles
    opts = dict(preset="3dmd", seed=6, outliers=False, noise_scale=0.0)
    plain = simulate_scan(*face, **opts)
    rough = simulate_scan(*face, detail_mm=0.3, **opts)
    assert rough.info["detail_mm"] == 0.3 and plain.info["detail_mm"] == 0.0
    gt = rough.pose.inverse().apply(rough.ground_truth)              # model frame
    d = gt - face[0]
    along = (d * vertex_normals(face[0], tri)).sum(1)
    assert abs(np.sqrt(np.mean(along ** 2)) - 0.3) < 0.03
    assert np.abs(d - along[:, None] * vertex_normals(face[0], tri)).max() < 1e-9
    # true landmarks follow the detailed face
    k = next(iter(rough.true_landmarks))
    assert np.allclose(rough.true_landmarks[k],
                       rough.ground_truth[kit.template.landmark_index(k)])
    # the scanned surface is the detailed one (no depth noise here)
    pts = rough.pose.inverse().apply(rough.vertices)
    d_rough, _, _ = MeshProximity(gt, tri).query(pts)
    d_plain, _, _ = MeshProximity(face[0], tri).query(pts)
    on = d_rough < 3
    assert np.median(d_rough[on]) < 0.02 < 0.1 < np.median(d_plain[on])


def test_zero_detail_reproduces_the_scan(face):
    a = simulate_scan(*face, preset="kinect", seed=2)
    b = simulate_scan(*face, preset="kinect", seed=2, detail_mm=0.0)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.triangles, b.triangles)
    assert np.array_equal(a.ground_truth, b.ground_truth)
    assert np.array_equal(a.ground_truth, a.pose.apply(face[0]))
    c = simulate_scan(*face, preset="kinect", seed=3, detail_mm=0.2)
    d = simulate_scan(*face, preset="kinect", seed=3, detail_mm=0.2)
    assert np.array_equal(c.ground_truth, d.ground_truth)            # seeded
    with pytest.raises(FacespaceError, match="detail_mm"):
        simulate_scan(*face, detail_mm=-1.0)
