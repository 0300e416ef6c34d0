"""Simulated 4D sequences: per-AU timing, blinks, speech, head motion (synth.sequence)."""
import json

import numpy as np
import pytest

from facespace.cli.main import main
from facespace.errors import FacespaceError
from facespace.synth.population import person_basis
from facespace.synth.sequence import (
    SimulatedSequenceOptions,
    blink_track,
    head_trajectory,
    sequence_sources,
    sequence_weights,
    synthesize_sequence,
)


@pytest.fixture(scope="module")
def names(kit):
    return list(kit.expression_names)


def apex_of(db, identity, expression):
    return np.asarray(db.ground_truth["expression_weights"][identity,
                      db.expression_names.index(expression)], float)


def weights(w_apex, names, seed=0, **opt):
    return sequence_weights(w_apex, names, SimulatedSequenceOptions(seed=seed, **opt),
                            (seed, 1, 4))


def groups(names, w_apex):
    """Active AUs: name -> blendshape columns (``_L``/``_R`` together)."""
    out = {}
    for j, n in enumerate(names):
        if w_apex[j] > 1e-9:
            out.setdefault(n[:-2] if n.endswith(("_L", "_R")) else n, []).append(j)
    return out


@pytest.mark.parametrize("expression", ["happiness", "surprise", "anger", "sadness"])
def test_trajectory_is_a_curve_through_the_apex(small_db, names, expression):
    w = apex_of(small_db, 2, expression)
    for seed in range(4):
        sw = weights(w, names, seed, blinks=False)
        W = sw.weights
        # the apex frame is exactly the database apex, frame 0 and the last frame are neutral
        np.testing.assert_allclose(W[sw.apex_frame], w, atol=1e-12)
        assert np.abs(W[0]).max() == 0 and np.abs(W[-1]).max() == 0
        assert sw.intensity[sw.apex_frame] == pytest.approx(1.0) and sw.intensity[0] == 0
        # not a line: frames with at least 30 % of the apex norm leave the apex direction
        n = np.linalg.norm(W, axis=1)
        big = n > 0.3 * np.linalg.norm(w)
        cos = W[big] @ w / (n[big] * np.linalg.norm(w))
        angle = np.degrees(np.arccos(np.clip(cos, -1, 1))).max()
        assert angle > 8.0, (seed, angle)       # a single s(t) · w_apex gives 0°


@pytest.mark.parametrize("expression", ["happiness", "surprise", "fear"])
def test_every_au_has_its_own_timing(small_db, names, expression):
    w = apex_of(small_db, 3, expression)
    aus = groups(names, w)
    assert len(aus) >= 3
    for seed in range(3):
        W = weights(w, names, seed, blinks=False).weights
        act = W / np.where(w > 0, w, 1.0)                   # per blendshape 0..1
        reach = {au: int(np.argmax(act[:, cols[0]] > 0.999)) for au, cols in aus.items()}
        start = {au: int(np.argmax(act[:, cols[0]] > 0.01)) for au, cols in aus.items()}
        assert len(set(reach.values())) >= 2, reach          # AUs peak at different frames
        assert len(set(start.values())) >= 2, start          # and start at different frames
        # the L/R lag: the two sides of a pair are not identical over time
        pairs = [c for c in aus.values() if len(c) == 2]
        assert any(np.abs(act[:, a] - act[:, b]).max() > 1e-3 for a, b in pairs)


def test_onset_order_brows_before_jaw_and_smile_before_squint(small_db, names):
    first = {}
    for expression, pair in (("surprise", ("browInnerUp_L", "jawOpen")),
                             ("happiness", ("mouthSmile_L", "eyeSquint_L"))):
        w = apex_of(small_db, 1, expression)
        lead = []
        for seed in range(20):
            act = weights(w, names, seed, blinks=False).weights
            a, b = (int(np.argmax(act[:, names.index(n)] > 0.02 * w[names.index(n)]))
                    for n in pair)
            lead.append(b - a)
        first[expression] = np.mean(lead)
        assert np.mean(np.array(lead) >= 0) > 0.8, (expression, lead)
    assert first["surprise"] > 0.5 and first["happiness"] > 0.5


def test_options_fast_open_ends_and_tongue(small_db, names):
    w = apex_of(small_db, 0, "surprise")
    for seed in range(5):
        fast = weights(w, names, seed, blinks=False, fast=True).weights
        moving = np.flatnonzero(np.abs(fast).max(1) > 1e-3)
        assert moving.max() - moving.min() <= 0.16 * 100          # within ~15 % of the sequence
    open_end = weights(w, names, 1, blinks=False, return_to_neutral=False).weights
    np.testing.assert_allclose(open_end[-1], w, atol=1e-12)
    late = weights(w, names, 1, blinks=False, start_neutral=False)
    assert late.intensity[0] > 0.01 and np.abs(late.weights[-1]).max() == 0
    t = weights(w, names, 1, blinks=False, tongue=True)
    assert t.weights[t.apex_frame, names.index("jawOpen")] >= 0.7


def test_frame_zero_is_neutral_without_blinks_and_speech(small_db, names):
    w = apex_of(small_db, 4, "disgust")
    for seed in range(10):
        sw = weights(w, names, seed, blinks=False, speech=False)
        assert np.abs(sw.weights[0]).max() == 0.0
        assert not sw.timing["blinks"] and sw.timing["speech"] is None


def test_blinks_close_the_eyes_briefly_at_a_plausible_rate(small_db, names):
    w = apex_of(small_db, 5, "anger")
    bl, br = names.index("eyeBlink_L"), names.index("eyeBlink_R")
    counts = []
    for seed in range(60):
        sw = weights(w, names, seed)
        lids = sw.weights[:, [bl, br]]
        counts.append(len(sw.timing["blinks"]))
        for b in sw.timing["blinks"]:
            span = slice(int(np.floor(b["start"])), int(np.ceil(b["start"] + b["duration"])) + 2)
            closed = (lids[span] > 0.8).sum(0)
            assert np.all((closed >= 1) & (closed <= 4)), (seed, closed)   # a few frames
            assert 3.5 <= b["duration"] <= 7.5                         # 0.15-0.30 s at 25 fps
        # between blinks the eyes are open (anger has no eyeBlink weight)
        assert np.all((lids > 0.8).sum(0) <= 4 * counts[-1])
        assert lids[0].max() == 0 and lids[-1].max() == 0            # endpoints stay neutral
        without = weights(w, names, seed, blinks=False).weights
        assert without[:, [bl, br]].max() == 0
        # blinks change nothing else but the lids' neighbours (eyeWide / eyeSquint)
        other = np.setdiff1d(np.arange(len(names)), [bl, br] + [
            names.index(n) for n in ("eyeWide_L", "eyeWide_R", "eyeSquint_L", "eyeSquint_R")])
        np.testing.assert_array_equal(sw.weights[:, other], without[:, other])
    # 15 /min over 4 s is one blink per 100 frames; none may touch the endpoints (≈ 0.85)
    assert 0.55 <= np.mean(counts) <= 1.2 and max(counts) <= 4, np.mean(counts)


def test_blink_rate_over_a_minute():
    n = [len(blink_track(1500, np.random.default_rng(s), 25.0, 15.0)[1]) for s in range(40)]
    assert 13.5 <= np.mean(n) <= 16.5                 # blinks per minute
    n20 = [len(blink_track(1500, np.random.default_rng(s), 25.0, 26.0)[1]) for s in range(40)]
    assert np.mean(n20) > np.mean(n) + 7
    assert not blink_track(100, np.random.default_rng(0), 25.0, 0.0)[1]


def test_speech_moves_the_jaw_at_the_syllable_rate(small_db, names):
    w = apex_of(small_db, 6, "sadness")
    jaw = names.index("jawOpen")
    for seed in range(5):
        talk = weights(w, names, seed, frames=250, blinks=False, speech=True)
        still = weights(w, names, seed, frames=250, blinks=False)
        d = talk.weights[:, jaw] - still.weights[:, jaw]
        assert 0.03 < d.max() < 0.3                                  # small amplitudes
        spec = np.abs(np.fft.rfft(d - d.mean()))
        freq = np.fft.rfftfreq(len(d), 1 / 25.0)
        f_peak = freq[1:][np.argmax(spec[1:])]
        assert 3.0 <= f_peak <= 6.0, f_peak
        assert abs(f_peak - talk.timing["speech"]["syllable_rate_hz"]) < 0.6
        lips = [names.index(n) for n in ("mouthClose", "mouthFunnel", "mouthPucker")]
        assert talk.weights[:, lips].max() > 0.05 and still.weights[:, lips].max() == 0


def test_head_motion_drift_and_nods():
    center = np.array([0.0, 5.0, 93.0])
    m, info = head_trajectory(1000, np.random.default_rng(0), 3.0, 4.0, center,
                              nods_per_min=0.0)
    np.testing.assert_allclose(m[0].rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(m[0].translation, 0, atol=1e-12)
    assert not info["nods"]
    angles = []
    for s in range(20):
        m, _ = head_trajectory(1000, np.random.default_rng(s), 3.0, 4.0, center,
                               nods_per_min=0.0)
        r = np.array([np.degrees(np.arccos(np.clip((np.trace(t.rotation) - 1) / 2, -1, 1)))
                      for t in m])
        angles.append(np.percentile(r, 95))
        # low frequency: ~0.1° per frame (2.5°/s at 25 fps) against a range of degrees
        steps = np.array([np.degrees(np.arccos(np.clip((np.trace(b.rotation @ a.rotation.T)
                                                        - 1) / 2, -1, 1)))
                          for a, b in zip(m, m[1:])])
        assert steps.mean() < 0.2 and r.max() > 10 * steps.mean()
    assert 1.5 < np.median(angles) < 7.0            # amplitude ≈ 2 SD per axis, 3°
    m, info = head_trajectory(500, np.random.default_rng(1), 3.0, 4.0, center,
                              nods_per_min=30.0)
    assert len(info["nods"]) >= 3
    nod = info["nods"][1]
    peak = int(nod["start"] + nod["duration"] / 2)
    # a nod pitches the face down about the neck: the nose moves down
    nose = center + [0, 0, 40]
    before = m[int(nod["start"]) - 1].apply(nose)
    assert m[peak].apply(nose)[1] < before[1] - 1.0
    still, _ = head_trajectory(50, np.random.default_rng(2), 0.0, 0.0, center)
    assert all(np.allclose(t.rotation, np.eye(3)) and np.allclose(t.translation, 0)
               for t in still)


def test_options_are_validated():
    with pytest.raises(FacespaceError):
        SimulatedSequenceOptions(fps=0)
    with pytest.raises(FacespaceError):
        SimulatedSequenceOptions(blink_rate_per_min=-1)
    with pytest.raises(FacespaceError):
        SimulatedSequenceOptions(frames=2)


def test_sequence_uses_the_person_basis_and_writes_its_timing(small_db, kit, tmp_path):
    # identity detail stored in the database must show in the sequence's faces
    db = small_db.subset(range(3), range(len(small_db.expression_names)))
    rng = np.random.default_rng(9)
    detail = np.zeros((3, kit.template.n_vertices, 3))
    detail[1] = 0.8 * rng.standard_normal((kit.template.n_vertices, 3))
    db.ground_truth["identity_detail"] = detail
    seq = synthesize_sequence(db, 1, "surprise", frames=6, seed=3, kit=kit, speech=True)
    neutral, used, deltas = person_basis(db, 1, kit, sequence_sources(kit))
    first = seq.scans[0].pose.inverse().apply(seq.scans[0].ground_truth)
    face0 = neutral + np.tensordot(seq.expression_weights[0, used], deltas, 1)
    assert np.abs(first - face0).max() < 1e-6
    assert np.abs(first - small_db.shapes[1, small_db.neutral_index]).max() > 1.0  # detail shows
    assert seq.expression_weights.shape == (6, 53)
    seq.write(tmp_path / "s")

    def strict(c):
        raise ValueError(c)

    meta = json.loads((tmp_path / "s" / "sequence.json").read_text(), parse_constant=strict)
    t = meta["timing"]
    assert {a["au"] for a in t["action_units"]} >= {"browInnerUp", "eyeWide", "jawOpen"}
    jaw = next(a for a in t["action_units"] if a["au"] == "jawOpen")["blendshapes"]["jawOpen"]
    assert jaw["onset"] < jaw["apex"] <= jaw["offset"] < jaw["end"]
    assert t["fps"] == 25.0 and t["speech"]["syllable_rate_hz"] >= 3.0
    assert "nods" in t["head"] and meta["options"]["blinks"] is True
    assert meta["apex_frame"] == seq.apex_frame == t["apex_frame"]


def test_synth_sequence_command_options(small_db, tmp_path):
    # the `facespace synth sequence` flags of this module's options (cli/sequence.py)
    small_db.save(tmp_path / "db.npz")
    assert main(["synth", "sequence", "--database", str(tmp_path / "db.npz"), "--identity", "1",
                 "--expression", "happiness", "--frames", "4", "--seed", "2", "--no-blinks",
                 "--speech", "--head-nods", "0", "--fps", "30", "--blink-rate", "20",
                 "--out", str(tmp_path / "s")]) == 0
    meta = json.loads((tmp_path / "s" / "sequence.json").read_text())
    o = meta["options"]
    assert (o["blinks"], o["speech"], o["fps"], o["head_nods_per_min"],
            o["blink_rate_per_min"]) == (False, True, 30.0, 0.0, 20.0)
    assert meta["timing"]["speech"] is not None and meta["timing"]["head"]["nods"] == []
