"""Templates of any registered topology (issue #13, part 1): boundary loops and charts from the
topology, landmarks by index or snapped coordinates, template files, and databases imported in
a second topology (the kit's face subdivided: a different vertex count, the shapes transferred
exactly because midpoint subdivision is linear)."""
import json

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from facespace.cli.main import main
from facespace.data import FaceDatabase
from facespace.data.template import Template
from facespace.errors import FacespaceError, MeshFormatError
from facespace.geometry.parameterization import boundary_loops, flipped_triangle_count, rectangle_uv
from facespace.groupwise.optimize import ring
from facespace.io import write_mesh
from facespace.io.landmarks import read_landmark_indices


def _subdivide(v, t):
    return trimesh.remesh.subdivide(np.asarray(v, float), t)


@pytest.fixture(scope="module")
def remeshed(tmp_path_factory, tiny_db):
    """The tiny database in a second topology: meshes + the author's FileCollection.txt."""
    d = tmp_path_factory.mktemp("remeshed")
    tpl = tiny_db.template
    names = []
    for j in range(tiny_db.n_expressions):
        for i in range(tiny_db.n_identities):
            v, f = _subdivide(tiny_db.shapes[i, j], tpl.triangles)
            write_mesh(d / f"Id_{i + 1}_Exp{j + 1}.ply", v, f)
            names.append(f"Id_{i + 1}_Exp{j + 1}.ply")
    (d / "FileCollection.txt").write_text(f"{tiny_db.n_expressions}\n{tiny_db.n_identities}\n"
                                          + "\n".join(names) + "\n")
    # the template's landmarks as the author's index file (subdivision keeps vertex ids)
    (d / "LmksAll_Indices.txt").write_text("".join(f"{k} {i}\n"
                                                   for k, i in tpl.landmarks.items()))
    return d


def test_loops_and_chart_of_the_kit_template(kit):
    tpl = kit.template
    loops = boundary_loops(tpl.triangles)
    got = sorted(sorted(lp.tolist()) for lp in loops)
    want = sorted(sorted(lp.tolist()) for lp in tpl.boundary_loops.values())
    assert got == want
    uv = rectangle_uv(tpl.vertices, tpl.triangles, tpl.boundary_loops["outer"])
    assert flipped_triangle_count(uv, tpl.triangles) == 0
    assert np.allclose(uv.min(0), 0) and uv.max(0)[1] == pytest.approx(1.0)
    # the outer loop lies on the rectangle's sides
    b = uv[tpl.boundary_loops["outer"]]
    w = uv.max(0)[0]
    on_side = (np.isclose(b[:, 0], 0) | np.isclose(b[:, 0], w) | np.isclose(b[:, 1], 0)
               | np.isclose(b[:, 1], 1))
    assert on_side.all()


def test_template_from_a_remeshed_face_finds_loops_landmarks_and_chart(kit):
    tpl = kit.template
    v, f = _subdivide(tpl.vertices, tpl.triangles)
    assert len(v) != tpl.n_vertices
    lm = {k: tpl.vertices[i] + 0.05 for k, i in tpl.landmarks.items()}
    with pytest.warns(UserWarning, match="snapped 18 landmarks"):
        t = Template.from_mesh((v, f), lm)
    assert t.n_vertices == len(v) and t.multipie68.shape == (0,)
    # subdivision keeps the original vertices first: the same landmark vertices
    assert t.landmarks == tpl.landmarks
    assert t.rigid_landmarks == tpl.rigid_landmarks
    assert set(t.boundary_loops) == {"outer", "mouth", "left_eye", "right_eye"}
    for k in t.boundary_loops:      # each loop holds the kit's loop (plus edge midpoints)
        assert set(tpl.boundary_loops[k].tolist()) <= set(t.boundary_loops[k].tolist())
        assert len(t.boundary_loops[k]) == 2 * len(tpl.boundary_loops[k])
    assert flipped_triangle_count(t.uv, t.triangles) == 0
    assert t.region_names == ("face",)
    assert "mp68_00" not in t.landmark_names
    with pytest.raises(FacespaceError, match="unknown landmark name"):
        t.landmark_index("mp68_00")
    # no landmarks: the mouth loop by its index among the inner loops (longest first)
    u = Template.from_mesh((v, f), mouth_loop=0)
    assert set(u.boundary_loops["mouth"].tolist()) == set(t.boundary_loops["mouth"].tolist())
    assert set(u.boundary_loops) == {"outer", "mouth", "loop_1", "loop_2"}


def test_template_landmark_and_boundary_files(kit, tmp_path):
    tpl = kit.template
    (tmp_path / "idx.txt").write_text("".join(f"{k} {i}\n" for k, i in tpl.landmarks.items()))
    (tmp_path / "outer.txt").write_text(" ".join(map(str, tpl.boundary_loops["outer"])))
    np.savetxt(tmp_path / "uv.txt", tpl.uv)
    t = Template.from_mesh((tpl.vertices, tpl.triangles), tmp_path / "idx.txt",
                           tmp_path / "uv.txt", outer_boundary=tmp_path / "outer.txt")
    assert t.landmarks == tpl.landmarks
    assert np.array_equal(t.boundary_loops["outer"], tpl.boundary_loops["outer"])
    assert np.allclose(t.uv, tpl.uv)
    t.save(tmp_path / "t.npz")
    back = Template.load(tmp_path / "t.npz")
    assert back.same_topology(t) and back.landmarks == t.landmarks
    assert {k: v.tolist() for k, v in back.boundary_loops.items()} == \
        {k: v.tolist() for k, v in t.boundary_loops.items()}
    # bad inputs: one line naming the file
    for text, match in [("nose_tip x\n", "not an integer"), ("nose_tip 99999999\n", "out of range"),
                        ("nose_tip 1\nnose_tip 2\n", "twice"), ("nose_tip 1 2\n", "3 fields"),
                        ("", "no landmarks")]:
        (tmp_path / "bad.txt").write_text(text)
        with pytest.raises(MeshFormatError, match=match) as e:
            read_landmark_indices(tmp_path / "bad.txt", tpl.n_vertices)
        assert "bad.txt" in str(e.value) and "\n" not in str(e.value)
    (tmp_path / "far.lmk.txt").write_text("nose_tip 0 0 900\n")
    with pytest.raises(FacespaceError, match="from the nearest vertex"):
        Template.from_mesh((tpl.vertices, tpl.triangles), tmp_path / "far.lmk.txt")
    (tmp_path / "odd.txt").write_text("eyebrow_tip 3\n")
    with pytest.raises(FacespaceError, match="unknown landmark"):
        Template.from_mesh((tpl.vertices, tpl.triangles), tmp_path / "odd.txt")
    (tmp_path / "loop.txt").write_text("1 2 x")
    with pytest.raises(FacespaceError, match="loop.txt"):
        Template.from_mesh((tpl.vertices, tpl.triangles), outer_boundary=tmp_path / "loop.txt")
    flipped = tpl.uv.copy()
    flipped[tpl.triangles[0]] = flipped[tpl.triangles[0]][[1, 0, 2]]
    with pytest.raises(FacespaceError, match="fold"):
        Template.from_mesh((tpl.vertices, tpl.triangles), uv=flipped)
    closed = trimesh.creation.icosphere(2, radius=80.0)
    with pytest.raises(FacespaceError, match="no boundary"):
        Template.from_mesh((closed.vertices, closed.faces))


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300))
def test_landmark_index_reader_never_crashes(tmp_path, data):
    p = tmp_path / "fuzz.txt"
    p.write_bytes(data)
    try:
        out = read_landmark_indices(p, 500)
    except MeshFormatError as e:
        assert "fuzz.txt" in str(e) and "\n" not in str(e)
    else:
        assert out and all(0 <= i < 500 for i in out.values())


def test_db_import_in_a_second_topology(remeshed, tiny_db, tmp_path, capsys):
    fc = remeshed / "FileCollection.txt"
    assert main(["db", "import", str(fc), "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "Id_1_Exp1.ply" in err and "--template first" in err
    assert main(["db", "import", str(fc), "--template", "first", "--out",
                 str(tmp_path / "r.npz")]) == 0
    db = FaceDatabase.load(tmp_path / "r.npz")
    assert db.shapes.shape[:2] == tiny_db.shapes.shape[:2]
    assert db.n_vertices == len(_subdivide(tiny_db.shapes[0, 0], tiny_db.template.triangles)[0])
    v, _ = _subdivide(tiny_db.shapes[2, 1], tiny_db.template.triangles)
    assert np.abs(db.shapes[2, 1] - v).max() < 1e-4
    assert set(db.template.boundary_loops) >= {"outer"}
    # the template as a file, and a model of the second topology
    assert main(["template", "make", str(remeshed / "Id_1_Exp1.ply"), "--mouth-loop", "0",
                 "--out", str(tmp_path / "t.npz")]) == 0
    assert main(["db", "import", str(fc), "--template", str(tmp_path / "t.npz"), "--out",
                 str(tmp_path / "r2.npz")]) == 0
    assert "mouth" in FaceDatabase.load(tmp_path / "r2.npz").template.boundary_loops
    assert main(["model", "build", str(tmp_path / "r.npz"), "--identity-components", "3",
                 "--expression-components", "3", "--out", str(tmp_path / "m.npz")]) == 0
    assert main(["model", "evaluate", str(tmp_path / "m.npz"), str(tmp_path / "r.npz"),
                 "--json", str(tmp_path / "q.json"), "--specificity-samples", "50",
                 "--curve-samples", "5"]) == 0
    t = Template.load(tmp_path / "m.npz")
    assert t.n_vertices == db.n_vertices


def test_fit_in_a_second_topology_ignores_landmarks_the_template_lacks(remeshed, kit, tmp_path,
                                                                        capsys):
    """A model of the remeshed topology (template with 17 of the 18 landmarks) fits one of its
    own training shapes, moved, to within a millimetre; the landmark the template lacks is
    dropped with one warning."""
    fc = remeshed / "FileCollection.txt"
    tpl = kit.template
    lm = {k: i for k, i in tpl.landmarks.items() if k != "chin"}   # same vertex ids: subdivided
    v, f = _subdivide(tpl.vertices, tpl.triangles)
    Template.from_mesh((v, f), lm).save(tmp_path / "t.npz")
    assert main(["db", "import", str(fc), "--template", str(tmp_path / "t.npz"), "--out",
                 str(tmp_path / "db.npz")]) == 0
    assert main(["model", "build", str(tmp_path / "db.npz"), "--identity-components", "3",
                 "--expression-components", "3", "--out", str(tmp_path / "m.npz")]) == 0
    db = FaceDatabase.load(tmp_path / "db.npz")
    s = db.shapes[1, 2].astype(float) + [5.0, 2.0, 0.0]
    write_mesh(tmp_path / "s.ply", s, db.template.triangles)
    (tmp_path / "s.lmk.txt").write_text("".join(f"{k} {s[i][0]} {s[i][1]} {s[i][2]}\n"
                                                for k, i in tpl.landmarks.items()))
    capsys.readouterr()
    assert main(["fit", str(tmp_path / "m.npz"), str(tmp_path / "s.ply"), "--landmarks",
                 str(tmp_path / "s.lmk.txt"), "--out", str(tmp_path / "fit.ply")]) == 0
    err = capsys.readouterr().err
    assert err.count("no landmark(s) chin") == 1
    from facespace.io import read_mesh
    fit = read_mesh(tmp_path / "fit.ply").vertices
    assert np.median(np.linalg.norm(fit - s, axis=1)) < 1.5
    # a multilinear wavelet model on the computed chart of that topology fits it too
    assert main(["model", "build", str(tmp_path / "db.npz"), "--kind", "wavelet-multilinear",
                 "--identity-components", "2", "--expression-components", "2", "--out",
                 str(tmp_path / "w.npz")]) == 0
    assert main(["fit", str(tmp_path / "w.npz"), str(tmp_path / "s.ply"), "--landmarks",
                 str(tmp_path / "s.lmk.txt"), "--out", str(tmp_path / "wfit.ply")]) == 0
    wfit = read_mesh(tmp_path / "wfit.ply").vertices
    assert np.median(np.linalg.norm(wfit - s, axis=1)) < 1.5
    # the landmark MRF trains on the template's 17 landmarks (the one it lacks is named)
    capsys.readouterr()
    assert main(["landmarks", "train", str(tmp_path / "db.npz"), "--out",
                 str(tmp_path / "lmk.npz")]) == 0
    assert "no landmark(s) chin" in capsys.readouterr().err
    from facespace.landmarks.model import LandmarkModel
    assert LandmarkModel.load(tmp_path / "lmk.npz").n_landmarks == 17


def _write_collection(db, d):
    names = []
    for j in range(db.n_expressions):
        for i in range(db.n_identities):
            names.append(f"Id_{i + 1}_Exp{j + 1}.ply")
            write_mesh(d / names[-1], db.shapes[i, j], db.template.triangles)
    (d / "FileCollection.txt").write_text(f"{db.n_expressions}\n{db.n_identities}\n"
                                          + "\n".join(names) + "\n")
    (d / "LmksAll_Indices.txt").write_text("".join(f"{k} {i}\n"
                                                   for k, i in db.template.landmarks.items()))
    return d


@pytest.fixture(scope="module")
def decimated(tmp_path_factory, tiny_db):
    """The tiny database on a decimated copy of the kit's face (libigl edge collapses: new
    vertex positions, not a superset of the old ones), carried over barycentrically."""
    from facespace.data.remesh import remesh_database
    return _write_collection(remesh_database(tiny_db, "decimate"),
                             tmp_path_factory.mktemp("decimated"))


def test_remeshed_databases_keep_the_surface_and_the_correspondence(tiny_db):
    from facespace.data.remesh import remesh_database
    from facespace.geometry.proximity import MeshProximity
    sub = remesh_database(tiny_db, "subdivide")
    v, _ = _subdivide(tiny_db.shapes[3, 1], tiny_db.template.triangles)
    assert np.abs(sub.shapes[3, 1] - v).max() < 1e-4
    dec = remesh_database(tiny_db, "decimate", faces=6000)
    assert len(dec.template.triangles) == 6000 and dec.n_vertices < tiny_db.n_vertices
    # every carried shape lies on its original surface, at the same surface point as the
    # template's new vertex does on the template: correspondence preserved
    for i, j in ((0, 0), (4, 3)):
        d = MeshProximity(tiny_db.shapes[i, j].astype(float), tiny_db.template.triangles
                          ).query(dec.shapes[i, j].astype(float))[0]
        assert np.percentile(d, 99) < 0.05
    lm = dec.template.landmarks
    assert set(lm) == set(tiny_db.template.landmarks)
    far = np.linalg.norm(dec.template.vertices[list(lm.values())]
                         - tiny_db.template.vertices[list(tiny_db.template.landmarks.values())],
                         axis=1)
    assert far.max() < 4.0
    with pytest.raises(FacespaceError, match="faces"):
        remesh_database(tiny_db, "decimate", faces=10 ** 7)


@pytest.mark.parametrize("topology", ["remeshed", "decimated"])
def test_scans_sequences_and_registrations_in_a_second_topology(topology, request, tiny_db):
    """Every step of the pipeline on the remeshed topology, measured against the database shapes
    it scanned: ``--template first`` picks up the author's landmark index file next to the
    listing; the scanner sees the foreign face alone; a model fits the scan and NICP registers
    it; a sequence blends the subject's first and apex shapes and registers."""
    import facespace as fs
    folder = request.getfixturevalue(topology)
    db = fs.import_database(folder / "FileCollection.txt", template="first")
    assert db.n_vertices != tiny_db.n_vertices
    assert set(db.template.landmarks) == set(tiny_db.template.landmarks)
    i, j = 1, 2
    s = fs.simulate_scan(db, identity=i, expression=db.expression_labels[j], seed=2)
    assert s.info["scene"] == "face" and len(s.mesh.vertices) > 10000
    truth = db.shapes[i, j].astype(float)
    assert np.abs(s.pose.inverse().apply(s.ground_truth) - truth).max() < 1e-3
    assert set(db.template.boundary_loops) >= {"outer", "mouth"}
    assert len(s.landmarks) >= 15
    m = fs.build_model(db, identity_components=6, expression_components=4)   # full rank
    fit = fs.fit(m, s.mesh, s.landmarks)
    err = np.linalg.norm(fit.vertices - s.ground_truth, axis=1)
    assert np.median(err) < 1.0
    # NICP from the database's mean face (the template itself is one person's face)
    reg = fs.register(db, s.mesh, s.landmarks, stiffness=(50.0, 10.0, 3.0))
    dist = np.linalg.norm(reg.vertices - s.ground_truth, axis=1)
    assert np.median(dist) < 3.0 and reg.distance_mm["median"] < 1.0
    seq = fs.simulate_sequence(db, identity=0, expression=db.expression_names[3], frames=5,
                               seed=1)
    assert seq.timing["blend"] == "neutral-apex" and seq.expression_weights.shape == (5, 1)
    assert seq.intensity[0] < 0.05 and seq.intensity.max() > 0.5
    first, apex = db.shapes[0, 0].astype(float), db.shapes[0, 3].astype(float)
    f = seq.frames[seq.apex_frame]
    want = first + seq.intensity[seq.apex_frame] * (apex - first)
    assert np.abs(f.pose.inverse().apply(f.ground_truth) - want).max() < 1e-3
    r = fs.register_sequence(m, seq)
    errs = [np.median(np.linalg.norm(v - f.ground_truth, axis=1))
            for v, f in zip(r.registration.vertices, seq.frames)]
    assert np.median(errs) < 1.5


def test_optimize_correspondence_in_a_second_topology(remeshed, tmp_path):
    """Issue #14's command on a database in another topology, with the chart and boundary
    loops its template computed (``--template first``; the mouth loop from the landmarks): the
    energy falls, the mouth 1-ring stays, and the result keeps that topology."""
    fc = remeshed / "FileCollection.txt"
    assert main(["db", "import", str(fc), "--template", "first", "--out",
                 str(tmp_path / "r.npz")]) == 0
    db = FaceDatabase.load(tmp_path / "r.npz")
    assert {"outer", "mouth"} <= set(db.template.boundary_loops)
    db.subset(range(3), range(3)).save(tmp_path / "small.npz")
    assert main(["optimize-correspondence", str(tmp_path / "small.npz"), "--iterations", "1",
                 "--runs-per-shape", "1", "--evaluations-per-run", "4",
                 "--specificity-samples", "50", "--out",
                 str(tmp_path / "opt.npz"), "--json", str(tmp_path / "opt.json")]) == 0
    rep = json.loads((tmp_path / "opt.json").read_text())
    e = [it["energy"] for it in rep["iterations"]]
    assert e[-1] < e[0]
    opt = FaceDatabase.load(tmp_path / "opt.npz")
    assert opt.n_vertices == db.n_vertices and opt.shapes.shape[:2] == (3, 3)
    assert np.array_equal(opt.template.triangles, db.template.triangles)
    mouth = ring(db.template.triangles, db.n_vertices, db.template.boundary_loops["mouth"])
    small = FaceDatabase.load(tmp_path / "small.npz")
    assert np.abs(opt.shapes[:, :, mouth] - small.shapes[:, :, mouth]).max() < 0.02
    assert np.abs(opt.shapes - small.shapes).max() > 1e-3
