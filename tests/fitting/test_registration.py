"""Sequence registration through the one entry point, for a global and a wavelet model."""
import numpy as np
import pytest

import facespace as fs
from facespace.evaluation.sequences import evaluate_registration
from facespace.io.sequences import read_registration


@pytest.fixture(scope="module")
def seq_world(small_db, tmp_path_factory):
    d = tmp_path_factory.mktemp("reg")
    seq = fs.simulate_sequence(small_db, 4, "surprise", frames=6, seed=21)
    seq.write(d / "seq")
    return small_db, seq, d


def test_global_model_registration_matches_the_ground_truth(seq_world):
    db, seq, d = seq_world
    model = fs.build_model(db, identity_components=7, expression_components=7)
    reg = fs.register_sequence(model, d / "seq", d / "seq" / "simulated_landmarks")
    assert reg.kind == "multilinear" and reg.preset == "default"
    assert reg.options["temporal_weight"] == 300.0
    reg.write(d / "out", model.template.triangles)
    ev = evaluate_registration(d / "out", d / "seq")
    assert ev["vertex_error_mm"]["median"] < 1.6
    back = read_registration(d / "out")
    assert np.allclose(back["identity"], reg.identity)
    assert back["report"]["preset"] == "default"
    # the registered faces' landmarks, against the simulated truth (db in true correspondence)
    lms = reg.landmarks(model.template)
    assert len(lms) == len(seq.frames) and "nose_tip" in lms[0]
    err = [np.linalg.norm(lm[k] - v) for lm, f in zip(lms, seq.frames)
           for k, v in f.true_landmarks.items() if k in lm]
    assert np.median(err) < 2.5
    thesis = fs.register_sequence(model, seq, preset="thesis", coarse_iterations=2,
                                  fine_iterations=1)
    assert thesis.options["temporal_weight"] == 1e4 and not thesis.options["refine_poses"]


def test_wavelet_model_sequence_tracking(seq_world):
    db, seq, d = seq_world
    mwm = fs.build_model(db, kind="wavelet-multilinear", wavelet_levels=4)
    reg = fs.register_sequence(mwm, seq)                 # the frames bring their landmarks
    assert reg.kind == "wavelet-multilinear" and reg.options["temporal_weight"] == 1.0
    err = [np.median(np.linalg.norm(v - s.ground_truth, axis=1))
           for v, s in zip(reg.vertices, seq.frames)]
    assert np.median(err) < 2.0
    moves = np.linalg.norm(np.diff(reg.registration.model_vertices, axis=0), axis=2)
    assert np.median(moves) < 1.0                       # temporally coherent
    with pytest.raises(fs.FacespaceError, match="unknown option"):
        fs.register_sequence(mwm, seq, refine_poses=False)


def test_landmarks_as_a_list_and_errors(seq_world):
    db, seq, d = seq_world
    model = fs.default_model()
    frames = [(s.vertices, s.triangles) for s in seq.frames]
    with pytest.raises(fs.FacespaceError, match="not a scan"):
        fs.register_sequence(model, frames)
    with pytest.raises(fs.FacespaceError, match="no landmarks"):
        fs.register_sequence(model, [s.mesh for s in seq.frames])
    with pytest.raises(fs.FacespaceError, match="landmark sets for"):
        fs.register_sequence(model, [s.mesh for s in seq.frames], [seq.frames[0].landmarks])
