"""Max-product belief propagation against brute force and Viterbi."""
import itertools

import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.landmarks.bp import labelling_score, max_product_bp


def brute_force_map(unary, edges, pairwise):
    best, arg = -np.inf, None
    for x in itertools.product(*[range(len(u)) for u in unary]):
        s = labelling_score(unary, edges, pairwise, np.array(x))
        if s > best:
            best, arg = s, np.array(x)
    return arg, best


def viterbi(unary, pairwise):
    """Chain MAP by dynamic programming: nodes 0..N-1, edge k = (k, k+1)."""
    score = unary[0].copy()
    back = []
    for k, p in enumerate(pairwise):
        tot = score[:, None] + p
        back.append(tot.argmax(0))
        score = tot.max(0) + unary[k + 1]
    x = [int(score.argmax())]
    for b in back[::-1]:
        x.append(int(b[x[-1]]))
    return np.array(x[::-1])


@pytest.mark.parametrize("seed", range(6))
def test_tree_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(3, 5, 5)
    edges = [(0, 1), (0, 2), (2, 3), (2, 4)]
    unary = [rng.normal(size=s) for s in sizes]
    pairwise = [rng.normal(scale=1.5, size=(sizes[i], sizes[j])) for i, j in edges]
    res = max_product_bp(unary, edges, pairwise)
    x, best = brute_force_map(unary, edges, pairwise)
    assert res.converged
    np.testing.assert_array_equal(res.labels, x)
    assert res.score == pytest.approx(best)
    # max-marginals are exact on a tree: each belief's maximum is at the MAP label
    for i, b in enumerate(res.beliefs):
        assert b.shape == (sizes[i],) and b.max() == 0.0
        assert int(np.argmax(b)) == x[i]


@pytest.mark.parametrize("seed", range(6))
def test_tree_undamped_and_float32(seed):
    rng = np.random.default_rng(100 + seed)
    sizes = rng.integers(2, 5, 6)
    edges = [(1, 0), (1, 2), (3, 1), (4, 3), (5, 3)]
    unary = [rng.normal(size=s) for s in sizes]
    pairwise = [rng.normal(size=(sizes[i], sizes[j])) for i, j in edges]
    x, _ = brute_force_map(unary, edges, pairwise)
    for kw in ({"damping": 0.0}, {"dtype": np.float32, "tol": 1e-4}):
        np.testing.assert_array_equal(max_product_bp(unary, edges, pairwise, **kw).labels, x)


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("n", [4, 5])
def test_cycle_smooth_potentials_equal_brute_force(seed, n):
    rng = np.random.default_rng(seed)
    n_labels = 4
    edges = [(i, (i + 1) % n) for i in range(n)]
    unary = [rng.normal(size=n_labels) for _ in range(n)]
    a = np.arange(n_labels)
    smooth = -0.7 * (a[:, None] - a[None, :]) ** 2           # attractive: neighbours agree
    pairwise = [smooth + 0.1 * rng.normal(size=smooth.shape) for _ in edges]
    res = max_product_bp(unary, edges, pairwise, max_iterations=200)
    x, best = brute_force_map(unary, edges, pairwise)
    np.testing.assert_array_equal(res.labels, x)
    assert res.score == pytest.approx(best)


@pytest.mark.parametrize("seed", range(4))
def test_chain_equals_viterbi(seed):
    rng = np.random.default_rng(seed)
    n = 30
    sizes = rng.integers(5, 40, n)
    unary = [rng.normal(size=s) for s in sizes]
    pairwise = [rng.normal(size=(sizes[k], sizes[k + 1])) for k in range(n - 1)]
    edges = [(k, k + 1) for k in range(n - 1)]
    res = max_product_bp(unary, edges, pairwise, max_iterations=300)
    assert res.converged
    np.testing.assert_array_equal(res.labels, viterbi(unary, pairwise))


def test_chain_with_reversed_edges_and_callables():
    rng = np.random.default_rng(7)
    sizes = [3, 5, 4, 6]
    unary = [rng.normal(size=s) for s in sizes]
    pairwise = [rng.normal(size=(sizes[k], sizes[k + 1])) for k in range(3)]
    want = viterbi(unary, pairwise)
    # same chain, edges given as (k + 1, k) with transposed matrices, lazily
    edges = [(k + 1, k) for k in range(3)]
    lazy = [(lambda p=p: p.T) for p in pairwise]
    np.testing.assert_array_equal(max_product_bp(unary, edges, lazy).labels, want)
    np.testing.assert_array_equal(
        max_product_bp(unary, edges, lambda k: pairwise[k].T).labels, want)


def test_no_edges_and_forbidden_labels():
    res = max_product_bp([np.array([0.0, 2.0, 1.0]), np.array([-np.inf, -5.0])], [], [])
    np.testing.assert_array_equal(res.labels, [1, 1])
    assert res.converged
    p = np.array([[0.0, -np.inf], [-np.inf, 0.0]])            # hard equality constraint
    res = max_product_bp([np.array([1.0, 0.0]), np.array([0.0, 3.0])], [(0, 1)], [p])
    np.testing.assert_array_equal(res.labels, [1, 1])


def test_bad_input():
    with pytest.raises(FacespaceError, match="shape"):
        max_product_bp([np.zeros(2), np.zeros(3)], [(0, 1)], [np.zeros((3, 2))])
    with pytest.raises(FacespaceError, match="edges"):
        max_product_bp([np.zeros(2), np.zeros(3)], [(0, 1)], [])
    with pytest.raises(FacespaceError, match="out of range"):
        max_product_bp([np.zeros(2)], [(0, 1)], [np.zeros((2, 2))])
    with pytest.raises(FacespaceError, match="empty"):
        max_product_bp([np.zeros(0)], [], [])
    with pytest.raises(FacespaceError, match="NaN"):
        max_product_bp([np.array([np.nan])], [], [])
    with pytest.raises(FacespaceError, match="damping"):
        max_product_bp([np.zeros(2)], [], [], damping=1.0)


@pytest.mark.parametrize("seed", range(3))
def test_bucketed_blocks_equal_single_block(seed, monkeypatch):
    """Big graphs group edges by label-count buckets; the result must not change."""
    import facespace.landmarks.bp as bp

    rng = np.random.default_rng(50 + seed)
    n = 40
    sizes = rng.integers(2, 70, n)
    unary = [rng.normal(size=s) for s in sizes]
    pairwise = [rng.normal(size=(sizes[k], sizes[k + 1])) for k in range(n - 1)]
    edges = [(k, k + 1) for k in range(n - 1)]
    want = viterbi(unary, pairwise)
    monkeypatch.setattr(bp, "_SMALL_GRAPH_ELEMENTS", 0)
    monkeypatch.setattr(bp, "_CHUNK_ELEMENTS", 5000)          # several chunks per block
    res = bp.max_product_bp(unary, edges, pairwise, max_iterations=300)
    np.testing.assert_array_equal(res.labels, want)
