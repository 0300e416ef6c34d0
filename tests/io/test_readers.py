import numpy as np
import pytest

from facespace.data import FaceDatabase, export_database, import_database
from facespace.errors import FacespaceError, MeshFormatError
from facespace.io import read_landmarks, read_mesh, write_landmarks, write_mesh


@pytest.fixture
def mesh(rng):
    v = rng.standard_normal((50, 3)) * 40
    t = rng.integers(0, 50, (80, 3))
    return v, t


@pytest.mark.parametrize("suffix", [".off", ".obj", ".ply"])
def test_mesh_round_trip_keeps_vertex_order(tmp_path, mesh, suffix):
    v, t = mesh
    v = np.vstack([v, [[1e3, 2e3, 3e3]]])     # an unreferenced vertex must survive too
    p = write_mesh(tmp_path / f"m{suffix}", v, t)
    m = read_mesh(p)
    assert np.allclose(m.vertices, v, atol=1e-6)
    assert np.array_equal(m.triangles, t)


@pytest.mark.parametrize("suffix", [".off", ".ply"])
def test_point_cloud_round_trip(tmp_path, mesh, suffix):
    v, _ = mesh
    m = read_mesh(write_mesh(tmp_path / f"pc{suffix}", v))
    assert m.is_point_cloud and np.allclose(m.vertices, v, atol=1e-6)


def test_legacy_off_variants(tmp_path):
    p = tmp_path / "legacy.off"
    p.write_text("OFF\n# a comment\n4 2 0\n0 0 0,\n1 0 0,\n0 1 0,  # trailing comma\n"
                 "1 1 0,\n3 0 1 2\n3 1 3 2\n")
    m = read_mesh(p)
    assert m.vertices.shape == (4, 3) and m.triangles.tolist() == [[0, 1, 2], [1, 3, 2]]
    c = tmp_path / "c.off"
    c.write_text("COFF 3 1 0\n0 0 0 255 0 0 255\n1 0 0 0 255 0 255\n0 1 0 0 0 255 255\n"
                 "3 0 1 2\n")
    m = read_mesh(c)
    assert m.colors.shape == (3, 4) and m.vertices[1, 0] == 1
    q = tmp_path / "quad.off"
    q.write_text("OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert read_mesh(q).triangles.tolist() == [[0, 1, 2], [0, 2, 3]]


@pytest.mark.parametrize("text,match", [
    ("OFF\n3 1 0\n0 0 0\n1 0 0\n", "truncated"),
    ("OFF\n3 1 0\n0 0 0\n1 nan 0\n0 1 0\n3 0 1 2\n", "NaN"),
    ("OFF\n3 1 0\n0 0 0\n1 inf 0\n0 1 0\n3 0 1 2\n", "NaN or infinite"),
    ("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "out of range"),
    ("", "empty"),
    ("OFF\n0 0 0\n", "no vertices"),
    ("PLY nonsense\n", "not an OFF"),
    ("OFF\n3 1 0\n0 0 0\n1 a 0\n0 1 0\n3 0 1 2\n", "malformed vertex"),
])
def test_malformed_off(tmp_path, text, match):
    p = tmp_path / "bad.off"
    p.write_text(text)
    with pytest.raises(MeshFormatError, match=match) as e:
        read_mesh(p)
    assert "bad.off" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("suffix,content", [(".ply", b""), (".obj", b""),
                                            (".ply", b"ply\nformat ascii 1.0\nelement vertex 5\n"
                                                     b"property float x\nend_header\n1\n")])
def test_malformed_ply_obj(tmp_path, suffix, content):
    p = tmp_path / f"bad{suffix}"
    p.write_bytes(content)
    with pytest.raises(MeshFormatError, match="bad"):
        read_mesh(p)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(MeshFormatError, match="no such file"):
        read_mesh(tmp_path / "nothing.off")
    (tmp_path / "x.stl").write_text("solid")
    with pytest.raises(MeshFormatError, match="unknown mesh format"):
        read_mesh(tmp_path / "x.stl")


def test_landmark_formats(tmp_path, kit, rng):
    names = kit.template.landmark_names
    named = {"nose_tip": np.array([0.0, 4.1, 130.7]), "left_eye_outer": np.array([44.6, 34, 86])}
    p = write_landmarks(tmp_path / "a.lmk.txt", named)
    back = read_landmarks(p, names)
    assert list(back) == list(named) and np.allclose(back["nose_tip"], named["nose_tip"])
    # 68-line Multi-PIE file
    pts = rng.standard_normal((68, 3))
    mp = tmp_path / "mp.txt"
    np.savetxt(mp, pts)
    back = read_landmarks(mp, names)
    assert len(back) == 68 and np.allclose(back["mp68_30"], pts[30])
    # the author's .tlmk, with one landmark missing (occluded)
    t = tmp_path / "scan.tlmk"
    write_landmarks(t, {k: rng.standard_normal(3) for k in ["nose_tip", "chin",
                                                            "right_eye_outer"]})
    back = read_landmarks(t, names)
    assert set(back) == {"nose_tip", "chin", "right_eye_outer"}
    text = t.read_text().splitlines()
    assert text[1] == "3 landmarks:" and "Outer right eye corner" in text
    # 13 x 3 values in the author's order
    a = tmp_path / "all.txt"
    np.savetxt(a, rng.standard_normal(39))
    back = read_landmarks(a, names)
    assert list(back)[0] == "left_eye_outer" and list(back)[12] == "chin"


@pytest.mark.parametrize("text,match", [("third_eye 1 2 3\n", "unknown landmark"),
                                        ("nose_tip 1 2\n", "expected 'name x y z'"),
                                        ("nose_tip 1 nan 3\n", "NaN"),
                                        ("", "empty"),
                                        ("1 2 3\n4 5 6\n", "6 numbers")])
def test_malformed_landmarks(tmp_path, kit, text, match):
    p = tmp_path / "bad.lmk.txt"
    p.write_text(text)
    with pytest.raises(MeshFormatError, match=match) as e:
        read_landmarks(p, kit.template.landmark_names)
    assert "bad.lmk.txt" in str(e.value)


def test_database_file_round_trip(tmp_path, tiny_db):
    p = tiny_db.save(tmp_path / "db.npz")
    db = FaceDatabase.load(p)
    assert np.array_equal(db.shapes, tiny_db.shapes)
    assert db.expression_labels == tiny_db.expression_labels
    assert db.identity_ids == tiny_db.identity_ids
    assert set(db.ground_truth) == set(tiny_db.ground_truth)
    assert np.array_equal(db.ground_truth["landmarks"], tiny_db.ground_truth["landmarks"])
    with np.load(p, allow_pickle=False) as z:
        assert "shapes" in z.files
    p.with_name("wrong.npz").write_bytes(b"PK\x03\x04 broken")
    with pytest.raises(FacespaceError, match="wrong.npz"):
        FaceDatabase.load(p.with_name("wrong.npz"))


@pytest.mark.parametrize("fmt", ["off", "obj", "ply"])
def test_database_export_import_round_trip(tmp_path, tiny_db, fmt):
    manifest = export_database(tiny_db, tmp_path / "meshes", fmt)
    rows = manifest.read_text().splitlines()
    assert rows[0] == "identity,expression,intensity,path" and len(rows) == 1 + 24
    db = import_database(tmp_path / "meshes")
    assert db.expression_labels == tiny_db.expression_labels
    assert db.identity_ids == tiny_db.identity_ids
    assert np.abs(db.shapes - tiny_db.shapes).max() < 1e-4       # vertex order preserved
    # the author's FileCollection.txt (identity fastest) is written and readable too
    (tmp_path / "meshes" / "manifest.csv").unlink()
    db2 = import_database(tmp_path / "meshes" / "FileCollection.txt")
    assert db2.shapes.shape == tiny_db.shapes.shape
    assert np.abs(db2.shapes[2, 1] - tiny_db.shapes[2, 1]).max() < 1e-4


def test_import_marks_missing_and_rejects_wrong_vertex_count(tmp_path, tiny_db):
    export_database(tiny_db, tmp_path / "m")
    (tmp_path / "m" / "Id_2_Exp3.off").unlink()
    (tmp_path / "m" / "manifest.csv").unlink()
    db = import_database(tmp_path / "m")
    assert db.present.sum() == 23 and not db.present[1, 2]
    write_mesh(tmp_path / "m" / "Id_1_Exp1.off", np.zeros((10, 3)))
    with pytest.raises(FacespaceError, match="wrong vertex count") as e:
        import_database(tmp_path / "m")
    assert "Id_1_Exp1.off" in str(e.value)


def test_import_detects_metres(tmp_path, tiny_db):
    from facespace.data.database import FaceDatabase
    with pytest.raises(FacespaceError, match="metres"):
        FaceDatabase(tiny_db.shapes / 1000, tiny_db.present, tiny_db.identity_ids,
                     tiny_db.expression_names, tiny_db.expression_intensities, tiny_db.template)
    export_database(tiny_db.subset([0], [0]), tmp_path / "m")
    f = next((tmp_path / "m").glob("Id_1_Exp1.*"))
    m = read_mesh(f)
    f.unlink()
    write_mesh(tmp_path / "m" / "Id_1_Exp1.off", m.vertices / 1000, m.triangles)
    with pytest.raises(FacespaceError, match="metres") as e:
        import_database(tmp_path / "m")
    assert "Id_1_Exp1.off" in str(e.value)
