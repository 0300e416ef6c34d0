"""Landmark MRF: graph, model training and files, sequence prediction, CLI."""
import argparse
import json

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from facespace.errors import FacespaceError
from facespace.geometry.curvature import curvature_descriptors
from facespace.geometry.rigid import RigidTransform, similarity_from_points
from facespace.landmarks import (
    LANDMARK_GRAPH_EDGES,
    LANDMARK_GRAPH_NODES,
    LandmarkModel,
    landmark_errors,
    predict_sequence_landmarks,
    track_sequence_landmarks,
)
from facespace.synth import synthesize_population

N_FRAMES = 5


@pytest.fixture(scope="module")
def lmk_model(small_db):
    return LandmarkModel.train(small_db)


@pytest.fixture(scope="module")
def sequence(kit, small_db):
    """A 5-frame DI3D sequence of a person not in the training set.

    The smile grows slowly (0 -> 40 % of a training subject's apex weights), the head turns and
    shifts a little per frame, and the whole sequence has one pose in scanner coordinates.
    """
    from facespace.synth.scanner import simulate_scan

    rng = np.random.default_rng([5, 12])                 # not one of small_db's 8 people
    w_id = rng.standard_normal(len(kit.identity_modes))
    happy = small_db.expression_index("happiness")
    w_apex = small_db.ground_truth["expression_weights"][0, happy]
    neutral = kit.face(w_id)
    c = neutral.mean(0)
    world = RigidTransform(Rotation.from_rotvec([0.15, -0.2, 0.05]).as_matrix(), np.zeros(3))
    world = RigidTransform(world.rotation, c - world.rotation @ c + [12.0, -8.0, 20.0])
    scans = []
    for f in range(N_FRAMES):
        w = 0.1 * f * w_apex
        rot = Rotation.from_rotvec(np.radians([0.6, 0.8, -0.4]) * f).as_matrix()
        motion = RigidTransform(rot, c - rot @ c + np.array([0.4, -0.3, 0.2]) * f)
        scans.append(simulate_scan(kit.face(w_id, w), w_id, w, preset="di3d", seed=100 + f,
                                   pose=False, head_motion=world.compose(motion), kit=kit))
    return scans


@pytest.fixture(scope="module")
def track(sequence, lmk_model):
    return track_sequence_landmarks([(s.vertices, s.triangles) for s in sequence], lmk_model)


# -- graph ---------------------------------------------------------------------------------------
def test_graph_is_connected_and_loopy(kit):
    assert len(LANDMARK_GRAPH_NODES) == 18
    assert set(LANDMARK_GRAPH_NODES) <= set(kit.template.landmarks)
    edges = {frozenset(e) for e in LANDMARK_GRAPH_EDGES}
    assert len(edges) == len(LANDMARK_GRAPH_EDGES)
    assert all(len(e) == 2 and e <= set(LANDMARK_GRAPH_NODES) for e in edges)
    assert len(edges) > len(LANDMARK_GRAPH_NODES) - 1          # loops
    seen, todo = {LANDMARK_GRAPH_NODES[0]}, [LANDMARK_GRAPH_NODES[0]]
    while todo:
        a = todo.pop()
        for e in edges:
            if a in e:
                (b,) = e - {a}
                if b not in seen:
                    seen.add(b)
                    todo.append(b)
    assert seen == set(LANDMARK_GRAPH_NODES)


# -- model ---------------------------------------------------------------------------------------
def test_model_training(lmk_model, small_db):
    m = lmk_model
    assert m.names == LANDMARK_GRAPH_NODES and m.edges.shape == (len(LANDMARK_GRAPH_EDGES), 2)
    assert m.n_training == small_db.present.sum()
    assert m.mean_face.shape == (small_db.n_vertices, 3)
    np.testing.assert_allclose(m.mean_landmarks, m.mean_face[m.landmark_vertices])
    for cov in (m.descriptor_cov, m.edge_cov):
        assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the nose tip is a cap (shape index near +1), the inner eye corners are concave
    assert m.descriptor_mean[m.names.index("nose_tip"), 2] > 0.7
    assert m.descriptor_mean[m.names.index("right_eye_inner"), 0] < 0
    # edge means point the right way: the nose tip is below the nasion, in front of it
    k = [tuple(m.names[i] for i in e) for e in m.edges].index(("nasion", "nose_tip"))
    assert m.edge_mean[k, 1] < -20 and m.edge_mean[k, 2] > 5
    # mouth landmarks move more with expressions than the nose
    sig = dict(zip(m.names, m.temporal_sigma_mm))
    assert sig["left_mouth_corner"] > sig["subnasale"] >= 1.0
    # potentials: the mean descriptor is the node's best, the mean edge vector the edge's best
    d = np.stack([m.descriptor_mean[0], m.descriptor_mean[0] + [0.05, 0.0, 0.2]])
    assert m.node_log_potential(0, d)[0] == pytest.approx(0.0)
    assert m.node_log_potential(0, d)[1] < 0
    a = np.zeros((1, 3))
    p = m.edge_log_potential(0, a, np.stack([m.edge_mean[0], m.edge_mean[0] + 3.0]))
    assert p.shape == (1, 2) and p[0, 0] == pytest.approx(0.0) and p[0, 1] < 0


def test_model_save_load_round_trip(lmk_model, tmp_path):
    path = lmk_model.save(tmp_path / "lmk.npz")
    with np.load(path, allow_pickle=False) as z:              # plain arrays only
        assert str(z["format"]) == "facespace-landmark-model" and int(z["version"]) == 2
    m = LandmarkModel.load(path)
    assert m.names == lmk_model.names and m.has_pdm
    for k in ("edges", "descriptor_mean", "descriptor_cov", "edge_mean", "edge_cov",
              "temporal_sigma_mm", "mean_face", "triangles", "landmark_vertices",
              "mean_landmarks", "alignment_vertices", "pdm_vertices", "pdm_mean", "pdm_basis",
              "pdm_sdev"):
        np.testing.assert_array_equal(getattr(m, k), getattr(lmk_model, k))
    assert m.smoothing_mm == lmk_model.smoothing_mm and m.n_training == lmk_model.n_training
    with pytest.raises(ValueError):
        m.mean_face[0, 0] = 1.0                                # immutable
    assert not list(tmp_path.glob(".lmk.npz*"))                # no temporary left behind


def test_point_distribution_model(lmk_model, small_db, tmp_path):
    m = lmk_model
    L = m.n_landmarks  # noqa: N806
    np.testing.assert_array_equal(m.pdm_vertices[:L], m.landmark_vertices)
    np.testing.assert_allclose(m.pdm_mean[:L], m.mean_landmarks, atol=1e-9)
    c = len(m.pdm_sdev)
    assert 0 < c < small_db.present.sum() and np.all(np.diff(m.pdm_sdev) <= 1e-9)
    flat = m.pdm_basis.reshape(c, -1)
    np.testing.assert_allclose(flat @ flat.T, np.eye(c), atol=1e-8)     # orthonormal
    # a version-1 file (no PDM) still loads; the tracker then runs the thesis method alone
    path = m.save(tmp_path / "v2.npz")
    with np.load(path) as z:
        a = {k: z[k] for k in z.files if not k.startswith("pdm_")}
    a["version"] = np.array(1)
    np.savez(tmp_path / "v1.npz", **a)
    old = LandmarkModel.load(tmp_path / "v1.npz")
    assert not old.has_pdm and old.n_landmarks == L


def test_model_file_errors(tmp_path, small_db):
    with pytest.raises(FacespaceError, match="no such file"):
        LandmarkModel.load(tmp_path / "missing.npz")
    small_db.save(tmp_path / "db.npz")
    with pytest.raises(FacespaceError, match="expected 'facespace-landmark-model'"):
        LandmarkModel.load(tmp_path / "db.npz")
    with pytest.raises(FacespaceError, match="at least 3 faces"):
        LandmarkModel.train(small_db.subset([0], [0, 1]))
    with pytest.raises(FacespaceError, match="unknown landmark 'pinky'.*mp68_00..mp68_67"):
        LandmarkModel.train(small_db, names=("nose_tip", "pinky"))


def test_multipie_landmarks_in_the_model(small_db):
    """Multi-PIE points train like the named ones: PDM landmark rows at the template's
    vertices (the graph's edges join named landmarks only)."""
    names = ("nose_tip", "chin", "right_eye_outer", "left_eye_outer", "mp68_08", "mp68_48")
    m = LandmarkModel.train(small_db, names=names)
    assert m.names == names and (np.asarray(m.edges).reshape(-1, 2) < 4).all()
    np.testing.assert_array_equal(m.pdm_vertices[:6], small_db.template.landmark_indices(names))
    assert np.isfinite(m.descriptor_mean).all()


def test_annotations_from_the_true_correspondence():
    """On a drifted world the landmarks are trained where they truly are (as manual landmarks
    are), not where the drifted registration put the landmark vertices."""
    db = synthesize_population(4, 1, seed=5, drift_mm=2.0)
    truth = LandmarkModel.train(db, pdm_vertex_spacing=0)
    reg = LandmarkModel.train(db, annotations="registered", pdm_vertex_spacing=0)
    auto = LandmarkModel.train(db, annotations="truth", pdm_vertex_spacing=0)
    np.testing.assert_allclose(truth.edge_mean, auto.edge_mean)     # auto = truth here
    idx = db.template.landmark_indices(truth.names)
    # descriptors are measured where the landmarks truly are
    faces = np.argwhere(db.present)
    d_true = np.mean([curvature_descriptors(db.true_shapes[i, e], db.template.triangles,
                                            truth.smoothing_mm)[idx] for i, e in faces], 0)
    np.testing.assert_allclose(truth.descriptor_mean, d_true, atol=1e-9)
    # the mean landmarks: the true landmarks of each face brought into the model's frame by
    # the rigid fit of its registered rigid part, averaged (what the drift-free labels give)
    rigid = truth.alignment_vertices
    mean_true = np.mean([similarity_from_points(db.shapes[i, e][rigid], truth.mean_face[rigid],
                                                scale=False).apply(db.true_shapes[i, e][idx])
                         for i, e in faces], 0)
    err = {name: float(np.linalg.norm(m.mean_landmarks - mean_true, axis=1).mean())
           for name, m in (("truth", truth), ("registered", reg))}
    assert err["truth"] < 0.01 and err["registered"] > 0.2, err     # measured 0.0009, 0.52
    drift = np.linalg.norm(db.shapes - db.true_shapes, axis=-1)[..., idx].mean()
    assert drift > 0.5                                     # the drift is there to be removed
    with pytest.raises(FacespaceError, match="true correspondence"):
        LandmarkModel.train(synthesize_population(3, 1, seed=5, drift_mm=0),
                            annotations="truth")
    with pytest.raises(FacespaceError, match="annotations must be"):
        LandmarkModel.train(db, annotations="manual")


# -- prediction ----------------------------------------------------------------------------------
def test_landmark_errors():
    truth = {"a": np.zeros(3), "b": np.array([1.0, 0, 0]), "c": np.zeros(3)}
    pred = {"a": np.array([0, 3.0, 4.0]), "b": np.array([1.0, 0, 1.0])}
    e = landmark_errors(pred, truth)
    assert e["per_landmark"] == {"a": 5.0, "b": 1.0} and e["missing"] == ["c"]
    assert e["median"] == 3.0 and e["max"] == 5.0 and e["success"]
    assert not landmark_errors(pred, truth, threshold_mm=4.0)["success"]
    with pytest.raises(FacespaceError):
        landmark_errors({"x": np.zeros(3)}, truth)


def test_sequence_prediction_accuracy(track, sequence, lmk_model):
    assert len(track.landmarks) == N_FRAMES and len(track.poses) == N_FRAMES
    assert track.vertices.shape == (N_FRAMES, 18)
    errs = [landmark_errors(track.landmarks[f], s.true_landmarks) for f, s in enumerate(sequence)]
    table = np.array([[e["per_landmark"][k] for k in lmk_model.names] for e in errs])
    # unseen identity: every landmark within 5 mm in every frame (the thesis method alone,
    # shape_prior=False, reached a median of ~1.8-2.3 mm and ~50 % success; see below)
    assert np.median(table) < 2.0
    assert np.mean([e["success"] for e in errs]) >= 0.99
    assert table[:, [lmk_model.names.index(k) for k in
                     ("chin", "left_mouth_corner", "right_mouth_corner")]].max() < 5.0
    # by default every landmark is the fitted PDM's (marked extrapolated)
    assert track.extrapolated.shape == (N_FRAMES, 18) and track.extrapolated.all()
    assert len(track.prior_landmarks) == N_FRAMES
    for lm, prior in zip(track.landmarks, track.prior_landmarks):
        assert all(np.array_equal(lm[k], prior[k]) for k in lmk_model.names)
    # the pose takes the scan close to the model frame (the sequence was moved by ~25 mm)
    tip = lmk_model.names.index("nose_tip")
    moved = track.poses[0].apply(sequence[0].true_landmarks["nose_tip"])
    assert np.linalg.norm(moved - lmk_model.mean_landmarks[tip]) < 8.0


def test_label_sets(track, sequence, lmk_model):
    """With every landmark the fitted PDM's (the default) the MRF is skipped: the same
    landmarks as with it, one label (the closest scan vertex) per landmark; ``mrf=True`` runs
    it (label spheres, the sequence-wide propagation)."""
    frames = [(s.vertices, s.triangles) for s in sequence]
    with_mrf = track_sequence_landmarks(frames, lmk_model, mrf=True)
    for a, b in zip(track.landmarks, with_mrf.landmarks):
        assert all(np.array_equal(a[k], b[k]) for k in lmk_model.names)
    assert (track.label_counts == 1).all() and track.sequence_bp["iterations"] == 0
    assert track.seconds["frame_bp"] == 0.0 < with_mrf.seconds["frame_bp"]
    for f, s in enumerate(sequence):
        near = cKDTree(s.vertices).query(np.stack([track.landmarks[f][k]
                                                   for k in lmk_model.names]))[1]
        np.testing.assert_array_equal(track.vertices[f], near)
    # later frames: spheres of radius 4 mm around the previous prediction and the shape prior
    # (~1 mm sampling)
    for f in range(1, N_FRAMES):
        assert 20 <= np.median(with_mrf.label_counts[f]) and \
            with_mrf.label_counts[f].max() <= 80
        # a landmark at the scan's crop boundary may have only a few vertices near it
        assert with_mrf.label_counts[f].min() >= 1
    assert with_mrf.sequence_bp["iterations"] > 0
    assert set(track.seconds) >= {"alignment", "labels", "frame_bp", "sequence_bp",
                                  "shape_prior", "total"}
    with pytest.raises(FacespaceError, match="mrf=False needs every landmark"):
        track_sequence_landmarks(frames[:1], lmk_model, mrf=False, prior_only="weak")


def test_shape_prior_improves_on_thesis_method(track, sequence, lmk_model):
    """The PDM shape prior (facespace improvement) against the thesis method alone."""
    frames = [(s.vertices, s.triangles) for s in sequence]
    plain = track_sequence_landmarks(frames, lmk_model, shape_prior=False,
                                     initial_pose=track.poses[0])
    assert not plain.prior_landmarks and not plain.extrapolated.any()

    def errors(lms):
        return np.array([[landmark_errors(lm, s.true_landmarks)["per_landmark"][k]
                          for k in lmk_model.names] for lm, s in zip(lms, sequence)])

    new, old = errors(track.landmarks), errors(plain.landmarks)
    assert new.max(1).mean() < old.max(1).mean()          # the worst landmark per frame
    assert (new.max(1) <= 5.0).mean() >= (old.max(1) <= 5.0).mean()   # success rate
    # the fitted PDM landmarks alone are already close to the truth
    assert np.median(errors(track.prior_landmarks)) < 2.5


def test_small_face_needs_no_scale_estimate(sequence, lmk_model):
    """A face 12 % smaller than the sequence's (scans and truth scaled about the face centre):
    the default alignment is rigid (the canonical frame keeps each face's size, the PDM
    carries it) and still finds every landmark within 5 mm. (On a uniformly scaled face the
    optional scale estimate is as good; on the validation people, whose upper and lower face
    differ, it lowered the success rate from 87 % to 66 %.)"""
    c = sequence[0].ground_truth.mean(0)
    frames = [(c + 0.88 * (s.vertices - c), s.triangles) for s in sequence[:3]]
    truth = [{k: c + 0.88 * (v - c) for k, v in s.true_landmarks.items()} for s in sequence[:3]]

    def worst(**opts):
        lms = predict_sequence_landmarks(frames, lmk_model, **opts)
        return np.array([[np.linalg.norm(lm[k] - t[k]) for k in lmk_model.names]
                         for lm, t in zip(lms, truth)])

    default, scaled = worst(), worst(estimate_scale=True)
    assert np.median(default) < 2.0 and default.max() < 5.0, default.max(1)
    assert np.median(scaled) < 2.0                      # the option works too


def test_first_frame_alignment_rejects_an_upside_down_hypothesis(sequence, lmk_model,
                                                                   monkeypatch):
    """When RANSAC's first hypothesis is the face upside down (as on some test sequences), the
    alternative that puts the mean face closer to the scan wins; within the margin the first
    hypothesis is kept."""
    import facespace.landmarks.alignment as al

    from facespace.geometry.mesh import vertex_normals

    s = sequence[0]
    v, t = s.vertices, s.triangles
    tree, nrm = cKDTree(v), vertex_normals(v, t)
    face_src = lmk_model.mean_face[::4]
    right = al.align_first_frame(v, t, nrm, tree, lmk_model, face_src, None, 0, 30, False)
    c = right.apply(lmk_model.mean_face.mean(0))
    # the face turned by 180° about the scanner's view axis, about its centre
    turn = RigidTransform(np.diag([-1.0, -1.0, 1.0]), c - np.diag([-1.0, -1.0, 1.0]) @ c)
    flipped = turn.compose(right)
    monkeypatch.setattr(al, "spin_image_alignments",
                        lambda *a, **k: [(flipped.inverse(), 2.0), (right.inverse(), 2.5)])

    def error(pose):
        p = pose.apply(lmk_model.mean_landmarks)
        return float(np.median([np.linalg.norm(p[j] - s.true_landmarks[n])
                                for j, n in enumerate(lmk_model.names)]))

    chosen = al.align_first_frame(v, t, nrm, tree, lmk_model, face_src, None, 0, 30, False,
                                  restarts=1, hypotheses=2)
    kept = al.align_first_frame(v, t, nrm, tree, lmk_model, face_src, None, 0, 30, False,
                                restarts=1, hypotheses=2, margin_mm=50.0)
    assert error(chosen) < 6.0 < 30.0 < error(kept)
    assert error(right) < 6.0


def test_first_frame_alignment_falls_back_to_further_seeds(sequence, lmk_model, monkeypatch):
    """Where every seed's spin-image alignment fails (as on one validation first frame),
    further seeds are tried one at a time; without the fallback (the thesis preset) the
    frame is an error naming the problem."""
    import facespace.landmarks.alignment as al

    from facespace.geometry.mesh import vertex_normals

    s = sequence[0]
    v, t = s.vertices, s.triangles
    tree, nrm = cKDTree(v), vertex_normals(v, t)
    face_src = lmk_model.mean_face[::4]
    real, seeds = al.spin_image_alignments, []

    def flaky(*a, seed=0, **k):
        seeds.append(seed)
        if seed < 4:
            raise FacespaceError("RANSAC: only 8 of 1200 correspondences agree (need 10)")
        return real(*a, seed=seed, **k)

    monkeypatch.setattr(al, "spin_image_alignments", flaky)
    pose = al.align_first_frame(v, t, nrm, tree, lmk_model, face_src, None, 0, 30, False,
                                restarts=3)
    assert seeds == [0, 1, 2, 3, 4]                     # three seeds, then one at a time
    p = pose.apply(lmk_model.mean_landmarks)
    assert np.median([np.linalg.norm(p[j] - s.true_landmarks[n])
                      for j, n in enumerate(lmk_model.names)]) < 6.0
    with pytest.raises(FacespaceError, match="spin images failed.*only 8 of 1200"):
        al.align_first_frame(v, t, nrm, tree, lmk_model, face_src, None, 0, 30, False,
                             restarts=3, fallback_restarts=0)


def test_prior_only_landmarks_are_the_fitted_pdm_positions(lmk_model, sequence):
    frames = [(s.vertices, s.triangles) for s in sequence[:2]]
    track = track_sequence_landmarks(frames, lmk_model, prior_only=("chin",), temporal=False)
    j = lmk_model.names.index("chin")
    assert track.extrapolated[:, j].all()
    for lm, prior in zip(track.landmarks, track.prior_landmarks):
        assert np.allclose(lm["chin"], prior["chin"])
    # the others are the MRF's scan vertices (unless the scan has a hole there)
    tip = lmk_model.names.index("nose_tip")
    assert not track.extrapolated[:, tip].any()
    for f, s in enumerate(sequence[:2]):
        np.testing.assert_array_equal(track.landmarks[f]["nose_tip"],
                                      s.vertices[track.vertices[f, tip]])


def test_tracking_presets(lmk_model, sequence):
    from facespace.landmarks.tracking import TRACKING_PRESETS, tracking_options

    assert tracking_options() == {} and tracking_options(None, radius_mm=3.0) == {
        "radius_mm": 3.0}
    th = tracking_options("thesis", radius_mm=3.0)
    assert th["shape_prior"] is False and th["radius_mm"] == 3.0
    assert tracking_options("thesis", shape_prior=True)["shape_prior"] is True   # explicit wins
    assert set(TRACKING_PRESETS) == {"default", "thesis"}
    with pytest.raises(FacespaceError, match="unknown landmark tracking preset"):
        tracking_options("fast")
    s = sequence[0]
    with pytest.raises(FacespaceError, match="pdm_noise_mm"):
        predict_sequence_landmarks([(s.vertices, s.triangles)], lmk_model, pdm_noise_mm=0.0)
    with pytest.raises(FacespaceError, match="prior_only names landmarks .* pogonion"):
        predict_sequence_landmarks([(s.vertices, s.triangles)], lmk_model,
                                   prior_only=("chin", "pogonion"))
    with pytest.raises(FacespaceError, match="pdm_trim"):
        predict_sequence_landmarks([(s.vertices, s.triangles)], lmk_model, pdm_trim=0.0)
    with pytest.raises(FacespaceError, match="restarts and hypotheses"):
        predict_sequence_landmarks([(s.vertices, s.triangles)], lmk_model,
                                   alignment_restarts=0)


def test_temporal_edges_keep_frames_close(sequence, lmk_model, track):
    frames = [(s.vertices, s.triangles) for s in sequence]

    def jitter(lms, poses):
        pts = np.array([[p.apply(lm[k]) for k in lmk_model.names] for lm, p in zip(lms, poses)])
        return np.linalg.norm(np.diff(pts, axis=0), axis=2).mean()

    # the thesis's MRF (no shape prior): the temporal edges are what keeps the landmarks of
    # adjacent frames close (in the model frame), from the same first-frame pose
    pose = track.poses[0]
    per_frame = predict_sequence_landmarks(frames, lmk_model, temporal=False, shape_prior=False,
                                           initial_pose=pose)
    assert len(per_frame) == N_FRAMES and set(per_frame[0]) == set(lmk_model.names)
    joint = predict_sequence_landmarks(frames, lmk_model, shape_prior=False, initial_pose=pose)
    assert jitter(joint, track.poses) < 0.7 * jitter(per_frame, track.poses)
    # with the shape prior (warm-started from frame to frame) the frames are close already;
    # the temporal edges keep them so
    prior_only = predict_sequence_landmarks(frames, lmk_model, temporal=False, initial_pose=pose)
    assert jitter(track.landmarks, track.poses) < 1.05 * jitter(prior_only, track.poses)


def test_prediction_input_errors(lmk_model, sequence):
    s = sequence[0]
    with pytest.raises(FacespaceError, match="no frames"):
        predict_sequence_landmarks([], lmk_model)
    with pytest.raises(FacespaceError, match="triangle mesh"):
        predict_sequence_landmarks([(s.vertices, np.zeros((0, 3), int))], lmk_model)
    with pytest.raises(FacespaceError, match="radius"):
        predict_sequence_landmarks([(s.vertices, s.triangles)], lmk_model, radius_mm=0.0)


# -- command line --------------------------------------------------------------------------------
def _cli(argv):
    from facespace.cli import landmarks

    p = argparse.ArgumentParser(prog="facespace")
    landmarks.add_parser(p.add_subparsers(dest="command", required=True))
    a = p.parse_args(argv)
    return a.func(a)


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory, sequence, kit):
    from facespace.io import write_landmarks, write_mesh

    d = tmp_path_factory.mktemp("lmkseq")
    frames = []
    for f, s in enumerate(sequence[:3]):
        name = f"frame_{f:04d}"
        write_mesh(d / f"{name}.ply", s.vertices, s.triangles)
        write_mesh(d / "ground_truth" / f"{name}.ply", s.ground_truth, kit.template.triangles)
        write_landmarks(d / "ground_truth" / f"{name}.lmk.txt", s.true_landmarks)
        frames.append({"scan": f"{name}.ply", "ground_truth": f"ground_truth/{name}.ply",
                       "landmarks_ground_truth": f"ground_truth/{name}.lmk.txt"})
    (d / "sequence.json").write_text(json.dumps({"frames": frames}))
    return d


def test_cli_train_and_predict(tmp_path, small_db, seq_dir):
    from facespace.io import read_landmarks

    small_db.save(tmp_path / "db.npz")
    assert _cli(["landmarks", "train", str(tmp_path / "db.npz"), "--out",
                 str(tmp_path / "lmk.npz")]) == 0
    assert LandmarkModel.load(tmp_path / "lmk.npz").n_training == small_db.present.sum()
    out = tmp_path / "pred"
    assert _cli(["landmarks", str(seq_dir), "--model", str(tmp_path / "lmk.npz"), "--out",
                 str(out)]) == 0
    for f in range(3):
        lm = read_landmarks(out / f"frame_{f:04d}.lmk.txt")
        assert set(lm) == set(LANDMARK_GRAPH_NODES)
    rep = json.loads((out / "landmarks.json").read_text())
    assert rep["n_frames"] == 3 and len(rep["frames"]) == 3
    assert {"median", "mean", "per_landmark"} <= set(rep["landmark_error_mm"])
    assert set(rep["landmark_error_mm"]["per_landmark"]) == set(LANDMARK_GRAPH_NODES)
    assert rep["landmark_error_mm"]["median"] < 3.0 and 0.0 <= rep["success_rate"] <= 1.0
    assert rep["seconds"]["total"] > 0 and rep["frames"][0]["landmarks_file"] == \
        "frame_0000.lmk.txt"
    # no sequence.json: the sorted meshes in the folder are the frames
    bare = tmp_path / "bare"
    bare.mkdir()
    for f in range(2):
        (bare / f"frame_{f:04d}.ply").write_bytes((seq_dir / f"frame_{f:04d}.ply").read_bytes())
    assert _cli(["landmarks", str(bare), "--model", str(tmp_path / "lmk.npz"), "--out",
                 str(tmp_path / "pred2"), "--no-temporal", "--preset", "thesis",
                 "--alignment-restarts", "1"]) == 0
    rep2 = json.loads((tmp_path / "pred2" / "landmarks.json").read_text())
    assert rep2["n_frames"] == 2 and "success_rate" not in rep2
    assert rep2["preset"] == "thesis" and rep["preset"] == "default"


def test_cli_usage_errors(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        _cli(["landmarks", "train", "--out", str(tmp_path / "x.npz")])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        _cli(["landmarks", str(tmp_path), "--out", str(tmp_path / "o")])      # no --model
    assert e.value.code == 2 and "--model" in capsys.readouterr().err
    with pytest.raises(FacespaceError, match="no sequence.json"):
        _cli(["landmarks", str(tmp_path), "--model", "m.npz", "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as e:
        _cli(["landmarks", "--help"])
    assert e.value.code == 0
    helptext = capsys.readouterr().out
    assert "landmarks train DB --out LMKMODEL" in helptext
    assert "landmarks SEQDIR --model LMKMODEL --out DIR" in helptext


def test_cli_tracker_flags_reach_the_tracker():
    """``--prior-only`` and ``--pdm-iterations`` become the tracker's keywords (unset: the
    library's defaults, every landmark at the fitted PDM's position); the set names resolve
    in the library."""
    from facespace.cli._common import given
    from facespace.cli.landmarks import TRACKER_FLAGS
    from facespace.cli.main import build_parser
    from facespace.landmarks.tracking import WEAK_LANDMARKS, prior_only_names

    def flags(*extra):
        return given(build_parser().parse_args(
            ["landmarks", "seq", "--model", "m.npz", "--out", "o", *extra]), TRACKER_FLAGS)

    names = ("chin", "right_brow_outer", "left_brow_outer", "nose_tip")
    assert flags() == {}
    assert flags("--prior-only", "weak", "--pdm-iterations", "3") == {
        "prior_only": "weak", "pdm_iterations": 3}
    assert prior_only_names("weak", names) == list(WEAK_LANDMARKS)
    assert flags("--prior-only", "none") == {"prior_only": "none"}
    assert prior_only_names("none", names) == []
    assert prior_only_names(flags("--prior-only", "all")["prior_only"], names) == list(names)
    assert prior_only_names(None, names) == list(names)
    assert flags("--no-shape-prior", "--pdm-noise", "4") == {"shape_prior": False,
                                                              "pdm_noise_mm": 4.0}
    with pytest.raises(FacespaceError, match="unknown prior_only set"):
        prior_only_names("most", names)
    with pytest.raises(FacespaceError, match="does not have: jaw"):
        prior_only_names(("jaw",), names)
