"""Spin images (Johnson & Hebert 1999), RANSAC on correspondences, and alignment of faces."""
import numpy as np
import pytest
import trimesh

from facespace.errors import FacespaceError
from facespace.geometry.mesh import vertex_normals
from facespace.geometry.rigid import RigidTransform, rotation_matrix
from facespace.geometry.spin_images import (
    align_by_spin_images,
    match_spin_images,
    ransac_rigid,
    spin_image_alignments,
    spin_image_shape,
    spin_images,
)


def _transform(angle_deg=30.0, axis=(0.3, -0.8, 0.5), shift_mm=50.0):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    direction = np.array([0.6, -0.3, 0.74])
    return RigidTransform(rotation_matrix(np.radians(angle_deg) * axis),
                          shift_mm * direction / np.linalg.norm(direction))


def _errors(estimate, truth, points):
    """Rotation error (degrees) and largest displacement error over ``points`` (mm)."""
    angle = estimate.compose(truth.inverse()).angle_degrees()
    return angle, np.linalg.norm(estimate.apply(points) - truth.apply(points), axis=1).max()


def test_spin_images_are_invariant_under_rigid_motion(kit):
    v, t = kit.template.vertices, kit.template.triangles
    n = vertex_normals(v, t)
    basis = np.arange(0, len(v), 97)
    w = np.random.default_rng(0).uniform(0.5, 2.0, len(v))
    images = spin_images(v, n, basis, support_mm=30.0, bin_mm=2.5, weights=w)
    assert images.shape == (len(basis), *spin_image_shape(30.0, 2.5))
    g = _transform()
    moved = spin_images(g.apply(v), g.apply_vectors(n), basis, support_mm=30.0, bin_mm=2.5,
                        weights=w)
    np.testing.assert_allclose(moved, images, atol=1e-9 * images.max())
    assert images.sum(axis=(1, 2)).min() > 0


def test_spin_image_of_a_plane():
    x, y = np.meshgrid(np.arange(-20, 21, 1.0), np.arange(-20, 21, 1.0))
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    centre = int(np.argmin(np.linalg.norm(pts, axis=1)))
    img = spin_images(pts, nrm, [centre], support_mm=10.0, bin_mm=2.0)[0]
    m = img.shape[0] - 1
    # every point within the support lands on the β = 0 row (column m), bilinear weights sum to 1
    assert img.sum() == pytest.approx((np.linalg.norm(pts, axis=1) <= 10.0).sum())
    assert img[:, m].sum() == pytest.approx(img.sum())
    # normals beyond the support angle are ignored
    tilted = nrm.copy()
    tilted[::2] = [0.0, np.sin(np.radians(70)), np.cos(np.radians(70))]
    tilted[centre] = [0.0, 0.0, 1.0]
    kept = spin_images(pts, tilted, [centre], support_mm=10.0, bin_mm=2.0,
                       support_angle_deg=60.0)[0]
    upright = np.ones(len(pts), bool)
    upright[::2] = False
    upright[centre] = True
    expected = spin_images(pts, nrm, [centre], support_mm=10.0, bin_mm=2.0,
                           weights=upright.astype(float))[0]
    np.testing.assert_allclose(kept, expected)


@pytest.mark.parametrize("measure", ["similarity", "correlation"])
def test_match_spin_images_finds_identical_images(kit, measure):
    v, t = kit.template.vertices, kit.template.triangles
    n = vertex_normals(v, t)
    basis = np.arange(0, len(v), 50)
    images = spin_images(v, n, basis)
    perm = np.random.default_rng(1).permutation(len(basis))
    src, dst, score = match_spin_images(images[perm], images, matches_per_point=1,
                                        measure=measure, min_score=-np.inf)
    assert len(src) == len(basis)
    assert np.all(np.diff(score) <= 0)
    # the template is mirror-symmetric and spin images are mirror-invariant: mirrored vertices
    # have the same image, so a match is right when the images agree
    np.testing.assert_allclose(images[dst], images[perm[src]], atol=1e-9)
    assert np.mean(dst == perm[src]) > 0.9


@pytest.mark.parametrize("guided", [True, False])
def test_ransac_rigid_with_40_percent_outliers(guided):
    rng = np.random.default_rng(7)
    src = rng.uniform(-75, 75, (150, 3))
    g = _transform(angle_deg=40.0, axis=(1, 2, 3), shift_mm=80.0)
    dst = g.apply(src) + rng.normal(0, 0.3, src.shape)
    outlier = rng.random(len(src)) < 0.4
    dst[outlier] = rng.uniform(-75, 75, (outlier.sum(), 3))
    est, inliers = ransac_rigid(src, dst, iterations=3000 if not guided else 500,
                                inlier_mm=2.0, guided=guided, seed=0)
    angle, shift = _errors(est, g, src)
    assert angle < 0.3 and shift < 0.5
    assert est.scale == 1.0
    assert (inliers == ~outlier).mean() > 0.97


def test_ransac_rigid_fails_on_random_correspondences():
    rng = np.random.default_rng(3)
    with pytest.raises(FacespaceError):
        ransac_rigid(rng.uniform(-75, 75, (60, 3)), rng.uniform(-75, 75, (60, 3)),
                     inlier_mm=2.0, min_inliers=10)
    with pytest.raises(FacespaceError):
        ransac_rigid(np.zeros((3, 3)), np.zeros((3, 3)))


def test_align_recovers_a_large_rigid_motion(kit):
    from facespace.synth.scanner import simulate_scan
    tpl = kit.template
    scan = simulate_scan(tpl.vertices, preset="3dmd", seed=2, pose=False)   # re-sampled, noisy
    g = _transform(angle_deg=30.0, shift_mm=50.0)
    moved = g.apply(scan.vertices)
    est = align_by_spin_images(tpl.vertices, tpl.triangles, moved, scan.triangles)
    angle, shift = _errors(est, g, tpl.vertices)
    assert angle < 2.0 and shift < 2.0
    back = align_by_spin_images(moved, scan.triangles, tpl.vertices, tpl.triangles)
    angle, shift = _errors(back, g.inverse(), moved)
    assert angle < 2.0 and shift < 2.0


@pytest.mark.parametrize("seed", [1, 4, 7])
def test_align_scan_to_template(kit, seed):
    from facespace.synth.scanner import simulate_scan
    tpl = kit.template
    scan = simulate_scan(tpl.vertices, preset="3dmd", seed=seed)
    truth = scan.pose.inverse()
    est = align_by_spin_images(scan.vertices, scan.triangles, tpl.vertices, tpl.triangles,
                               seed=seed)
    angle, shift = _errors(est, truth, scan.ground_truth)
    assert angle < 2.0 and shift < 2.0
    assert np.linalg.norm(est.translation - truth.translation) < 2.0


def test_alignments_give_ranked_alternatives(kit):
    """Sequential RANSAC: the alternatives are distinct, ranked by their trimmed residual, and
    the best is what align_by_spin_images returns (the true pose)."""
    from facespace.synth.scanner import simulate_scan
    tpl = kit.template
    scan = simulate_scan(tpl.vertices, preset="3dmd", seed=4)
    hyps = spin_image_alignments(scan.vertices, scan.triangles, tpl.vertices, tpl.triangles,
                                 seed=4, hypotheses=3)
    scores = [s for _, s in hyps]
    assert 1 <= len(hyps) <= 3 and scores == sorted(scores) and scores[0] < 1.5
    for (a, _), (b, _) in zip(hyps, hyps[1:]):          # no pose twice
        assert a.compose(b.inverse()).angle_degrees() > 1.0 or np.linalg.norm(
            a.translation - b.translation) > 1.0
    best = align_by_spin_images(scan.vertices, scan.triangles, tpl.vertices, tpl.triangles,
                                seed=4, hypotheses=3)
    assert np.allclose(best.rotation, hyps[0][0].rotation)
    angle, shift = _errors(best, scan.pose.inverse(), scan.ground_truth)
    assert angle < 2.0 and shift < 2.0


def test_align_raises_without_a_consistent_alignment(kit):
    tpl = kit.template
    box = trimesh.creation.box(extents=(150.0, 150.0, 150.0)).subdivide_to_size(3.0)
    with pytest.raises(FacespaceError):
        align_by_spin_images(np.asarray(box.vertices), np.asarray(box.faces),
                             tpl.vertices, tpl.triangles)
