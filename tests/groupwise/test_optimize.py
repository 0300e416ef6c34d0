"""Groupwise correspondence optimisation (thesis ch. 6): the schedule lowers the energy within
the constraints, a killed run resumes to the same result, PCA-MDL, the command's report; and
the surface maps (mesh, exact TPS, grid) with their Jacobians."""
import json

import numpy as np
import pytest

from facespace.cli.main import main
from facespace.data import FaceDatabase
from facespace.errors import FacespaceError
from facespace.geometry.proximity import MeshProximity
from facespace.groupwise import CorrespondenceOptions, optimize_correspondence
from facespace.groupwise.optimize import mm_per_uv, ring
from facespace.groupwise.parametrization import GridMapping, MeshMapping, TpsMapping
from facespace.groupwise.report import correspondence_errors
from facespace.reports import write_correspondence_optimization
from facespace.synth import synthesize_population

FAST = dict(runs_per_shape=2, evaluations_per_run=5)


@pytest.fixture(scope="module")
def drifted():
    """4 identities × 3 expressions registered with 1 mm of tangential drift (true
    correspondence stored)."""
    return synthesize_population(4, 1, seed=2, drift_mm=1.0).subset(range(4), [0, 3, 6])


def test_the_schedule_lowers_the_energy_within_the_constraints(drifted):
    r = optimize_correspondence(drifted, iterations=2, **FAST)
    e = [it["energy"] for it in r.iterations]
    assert len(e) == 3 and e[2] < e[1] < e[0]
    tpl = drifted.template
    uv = np.asarray(tpl.uv, float)
    p = r.parameters.reshape(-1, tpl.n_vertices, 2)
    mouth = ring(tpl.triangles, tpl.n_vertices, tpl.boundary_loops["mouth"])
    assert np.array_equal(p[:, mouth], np.broadcast_to(uv[mouth], p[:, mouth].shape))
    outer = ring(tpl.triangles, tpl.n_vertices, tpl.boundary_loops["outer"])
    slack = 20.0 / mm_per_uv(tpl)
    assert np.abs(p[:, outer] - uv[outer]).max() <= slack + 1e-12
    moved = np.linalg.norm(p - uv, axis=2)
    assert moved.max() > 0
    # every optimised vertex whose parameter lies in the chart is on its registered surface
    # (the mesh mapping), in its frame; the few beyond the outer boundary or in a hole are
    # extrapolated by the nearest triangle's plane, close to the surface
    chart = MeshMapping(uv, tpl.triangles, np.zeros((1, tpl.n_vertices, 3)))
    for q in (0, 7):
        i, j = divmod(q, drifted.n_expressions)
        d = MeshProximity(drifted.shapes[i, j].astype(float), tpl.triangles, k=32).query(
            r.database.shapes[i, j].astype(float))[0]
        lam = chart.locate(r.parameters[i, j])[1]
        inside = (lam >= -1e-9).all(1) & (lam.sum(1) <= 1 + 1e-9)
        assert d[inside].max() < 1e-3 and (~inside).mean() < 0.03
        assert d[~inside].max() < 2.0
    assert r.database.ground_truth["gt_shapes"] is drifted.ground_truth["gt_shapes"]


def test_a_killed_run_resumes_to_the_same_result(drifted, tmp_path):
    whole = optimize_correspondence(drifted, iterations=2, **FAST)

    class Killed(Exception):
        pass

    def kill_after(it, its, shape, shapes, e, calls=[0]):
        calls[0] += 1
        if calls[0] == 17:                  # mid second iteration
            raise Killed

    with pytest.raises(Killed):
        optimize_correspondence(drifted, iterations=2, checkpoint=tmp_path, progress=kill_after,
                                **FAST)
    resumed = optimize_correspondence(drifted, iterations=2, checkpoint=tmp_path, resume=True,
                                      **FAST)
    assert np.array_equal(resumed.parameters, whole.parameters)
    assert np.array_equal(resumed.database.shapes, whole.database.shapes)
    assert [it["energy"] for it in resumed.iterations] == [it["energy"] for it in
                                                            whole.iterations]
    with pytest.raises(FacespaceError, match="other options"):
        optimize_correspondence(drifted, iterations=3, checkpoint=tmp_path, resume=True, **FAST)


def test_parallel_shapes_resume_and_match_the_serial_quality(drifted, tmp_path):
    serial = optimize_correspondence(drifted, iterations=2, **FAST)
    whole = optimize_correspondence(drifted, iterations=2, parallel_shapes=2, **FAST)

    class Killed(Exception):
        pass

    def kill_after(it, its, shape, shapes, e, calls=[0]):
        calls[0] += 1
        if calls[0] == 9:                   # mid second iteration (6 groups of 2 per iteration)
            raise Killed

    with pytest.raises(Killed):
        optimize_correspondence(drifted, iterations=2, checkpoint=tmp_path, progress=kill_after,
                                parallel_shapes=2, **FAST)
    resumed = optimize_correspondence(drifted, iterations=2, checkpoint=tmp_path, resume=True,
                                      parallel_shapes=2, **FAST)
    assert np.array_equal(resumed.parameters, whole.parameters)
    e = [it["energy"] for it in whole.iterations]
    assert e[2] < e[1] < e[0]
    # against the same snapshot instead of strictly one after another: the same energy and
    # correspondence error (on this small world) to a small fraction of what the run gains
    gain = serial.iterations[0]["energy"] - serial.iterations[-1]["energy"]
    assert abs(e[-1] - serial.iterations[-1]["energy"]) < 0.2 * gain
    err = [correspondence_errors(r.database).mean() for r in (serial, whole)]
    assert abs(err[1] - err[0]) < 0.01 * err[0]
    with pytest.raises(FacespaceError, match="parallel shapes"):
        optimize_correspondence(drifted, iterations=1, parallel_shapes=0)


def test_pca_mdl_and_bad_input(drifted):
    r = optimize_correspondence(drifted, iterations=1, method="pca", **FAST)
    assert r.iterations[1]["compactness_energy"] < r.iterations[0]["compactness_energy"]
    with pytest.raises(FacespaceError, match="method"):
        CorrespondenceOptions(method="svd")
    holes = drifted.subset(range(4), range(3))
    present = holes.present.copy()
    present[1, 2] = False
    from facespace.data import FaceDatabase
    bad = FaceDatabase(holes.shapes, present, holes.identity_ids, holes.expression_names,
                       holes.expression_intensities, holes.template)
    with pytest.raises(FacespaceError, match="complete"):
        optimize_correspondence(bad, iterations=1)


def test_command_report_and_pictures(drifted, tmp_path):
    drifted.save(tmp_path / "db.npz")
    assert main(["optimize-correspondence", str(tmp_path / "db.npz"), "--iterations", "1",
                 "--runs-per-shape", "1", "--evaluations-per-run", "4",
                 "--out", str(tmp_path / "opt.npz"), "--json", str(tmp_path / "r.json"),
                 "--plots", str(tmp_path / "p"), "--specificity-samples", "50",
                 "--identity-components", "3", "--expression-components", "2"]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert [it["iteration"] for it in rep["iterations"]] == [0, 1]
    for key in ("energy", "compactness_energy", "regularization_energy", "seconds"):
        assert key in rep["iterations"][1]
    assert set(rep["quality"]) == {"before", "after"}
    assert "compactness" in rep["quality"]["after"]["identity"]
    assert rep["mesh_regularity"]["before"]["flipped_triangles"] == 0
    c = rep["correspondence_error_mm"]
    assert 0.3 < c["before"]["median"] < 2.0 and set(c["after"]) == {"median", "mean", "p90"}
    assert len(rep["plots"]) == 4 and all((tmp_path / "p").joinpath(p.split("/")[-1]).exists()
                                          for p in rep["plots"])


def _plane(n=9):
    """A small curved patch: uv grid, triangles, heights."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    uv = np.c_[u.ravel(), v.ravel()]
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[:-1, 1:].ravel(), \
        idx[1:, 1:].ravel()
    tri = np.r_[np.c_[a, b, d], np.c_[a, d, c]]
    xyz = np.c_[uv * 50, 10 * np.sin(3 * uv[:, 0]) * np.cos(2 * uv[:, 1])]
    return uv, tri, xyz[None]


def _fd_jacobian(mapping, alpha, h=1e-6):
    jac = np.zeros((len(alpha), 3, 2))
    for d in range(2):
        e = np.zeros(2)
        e[d] = h
        jac[:, :, d] = (mapping.points(0, alpha + e) - mapping.points(0, alpha - e)) / (2 * h)
    return jac


def test_surface_maps_and_their_jacobians(rng):
    uv, tri, xyz = _plane()
    alpha = uv + rng.uniform(-0.03, 0.03, uv.shape)
    alpha = np.clip(alpha, 0.01, 0.99)
    tps = TpsMapping(uv, xyz)
    assert np.abs(tps.points(0, uv) - xyz[0]).max() < 1e-8       # interpolates every vertex
    x, j = tps.points_and_jacobian(0, alpha)
    assert np.abs(j - _fd_jacobian(tps, alpha)).max() < 1e-5
    mesh = MeshMapping(uv, tri, xyz)
    assert np.abs(mesh.points(0, uv) - xyz[0]).max() < 1e-12
    # inside triangles (away from edges) the finite differences see the same affine map
    t, lam = mesh.locate(alpha)
    inside = (lam.min(1) > 1e-3) & (lam.sum(1) < 1 - 1e-3)
    jm = mesh.jacobian(0, alpha)
    assert np.abs(jm[inside] - _fd_jacobian(mesh, alpha)[inside]).max() < 1e-5
    grid = GridMapping(uv, xyz, (np.zeros(2), np.ones(2)), resolution=200, tps=tps)
    gx, gj = grid.points_and_jacobian(0, alpha)
    assert np.abs(gx - x).max() < 1e-3 and np.abs(gj - j).max() < 0.5


def test_command_thesis_preset_and_parameter_noise(drifted, tmp_path):
    """``--preset thesis`` gives the thesis's energy and variables (an explicit flag still
    wins); ``--parameter-noise`` runs §6.2.3 and scores against the database as given."""
    assert CorrespondenceOptions.thesis().mapping == "tps"
    drifted.save(tmp_path / "db.npz")
    assert main(["optimize-correspondence", str(tmp_path / "db.npz"), "--iterations", "1",
                 "--preset", "thesis", "--mapping", "mesh", "--runs-per-shape", "1",
                 "--evaluations-per-run", "4", "--out", str(tmp_path / "t.npz"),
                 "--json", str(tmp_path / "t.json"), "--specificity-samples", "50"]) == 0
    opts = json.loads((tmp_path / "t.json").read_text())["options"]
    assert (opts["mapping"], opts["regularizer"], opts["regularization_weight"],
            opts["scaled_parameters"], opts["lazy_bounds"]) == ("mesh", "bilaplacian", 0.5,
                                                                False, False)
    assert main(["optimize-correspondence", str(tmp_path / "db.npz"), "--iterations", "1",
                 "--parameter-noise", "0.75", "--noise-seed", "2", "--runs-per-shape", "2",
                 "--evaluations-per-run", "20", "--out", str(tmp_path / "n.npz"),
                 "--json", str(tmp_path / "n.json"), "--specificity-samples", "50"]) == 0
    rep = json.loads((tmp_path / "n.json").read_text())
    assert rep["options"]["regularizer"] == "mean-value" and rep["options"]["scaled_parameters"]
    assert rep["options"]["lazy_bounds"]
    assert rep["parameter_noise"] == {"factor": 0.75, "scale": "3d", "seed": 2}
    c = rep["correspondence_error_mm"]             # the drifted database's own truth
    assert c["after"]["mean"] < 0.9 * c["before"]["mean"]
    assert c["before"]["median"] > 1.0             # drift and noise together


def test_options_from_a_preset():
    """Named presets with single fields on top, as the command builds them; bad names are
    errors naming the known ones."""
    assert CorrespondenceOptions.from_preset() == CorrespondenceOptions()
    assert CorrespondenceOptions.from_preset("facespace", iterations=2) == \
        CorrespondenceOptions(iterations=2)
    t = CorrespondenceOptions.from_preset("thesis", mapping="mesh")
    assert (t.mapping, t.regularizer, t.regularization_weight, t.scaled_parameters,
            t.lazy_bounds) == ("mesh", "bilaplacian", 0.5, False, False)
    assert CorrespondenceOptions().regularization_weight == 8.0   # chosen on validation
    with pytest.raises(FacespaceError, match="unknown preset 'fast'.*thesis"):
        CorrespondenceOptions.from_preset("fast")
    with pytest.raises(FacespaceError, match="unknown option 'weight'.*regularization_weight"):
        CorrespondenceOptions.from_preset("thesis", weight=1.0)


@pytest.mark.parametrize("lazy", [True, False])
def test_a_tight_box_holds_with_and_without_lazy_bounds(drifted, lazy):
    """With 0.05 mm of outer slack the unconstrained run leaves the box: the lazy solver must
    then redo the run within it (some outer vertex ends on its bound, none beyond)."""
    r = optimize_correspondence(drifted, iterations=1, outer_boundary_mm=0.05,
                                lazy_bounds=lazy, **FAST)
    tpl = drifted.template
    uv = np.asarray(tpl.uv, float)
    p = r.parameters.reshape(-1, tpl.n_vertices, 2)
    outer = ring(tpl.triangles, tpl.n_vertices, tpl.boundary_loops["outer"])
    moved = np.abs(p[:, outer] - uv[outer])
    slack = 0.05 / mm_per_uv(tpl)
    assert moved.max() <= slack * (1 + 1e-9)
    assert (moved >= slack * (1 - 1e-6)).sum() > 10
    assert r.iterations[1]["energy"] < r.iterations[0]["energy"]


def test_the_command_is_one_library_call(drifted, tmp_path):
    """``fs.reports.write_correspondence_optimization`` writes what the command writes: the
    optimised database (no report without ``json_path``/``plots``), and with ``parameter_noise``
    a report scored against the database as given."""
    opts = CorrespondenceOptions(iterations=1, **FAST)
    res, rep = write_correspondence_optimization(drifted, tmp_path / "o.npz", opts)
    assert rep is None
    assert np.array_equal(FaceDatabase.load(tmp_path / "o.npz").shapes, res.database.shapes)
    res, rep = write_correspondence_optimization(
        drifted, tmp_path / "n.npz", opts, json_path=tmp_path / "n.json", parameter_noise=0.75,
        specificity_samples=50)
    assert rep["parameter_noise"]["factor"] == 0.75 and "database" not in rep
    assert json.loads((tmp_path / "n.json").read_text())["out"] == str(tmp_path / "n.npz")
    c = rep["correspondence_error_mm"]
    # scored against the database as given: f = 0.75 of a ~2.5 mm edge is injected (§6.2.3)
    assert 1.0 < c["before"]["mean"] and c["after"]["mean"] < c["before"]["mean"]
