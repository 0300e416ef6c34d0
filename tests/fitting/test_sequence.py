"""4D sequences: synthesis, sequence energy, block solves, registration, temporal registration."""
import numpy as np

from facespace.fitting.evaluation import oracle_projections
import pytest

from facespace.errors import FacespaceError
from facespace.fitting.energies import GaussianPriorTerm, Objective
from facespace.fitting.optimize import minimize_lbfgsb
from facespace.fitting.sequence import (
    SequenceDataTerm,
    SequenceFrame,
    SequenceOptions,
    TemporalSmoothnessTerm,
    arc_length,
    block_coordinate_solve,
    register_sequence,
    resample_arc_length,
)


def _random_problem(rng, m2=4, m3=3, F=12):
    K = m2 * m3
    B = rng.normal(size=(F, K, 3 * K))
    a = B @ np.swapaxes(B, 1, 2) / (3 * K)
    data = SequenceDataTerm(a, rng.normal(size=(F, K)), rng.random(F), m2, m3)
    temporal = TemporalSmoothnessTerm(m2, m3, rng.normal(size=m3) * 0.1, 50.0)
    return data, temporal, rng.normal(size=m2 + F * m3) * 0.3


@pytest.mark.parametrize("endpoints", [True, False])
def test_sequence_energy_gradient_matches_finite_differences(rng, endpoints):
    data, temporal, x = _random_problem(rng)
    temporal.endpoints = endpoints
    obj = Objective([data, temporal])
    f0, g = obj(x)
    eps = 1e-6
    num = np.array([(obj(x + eps * e)[0] - obj(x - eps * e)[0]) / (2 * eps)
                    for e in np.eye(len(x))])
    assert np.allclose(g, num, rtol=1e-5, atol=1e-6 * max(1.0, abs(f0)))
    # the per-frame energies add up to the data term
    assert np.isclose(data.per_frame(x).sum(), data.value_and_grad(x)[0])


def test_temporal_term_matches_equation_4_5(rng):
    m2, m3 = 2, 3
    w3 = rng.normal(size=(5, m3))
    ne = rng.normal(size=m3)
    x = np.concatenate([rng.normal(size=m2), w3.ravel()])
    t = TemporalSmoothnessTerm(m2, m3, ne, weight=7.0)
    expect = 7.0 / m3 * (np.sum((w3[0] - ne) ** 2) + np.sum((w3[-1] - ne) ** 2)
                         + np.sum(np.diff(w3, axis=0) ** 2))
    assert np.isclose(t.value_and_grad(x)[0], expect)


def test_block_coordinate_solve_reaches_the_quasi_newton_optimum(rng):
    data, temporal, x0 = _random_problem(rng, F=30)
    temporal.weight = 1e4           # the stiff chain of the thesis's w_T
    obj = Objective([data, temporal])
    lo, hi = -np.ones_like(x0), np.ones_like(x0)
    xb = block_coordinate_solve(data, temporal, x0, lo, hi, sweeps=6)
    ref = minimize_lbfgsb(obj, x0, (lo, hi), 400, 1e3, 1e-8)
    assert obj(xb)[0] <= ref.value + 1e-6 * abs(ref.value)


def test_block_coordinate_solve_with_a_gaussian_prior(rng):
    data, temporal, x0 = _random_problem(rng, F=12)
    prior = GaussianPriorTerm(rng.normal(0, 0.1, len(x0)), rng.uniform(0.5, 5.0, len(x0)))
    obj = Objective([data, temporal, prior])
    lo, hi = -np.ones_like(x0), np.ones_like(x0)
    xb = block_coordinate_solve(data, temporal, x0, lo, hi, sweeps=40, prior=prior)
    ref = minimize_lbfgsb(obj, x0, (lo, hi), 600, 1e3, 1e-9)
    assert obj(xb)[0] <= ref.value + 1e-6 * abs(ref.value)     # alternation: linear rate
    # the prior moves the solution (it is not ignored by the block solves)
    plain = block_coordinate_solve(data, temporal, x0, lo, hi, sweeps=40)
    assert obj(plain)[0] > obj(xb)[0] + 1e-6 * abs(obj(xb)[0])


def test_arc_length_resampling_of_a_known_curve():
    # a polyline 0 -> (1, 0) -> (1, 3): length 4, traversed unevenly in time
    t = np.concatenate([np.linspace(0, 1, 30), 1 + np.linspace(0, 3, 5)[1:]])
    curve = np.stack([np.minimum(t, 1.0), np.maximum(t - 1.0, 0.0)], axis=1)
    assert np.isclose(arc_length(curve)[-1], 4.0)
    r = resample_arc_length(curve, 9)
    s = np.linspace(0, 4, 9)
    expect = np.stack([np.minimum(s, 1.0), np.maximum(s - 1.0, 0.0)], axis=1)
    assert np.allclose(r, expect, atol=1e-9)
    # evenly spaced along the curve
    assert np.allclose(np.linalg.norm(np.diff(r, axis=0), axis=1), 0.5, atol=1e-9)


def test_arc_length_puts_a_symmetric_apex_in_the_middle():
    # neutral -> apex -> neutral with a fast rise and a slow fall: the apex is at frame 10 of 60
    up, down = np.linspace(0, 1, 11), np.linspace(1, 0, 50)[1:]
    s = np.concatenate([up, down])
    curve = np.outer(s, [0.3, -0.2, 0.1])
    r = resample_arc_length(curve, 41)
    assert np.argmax(np.linalg.norm(r, axis=1)) == 20
    with pytest.raises(FacespaceError):
        resample_arc_length(curve[:1], 5)


@pytest.fixture(scope="module")
def short_sequence(small_db):
    from facespace.synth.sequence import synthesize_sequence
    return synthesize_sequence(small_db, 3, "happiness", frames=8, seed=2)


def test_synthetic_sequence_ground_truth(short_sequence, small_db):
    seq = short_sequence
    assert len(seq.scans) == 8 and seq.intensity[0] == 0 and seq.intensity.max() > 0.99
    neutral = small_db.shapes[3, small_db.neutral_index]
    apex = small_db.shapes[3, small_db.expression_index("happiness_1")]
    first = seq.scans[0].pose.inverse().apply(seq.scans[0].ground_truth)
    top = seq.scans[seq.apex_frame].pose.inverse().apply(seq.scans[seq.apex_frame].ground_truth)
    assert np.abs(first - neutral).max() < 1e-3      # frame 0 is the subject's neutral
    assert np.abs(top - apex).max() < 1e-3           # the apex is the database apex
    # independent scans: different vertex counts, all in one scanner frame near the face
    assert len({len(s.vertices) for s in seq.scans}) > 1
    with pytest.raises(FacespaceError):
        from facespace.synth.sequence import synthesize_sequence
        synthesize_sequence(small_db, 3, "boredom", frames=8)


def test_sequence_registration_is_accurate_and_temporally_coherent(short_sequence):
    from facespace.models import load_model
    model = load_model("default")
    frames = [SequenceFrame(s.vertices, s.triangles, s.landmarks, f"{k}")
              for k, s in enumerate(short_sequence.scans)]
    # 8 frames for a whole expression is fast motion: a lighter temporal weight than w_T = 1e4.
    # No landmark term in the optimisation (default 0.1): this scan's annotations carry noise
    # drawn anew in every frame, which such a term turns into jitter (0.44 mm where the face
    # stands still, against 0.38 mm for the per-frame fits); the test is of the temporal term
    opts = SequenceOptions(coarse_iterations=3, fine_iterations=1, temporal_weight=1000.0,
                           landmark_weight=0.0)
    reg = register_sequence(model, frames, opts)
    err = np.array([np.linalg.norm(reg.vertices[f] - s.ground_truth, axis=1)
                    for f, s in enumerate(short_sequence.scans)])
    truths = np.stack([s.ground_truth for s in short_sequence.scans])
    oracle = np.median(np.linalg.norm(oracle_projections(model, truths)[0] - truths, axis=2))
    # unseen identity, di3d scans, 8 frames (fast motion). The shipped model is trained on
    # drifted registrations (issue #11), so a surface fit inherits their sliding: measured
    # 2.87 mm against a per-frame vertex oracle of 1.03 mm (2.00 mm on the old, drift-free
    # world); BENCHMARKS.md tracks the 1.5 x oracle target on the benchmark sequences
    assert np.median(err) < 3.2 and np.median(err) < 3.2 * oracle
    assert reg.identity.shape == (model.n_identity_components,)
    assert reg.expression.shape == (8, model.n_expression_components)
    lo, hi = model.box_bounds()
    assert np.all(reg.expression >= lo[model.n_identity_components:] - 1e-9)
    # endpoint terms: first and last frames near the neutral expression
    ne = model.neutral_expression
    assert np.linalg.norm(reg.expression[0] - ne) < np.linalg.norm(
        reg.expression[short_sequence.apex_frame] - ne)
    # temporal coherence: where the ground truth stands still, the joint registration
    # jitters less than the independent per-frame fits it starts from
    init = register_sequence(model, frames, SequenceOptions(coarse_iterations=0,
                                                            fine_iterations=0))
    gt_model = np.array([s.pose.inverse().apply(s.ground_truth) for s in short_sequence.scans])
    gt_move = np.linalg.norm(np.diff(gt_model, axis=0), axis=2).mean(1)

    def jitter(r):
        return np.linalg.norm(np.diff(r.model_vertices, axis=0), axis=2).mean(1)

    still = gt_move < 0.2
    assert still.any()
    # 0.24 vs 0.34 mm; the per-frame fits jittered 0.85 mm while their L-BFGS-B stopped at
    # its evaluation cap (before issue #10), hence the former factor 0.6
    assert jitter(reg)[still].mean() < 0.8 * jitter(init)[still].mean()


def test_registration_needs_landmarks_for_the_first_frame(short_sequence):
    from facespace.models import load_model
    s = short_sequence.scans[0]
    frames = [SequenceFrame(s.vertices, s.triangles, {}, "a"),
              SequenceFrame(s.vertices, s.triangles, {}, "b")]
    with pytest.raises(FacespaceError, match="landmarks"):
        register_sequence(load_model("default"), frames)
    with pytest.raises(FacespaceError, match="variant"):
        register_sequence(load_model("default"), frames, SequenceOptions(variant="fancy"))


def test_intensity_profiles_of_the_hard_cases():
    from facespace.synth.sequence import intensity_profile
    rng = np.random.default_rng(0)
    s, apex = intensity_profile(100, rng)
    assert s[0] == 0 and s[-1] == 0 and s[apex] > 0.99 and 30 < apex < 70
    assert np.all(np.diff(s[: apex + 1]) >= -1e-12)          # rises to the apex
    fast, _ = intensity_profile(100, rng, fast=True)
    assert (fast > 0.05).sum() < (s > 0.05).sum() / 2         # the expression is brief
    open_end, _ = intensity_profile(100, rng, return_to_neutral=False)
    assert open_end[-1] == 1 and open_end[0] == 0
    late, _ = intensity_profile(100, rng, start_neutral=False)
    assert late[0] > 0


def test_pose_step_landmarks_fix_the_slide_that_planes_leave_free(rng):
    """On a plane, point-to-plane rows cannot see a sliding translation; the landmark rows of
    the pose step (weight w_L / l, as in the landmark term) recover it."""
    from facespace.fitting.sequence import _pose_step
    from facespace.fitting.static import rigid_plane_step

    model_pts = np.c_[rng.uniform(-40, 40, size=(400, 2)), np.zeros(400)]
    normals = np.tile([0.0, 0.0, 1.0], (400, 1))
    shift = np.array([2.0, -1.5, 0.7])
    targets = model_pts + shift                       # scan points, slid and lifted
    lm_model = model_pts[:6]
    lm_scan = lm_model + shift
    plain = rigid_plane_step(targets, model_pts, normals)
    assert np.allclose(plain.apply(targets)[:, 2], 0.0, atol=1e-9)     # lift removed ...
    assert np.linalg.norm(plain.apply(lm_scan) - lm_model, axis=1).min() > 2.0  # ... slide not
    step = _pose_step(targets, model_pts, normals, lm_scan, lm_model, 0.3)
    assert np.allclose(step.apply(lm_scan), lm_model, atol=1e-6)
    assert np.allclose(_pose_step(targets, model_pts, normals, lm_scan, lm_model, 0.0)
                       .apply(targets), plain.apply(targets))
    # unit axes as the landmarks' directions: the isotropic step; a direction weighted 0
    # (a landmark free along x) leaves that slide to the planes, i.e. unresolved
    axes = np.tile(np.eye(3), (6, 1, 1))
    assert np.allclose(_pose_step(targets, model_pts, normals, lm_scan, lm_model, 0.3, axes)
                       .apply(lm_scan), lm_model, atol=1e-6)
    free_x = axes * np.array([0.0, 1.0, 1.0])[None, :, None]
    part = _pose_step(targets, model_pts, normals, lm_scan, lm_model, 0.3, free_x)
    off = part.apply(lm_scan) - lm_model
    assert np.allclose(off[:, 1:], 0.0, atol=1e-6) and np.abs(off[:, 0]).min() > 1.9
    # weights: duplicating a row equals doubling its weight
    noisy = targets + rng.normal(0, 0.3, (400, 3))
    curved = model_pts + np.c_[np.zeros((400, 2)), 0.01 * model_pts[:, 0] ** 2]
    bent = normals + np.c_[-0.02 * model_pts[:, 0], np.zeros((400, 2))]
    bent /= np.linalg.norm(bent, axis=1)[:, None]
    w = np.ones(400)
    w[:50] = 2.0
    a = rigid_plane_step(noisy, curved, bent, w)
    b = rigid_plane_step(np.vstack([noisy, noisy[:50]]), np.vstack([curved, curved[:50]]),
                         np.vstack([bent, bent[:50]]))
    assert np.allclose(a.apply(noisy), b.apply(noisy), atol=1e-9)
    assert not np.allclose(a.apply(noisy), rigid_plane_step(noisy, curved, bent).apply(noisy),
                           atol=1e-6)


def test_given_landmarks_in_the_energy_and_the_pose_updates_lower_the_error(short_sequence):
    """With accurate landmarks (the simulated annotations), a landmark term that also steers
    each frame's pose update gives a lower vertex error than the landmark-free default (issue
    #11, 12 validation sequences: w_L 0.1 / 0.3 1.364 / 1.385 mm vs 1.499 mm; before the pose
    update saw the landmarks, w_L = 0.3 made the error worse: 1.84 vs 1.58 mm on 6 of them)."""
    from facespace.models import load_model
    model = load_model("default")
    frames = [SequenceFrame(s.vertices, s.triangles, s.landmarks, f"{k}")
              for k, s in enumerate(short_sequence.scans)]
    truths = np.stack([s.ground_truth for s in short_sequence.scans])
    errors = {}
    for w, cov in ((0.0, "isotropic"), (0.3, "isotropic"), (0.3, "annotation")):
        opts = SequenceOptions(coarse_iterations=3, fine_iterations=1, temporal_weight=1000.0,
                               landmark_weight=w, landmark_covariance=cov)
        reg = register_sequence(model, frames, opts)
        errors[w, cov] = float(np.median(np.linalg.norm(reg.vertices - truths, axis=2)))
    # measured 0.70-0.74 on three seeds
    assert errors[0.3, "isotropic"] < 0.85 * errors[0.0, "isotropic"]
    # each landmark weighted by its annotation uncertainty: still well below landmark-free
    assert errors[0.3, "annotation"] < 0.9 * errors[0.0, "isotropic"]
