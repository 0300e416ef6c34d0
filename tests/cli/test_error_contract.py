"""The CLI's one error path (issue #12): unwritable outputs, a full disk, out of memory and bugs
are one line with the right exit status; the outputs of one command are written together or
not at all; names read from files never leave the output folder."""
import errno
import json

import numpy as np
import pytest

from facespace.cli import db as cli_db
from facespace.cli.main import main
from facespace.errors import FacespaceError, about
from facespace.io import atomic
from facespace.io.atomic import output_group, write_text


@pytest.fixture(scope="module")
def acc(tmp_path_factory, small_db):
    d = tmp_path_factory.mktemp("contract")
    small_db.save(d / "db.npz")
    assert main(["model", "build", str(d / "db.npz"), "--identity-components", "3",
                 "--expression-components", "3", "--out", str(d / "mm.npz")]) == 0
    assert main(["synth", "scan", "--database", str(d / "db.npz"), "--identity", "2",
                 "--expression", "happiness", "--intensity", "1", "--seed", "3", "--out",
                 str(d / "scan.ply"), "--landmarks-out", str(d / "scan.lmk.txt")]) == 0
    return d


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("facespace: warning:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _fit_args(d, out, js):
    return ["fit", str(d / "mm.npz"), str(d / "scan.ply"), "--landmarks", str(d / "scan.lmk.txt"),
            "--out", str(out), "--json", str(js)]


def test_output_under_a_file_is_one_line_and_rolls_back(acc, tmp_path, capsys):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    out = tmp_path / "fit.ply"
    assert main(_fit_args(acc, out, blocker / "fit.json")) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("facespace: error: ") and "fit.json" in line
    assert not out.exists(), "the mesh of a failed command must not stay behind"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


def test_failed_command_restores_the_output_it_replaced(acc, tmp_path, capsys):
    out, js = tmp_path / "fit.ply", tmp_path / "fit.json"
    assert main(_fit_args(acc, out, js)) == 0
    capsys.readouterr()
    before = out.read_bytes()
    # the second run writes a different mesh, then fails writing its report
    js.unlink()
    js.mkdir()
    assert main(_fit_args(acc, out, js) + ["--box-identity", "0.5"]) == 2
    assert "fit.json" in _one_error_line(capsys.readouterr().err)
    assert out.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("code,words", [(errno.ENOSPC, "No space left"),
                                        (errno.EROFS, "Read-only file system"),
                                        (errno.EACCES, "Permission denied")])
def test_unwritable_outputs_are_one_line(acc, tmp_path, capsys, monkeypatch, code, words):
    def refuse(*a, **k):
        raise OSError(code, words)
    monkeypatch.setattr(atomic.tempfile, "mkstemp", refuse)
    assert main(_fit_args(acc, tmp_path / "f.ply", tmp_path / "f.json")) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert words in line and "f.ply" in line
    assert list(tmp_path.iterdir()) == []


def test_disk_full_while_writing(tmp_path, monkeypatch):
    real = np.savez

    def full(fh, **arrays):
        real(fh, **arrays)
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(np, "savez", full)
    with pytest.raises(FacespaceError, match="No space left") as e:
        atomic.save_npz(tmp_path / "x.npz", a=np.zeros(3))
    assert "x.npz" in str(e.value) and list(tmp_path.iterdir()) == []


def test_output_group_is_all_or_nothing(tmp_path):
    write_text(tmp_path / "old.txt", "old")
    with pytest.raises(RuntimeError), output_group():
        write_text(tmp_path / "new.txt", "new")
        write_text(tmp_path / "old.txt", "replaced")
        assert (tmp_path / "old.txt").read_text() == "replaced"   # readable inside the group
        raise RuntimeError("interrupted")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]
    assert (tmp_path / "old.txt").read_text() == "old"
    with output_group():
        write_text(tmp_path / "old.txt", "kept")
    assert (tmp_path / "old.txt").read_text() == "kept"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]


def test_bugs_are_one_line_and_exit_1_and_debug_shows_the_traceback(monkeypatch, capsys,
                                                                     tmp_path):
    def broken(a):
        raise ZeroDivisionError("something\nunexpected")
    monkeypatch.setattr(cli_db, "run_info", broken)
    args = ["db", "info", str(tmp_path / "x.npz")]
    assert main(args) == 1
    err = capsys.readouterr().err
    line = _one_error_line(err)
    assert line.startswith("facespace: bug:") and "ZeroDivisionError" in line
    assert "--debug" in line
    assert main(["--debug", *args]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err


def test_out_of_memory_is_a_user_error(monkeypatch, capsys, tmp_path):
    def hungry(a):
        raise MemoryError
    monkeypatch.setattr(cli_db, "run_info", hungry)
    assert main(["db", "info", str(tmp_path / "x.npz")]) == 2
    assert "out of memory" in _one_error_line(capsys.readouterr().err)


def test_about_names_the_file_only_where_none_is_named():
    with pytest.raises(FacespaceError) as e, about("scan.ply", "frame 3"):
        raise FacespaceError("only 2 points")
    assert str(e.value) == "scan.ply: frame 3: only 2 points"
    with pytest.raises(FacespaceError) as e, about("scan.ply"):
        raise FacespaceError("bad", "other.ply")
    assert str(e.value) == "other.ply: bad"


def test_truncated_ply_is_refused_by_every_scan_command(acc, tmp_path, capsys):
    """The users' case: an ASCII PLY whose header promises more vertices than the body holds
    (and no faces) was fitted, aligned and registered with exit 0."""
    import trimesh

    m = trimesh.load(acc / "scan.ply", process=False)
    full = tmp_path / "full.ply"
    m.export(full, encoding="ascii")
    lines = full.read_text().splitlines(True)
    head = next(i for i, s in enumerate(lines) if s.startswith("end_header")) + 1
    cut = tmp_path / "cut.ply"
    cut.write_text("".join(lines[:head + int(0.8 * len(m.vertices))]))
    lm = str(acc / "scan.lmk.txt")
    for args in (["fit", str(acc / "mm.npz"), str(cut), "--landmarks", lm, "--out",
                  str(tmp_path / "o" / "f.ply")],
                 ["align", str(cut), "--landmarks", lm, "--model", str(acc / "mm.npz"),
                  "--out", str(tmp_path / "o" / "a.ply")],
                 ["register", str(cut), "--landmarks", lm, "--out", str(tmp_path / "o" / "r.ply")]):
        assert main(args) == 2, args
        line = _one_error_line(capsys.readouterr().err)
        assert "cut.ply" in line and "truncated" in line
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_tiny_remnant_is_called_truncated_not_centimetres(acc, tmp_path, capsys):
    from facespace.io import write_mesh
    write_mesh(tmp_path / "ten.ply", np.random.default_rng(0).normal(size=(10, 3)))
    assert main(["fit", str(acc / "mm.npz"), str(tmp_path / "ten.ply"), "--landmarks",
                 str(acc / "scan.lmk.txt"), "--out", str(tmp_path / "f.ply")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "ten.ply" in line and "truncated" in line and "centimetres" not in line


def test_landmarks_in_metres_are_refused(acc, tmp_path, capsys):
    from facespace.io import read_landmarks, write_landmarks
    lm = read_landmarks(acc / "scan.lmk.txt")
    write_landmarks(tmp_path / "m.lmk.txt", {k: v / 1000 for k, v in lm.items()})
    assert main(["fit", str(acc / "mm.npz"), str(acc / "scan.ply"), "--landmarks",
                 str(tmp_path / "m.lmk.txt"), "--out", str(tmp_path / "f.ply")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "m.lmk.txt" in line and "metres" in line
    # landmarks of another scan (far outside this one)
    write_landmarks(tmp_path / "far.lmk.txt", {k: v + 500 for k, v in lm.items()})
    assert main(["align", str(acc / "scan.ply"), "--landmarks", str(tmp_path / "far.lmk.txt"),
                 "--model", str(acc / "mm.npz"), "--out", str(tmp_path / "a.ply")]) == 2
    assert "far.lmk.txt" in _one_error_line(capsys.readouterr().err)


def test_duplicated_points_are_merged_not_multiplied(acc, tmp_path):
    """A scan of many copies of the same points stays as small as the distinct points."""
    from facespace.fitting.scan import prepare_scan
    from facespace.io import read_mesh, write_mesh
    m = read_mesh(acc / "scan.ply")
    write_mesh(tmp_path / "dup.ply", np.tile(m.vertices, (20, 1)))
    p = prepare_scan(tmp_path / "dup.ply")
    assert len(p.surface.vertices) == len(np.unique(m.vertices, axis=0))
    assert any("merged" in n for n in p.notes)


def test_evaluate_fit_names_the_file_not_in_template_topology(acc, tmp_path, capsys):
    from facespace.io import read_mesh, write_mesh
    assert main(_fit_args(acc, tmp_path / "f.ply", tmp_path / "f.json")) == 0
    gt = read_mesh(tmp_path / "f.ply")
    write_mesh(tmp_path / "gt_cut.ply", gt.vertices[:-5])
    capsys.readouterr()
    assert main(["evaluate-fit", str(tmp_path / "f.ply"), "--ground-truth",
                 str(tmp_path / "gt_cut.ply"), "--json", str(tmp_path / "e.json")]) == 2
    assert "gt_cut.ply" in _one_error_line(capsys.readouterr().err)
    # a scan of 3 points, and ground truth in metres
    write_mesh(tmp_path / "s3.ply", gt.vertices[:3])
    assert main(["evaluate-fit", str(tmp_path / "f.ply"), "--ground-truth", str(tmp_path / "f.ply"),
                 "--scan", str(tmp_path / "s3.ply"), "--json", str(tmp_path / "e.json")]) == 2
    assert "s3.ply" in _one_error_line(capsys.readouterr().err)
    write_mesh(tmp_path / "m.ply", gt.vertices / 1000, gt.triangles)
    assert main(["evaluate-fit", str(tmp_path / "m.ply"), "--ground-truth", str(tmp_path / "m.ply"),
                 "--json", str(tmp_path / "e.json")]) == 2
    assert "metres" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "e.json").exists()


def test_corrupt_json_inputs(acc, tmp_path, capsys):
    (tmp_path / "bad.json").write_bytes(b"{\"options\": [1, 2")
    assert main(_fit_args(acc, tmp_path / "f.ply", tmp_path / "f.json")) == 0
    capsys.readouterr()
    assert main(["evaluate-fit", str(tmp_path / "f.ply"), "--ground-truth", str(tmp_path / "f.ply"),
                 "--model", str(acc / "mm.npz"), "--fit-json", str(tmp_path / "bad.json"),
                 "--json", str(tmp_path / "e.json")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "bad.json" in line and "JSON" in line
    (tmp_path / "c.json").write_text(json.dumps({"identity": ["x"]}))
    assert main(["synth", "scan", "--coefficients", str(tmp_path / "c.json"), "--out",
                 str(tmp_path / "s.ply")]) == 2
    assert "c.json" in _one_error_line(capsys.readouterr().err)


def test_duplicated_huge_scan_stays_in_bounded_memory(acc, tmp_path):
    """The users' case: a 1.5 M-vertex scan of duplicated points grew to 24 GB and was killed.
    Under a 4 GiB address-space limit the fit must finish (an allocation beyond it would be a
    MemoryError, exit 2)."""
    import resource
    import subprocess
    import sys

    from facespace.io import read_mesh, write_mesh
    v = read_mesh(acc / "scan.ply").vertices
    write_mesh(tmp_path / "big.ply", np.tile(v, (1_500_000 // len(v) + 1, 1))[:1_500_000])

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 * 2 ** 30, 4 * 2 ** 30))
    r = subprocess.run([sys.executable, "-m", "facespace", "fit", str(acc / "mm.npz"),
                        str(tmp_path / "big.ply"), "--landmarks", str(acc / "scan.lmk.txt"),
                        "--out", str(tmp_path / "f.ply")], capture_output=True, text=True,
                       preexec_fn=limit, env={"FACESPACE_QUIET": "1", "MPLBACKEND": "Agg",
                                              "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    assert "merged" in r.stderr and "Traceback" not in r.stderr
