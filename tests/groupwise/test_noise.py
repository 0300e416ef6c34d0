"""Parameter-domain noise (thesis §6.2.3), the mean-value umbrella operator and the regularisers'
gradients through the surface map."""
import numpy as np
import pytest

from facespace.errors import FacespaceError
from facespace.geometry.parameterization import boundary_loops
from facespace.geometry.proximity import MeshProximity
from facespace.groupwise.energy import mean_value_matrix, umbrella_matrix
from facespace.groupwise.noise import mean_parameter_edge, perturb_parameters
from facespace.groupwise.optimize import REGULARIZERS, CorrespondenceOptions, _Run, ring
from facespace.groupwise.report import correspondence_errors
from facespace.synth import synthesize_population


@pytest.fixture(scope="module")
def clean():
    """3 identities × 2 expressions (registered with the world's default drift)."""
    return synthesize_population(3, 1, seed=4).subset(range(3), [0, 3])


def test_noise_moves_vertices_within_their_surfaces_and_keeps_the_truth(clean):
    tpl = clean.template
    zero = perturb_parameters(clean, 0.0, seed=1)
    assert np.abs(zero.shapes - clean.shapes).max() < 1e-4          # f = 0: the input
    errors = []
    for f in (0.25, 0.75):
        noisy = perturb_parameters(clean, f, seed=1)
        truth = clean.ground_truth.get("gt_shapes", clean.shapes)   # the input's truth is kept
        assert np.array_equal(noisy.ground_truth["gt_shapes"], truth)
        e = np.linalg.norm(noisy.shapes - clean.shapes, axis=-1)
        errors.append(e.mean())
        mouth = ring(tpl.triangles, tpl.n_vertices, tpl.boundary_loops["mouth"])
        assert e[..., mouth].max() < 1e-4                            # the mouth 1-ring stays
        assert correspondence_errors(noisy).mean() > correspondence_errors(clean).mean()
        x = np.asarray(noisy.shapes, float).reshape(-1, tpl.n_vertices, 3)
        y = np.asarray(clean.shapes, float).reshape(-1, tpl.n_vertices, 3)
        for q in (0, len(x) - 1):                                    # on the shape's surface
            d = MeshProximity(y[q], tpl.triangles, k=32).query(x[q])[0]
            assert d.max() < 1e-3
    # the displacement grows with f, of the order of f mean edges in 3D
    edge_mm = np.linalg.norm(np.diff(np.asarray(tpl.vertices)[tpl.triangles[:, :2]], axis=1),
                             axis=2).mean()
    assert 0.1 * 0.25 * edge_mm < errors[0] < errors[1] < 3 * 0.75 * edge_mm
    assert mean_parameter_edge(tpl) > 0
    with pytest.raises(FacespaceError, match="noise factor"):
        perturb_parameters(clean, -1.0)


def test_mean_value_operator_reproduces_the_template_parameters(clean):
    tpl = clean.template
    s = mean_value_matrix(tpl.triangles, tpl.uv)
    n = tpl.n_vertices
    inner = np.ones(n, bool)
    inner[np.concatenate(boundary_loops(tpl.triangles))] = False
    uv = np.asarray(tpl.uv, float)
    assert np.abs((s @ uv)[inner]).max() < 1e-12                    # linear precision
    assert np.abs((umbrella_matrix(tpl.triangles, n) @ uv)[inner]).max() > 1e-4
    assert np.abs(np.asarray(s.sum(1)).ravel()).max() < 1e-12        # rows sum to zero
    off = s.tolil()
    off.setdiag(0)
    assert off.tocsr().data.min() > 0                                # positive weights


@pytest.mark.parametrize("regularizer", REGULARIZERS)
def test_the_objective_gradient_for_every_regularizer(clean, regularizer):
    noisy = perturb_parameters(clean, 0.25, seed=2)
    run = _Run(noisy, CorrespondenceOptions(regularizer=regularizer))
    fun = run.objective(1)
    rng = np.random.default_rng(0)
    z = run.alpha[1][run.free].ravel() + rng.normal(scale=1e-4, size=2 * len(run.free))
    d = np.zeros_like(z)                  # a few coordinates: the mesh map is piecewise linear
    d[rng.choice(len(z), 20, replace=False)] = rng.normal(size=20)
    value, grad = fun(z)
    assert np.isfinite(value)
    eps = 1e-6
    numeric = (fun(z + eps * d)[0] - fun(z - eps * d)[0]) / (2 * eps)
    assert numeric == pytest.approx(float(grad @ d), rel=1e-4)
