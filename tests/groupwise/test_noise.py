"""Parameter-domain noise (thesis §6.2.3), the mean-value umbrella operator and the regularisers'
gradients through the surface map."""
import numpy as np
import pytest

from facespace.data.database import FaceDatabase
from facespace.errors import FacespaceError
from facespace.geometry.parameterization import boundary_loops
from facespace.geometry.proximity import MeshProximity
from facespace.groupwise.energy import mean_value_matrix, umbrella_matrix
from facespace.groupwise.noise import (
    mean_parameter_edge,
    noisy_start,
    parameter_noise,
    perturb_parameters,
    resample,
)
from facespace.groupwise.optimize import (
    REGULARIZERS,
    CorrespondenceOptions,
    _Run,
    optimize_correspondence,
    ring,
)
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
    z = run.variables(1) + rng.normal(scale=1e-4, size=2 * len(run.free)) * run.scale
    d = np.zeros_like(z)                  # a few coordinates: the mesh map is piecewise linear
    d[rng.choice(len(z), 20, replace=False)] = rng.normal(size=20)
    value, grad = fun(z)
    assert np.isfinite(value)
    eps = 1e-6
    numeric = (fun(z + eps * d)[0] - fun(z - eps * d)[0]) / (2 * eps)
    assert numeric == pytest.approx(float(grad @ d), rel=1e-4)


def test_noise_in_3d_units_moves_every_vertex_about_as_far(clean):
    """The thesis's f × the mean 3-D edge: converted per vertex, the compressed parts of the
    kit's chart (nostrils, eyelids) no longer jump by centimetres."""
    tpl = clean.template
    edge_mm = np.linalg.norm(np.diff(np.asarray(tpl.vertices)[tpl.triangles[:, :2]], axis=1),
                             axis=2).mean()
    moved = {s: np.linalg.norm(perturb_parameters(clean, 0.75, 1, s).shapes - clean.shapes,
                               axis=-1) for s in ("3d", "parameter")}
    assert 0.5 * 0.75 * edge_mm < moved["3d"].mean() < 1.6 * 0.75 * edge_mm
    assert np.percentile(moved["3d"], 99) < 4.5 * 0.75 * edge_mm
    assert np.percentile(moved["parameter"], 99) > 1.5 * np.percentile(moved["3d"], 99)
    with pytest.raises(FacespaceError, match="noise scale"):
        parameter_noise(clean, 0.25, scale="mm")


def test_the_thesis_protocol_removes_injected_noise(clean):
    """§6.2.3 as the thesis runs it: the start parameters are disturbed while every shape's
    surface map stays its registration's; scored against the registration (the truth)."""
    db = FaceDatabase(clean.shapes, clean.present, clean.identity_ids, clean.expression_names,
                      clean.expression_intensities, clean.template, {"gt_shapes": clean.shapes})
    a0 = parameter_noise(db, 0.75, seed=3)
    before = correspondence_errors(resample(db, a0))
    r = optimize_correspondence(db, iterations=1, initial_parameters=a0,
                                regularizer="mean-value", runs_per_shape=2,
                                evaluations_per_run=20)
    after = correspondence_errors(r.database)
    assert after.mean() < 0.8 * before.mean()
    assert np.median(after) < 0.7 * np.median(before)
    # the run's log scores every iteration against the truth: the start and the result
    first, last = (r.iterations[k]["correspondence_error_mm"] for k in (0, -1))
    assert first["mean"] == pytest.approx(before.mean(), rel=1e-4)
    assert last["mean"] == pytest.approx(after.mean(), rel=1e-4)
    assert last["median"] == pytest.approx(np.median(after), rel=1e-4)
    # the start is where the run begins: no iteration gives back the disturbed database
    r0 = optimize_correspondence(db, iterations=0, initial_parameters=a0)
    assert np.allclose(r0.database.shapes, resample(db, a0).shapes, atol=1e-4)
    assert np.array_equal(r0.parameters, a0)
    for bad, match in ((a0[:1], "must have shape"), (a0 * np.nan, "NaN"),
                       (a0 + 5.0, "outside the parameter domain")):
        with pytest.raises(FacespaceError, match=match):
            optimize_correspondence(db, iterations=0, initial_parameters=bad)


def test_scaled_parameters_keep_the_objective_and_its_gradient(clean):
    """The solver's variables in mm (α × the local mm per UV unit) describe the same energy."""
    noisy = perturb_parameters(clean, 0.25, seed=2)
    plain = _Run(noisy, CorrespondenceOptions(scaled_parameters=False))
    scaled = _Run(noisy, CorrespondenceOptions())
    assert np.allclose(scaled.variables(1) / scaled.scale, plain.variables(1))
    vp, gp = plain.objective(1)(plain.variables(1))
    vs, gs = scaled.objective(1)(scaled.variables(1))
    assert vs == pytest.approx(vp, rel=1e-12)
    assert np.allclose(gs * scaled.scale, gp)
    assert scaled.scale.min() > 0 and scaled.scale.max() > 10 * scaled.scale.min()


def test_noisy_start_sets_up_the_thesis_experiment(clean):
    """``noisy_start``: the given surfaces as the truth, disturbed start parameters, and the
    start as meshes (what ``optimize-correspondence --parameter-noise`` runs from)."""
    start = noisy_start(clean, 0.25, seed=4)
    truth = clean.ground_truth.get("gt_shapes", clean.shapes)
    assert np.array_equal(start.database.shapes, clean.shapes)
    assert np.allclose(start.database.ground_truth["gt_shapes"], truth)
    assert np.array_equal(start.initial_parameters, parameter_noise(clean, 0.25, 4))
    assert np.allclose(start.before.shapes, resample(start.database,
                                                     start.initial_parameters).shapes)
    moved = np.linalg.norm(start.before.shapes - clean.shapes, axis=-1)
    assert 0.3 < moved.mean() < 2.0           # about 0.25 × the mean edge, on the surface
    assert correspondence_errors(start.before).mean() > \
        correspondence_errors(start.database).mean()
    assert np.allclose(start.before.ground_truth["gt_shapes"], truth)
