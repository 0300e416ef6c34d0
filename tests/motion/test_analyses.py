"""Motion analyses: morphing, combined PCA synthesis, scan animation, expression recognition
(thesis §4.4, §4.5.4-4.5.7), and their commands."""
import argparse
import json

import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.fitting.sequence import resample_arc_length
from facespace.fitting.static import FitOptions
from facespace.geometry.rigid import RigidTransform, rotation_matrix
from facespace.models import MultilinearModel
from facespace.motion import (
    CombinedPCA,
    LandmarkExpressionClassifier,
    RegisteredSequence,
    animate_scan,
    apex_expression,
    confusion_matrix,
    expression_name,
    feature_noise_covariance,
    frame_coefficients,
    load_registered_sequence,
    morph,
    model_space_database,
    recognize_registrations,
    select_by_expression,
    sequence_apex,
    temporally_register,
)

CLASSES = ("anger", "happiness", "surprise")
FAST_FIT = FitOptions(coarse_iterations=2, fine_iterations=2, max_evaluations=100,
                      box_identity=3.0)


@pytest.fixture(scope="module")
def model(small_db):
    return MultilinearModel.from_database(small_db, identity_components=5,
                                          expression_components=5)


@pytest.fixture(scope="module")
def held_out():
    """Four identities not in the training population (another seed)."""
    from facespace.synth import synthesize_population
    return synthesize_population(4, 1, seed=6, drift_mm=0)


@pytest.fixture(scope="module")
def train_db():
    """The recognizer's training people: with the calibrated world's performance variation
    (optional AUs, log-normal gains), 8 people per class are too few (58 % on the held-out
    people); 30 give the thesis's ~90 %."""
    from facespace.synth import synthesize_population
    return synthesize_population(30, 1, seed=5, drift_mm=0)


def expression_row(model, name):
    return model.expression_coefficients[model.expression_labels.index(f"{name}_1")]


def sequence_curve(start, apex, rise=7, fall=4):
    """neutral → apex → neutral with uneven speed (fast out, slow back), (rise + fall - 1, m3)."""
    s = np.r_[np.linspace(0, 1, rise) ** 2, np.linspace(1, 0, fall)[1:]]
    return (1 - s)[:, None] * start + s[:, None] * apex


def registered_sequence(model, shapes_neutral, shape_apex, rise=7, fall=4):
    """A stand-in for a registered sequence of a face: identity from the neutral face (held
    fixed over the sequence, as in the sequence registration), expressions by least squares."""
    w2, w3n = model.project(shapes_neutral)
    j3 = model.jacobians(w2, w3n)[1]
    w3 = np.linalg.lstsq(j3, (np.asarray(shape_apex, float) - model.mean).ravel(),
                         rcond=None)[0]
    return w2, sequence_curve(w3n, w3, rise, fall)


# -- morphing ----------------------------------------------------------------------------------
def test_morph_endpoints_and_interpolation(model):
    w2 = model.identity_coefficients[2]
    a, b = model.neutral_expression, expression_row(model, "happiness")
    seq = morph(model, w2, a, w2, b, frames=9)
    assert seq.shape == (9, model.template.n_vertices, 3)
    np.testing.assert_allclose(seq[0], model.reconstruct(w2, a), atol=1e-9)
    np.testing.assert_allclose(seq[-1], model.reconstruct(w2, b), atol=1e-9)
    np.testing.assert_allclose(seq[4], model.reconstruct(w2, (a + b) / 2), atol=1e-9)
    # two identities: their mean is used for every frame
    v2 = model.identity_coefficients[5]
    seq2 = morph(model, w2, a, v2, b, frames=3)
    np.testing.assert_allclose(seq2[0], model.reconstruct((w2 + v2) / 2, a), atol=1e-9)
    with pytest.raises(FacespaceError, match="at least 2 frames"):
        morph(model, w2, a, w2, b, frames=1)
    with pytest.raises(FacespaceError, match="do not fit the model"):
        morph(model, w2[:3], a, w2, b)


# -- temporal registration ---------------------------------------------------------------------
def test_arc_length_resampling_puts_apex_in_the_middle(rng):
    start, apex = rng.standard_normal(4), rng.standard_normal(4)
    curve = sequence_curve(start, apex, rise=11, fall=4)       # apex at frame 10 of 13
    r = resample_arc_length(curve, 21)
    steps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    np.testing.assert_allclose(steps, steps.mean(), rtol=1e-9)  # even in arc length
    np.testing.assert_allclose(r[[0, -1]], curve[[0, -1]])
    np.testing.assert_allclose(r[10], apex, atol=1e-12)
    np.testing.assert_allclose(apex_expression(curve), apex, atol=1e-9)
    np.testing.assert_allclose(apex_expression(curve[:1]), curve[0])
    np.testing.assert_allclose(resample_arc_length(np.ones((3, 2)), 4), np.ones((4, 2)))
    regs = temporally_register([curve, curve[::2]], 7)
    assert regs.shape == (2, 7, 4)


# -- combined PCA ------------------------------------------------------------------------------
def test_combined_pca_variations(model, rng):
    S, T = 6, 8
    m2, m3 = model.n_identity_components, model.n_expression_components
    ids = model.identity_mean + 0.1 * rng.standard_normal((S, m2))
    curves = np.stack([sequence_curve(model.neutral_expression, expression_row(
        model, "happiness") * (0.6 + 0.1 * k), rise=5, fall=4) for k in range(S)])
    curves += 0.01 * rng.standard_normal(curves.shape)
    pca = CombinedPCA.fit(ids, curves)
    assert pca.n_frames == T and pca.curve_mean_.shape == (T, m3)
    # σ is the standard deviation along each component (sample covariance eigenvalues)
    ev = np.sort(np.linalg.eigvalsh(np.cov(ids.T)))[::-1][:len(pca.identity_sigmas_)]
    np.testing.assert_allclose(pca.identity_sigmas_ ** 2, ev, rtol=1e-8)
    ev3 = np.linalg.eigvalsh(np.cov(curves.reshape(S, -1).T))[::-1][:len(pca.curve_sigmas_)]
    np.testing.assert_allclose(pca.curve_sigmas_ ** 2, ev3, rtol=1e-6)
    for k in (0, 1):
        v = pca.identity_variation(k, [-3, -1, 0, 1, 3])
        np.testing.assert_allclose(v[2], ids.mean(0), atol=1e-12)
        np.testing.assert_allclose(v[3] - v[2], pca.identity_sigmas_[k]
                                   * pca.identity_components_[k], atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(v[4] - v[2]), 3 * pca.identity_sigmas_[k])
        c = pca.curve_variation(k, [-1, 0, 1])
        assert c.shape == (3, T, m3)
        np.testing.assert_allclose(c[1], curves.mean(0), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(c[2] - c[1]), pca.curve_sigmas_[k])
        np.testing.assert_allclose(np.linalg.norm(c[0] - c[1]), pca.curve_sigmas_[k])
    # the projection of the centred data onto a component has that standard deviation
    proj = (curves.reshape(S, -1) - curves.reshape(S, -1).mean(0)) @ pca.curve_components_[0]
    np.testing.assert_allclose(proj.std(ddof=1), pca.curve_sigmas_[0])
    frames = pca.synthesize(model, 0.0, 0.0)
    np.testing.assert_allclose(frames, model.reconstruct(ids.mean(0), curves.mean(0)),
                               atol=1e-9)
    plus = pca.synthesize(model, 0.0, 3.0)
    assert plus.shape == (T, model.template.n_vertices, 3)
    assert np.abs(plus - frames).max() > 0.1
    with pytest.raises(FacespaceError, match="out of range"):
        pca.identity_variation(S, [1.0])
    with pytest.raises(FacespaceError, match="at least 2"):
        CombinedPCA.fit(ids[:1], curves[:1])


# -- scan animation ----------------------------------------------------------------------------
def test_animate_scan_picks_the_matching_identity(model):
    tpl = model.template
    cands = [1, 4, 6]
    seqs = [(model.identity_coefficients[i],
             sequence_curve(model.neutral_expression, expression_row(model, "surprise")
                            * (0.8 + 0.1 * k), rise=4, fall=3)) for k, i in enumerate(cands)]
    truth = 1                                              # the scan is candidate 1's face
    face = model.reconstruct(seqs[truth][0], model.neutral_expression)
    pose = RigidTransform(rotation_matrix([0.05, -0.2, 0.03]), np.array([4.0, -10.0, 30.0]))
    scan = pose.apply(face)
    lm = {k: scan[v] for k, v in tpl.landmarks.items()}
    res = animate_scan(model, scan, tpl.triangles, lm, seqs, FAST_FIT)
    assert res.best_index == truth
    assert res.distances.shape == (3,)
    assert res.distances[truth] < 0.5 * np.delete(res.distances, truth).min()
    assert res.frames.shape == (len(seqs[truth][1]), tpl.n_vertices, 3)
    np.testing.assert_allclose(res.expression, seqs[truth][1])
    # frames are in the scan's frame; the first (neutral) frame matches the scan
    assert np.linalg.norm(res.frames[0] - scan, axis=1).mean() < 0.5
    apex = model.reconstruct(seqs[truth][0], seqs[truth][1][3])
    assert np.linalg.norm(res.frames[3] - pose.apply(apex), axis=1).mean() < 0.5


def test_identity_distance_is_rms_vertex_distance(small_db):
    """With an untruncated expression mode the weighted identity distance is the RMS vertex
    distance of the two identities' faces over the training expressions."""
    full = MultilinearModel.from_database(small_db, identity_components=6)
    a, b = full.identity_coefficients[0], full.identity_coefficients[3] + 0.05
    e = full.expression_coefficients
    rms = np.sqrt((np.linalg.norm(full.reconstruct(a, e) - full.reconstruct(b, e), axis=2) ** 2)
                  .mean())
    from facespace.motion import identity_distance
    np.testing.assert_allclose(identity_distance(full, a, b), rms, rtol=1e-6)


# -- expression recognition --------------------------------------------------------------------
def _model_database(model, rng, count, noise):
    """Faces of random identities in neutral + the three classes' prototype expressions."""
    from facespace.data import FaceDatabase
    w2, _ = model.sample(count, rng)
    protos = [model.neutral_expression] + [expression_row(model, c) for c in CLASSES]
    w3 = np.stack([p + noise * rng.standard_normal((count, len(p))) for p in protos], 1)
    shapes = model.reconstruct(np.repeat(w2, len(protos), 0), w3.reshape(-1, w3.shape[-1]))
    return FaceDatabase(shapes.reshape(count, len(protos), -1, 3), np.ones((count, 4), bool),
                        [f"M{i}" for i in range(count)], ("neutral",) + CLASSES, [0, 1, 1, 1],
                        model.template)


def _grid(clf, db, classes=CLASSES):
    """Landmarks (N, L, 3), the subjects' neutral landmarks and true labels of a database."""
    lm = clf.landmarks_of(db.template, db.shapes[:, [db.expression_index(c) for c in classes]])
    ne = clf.landmarks_of(db.template, db.shapes[:, db.neutral_index])
    return (lm.reshape(-1, *lm.shape[2:]), np.repeat(ne, len(classes), 0),
            np.tile(classes, db.n_identities))


def test_recognizer_separates_clean_classes(model, rng):
    train, test = _model_database(model, rng, 12, 0.01), _model_database(model, rng, 6, 0.01)
    for relative, pooled in ((True, False), (False, False), (True, True)):
        clf = LandmarkExpressionClassifier.fit(train, CLASSES, relative_to_neutral=relative,
                                               pooled_variance=pooled)
        assert clf.landmark_names[0] == "mp68_00" and len(clf.landmark_names) == 68
        x, n, y = _grid(clf, test)
        pred = clf.predict(x, n if relative else None)
        cm = confusion_matrix(y, pred, CLASSES)
        if relative and not pooled:
            np.testing.assert_allclose(cm, 100 * np.eye(3))
        elif relative:  # the default, nearest class mean: the clean prototypes' identity
            assert np.diag(cm).mean() >= 90.0          # interaction shows (measured 94 %)
        else:   # absolute positions: the heavy-tailed identities of the calibrated world
            assert np.diag(cm).mean() >= 80.0          # show through (measured 89 %)


def test_recognizer_on_held_out_identities(train_db, held_out, model):
    # the per-class rule (the default pools one variance: better on the benchmark pipeline's
    # validation sequences, 75 % on these model-made ones; see test_cli_recognize)
    clf = LandmarkExpressionClassifier.fit(train_db, CLASSES, pooled_variance=False,
                                           per_landmark_variance=False)
    assert clf.intensities == ((1,), (1,), (1,)) and clf.counts_.tolist() == [30, 30, 30]
    x, n, y = _grid(clf, held_out)
    pred = clf.predict(x, n)
    assert (pred == y).mean() >= 0.9
    cm = confusion_matrix(y, pred, CLASSES)
    np.testing.assert_allclose(cm.sum(1), 100.0)
    # invariant to a rigid motion of the test faces (Procrustes alignment)
    pose = RigidTransform(rotation_matrix([0.3, -0.4, 0.1]), np.array([20.0, 5.0, -40.0]))
    np.testing.assert_array_equal(clf.predict(pose.apply(x), n), pred)
    # the thesis variant (absolute aligned positions) is also high on this data
    absolute = LandmarkExpressionClassifier.fit(train_db, CLASSES, relative_to_neutral=False)
    assert (absolute.predict(x) == y).mean() >= 0.75
    # registered sequences of the held-out faces, classified at the apex of their curves
    tpl = model.template
    right = []
    for i in range(held_out.n_identities):
        for c in CLASSES:
            w2, curve = registered_sequence(model, held_out.shapes[i, held_out.neutral_index],
                                            held_out.shapes[i, held_out.expression_index(c)])
            apex, neutral = sequence_apex(model, w2, curve, neutral="first-frame")
            right.append(clf.predict(clf.landmarks_of(tpl, apex),
                                     clf.landmarks_of(tpl, neutral))[0] == c)
    assert np.mean(right) >= 0.9
    with pytest.raises(FacespaceError, match="neutral landmarks"):
        clf.predict(x)
    with pytest.raises(FacespaceError, match="not in the database"):
        LandmarkExpressionClassifier.fit(train_db, ("anger", "contempt"))
    # training levels as a command line gives them ("all", decimal strings) or as ints
    assert LandmarkExpressionClassifier.fit(train_db, CLASSES, intensities=["1"]).intensities \
        == clf.intensities
    assert LandmarkExpressionClassifier.fit(train_db, CLASSES, intensities=["all"]
                                            ).intensities == clf.intensities
    with pytest.raises(FacespaceError, match="integer levels, 'all' or 'apex', got one"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, intensities=["one"])
    with pytest.raises(FacespaceError, match="integer levels, 'all' or 'apex', got 1.5"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, intensities=[1.5])
    with pytest.raises(FacespaceError, match="no 'anger' faces at intensity \\[3\\]"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, intensities=[3])


def test_recognizer_full_covariance(train_db, held_out):
    """The pooled full covariance (LDA): its Mahalanobis rule on held-out people, the
    isotropic rule at shrinkage 1, the training features' covariance at shrinkage 0."""
    iso = LandmarkExpressionClassifier.fit(train_db, CLASSES)
    lda = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True)
    assert iso.precision_ is None and lda.precision_.shape == (3 * 68, 3 * 68)
    assert lda.report()["full_covariance"] is True
    x, n, y = _grid(lda, held_out)
    assert (lda.predict(x, n) == y).mean() >= 0.9
    # λ = 1: the covariance is the isotropic pooled variance, so the same decisions
    one = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True, shrinkage=1)
    np.testing.assert_array_equal(one.predict(x, n), iso.predict(x, n))
    ll = one.log_likelihoods(x, n) - iso.log_likelihoods(x, n)
    np.testing.assert_allclose(ll - ll[:, :1], 0, atol=1e-4)        # equal up to a constant
    # λ = 0: the plain pooled covariance of the training features (a direct check)
    raw = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True, shrinkage=0)
    f = raw.features(*_grid(raw, train_db)[:2])
    lab = np.tile(np.arange(3), train_db.n_identities)
    r = (f - raw.means_[lab]).reshape(len(f), -1)
    np.testing.assert_allclose(np.linalg.inv(raw.precision_), r.T @ r / len(r), rtol=1e-3,
                               atol=1e-5)
    with pytest.raises(FacespaceError, match="needs pooled_variance"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True,
                                         pooled_variance=False)
    with pytest.raises(FacespaceError, match="shrinkage must be in"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True, shrinkage=2)


def test_sequence_apex_rules(model):
    """A blink-like detour early in the sequence shifts the arc-length midpoint (thesis) off
    the apex; the farthest frame from the neutral face stays on it."""
    w2 = model.identity_coefficients[1]
    w3n, w3a = model.neutral_expression, expression_row(model, "surprise")
    curve = sequence_curve(w3n, w3a, rise=7, fall=7)                  # apex at frame 6
    apex_truth = model.reconstruct(w2, w3a)
    other = expression_row(model, "happiness")
    blink = np.r_[[w3n + 0.8 * (other - w3n)] * 3, [w3n] * 3]         # a detour and back
    detour = np.r_[[w3n] * 2, blink, curve]                           # apex now at frame 14
    for c, arc_ok in ((curve, True), (detour, False)):
        far, neutral = sequence_apex(model, w2, c, apex="farthest")
        np.testing.assert_allclose(far, apex_truth, atol=1e-9)
        np.testing.assert_allclose(neutral, model.reconstruct(w2, w3n), atol=1e-9)
        arc, _ = sequence_apex(model, w2, c)                          # default: arc length
        assert (np.abs(arc - apex_truth).max() < 1e-6) == arc_ok
    # the endpoints' neutral: the mean of the first and last frames' expressions
    ends = np.r_[[w3n + 0.1], curve[1:-1], [w3n - 0.1]]
    _, neutral = sequence_apex(model, w2, ends, neutral="endpoints")
    np.testing.assert_allclose(neutral, model.reconstruct(w2, w3n), atol=1e-9)
    _, first = sequence_apex(model, w2, ends, neutral="first-frame")
    np.testing.assert_allclose(first, model.reconstruct(w2, w3n + 0.1), atol=1e-9)
    with pytest.raises(FacespaceError, match="apex must be one of arc-length, farthest"):
        sequence_apex(model, w2, curve, apex="middle")
    with pytest.raises(FacespaceError, match="neutral must be one of model, first-frame, "
                       "endpoints"):
        sequence_apex(model, w2, curve, neutral="last")


def test_confusion_matrix_rows():
    cm = confusion_matrix(["a", "a", "b", "b", "b"], ["a", "b", "b", "b", "a"], ["a", "b", "c"])
    np.testing.assert_allclose(cm[:2], [[50, 50, 0], [100 / 3, 200 / 3, 0]])
    np.testing.assert_allclose(cm[:2].sum(1), 100.0)
    assert np.isnan(cm[2]).all()
    with pytest.raises(FacespaceError, match="not among the classes"):
        confusion_matrix(["a"], ["d"], ["a", "b"])


# -- commands ----------------------------------------------------------------------------------
def cli(argv):
    from facespace.cli import motion
    p = argparse.ArgumentParser(prog="facespace")
    motion.add_parser(p.add_subparsers(dest="command", required=True))
    a = p.parse_args([str(x) for x in argv])
    return a.func(a)


def write_registration(folder, w2, curve, label, subject):
    """A registration folder in the format of ``facespace register-sequence``."""
    from facespace.io.sequences import write_registration_arrays
    f = len(curve)
    write_registration_arrays(folder, w2, curve, [RigidTransform() for _ in range(f)],
                              [f"{subject}_{k:03d}" for k in range(f)], expression_label=label,
                              subject=subject, variant="test")
    return folder


@pytest.fixture(scope="module")
def regs(tmp_path_factory, model, held_out):
    d = tmp_path_factory.mktemp("motion")
    model.save(d / "mm.npz")
    out, curves = {}, {}
    for i in range(held_out.n_identities):
        for c in CLASSES:
            w2, curve = registered_sequence(model, held_out.shapes[i, held_out.neutral_index],
                                            held_out.shapes[i, held_out.expression_index(c)],
                                            rise=4, fall=3)
            out[(i, c)] = write_registration(d / f"H{i}_{c}", w2, curve, c, f"H{i}")
            curves[(i, c)] = (w2, curve)
    return d, out, curves


def test_cli_morph_and_synthesize(regs):
    d, r, _ = regs
    o = d / "morph"
    assert cli(["morph", d / "mm.npz", r[(0, "anger")], "apex", r[(0, "happiness")], "H0_004",
                "--frames", 4, "--strip-frames", 3, "--gif-size", 64, "--out", o]) == 0
    rep = json.loads((o / "morph.json").read_text())
    assert rep["frames"] == 4 and len(rep["meshes"]) == 4 and rep["end"]["frame"] == "H0_004"
    assert (o / "morph.png").stat().st_size > 1000 and (o / "morph.gif").stat().st_size > 500
    assert (o / "frames" / "frame_003.ply").exists()
    o = d / "synth"
    seqs = [r[(i, "happiness")] for i in range(4)] + [r[(0, "surprise")]]
    assert cli(["synthesize-motion", d / "mm.npz", *seqs, "--expression", "happiness",
                "--sigmas", -3, 0, 3, "--frames", 4, "--strip-frames", 3, "--gif-size", 64,
                "--out", o]) == 0
    rep = json.loads((o / "synthesis.json").read_text())
    assert len(rep["sequences"]) == 4 and rep["frames"] == 4 and len(rep["variations"]) == 3
    assert (o / "synthesis.png").exists() and (o / "expression_pc0_+3sigma.gif").exists()
    assert (o / "expression_pc0_-3sigma" / "frame_003.ply").exists()
    with pytest.raises(FacespaceError, match="labelled 'fear'"):
        cli(["synthesize-motion", d / "mm.npz", *seqs, "--expression", "fear", "--out", o])


def test_cli_recognize(regs, train_db):
    d, r, _ = regs
    train_db.save(d / "db.npz")
    js = d / "rec" / "recognition.json"
    # the defaults (pooled variance, every level, the model's neutral) were chosen on the
    # benchmark pipeline's validation sequences (86 / 92 % there vs 72 / 69 % with the first
    # ones); on these noise-free sequences made by a 5 × 5 model, whose test faces come from
    # the training distribution, they give 75 % (one variance per landmark 67 %), the
    # per-class rule this test was calibrated on 100 % (below)
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js]) == 0
    assert json.loads(js.read_text())["accuracy"] >= 70.0
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js,
                "--per-landmark-variance"]) == 0
    rep = json.loads(js.read_text())
    assert rep["accuracy"] >= 60.0
    sig = rep["classifier"]["landmark_sigma_mm"]
    assert len(sig) == 68 and max(sig.values()) > 1.5 * min(sig.values())  # one σ per landmark
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js,
                "--no-pooled-variance", "--neutral", "first-frame", "--intensities",
                "apex"]) == 0
    rep = json.loads(js.read_text())
    assert rep["classes"] == list(CLASSES) and rep["evaluated"] == 12
    assert rep["neutral"] == "first-frame" and rep["apex"] == "arc-length"
    assert len(set(rep["classifier"]["class_sigma_mm"].values())) == 3     # one σ per class
    assert rep["accuracy"] >= 90.0
    np.testing.assert_allclose(np.sum(rep["confusion_matrix"], 1), 100.0)
    assert {"true", "predicted", "correct"} <= set(rep["sequences"][0])
    assert (d / "rec" / "recognition_confusion.png").stat().st_size > 1000
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js,
                "--no-pooled-variance", "--neutral", "first-frame", "--intensities",
                "apex", "--apex", "farthest"]) == 0
    far = json.loads(js.read_text())
    assert far["apex"] == "farthest" and far["accuracy"] >= 90.0   # sequences peak at the apex
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js,
                "--full-covariance", "--shrinkage", "0.3"]) == 0
    lda = json.loads(js.read_text())
    assert lda["classifier"]["full_covariance"] is True and lda["accuracy"] >= 70.0
    assert cli(["recognize", d / "mm.npz", d / "db.npz", *r.values(), "--json", js,
                "--no-pooled-variance", "--neutral", "first-frame", "--intensities",
                "apex", "--training", "model"]) == 0
    proj = json.loads(js.read_text())
    assert proj["training"] == "model" and proj["accuracy"] >= 90.0
    bad = write_registration(d / "bad", np.zeros(3), np.zeros((4, 5)), "anger", "X")
    with pytest.raises(FacespaceError, match="another model"):
        cli(["recognize", d / "mm.npz", d / "db.npz", bad, "--json", js])


def test_cli_animate(regs, model):
    from facespace.io import write_landmarks, write_mesh
    d, r, coef = regs
    tpl = model.template
    w2, curve = coef[(2, "surprise")]           # the scan: H2 as in its sequence's first frame
    scan = model.reconstruct(w2, curve[0]) + np.array([0.0, 0.0, 25.0])
    write_mesh(d / "scan.ply", scan, tpl.triangles)
    write_landmarks(d / "scan.lmk.txt", {k: scan[v] for k, v in tpl.landmarks.items()})
    o = d / "anim"
    cands = [r[(i, "surprise")] for i in (0, 2)] + [r[(1, "anger")]]
    assert cli(["animate", d / "mm.npz", d / "scan.ply", "--landmarks", d / "scan.lmk.txt",
                *cands, "--expression", "surprise", "--coarse-iterations", 2,
                "--fine-iterations", 2, "--max-evaluations", 100, "--box-identity", 3,
                "--strip-frames", 3, "--gif-size", 64, "--out", o]) == 0
    rep = json.loads((o / "animation.json").read_text())
    assert len(rep["distances"]) == 2 and rep["best_sequence"]["subject"] == "H2"
    assert rep["distances"][1] < 0.5 * rep["distances"][0]
    assert (o / "animation.gif").exists() and (o / "frames" / "frame_000.ply").exists()


# -- registered sequences (library) -------------------------------------------------------------
def test_load_and_select_registered_sequences(regs, model, tmp_path):
    from facespace.io import save_npz
    d, r, coef = regs
    reg = load_registered_sequence(r[(1, "happiness")], model)
    assert isinstance(reg, RegisteredSequence)
    w2, curve = coef[(1, "happiness")]
    np.testing.assert_allclose(reg.identity, w2)
    np.testing.assert_allclose(reg.expression, curve)
    assert reg.label == "happiness" and reg.subject == "H1" and reg.frames[0] == "H1_000"
    assert reg.describe() == {"registration": str(r[(1, "happiness")]), "subject": "H1",
                              "expression_label": "happiness", "frames": len(curve)}
    # the npz file itself is accepted too
    assert load_registered_sequence(r[(1, "happiness")] / "registration.npz", model).subject \
        == "H1"
    np.testing.assert_allclose(frame_coefficients(reg, "apex")[0], apex_expression(curve))
    assert frame_coefficients(reg, "H1_002")[1] == "H1_002"
    w, name = frame_coefficients(reg, "-1")
    np.testing.assert_allclose(w, curve[-1])
    assert name == reg.frames[-1]
    with pytest.raises(FacespaceError, match="out of range"):
        frame_coefficients(reg, str(len(curve)))
    with pytest.raises(FacespaceError, match="no frame 'x'"):
        frame_coefficients(reg, "x")
    assert expression_name(" Happy_3 ") == "happiness" and expression_name("anger") == "anger"
    all_regs = [load_registered_sequence(p, model) for p in r.values()]
    sel = select_by_expression(all_regs, "surprised")
    assert len(sel) == 4 and {s.label for s in sel} == {"surprise"}
    assert select_by_expression(all_regs, None) == all_regs
    with pytest.raises(FacespaceError, match="labelled 'fear'"):
        select_by_expression(all_regs, "fear")
    with pytest.raises(FacespaceError, match="no registration.npz"):
        load_registered_sequence(tmp_path, model)
    save_npz(tmp_path / "other.npz", format=np.array("facespace-database"), x=np.zeros(2))
    with pytest.raises(FacespaceError, match="'facespace-database' file, expected"):
        load_registered_sequence(tmp_path / "other.npz", model)


def test_recognize_registrations(regs, model, train_db, tmp_path):
    d, r, coef = regs
    folders = list(r.values())
    assert recognize_registrations(model, train_db, folders)["neutral"] == "model"   # default
    res = recognize_registrations(model, train_db, folders, pooled_variance=False,
                                  per_landmark_variance=False, neutral="first-frame")
    assert res["classes"] == list(CLASSES) and res["neutral"] == "first-frame"
    assert res["evaluated"] == 12 and len(res["sequences"]) == 12 and res["notes"] == []
    assert res["accuracy"] >= 90.0
    cm = np.array(res["confusion_matrix"], dtype=float)
    assert cm.shape == (3, 3)
    np.testing.assert_allclose(cm.sum(1), 100.0)
    row = res["sequences"][0]
    assert {"registration", "subject", "true", "predicted", "correct", "included",
            "log_likelihoods"} <= set(row)
    assert set(row["log_likelihoods"]) == set(CLASSES)
    assert res["classifier"]["relative_to_neutral"] is True
    json.dumps(res)                                             # JSON-ready
    # loaded sequences give the same predictions; a path to the database is loaded
    train_db.save(tmp_path / "db.npz")
    res2 = recognize_registrations(model, tmp_path / "db.npz",
                                   [load_registered_sequence(p, model) for p in folders],
                                   pooled_variance=False, per_landmark_variance=False,
                                   neutral="first-frame")
    assert [s["predicted"] for s in res2["sequences"]] == \
        [s["predicted"] for s in res["sequences"]]
    # sequences with labels outside the classes are classified but not scored
    extra = write_registration(tmp_path / "X", *coef[(0, "anger")], "fear", "X")
    res3 = recognize_registrations(model, train_db, folders[:3] + [extra])
    assert res3["evaluated"] == 3 and not res3["sequences"][-1]["included"]
    assert len(res3["notes"]) == 1 and res3["notes"][0].startswith("note: 1 sequence")
    res4 = recognize_registrations(model, train_db, [extra], neutral="model")
    assert res4["accuracy"] is None and res4["evaluated"] == 0
    assert res4["confusion_matrix"] == [[None] * 3] * 3
    assert res4["notes"][0].startswith("warning: no sequence")
    with pytest.raises(FacespaceError, match="another model"):
        recognize_registrations(model, train_db, [write_registration(
            tmp_path / "bad", np.zeros(3), np.zeros((4, 5)), "anger", "B")])


def test_feature_noise_covariance(train_db, held_out, regs, model):
    """Registration noise along one direction (the mouth corners moving together): the plain
    full covariance (λ = 0) trusts that direction and fails, the covariance with the noise
    estimated on other faces added does not; enormous isotropic noise is the isotropic rule."""
    rng = np.random.default_rng(3)
    iso = LandmarkExpressionClassifier.fit(train_db, CLASSES)
    d = np.zeros((68, 3))
    d[48], d[54] = (-1, 1, 0), (1, 1, 0)
    d /= np.linalg.norm(d)

    def corrupt(x, sd):
        return x + rng.normal(0, sd, (len(x), 1, 1)) * d[None]

    xc, nc, _ = _grid(iso, train_db)
    noise = feature_noise_covariance(iso, corrupt(xc, 6.0), nc, xc, nc)
    assert noise.shape == (204, 204)
    np.testing.assert_allclose(noise, noise.T)
    assert np.linalg.eigvalsh(noise).min() > -1e-9
    x, n, y = _grid(iso, held_out)
    xs, ns, ys = corrupt(np.tile(x, (10, 1, 1)), 10.0), np.tile(n, (10, 1, 1)), np.tile(y, 10)
    raw = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True, shrinkage=0)
    aware = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True,
                                             shrinkage=0, noise_covariance=noise)
    assert (raw.predict(xs, ns) == ys).mean() < 0.8 <= 0.9 <= (aware.predict(xs, ns) == ys).mean()
    flat = LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True,
                                            noise_covariance=1e6 * np.eye(204))
    np.testing.assert_array_equal(flat.predict(xs, ns), iso.predict(xs, ns))
    # the diagonal alone at shrinkage 1
    diag = feature_noise_covariance(iso, corrupt(xc, 6.0), nc, xc, nc, shrinkage=1.0)
    np.testing.assert_array_equal(diag, np.diag(np.diag(diag)))
    folders = list(regs[1].values())
    res = recognize_registrations(model, train_db, folders, full_covariance=True,
                                  noise_covariance=noise)
    assert res["noise_covariance"] is True and res["classifier"]["full_covariance"] is True
    with pytest.raises(FacespaceError, match="needs full_covariance"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, noise_covariance=noise)
    with pytest.raises(FacespaceError, match="finite \\(204, 204\\) array"):
        LandmarkExpressionClassifier.fit(train_db, CLASSES, full_covariance=True,
                                         noise_covariance=np.eye(3))
    with pytest.raises(FacespaceError, match="at least two registered faces"):
        feature_noise_covariance(iso, xc[:1], nc[:1], xc[:1], nc[:1])


def test_model_space_training(regs, model, train_db):
    """The classifier trained on the training faces' projections onto the model: each person's
    faces are the model's faces of one identity (idempotent), the neutral at w3^ne."""
    proj = model_space_database(model, train_db)
    assert proj.shapes.shape == train_db.shapes.shape
    np.testing.assert_array_equal(proj.present, train_db.present)
    ne = train_db.neutral_index
    for i in (0, 7):
        w2, w3 = model.project_person(proj.shapes[i], ne)
        np.testing.assert_allclose(model.reconstruct(w2, w3), proj.shapes[i], atol=2e-3)
        np.testing.assert_allclose(w3[ne], model.neutral_expression)
        # closer to the faces than the model's mean face, further than nothing
        d = np.linalg.norm(proj.shapes[i] - train_db.shapes[i], axis=2).mean()
        assert 0 < d < np.linalg.norm(model.mean - train_db.shapes[i], axis=2).mean()
    folders = list(regs[1].values())
    res = recognize_registrations(model, train_db, folders, training="model",
                                  pooled_variance=False, per_landmark_variance=False,
                                  neutral="first-frame")      # as test_recognize_registrations
    assert res["training"] == "model" and res["accuracy"] >= 90.0
    assert recognize_registrations(model, train_db, folders)["training"] == "faces"
    with pytest.raises(FacespaceError, match="training must be one of faces, model"):
        recognize_registrations(model, train_db, folders, training="scans")
    with pytest.raises(FacespaceError, match="needs its neutral expression"):
        model_space_database(model, train_db.subset(range(3), [1, 2]))


def test_variance_per_class_and_landmark(model, rng):
    """``variances_`` is (C, L): equal down the columns when pooled, along the rows with one
    variance for all landmarks; the log-likelihood is the sum of per-landmark Gaussians."""
    train = _model_database(model, rng, 10, 0.3)
    fits = {(p, pl): LandmarkExpressionClassifier.fit(train, CLASSES, pooled_variance=p,
                                                      per_landmark_variance=pl)
            for p in (True, False) for pl in (True, False)}
    for (p, pl), clf in fits.items():
        v = clf.variances_
        assert v.shape == (3, 68) and (v > 0).all()
        assert np.allclose(v, v[:1]) == p                 # pooled: one row for all classes
        assert np.allclose(v, v[:, :1]) == (not pl)       # one variance for all landmarks
    # pooled per landmark: the mean of the per-class variances weighted by the counts
    counts = fits[False, True].counts_
    np.testing.assert_allclose(fits[True, True].variances_[0],
                               counts @ fits[False, True].variances_ / counts.sum())
    x, n, _ = _grid(fits[True, True], train)
    clf = fits[False, True]
    f = clf.features(x[:5], n[:5])
    d = ((f[:, None] - clf.means_[None]) ** 2).sum(3)
    manual = (-d / (2 * clf.variances_) - 1.5 * np.log(2 * np.pi * clf.variances_)).sum(2)
    np.testing.assert_allclose(clf.log_likelihoods(x[:5], n[:5]), manual)
