"""Discrete curvatures (Meyer et al. 2003) and shape index (Koenderink & van Doorn 1992)."""
import numpy as np
import pytest
import trimesh

from facespace.errors import FacespaceError
from facespace.geometry.curvature import (
    curvature_descriptors,
    gaussian_curvature,
    mean_curvature,
    mixed_voronoi_areas,
    principal_curvatures,
    shape_index,
    shape_index_from_curvatures,
)
from facespace.geometry.mesh import cotangent_laplacian, triangle_areas, vertex_normals


def _sphere(radius, subdivisions=4):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices, float), np.asarray(s.faces)


def _cylinder(radius=10.0, n_around=72, n_rows=31, height=30.0):
    """Open cylinder grid around the z axis, outward (counter-clockwise) triangles.

    Returns vertices, triangles and the mask of vertices at least 3 rows from either end.
    """
    theta = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0, height, n_rows)
    tt, zz = np.meshgrid(theta, z)                       # (rows, around)
    v = np.stack([radius * np.cos(tt), radius * np.sin(tt), zz], -1).reshape(-1, 3)
    idx = np.arange(n_rows * n_around).reshape(n_rows, n_around)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]       # (i, j), (i, j+1)
    c, d = np.roll(idx, -1, axis=1)[1:], idx[1:]         # (i+1, j+1), (i+1, j)
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                          np.stack([a, c, d], -1).reshape(-1, 3)])
    rows = np.repeat(np.arange(n_rows), n_around)
    interior = (rows >= 3) & (rows <= n_rows - 4)
    return v, tri, interior


def _plane(n=25, spacing=1.5, jitter=0.3, seed=0):
    """Jittered planar grid in z = 0 (triangles counter-clockwise seen from +z)."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    v = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3)
    v[:, :2] += rng.uniform(-jitter, jitter, (len(v), 2))
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    tri = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                          np.stack([a, c, d], -1).reshape(-1, 3)])
    ii, jj = np.divmod(np.arange(n * n), n)
    interior = (ii > 0) & (ii < n - 1) & (jj > 0) & (jj < n - 1)
    return v, tri, interior


def test_mixed_areas_tile_the_surface():
    for v, t in (_sphere(20.0), _plane(jitter=0.6)[:2]):   # the jittered plane has obtuse ones
        a = mixed_voronoi_areas(v, t)
        assert a.shape == (len(v),)
        assert np.all(a > 0)
        assert a.sum() == pytest.approx(triangle_areas(v, t).sum(), rel=1e-10)


def test_sphere_curvatures():
    r = 20.0
    v, t = _sphere(r)
    h, k = mean_curvature(v, t), gaussian_curvature(v, t)
    np.testing.assert_allclose(h, 1 / r, rtol=0.02)
    np.testing.assert_allclose(k, 1 / r ** 2, rtol=0.03)
    k1, k2 = principal_curvatures(v, t)
    assert np.all(k1 >= k2)
    np.testing.assert_allclose(k1, 1 / r, rtol=0.05)
    np.testing.assert_allclose(k2, 1 / r, rtol=0.05)
    np.testing.assert_allclose(shape_index(v, t), 1.0, atol=0.02)
    d = curvature_descriptors(v, t, smoothing_mm=None)
    np.testing.assert_allclose(d[:, 0], h)
    np.testing.assert_allclose(d[:, 1], k)


def test_mean_curvature_matches_cotangent_laplacian():
    v, t = _sphere(15.0, subdivisions=3)
    v = v + np.random.default_rng(3).normal(0, 0.2, v.shape)
    lap = cotangent_laplacian(v, t) @ v
    expected = (lap * vertex_normals(v, t)).sum(1) / (2 * mixed_voronoi_areas(v, t))
    np.testing.assert_allclose(mean_curvature(v, t), expected, rtol=1e-9, atol=1e-12)


def test_cylinder_curvatures():
    r = 10.0
    v, t, inner = _cylinder(r)
    h, k, si = curvature_descriptors(v, t, smoothing_mm=None).T
    np.testing.assert_allclose(h[inner], 1 / (2 * r), rtol=0.03)
    np.testing.assert_allclose(k[inner], 0.0, atol=1e-3 / r ** 2)
    np.testing.assert_allclose(si[inner], 0.5, atol=0.02)
    k1, k2 = principal_curvatures(v, t)
    np.testing.assert_allclose(k1[inner], 1 / r, rtol=0.03)
    np.testing.assert_allclose(k2[inner], 0.0, atol=1e-3 / r)
    smoothed = curvature_descriptors(v, t, smoothing_mm=3.0)
    np.testing.assert_allclose(smoothed[inner, 0], 1 / (2 * r), rtol=0.05)
    np.testing.assert_allclose(smoothed[inner, 2], 0.5, atol=0.05)


def test_flipping_orientation_flips_mean_curvature():
    v, t = _sphere(12.0, subdivisions=3)
    flipped = t[:, ::-1]
    np.testing.assert_allclose(mean_curvature(v, flipped), -mean_curvature(v, t))
    np.testing.assert_allclose(gaussian_curvature(v, flipped), gaussian_curvature(v, t))
    np.testing.assert_allclose(shape_index(v, flipped), -1.0, atol=0.02)
    np.testing.assert_allclose(curvature_descriptors(v, flipped)[:, 0],
                               -curvature_descriptors(v, t)[:, 0], rtol=1e-9, atol=1e-12)


def test_plane_is_flat():
    v, t, inner = _plane()
    d = curvature_descriptors(v, t, smoothing_mm=None)
    np.testing.assert_allclose(d[:, 0], 0.0, atol=1e-12)
    np.testing.assert_allclose(d[inner, 1], 0.0, atol=1e-10)
    np.testing.assert_allclose(d[inner, 2], 0.0, atol=1e-12)
    s = curvature_descriptors(v, t, smoothing_mm=3.0)
    np.testing.assert_allclose(s[:, :2], 0.0, atol=1e-10)
    np.testing.assert_allclose(s[:, 2], 0.0, atol=1e-12)


def test_shape_index_special_cases():
    h = np.array([0.1, -0.1, 0.0, 0.05, -0.05, 0.0])
    k = np.array([0.01, 0.01, -0.01, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(shape_index_from_curvatures(h, k),
                               [1.0, -1.0, 0.0, 0.5, -0.5, 0.0], atol=1e-12)
    assert np.isnan(shape_index_from_curvatures(np.array([np.nan]), np.array([0.0]))[0])


def test_isolated_vertices_are_nan_and_do_not_spread():
    v, t = _sphere(20.0)
    extra = np.vstack([v, v[0] * 1.01])          # an unused vertex right next to vertex 0
    for fn in (mean_curvature, gaussian_curvature, shape_index):
        out = fn(extra, t)
        assert np.isnan(out[-1]) and np.isfinite(out[:-1]).all()
    assert np.isnan(np.asarray(principal_curvatures(extra, t))[:, -1]).all()
    d_extra = curvature_descriptors(extra, t, smoothing_mm=3.0)
    assert np.isnan(d_extra[-1]).all()
    np.testing.assert_allclose(d_extra[:-1], curvature_descriptors(v, t, smoothing_mm=3.0))


def test_degenerate_triangles_are_harmless():
    v, t = _sphere(20.0, subdivisions=3)
    a, b, c = t[0]
    m = len(v)                                 # new vertex on edge ab: (a, b, c) becomes
    split_v = np.vstack([v, 0.5 * (v[a] + v[b])])  # (a, m, c), (m, b, c) and a flat (m, a, b)
    split_t = np.vstack([t[1:], [[a, m, c], [m, b, c], [m, a, b]]])
    d = curvature_descriptors(split_v, split_t, smoothing_mm=None)
    assert np.isfinite(d).all()
    defect = gaussian_curvature(split_v, split_t) * mixed_voronoi_areas(split_v, split_t)
    np.testing.assert_allclose(defect[:m], gaussian_curvature(v, t) * mixed_voronoi_areas(v, t),
                               atol=1e-12)
    assert defect[m] == pytest.approx(0.0, abs=1e-12)      # m is flat: π + π + 0
    assert mixed_voronoi_areas(split_v, split_t).sum() == pytest.approx(
        triangle_areas(v, t).sum(), rel=1e-12)


def test_smoothed_descriptors_of_noisy_sphere():
    r = 30.0
    v, t = _sphere(r, subdivisions=5)                 # ~1.2 mm spacing, like a 3dMD scan
    noisy = v + np.random.default_rng(0).normal(0, 0.15, v.shape)
    raw = curvature_descriptors(noisy, t, smoothing_mm=None)
    d = curvature_descriptors(noisy, t, smoothing_mm=3.0)
    assert np.median(d[:, 0]) == pytest.approx(1 / r, rel=0.03)
    assert np.median(d[:, 1]) == pytest.approx(1 / r ** 2, rel=0.05)
    assert np.median(d[:, 2]) > 0.9
    assert np.percentile(np.abs(d[:, 0] * r - 1), 90) < 0.25
    assert np.percentile(d[:, 2], 10) > 0.7
    # raw curvatures of the same mesh are dominated by the noise
    assert np.percentile(np.abs(raw[:, 0] * r - 1), 90) > 2.0


def test_nose_tip_of_a_scan_is_a_cap(kit):
    from facespace.synth.scanner import simulate_scan
    tpl = kit.template
    s = simulate_scan(tpl.vertices, preset="3dmd", seed=1)
    d = curvature_descriptors(s.vertices, s.triangles, smoothing_mm=3.0)
    assert d.shape == (len(s.vertices), 3)
    assert np.isfinite(d).all()
    nose = s.ground_truth[tpl.landmarks["nose_tip"]]
    near = np.linalg.norm(s.vertices - nose, axis=1) < 2.0
    assert np.median(d[near, 0]) > 0.05 and np.median(d[near, 2]) > 0.7


def test_bad_input_raises():
    v, t = _sphere(10.0, subdivisions=1)
    with pytest.raises(FacespaceError):
        mean_curvature(v[:, :2], t)
    with pytest.raises(FacespaceError):
        gaussian_curvature(v, t + len(v))
    with pytest.raises(FacespaceError):
        curvature_descriptors(v, t, smoothing_mm=-1.0)
