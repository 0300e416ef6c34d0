import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from facespace.data.kit import load_kit
from facespace.errors import FacespaceError
from facespace.geometry.mesh import edges, vertex_normals
from facespace.geometry.proximity import MeshProximity
from facespace.data.landmarks import ANNOTATION_NOISE, annotation_frames
from facespace.geometry.rigid import RigidTransform
from facespace.synth.scanner import PRESETS, head_geometry, region_memberships, simulate_scan


@pytest.fixture(scope="module")
def face(small_db):
    j = small_db.expression_index("surprise_1")
    gt = small_db.ground_truth
    return (small_db.shapes[2, j], gt["identity_coefficients"][2],
            gt["expression_weights"][2, j])


def test_3dmd_scan_is_on_the_surface_with_its_noise(face, small_db):
    s = simulate_scan(*face, preset="3dmd", seed=3, outliers=False, pose=False)
    assert 25_000 < len(s.vertices) < 50_000
    # scan points near the face lie on the true surface within the depth noise (0.15 mm)
    prox = MeshProximity(s.ground_truth, small_db.template.triangles)
    d, _, _ = prox.query(s.vertices)
    on_face = d < 3
    assert np.median(d[on_face]) < 0.2 and np.quantile(d[on_face], 0.9) < 0.45
    # most of the template is covered
    near, _ = cKDTree(s.vertices).query(s.ground_truth)
    assert (near < 2).mean() > 0.7
    assert s.triangles.max() < len(s.vertices)


def test_pose_and_landmarks_ground_truth(face):
    s = simulate_scan(*face, preset="3dmd", seed=4)
    assert s.pose.angle_degrees() <= 15 + 1e-9
    assert np.allclose(s.pose.apply(face[0]), s.ground_truth)
    errs = [np.linalg.norm(s.landmarks[k] - s.true_landmarks[k]) for k in s.landmarks]
    assert 0.5 < np.mean(errs) < 3.0                                  # ~1-2 mm noise
    assert set(s.landmarks) | set(s.occluded_landmarks) == set(s.true_landmarks)


@pytest.mark.parametrize("occ,hidden", [("hand-mouth", "upper_lip_center"),
                                        ("hand-eye", None), ("glasses", None), ("hair", None)])
def test_occlusions_hide_landmarks(face, occ, hidden):
    s = simulate_scan(*face, preset="3dmd", seed=5, occlusion=occ)
    clean = simulate_scan(*face, preset="3dmd", seed=5)
    assert len(s.occluded_landmarks) >= len(clean.occluded_landmarks)
    if hidden:
        assert hidden in s.occluded_landmarks
    if occ == "hand-eye":
        eyes = {"left_eye_outer", "left_eye_inner", "right_eye_outer", "right_eye_inner"}
        assert eyes & set(s.occluded_landmarks)


def test_presets_differ_in_density_and_noise(face, small_db):
    k = simulate_scan(*face, preset="kinect", seed=1, pose=False, outliers=False)
    d3 = simulate_scan(*face, preset="3dmd", seed=1, pose=False, outliers=False)
    assert len(k.vertices) < 0.3 * len(d3.vertices)
    prox = MeshProximity(k.ground_truth, small_db.template.triangles)
    d, _, _ = prox.query(k.vertices)
    assert np.median(d[d < 6]) > 0.5                                  # ~1.5 mm noise
    with pytest.raises(FacespaceError, match="preset"):
        simulate_scan(*face, preset="lidar")


# -- realistic scanner effects (issue #11 §2) ----------------------------------------------------


def _coverage(scan, reach_mm=2.0):
    """Per template vertex: does the scan have a point within ``reach_mm``?"""
    d, _ = cKDTree(scan.vertices).query(scan.ground_truth)
    return d < reach_mm


def test_pose_changes_what_the_scanner_sees(face):
    kw = dict(preset="kinect", seed=8, pose=False, outliers=False, crop=False)
    a = simulate_scan(*face, **kw)
    c = face[0].mean(0)
    rot = Rotation.from_euler("y", 35, degrees=True).as_matrix()
    turned = RigidTransform(rot, c - rot @ c, 1.0)
    b = simulate_scan(*face, **kw, head_motion=turned)
    assert np.allclose(b.ground_truth, turned.apply(face[0]))
    ca, cb = _coverage(a, 4.0), _coverage(b, 4.0)
    x = face[0][:, 0]
    # turning the head by 35° about +y (nose towards +x) turns its left side (x > 0) away
    # from the single frontal camera: coverage there drops, the right side keeps it
    left, right = x > 50, x < -50
    assert cb[left].mean() < ca[left].mean() - 0.2
    assert cb[right].mean() > ca[right].mean() - 0.05
    # the random pose acts before rasterising too: same seed with and without pose differ
    # in the visible set, beyond a rigid motion of the same points
    a = simulate_scan(*face, preset="3dmd", seed=8, pose=False, outliers=False, crop=False)
    p = simulate_scan(*face, preset="3dmd", seed=8, outliers=False, crop=False)
    assert p.pose.angle_degrees() > 1.0
    assert (_coverage(p) != _coverage(a)).mean() > 0.005
    assert np.allclose(p.pose.apply(face[0]), p.ground_truth)


def test_holes_concentrate_on_documented_regions(face, small_db):
    tpl = small_db.template
    kit = load_kit()
    head = head_geometry(kit, face[0], face[1], face[2])            # model frame (no pose)
    m = {k: v[:tpl.n_vertices] for k, v in region_memberships(kit, head).items()}
    brows = m["eyebrows"] > 0.6
    cheeks = tpl.region_mask("left_cheek") | tpl.region_mask("right_cheek")
    frontal = vertex_normals(face[0], tpl.triangles)[:, 2] > 0.7
    miss_brow, miss_cheek = [], []
    for seed in range(3):
        s = simulate_scan(*face, preset="di3d", seed=seed, pose=False, outliers=False,
                          holes=False, crop=False)
        covered = _coverage(s)
        miss_brow.append(1 - covered[brows].mean())
        miss_cheek.append(1 - covered[cheeks & frontal].mean())
    # di3d loses ~45 % of the brow points (as blobs); frontal cheeks are kept
    assert np.mean(miss_brow) > 0.15 and np.mean(miss_cheek) < 0.02
    assert np.mean(miss_brow) > 5 * np.mean(miss_cheek)
    assert s.info["lost_points"]["region"] > 1000
    # switched off: brows are covered like cheeks
    off = simulate_scan(*face, preset="di3d", seed=2, pose=False, outliers=False, holes=False,
                        crop=False, region_losses=False)
    assert 1 - _coverage(off)[brows].mean() < 0.1
    # blobby, not salt-and-pepper: of the template edges touching a missed vertex, many
    # have both ends missed (i.i.d. losses at this miss rate q would give q / (2 (1 - q)))
    lost = ~covered
    e = edges(tpl.triangles)
    both = (lost[e[:, 0]] & lost[e[:, 1]]).sum()
    one = (lost[e[:, 0]] ^ lost[e[:, 1]]).sum()
    q = lost.mean()
    assert both / one > 5 * q / (2 * (1 - q))


def test_kinect_noise_grows_with_depth(face, small_db):
    prox_tri = small_db.template.triangles
    sds = []
    for dz in (-250.0, 0.0, 350.0):          # head nearer / at / farther than 0.8 m
        move = RigidTransform(np.eye(3), np.array([0.0, 0.0, -dz]), 1.0)
        s = simulate_scan(*face, preset="kinect", seed=4, pose=False, outliers=False,
                          head_motion=move)
        d, cp, tri = MeshProximity(s.ground_truth, prox_tri).query(s.vertices)
        ok = d < 10
        sds.append(float(np.sqrt(np.mean(d[ok] ** 2))))
    assert sds[0] < sds[1] < sds[2]
    assert sds[2] > 1.2 * sds[1]            # measured 2.35 vs 1.81 mm (1.15 vs 0.8 m)
    # the preset's axial model: 1.5 mm at 0.8 m, quadratic growth
    k = PRESETS["kinect"]
    assert abs(float(k.noise_sd(np.array(800.0))) - 1.5) < 0.01
    assert float(k.noise_sd(np.array(1600.0))) > 3.8
    # disparity quantisation: the depth step at 0.8 m is z²/c ≈ 1.8 mm
    assert abs(800.0 ** 2 / k.disparity_constant_mm - 1.84) < 0.01
    # stereo sd grows with depth²
    d3 = PRESETS["3dmd"]
    assert np.isclose(d3.noise_sd(np.array(2 * d3.distance_mm)), 4 * d3.depth_noise_mm)


def test_mp68_and_all_landmark_sets(face):
    s = simulate_scan(*face, preset="3dmd", seed=4, landmark_set="mp68")
    names = set(s.landmarks) | set(s.occluded_landmarks)
    assert names == {f"mp68_{k:02d}" for k in range(68)}
    assert len(s.true_landmarks) == 68
    a = simulate_scan(*face, preset="3dmd", seed=4, landmark_set="all")
    assert len(a.true_landmarks) == 68 + 18
    with pytest.raises(FacespaceError, match="landmark set"):
        simulate_scan(*face, landmark_set="dlib")


def test_landmark_noise_slides_along_the_surface(face, small_db):
    tpl = small_db.template
    names = ("chin", "right_eye_inner")
    off = {k: [] for k in names}
    for seed in range(25):
        s = simulate_scan(*face, preset="3dmd", seed=seed, pose=False, outliers=False)
        frames, _ = annotation_frames(s.ground_truth, tpl, names)
        for i, k in enumerate(names):
            if k in s.landmarks:
                off[k].append(frames[i] @ (s.landmarks[k] - s.true_landmarks[k]))
    chin = np.array(off["chin"])
    eye = np.array(off["right_eye_inner"])
    sd_chin, sd_eye = chin.std(0), eye.std(0)
    # tangential sd of the chin ~2.5 mm (table), normal sd much smaller
    assert 1.5 < sd_chin[0] < 3.5
    assert sd_chin[2] < 0.35 * sd_chin[0]
    # the eye corner slides less than the chin
    assert np.hypot(*sd_eye[:2]) < 0.5 * np.hypot(*sd_chin[:2])
    assert ANNOTATION_NOISE[8].along > 2 * ANNOTATION_NOISE[39].along
    # noisy landmarks lie near the true surface
    s = simulate_scan(*face, preset="3dmd", seed=1, landmark_set="all")
    d, _, _ = MeshProximity(s.ground_truth, tpl.triangles).query(
        np.array(list(s.landmarks.values())))
    assert np.quantile(d, 0.95) < 1.0
