import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from facespace.errors import FacespaceError
from facespace.geometry.mesh import vertex_normals
from facespace.geometry.rigid import RigidTransform, icp_point_to_plane, similarity_from_points


def test_procrustes_recovers_similarity_exactly(kit, rng):
    src = kit.template.vertices[kit.template.landmark_indices(kit.template.rigid_landmarks)]
    rot = Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix()
    true = RigidTransform(rot, np.array([12.0, -40.0, 7.5]), 1.3)
    t = similarity_from_points(src, true.apply(src), scale=True)
    assert np.allclose(t.rotation, rot, atol=1e-12) and t.scale == pytest.approx(1.3, rel=1e-12)
    assert np.allclose(t.translation, true.translation, atol=1e-10)
    r = similarity_from_points(src, RigidTransform(rot, true.translation).apply(src), scale=False)
    assert np.allclose(r.rotation, rot, atol=1e-12) and r.scale == 1.0
    assert np.allclose(t.inverse().compose(t).apply(src), src)


def test_procrustes_rejects_degenerate(rng):
    with pytest.raises(FacespaceError, match="at least 3"):
        similarity_from_points(np.zeros((2, 3)), np.zeros((2, 3)))
    line = np.outer(np.arange(5.0), [1, 2, 3])
    with pytest.raises(FacespaceError, match="collinear"):
        similarity_from_points(line, line)


def test_icp_converges_from_10_degrees_10_mm(kit):
    v = kit.template.vertices
    n = vertex_normals(v, kit.template.triangles)
    rot = Rotation.from_rotvec(np.radians(10) * np.array([0.3, 0.9, 0.3]) /
                               np.linalg.norm([0.3, 0.9, 0.3])).as_matrix()
    offset = RigidTransform(rot, np.array([6.0, -6.0, 5.3]))      # 10° and ~10 mm
    src = offset.apply(v[::3])
    res = icp_point_to_plane(src, v, n, max_iterations=60, trim=0.9, max_distance=30.0)
    back = res.transform.apply(src)
    assert np.abs(back - v[::3]).max() < 0.05                       # mm
    assert res.transform.compose(offset).angle_degrees() < 0.05
