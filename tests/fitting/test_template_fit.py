"""Template fitting (optimal-step NICP, ``facespace.fitting.template_fit``) against ground truth,
and its linear algebra: the symmetric factorisation with the cached fill-reducing ordering solves
the same normal equations as the direct sparse solve of the pre-ordering implementation."""
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from facespace.errors import FacespaceError
from facespace.fitting.evaluation import surface_errors, vertex_errors
from facespace.fitting.template_fit import (
    NicpSystem,
    TemplateFitOptions,
    factorize_spd,
    fit_template_to_scan,
    vertex_ordering,
)
from facespace.geometry.mesh import edges
from facespace.synth.scanner import simulate_scan


@pytest.fixture(scope="module")
def clean_scan(kit):
    """A clean 3dmd scan of a kit face (random identity, a smile with the jaw a little open)."""
    rng = np.random.default_rng(21)
    identity = rng.standard_normal(len(kit.identity_modes))
    expression = np.zeros(len(kit.expression_names))
    for name, w in (("jawOpen", 0.25), ("mouthSmile_L", 0.6), ("mouthSmile_R", 0.6)):
        expression[kit.expression_index(name)] = w
    face = kit.face(identity, expression)
    return simulate_scan(face, identity, expression, preset="3dmd", seed=4)


def test_registration_of_a_clean_scan_matches_the_ground_truth(kit, clean_scan):
    s, tpl = clean_scan, kit.template
    r = fit_template_to_scan(tpl, s.vertices, s.triangles, s.landmarks)
    assert r.vertices.shape == tpl.vertices.shape and r.solves == 10
    surface = surface_errors(r.vertices, s.ground_truth, tpl.triangles)
    vertex = vertex_errors(r.vertices, s.ground_truth)
    # measured (issue #10): surface error median 0.138 mm, p90 1.80 mm (the unscanned border
    # follows the stiffness only); vertex error median 2.17 mm (NICP has no model: the template
    # slides along the surface); valid fraction 0.631; scan distance median 0.573 mm
    assert np.median(surface) < 0.2
    assert np.quantile(surface, 0.9) < 2.5
    assert np.median(vertex) < 3.0
    assert r.valid_fraction > 0.5      # issue #11 scanner (region losses): measured 0.547
    assert r.distance_mm["median"] < 0.8


def _old_style_system(src, triangles, gamma, valid, targets, alpha, beta2, lm_idx, lm_pts):
    """The normal equations as assembled before issue #10: unknowns in vertex order."""
    n = len(src)
    e = edges(triangles)
    ne = len(e)
    inc = sp.csr_matrix((np.r_[-np.ones(ne), np.ones(ne)],
                         (np.r_[np.arange(ne), np.arange(ne)], np.r_[e[:, 0], e[:, 1]])),
                        shape=(ne, n))
    mg = sp.kron(inc, sp.diags([1.0, 1.0, 1.0, gamma])).tocsr()
    vh = np.hstack([src, np.ones((n, 1))])
    d = sp.csr_matrix((vh.ravel(), (np.repeat(np.arange(n), 4), np.arange(4 * n))),
                      shape=(n, 4 * n))
    dl = d[lm_idx]
    a = d.T @ sp.diags(valid.astype(float)) @ d + alpha ** 2 * (mg.T @ mg) + beta2 * (dl.T @ dl)
    b = d.T @ (valid[:, None] * targets) + beta2 * (dl.T @ lm_pts)
    return a.tocsc(), np.asarray(b), d


def test_symmetric_factorisation_solves_the_same_system_as_spsolve(kit):
    tpl = kit.template
    rng = np.random.default_rng(3)
    n = tpl.n_vertices
    src = tpl.vertices
    valid = rng.random(n) < 0.7
    targets = src + rng.normal(0, 2.0, (n, 3))
    lm_idx = tpl.landmark_indices(list(tpl.landmarks))
    lm_pts = src[lm_idx] + rng.normal(0, 1.0, (len(lm_idx), 3))
    alpha, beta2, gamma = 5.0, 25.0, 1.0

    position = vertex_ordering(tpl.triangles, n)
    assert np.array_equal(np.sort(position), np.arange(n))
    system = NicpSystem(src, tpl.triangles, gamma, lm_idx, position)
    a = system.matrix(valid, alpha, beta2)
    b = system.rhs(valid, targets, beta2, lm_pts)
    x = factorize_spd(a).solve(b)
    x_direct = spsolve(a, b)
    assert np.linalg.norm(x - x_direct) <= 1e-8 * np.linalg.norm(x_direct)
    # ... and it is the system of the implementation before the ordering, renumbered
    a_old, b_old, d_old = _old_style_system(src, tpl.triangles, gamma, valid, targets, alpha,
                                            beta2, lm_idx, lm_pts)
    perm = np.argsort(system.cols.ravel())               # new unknown -> old unknown
    assert abs(a - a_old[perm][:, perm]).max() <= 1e-12 * abs(a_old).max()
    assert np.allclose(b, b_old[perm], rtol=0, atol=1e-12 * np.abs(b_old).max())
    moved_old = d_old @ spsolve(a_old, b_old)
    moved = system.deform(x)
    assert np.linalg.norm(moved - moved_old) <= 1e-8 * np.linalg.norm(moved_old)


def test_ordering_is_cached_by_triangle_content(kit):
    tpl = kit.template
    p = vertex_ordering(tpl.triangles, tpl.n_vertices)
    assert vertex_ordering(tpl.triangles.copy(), tpl.n_vertices) is p        # same content
    assert not p.flags.writeable
    # same shape, other content (flipped orientation, same graph): its own entry, same order
    q = vertex_ordering(tpl.triangles[:, ::-1].copy(), tpl.n_vertices)
    assert q is not p and np.array_equal(q, p)
    # another graph of the same size gets another ordering
    r = vertex_ordering(np.roll(tpl.triangles, 1, axis=0)[:-50], tpl.n_vertices)
    assert r is not p and np.array_equal(np.sort(r), np.arange(tpl.n_vertices))


def test_unknown_solver_is_refused():
    with pytest.raises(FacespaceError, match="solver"):
        TemplateFitOptions(solver="cg")
    assert TemplateFitOptions().solver == "symmetric"
