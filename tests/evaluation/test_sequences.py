"""evaluate_registration / summarise: the per-frame oracle and the relative registered rule."""
import json

import numpy as np
import pytest

import facespace as fs
from facespace.evaluation.sequences import (
    evaluate_registration,
    evaluate_sequences,
    summarise,
)
from facespace.geometry.rigid import RigidTransform
from facespace.io.meshes import read_mesh, write_mesh
from facespace.io.sequences import read_sequence_meta, write_registration_arrays
from facespace.viz.plots import plot_sequence_evaluation


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("seqeval")
    db = fs.synthesize_population(identities=6, intensities=1, seed=0, drift_mm=0)
    seq = fs.simulate_sequence(db, 5, "surprise", frames=4, seed=2)     # an unseen person
    seq.write(d / "seq")
    meta = read_sequence_meta(d / "seq")
    truths = np.stack([read_mesh(d / "seq" / f["ground_truth"]).vertices
                       for f in meta["frames"]])
    return db, d, truths, [f["ground_truth"].split("/")[-1][:-4] for f in meta["frames"]]


def fake_registration(d, name, meshes, frames, tri, model_path=""):
    """A registration folder whose frames are ``meshes`` (F, n, 3)."""
    out = d / name
    for f, v in zip(frames, meshes):
        write_mesh(out / f"{f}.ply", v, tri)
    write_registration_arrays(out, np.zeros(0), np.zeros((len(frames), 0)),
                              [RigidTransform()] * len(frames), frames)
    (out / "registration.json").write_text(json.dumps({"model": model_path}))
    return out


def test_registered_follows_the_oracle_not_the_absolute_threshold(world):
    db, d, truths, frames = world
    tri = db.template.triangles
    full = fs.build_model(db)                          # represents the person: oracle ~ 0
    low = fs.build_model(db.subset(range(5), range(7)), identity_components=2,
                         expression_components=2)
    low.save(d / "low.npz")
    shift = np.array([0.6, 0.0, 0.0])                  # 0.6 mm everywhere
    reg = fake_registration(d, "shifted", truths + shift, frames, tri, str(d / "low.npz"))
    # with the full model the oracle is ~0: 0.6 mm is not within 1.5 × the oracle
    e_full = evaluate_registration(reg, d / "seq", model=full)
    assert e_full["oracle_vertex_error_mm"]["median"] < 1e-3
    assert np.isclose(e_full["vertex_error_mm"]["median"], 0.6)
    assert e_full["registered_absolute"] and not e_full["registered"]
    assert e_full["registered_rule"] == "oracle"
    assert len(e_full["per_frame_median_oracle_vertex_error_mm"]) == 4
    # the recorded (low-rank) model cannot come near: its oracle is the floor
    e_low = evaluate_registration(reg, d / "seq")
    orc = e_low["oracle_vertex_error_mm"]["median"]
    assert e_low["oracle_model"] == str(d / "low.npz") and orc > 0.6
    assert e_low["registered"]
    # a registration 1.3 × the oracle's per-frame projection: registered by the oracle rule
    # although above 1.5 mm, and 2 × it is not
    proj, _, _ = fs.fitting.evaluation.oracle_projections(low, truths)
    far = truths + 1.3 * (proj - truths)
    e13 = evaluate_registration(fake_registration(d, "r13", far, frames, tri, str(d / "low.npz")),
                                d / "seq", success_mm=0.5)
    assert e13["vertex_error_mm"]["median"] > 0.5 and not e13["registered_absolute"]
    assert e13["registered"]
    far2 = truths + 2.0 * (proj - truths)
    e20 = evaluate_registration(fake_registration(d, "r20", far2, frames, tri,
                                                  str(d / "low.npz")), d / "seq")
    assert not e20["registered"]
    s = summarise([e_full, e13, e20])
    assert s["registered_fraction"] == pytest.approx(1 / 3)
    assert s["registered_fraction_absolute"] == pytest.approx(1 / 3)   # e_full only
    assert s["sequences_with_oracle"] == 3 and "oracle_vertex_error_mm" in s
    # the absolute rule alone
    e_abs = evaluate_registration(reg, d / "seq", oracle=False)
    assert e_abs["registered_rule"] == "absolute" and e_abs["registered"]
    assert "oracle_vertex_error_mm" not in e_abs


def test_missing_recorded_model_is_an_error(world):
    db, d, truths, frames = world
    reg = fake_registration(d, "lost", truths, frames, db.template.triangles,
                            str(d / "nowhere.npz"))
    with pytest.raises(fs.FacespaceError, match="not found"):
        evaluate_registration(reg, d / "seq")
    with pytest.raises(fs.FacespaceError, match="oracle factor"):
        evaluate_registration(reg, d / "seq", oracle_factor=0.0)


def test_evaluate_sequences_pools_the_registrations(world, tmp_path):
    """The library call behind ``evaluate-sequences``: per-sequence reports equal to
    :func:`evaluate_registration`, pooled arrays for the pictures, clear count errors."""
    db, d, truths, frames = world
    tri = db.template.triangles
    a = fake_registration(d, "pool_a", truths + [0.4, 0.0, 0.0], frames, tri)
    b = fake_registration(d, "pool_b", truths + [0.0, 0.8, 0.0], frames, tri)
    rep = evaluate_sequences([a, b], [d / "seq", d / "seq"], model=fs.build_model(db))
    arr = rep.pop("_arrays")
    assert arr["vertex_error"].shape == (2 * len(frames), db.n_vertices)    # PLY: float32
    np.testing.assert_allclose(np.median(arr["vertex_error"][:len(frames)]), 0.4, atol=1e-4)
    np.testing.assert_allclose(np.median(arr["vertex_error"][len(frames):]), 0.8, atol=1e-4)
    assert rep["summary"]["sequences"] == 2 and "_arrays" not in rep["sequences"][0]
    one = evaluate_registration(b, d / "seq", model=fs.build_model(db))
    assert rep["sequences"][1]["vertex_error_mm"] == one["vertex_error_mm"]
    pngs = plot_sequence_evaluation(arr, tmp_path / "ev", db.template.vertices, tri, 2)
    assert len(pngs) == 3 and all((tmp_path / p).stat().st_size > 1000 for p in pngs)
    with pytest.raises(fs.FacespaceError, match="ground-truth folders"):
        evaluate_sequences([a, b], [d / "seq"])
    with pytest.raises(fs.FacespaceError, match="landmarks folder"):
        evaluate_sequences([a], [d / "seq"], landmarks=[d, d])


def test_model_comparison_tables_without_template_regions(kit):
    """Region-based reports of a template without region labels say so instead of failing."""
    import dataclasses

    from facespace.evaluation.models import NO_REGIONS, region_union
    from facespace.evaluation.models import summarise as summarise_models
    tpl = kit.template
    bare = dataclasses.replace(tpl, vertex_region=np.zeros(tpl.n_vertices, np.int64),
                               region_names=("face",))
    assert region_union(bare, ("nose", "mouth")) is None
    assert region_union(tpl, ("nose", "no-such")).sum() == tpl.region_mask("nose").sum()
    rng = np.random.default_rng(0)
    errs = [{"m": {"surface": rng.random(tpl.n_vertices), "vertex": rng.random(tpl.n_vertices),
                   "seconds": 1.0}} for _ in range(2)]
    with_regions = summarise_models(errs, tpl)["m"]
    without = summarise_models(errs, bare)["m"]
    assert isinstance(with_regions["characteristic_regions_surface_error_mm"], dict)
    assert without["characteristic_regions_surface_error_mm"] == NO_REGIONS
    assert without["surface_error_mm"] == with_regions["surface_error_mm"]
