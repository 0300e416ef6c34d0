"""Issue #12, the command-line contract on bad input: every reading command, run on a sample of
the corpus of ``tests/bad_inputs/make_corpus.py``, answers with exit status 2 and exactly one
``facespace: error: <file>: <problem>`` line on stderr naming the offending file, never a
traceback, never a result from bad data (exit 0), nothing written outside its output folder, no
hang and no running out of memory.

Most runs are in-process (``facespace.cli.main.main`` with capsys: fast); a handful go through
``python -m facespace`` to show that no traceback reaches a terminal, and those that could
exhaust memory run there under an address-space limit.

Failure messages start with a tag, for grep: ``[TRACEBACK <type>]`` (an exception escaped),
``[ACCEPTED]`` (exit 0 on bad data), ``[EXIT n]`` (another status), ``[LINES n]`` (not exactly
one error line), ``[UNNAMED]`` (the error line does not name the file), ``[ESCAPE]`` (a file
written or changed outside the output folder), ``[HANG]``. With ``FACESPACE_BAD_INPUT_REPORT``
set to a path, every run appends a JSON line there.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import facespace
from facespace.cli.main import main
from tests.bad_inputs.guards import TimeLimit, memory_ceiling, time_limit
from tests.bad_inputs.make_corpus import (
    COMMANDS,
    Case,
    Fixtures,
    big_scan,
    build_corpus,
    list_cases,
    sample_cases,
    valid_argv,
)

pytestmark = pytest.mark.fuzz

#: how many corpus cases run in-process (a deterministic stratified sample)
N_SAMPLE = int(os.environ.get("FACESPACE_BAD_INPUT_SAMPLE", "220"))
#: one in-process run longer than this is a hang
RUN_SECONDS = 20

ALL = list_cases(big=True)
SAMPLE = sample_cases([c for c in ALL if c.expect == "error" and not c.big], N_SAMPLE)
HOSTILE = [c for c in ALL if c.expect == "contained" and not c.big]
BY_ID = {c.id: c for c in ALL}
#: corpus cases also run as real subprocesses
SUBPROCESS_IDS = [
    "fit|scan/user-36801-header-29440-lines.ply",
    "db import|source/manifest-binary",
    "fit|model/cut-0.3.npz",
    "register-sequence|seq/json-invalid",
    "landmarks|lmkmodel/object-mean_face.npz",
    "synth scan --coefficients|coef/identity-too-long.json",
    "fit|model/wavelet-levels-40.npz",
]
BIG = BY_ID["fit|scan/big-1.5M-duplicated-points.ply"]


@pytest.fixture(scope="module")
def corpus(corpus_dir):
    build_corpus(corpus_dir, only=SAMPLE + HOSTILE + [BY_ID[i] for i in SUBPROCESS_IDS])
    return corpus_dir


# -- running ------------------------------------------------------------------------------------
@dataclass
class Outcome:
    rc: int | str | None
    out: str
    err: str
    exc: str | None = None          # an exception that escaped main (type: message)
    exc_type: str | None = None
    changed: list[str] = field(default_factory=list)   # outside the output folder

    @property
    def error_lines(self) -> list[str]:
        return [ln for ln in self.err.splitlines() if ln.startswith("facespace: error:")]


def snapshot(base: Path, exclude: Path) -> dict[str, tuple]:
    """Every file and folder under ``base`` except ``exclude``: (size, mtime) of files."""
    snap = {}
    for dirpath, dirnames, filenames in os.walk(base):
        d = Path(dirpath)
        dirnames[:] = [n for n in dirnames if d / n != exclude]
        for n in dirnames:
            snap[str((d / n).relative_to(base)) + "/"] = ("dir",)
        for n in filenames:
            st = os.lstat(d / n)
            snap[str((d / n).relative_to(base))] = (st.st_size, st.st_mtime_ns)
    return snap


def run_in_process(argv: list[str], out: Path, base: Path, capsys,
                   seconds: float = RUN_SECONDS) -> Outcome:
    """``main(argv)`` within a time limit and an address-space ceiling (MemoryError beyond
    6 GiB more); what it printed, returned, raised and wrote outside ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    before = snapshot(base, out)
    capsys.readouterr()
    exc = exc_type = None
    try:
        with memory_ceiling(6.0), time_limit(seconds):
            rc = main(argv)
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except TimeLimit:
        rc = "hang"
    except Exception as e:                # escaped main: a traceback on a real terminal
        rc, exc_type = None, type(e).__name__
        exc = f"{exc_type}: {e}".splitlines()[0][:300] + " @ " + _where(e)
    cap = capsys.readouterr()
    after = snapshot(base, out)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    return Outcome(rc, cap.out, cap.err, exc, exc_type, changed)


def _where(e: BaseException) -> str:
    """The innermost facespace frame of a traceback (file:line function)."""
    frames = [f for f in traceback.extract_tb(e.__traceback__) if "facespace" in f.filename]
    f = (frames or traceback.extract_tb(e.__traceback__))[-1]
    return f"{Path(f.filename).name}:{f.lineno} {f.name}"


def problems(case: Case, o: Outcome, corpus: Path) -> list[str]:
    """What is wrong with the outcome of a bad-input run (empty: the contract holds)."""
    p = []
    if o.exc:
        p.append(f"[TRACEBACK {o.exc_type}] {o.exc}")
    elif o.rc == "hang":
        p.append(f"[HANG] still running after {RUN_SECONDS} s")
    elif o.rc == 0:
        p.append("[ACCEPTED] exit 0 on bad input")
    elif o.rc != 2:
        p.append(f"[EXIT {o.rc}] expected 2" + (" (out of memory)" if o.rc == 3 else ""))
    if "Traceback" in o.err:
        p.append("[TRACEBACK text] on stderr")
    lines = o.error_lines
    if not o.exc and o.rc not in (0, "hang"):
        if len(lines) != 1:
            p.append(f"[LINES {len(lines)}] expected one 'facespace: error:' line")
        names = [q.name for q in case.offending_paths(corpus)]
        if lines and not any(n in lines[0] for n in names):
            p.append(f"[UNNAMED] the error line does not name {' or '.join(names)}")
    if o.changed:
        p.append(f"[ESCAPE] wrote outside the output folder: {o.changed[:5]}")
    return p


def _report(case: Case, o: Outcome, probs: list[str]) -> None:
    path = os.environ.get("FACESPACE_BAD_INPUT_REPORT")
    if path:
        with open(path, "a") as fh:
            fh.write(json.dumps({"id": case.id, "command": case.command, "kind": case.kind,
                                 "expect": case.expect, "rc": o.rc, "exc": o.exc,
                                 "error_line": (o.error_lines or [""])[0][:300],
                                 "problems": probs, "changed": o.changed[:5]}) + "\n")


def _message(case: Case, argv: list[str], o: Outcome, probs: list[str]) -> str:
    return (f"{case.id} [{case.kind}]: " + "; ".join(probs)
            + f"\n  argv: facespace {' '.join(argv)}\n  stderr: {o.err.strip()[-600:]!r}")


def _out_dir(corpus: Path, name: str) -> Path:
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return corpus.parent / "runs" / safe / "out"


# -- the valid inputs work ------------------------------------------------------------------------
VALID_VARIANTS = {
    **{cmd: valid_argv(cmd) for cmd in COMMANDS},
    # the valid bases of the corpus's other formats
    **{f"fit {name}": [a.replace("valid/scan.ply", f"valid/{name}") for a in valid_argv("fit")]
       for name in ("scan_ascii.ply", "scan.obj", "scan.off")},
    **{f"fit {name}": [a.replace("valid/scan.lmk.txt", f"valid/{name}")
                       for a in valid_argv("fit")]
       for name in ("scan.mp68.txt", "scan.t13.txt", "scan.tlmk")},
    "db import manifest.csv": [a.replace("valid/export", "valid/export/manifest.csv")
                               for a in valid_argv("db import")],
    "db import FileCollection.txt": [
        a.replace("valid/export", "valid/export/FileCollection.txt")
        for a in valid_argv("db import")],
}


@pytest.mark.parametrize("name", sorted(VALID_VARIANTS))
def test_valid_inputs_succeed(corpus, name, capsys):
    """Each command exits 0 on the valid fixtures, so a bad-input failure is the bad input's."""
    out = _out_dir(corpus, f"valid-{name}")
    argv = [a.replace("{corpus}", str(corpus)).replace("{out}", str(out))
            for a in VALID_VARIANTS[name]]
    o = run_in_process(argv, out, corpus.parent, capsys)
    assert o.exc is None, f"{name}: {o.exc}"
    assert o.rc == 0 and not o.error_lines, f"{name}: exit {o.rc}: {o.err[-800:]}"
    assert not o.changed, f"{name}: wrote outside its output folder: {o.changed[:5]}"


def test_corpus_files_exist(corpus):
    for c in SAMPLE + HOSTILE:
        for a in c.render(corpus, "OUT"):
            if str(corpus) in a and "ESCAPED" not in a:
                assert Path(a).exists() or Path(a).is_symlink(), f"{c.id}: {a} was not built"


# -- the corpus -----------------------------------------------------------------------------------
@pytest.mark.parametrize("case", SAMPLE, ids=[c.id for c in SAMPLE])
def test_bad_input_is_one_clear_error(corpus, case, capsys):
    out = _out_dir(corpus, case.id)
    argv = case.render(corpus, out)
    o = run_in_process(argv, out, corpus.parent, capsys)
    probs = problems(case, o, corpus)
    _report(case, o, probs)
    assert not probs, _message(case, argv, o, probs)


@pytest.mark.parametrize("case", HOSTILE, ids=[c.id for c in HOSTILE])
def test_hostile_names_stay_inside_out(corpus, case, capsys):
    """Hostile ids in every batch manifest (fit-batch, register manifest, register-batch) and
    a sequence.json frame outside its folder: a clear exit-2 error, or a run that writes
    nothing outside --out."""
    out = _out_dir(corpus, case.id)
    argv = case.render(corpus, out)
    o = run_in_process(argv, out, corpus.parent, capsys)
    probs = []
    if o.exc:
        probs.append(f"[TRACEBACK {o.exc_type}] {o.exc}")
    if o.rc == "hang":
        probs.append("[HANG]")
    if "Traceback" in o.err:
        probs.append("[TRACEBACK text] on stderr")
    if o.changed:
        probs.append(f"[ESCAPE] wrote outside the output folder: {o.changed[:5]}")
    if any((corpus / "ESCAPED").iterdir()):
        probs.append("[ESCAPE] wrote into ESCAPED/ (an absolute id)")
    if o.rc == 2 and len(o.error_lines) != 1:
        probs.append(f"[LINES {len(o.error_lines)}]")
    _report(case, o, probs)
    assert not probs, _message(case, argv, o, probs)


# -- real processes --------------------------------------------------------------------------------
def _limit_memory(gib: float):
    def limit():
        n = int(gib * 2 ** 30)
        resource.setrlimit(resource.RLIMIT_AS, (n, n))
    return limit


def run_subprocess(argv: list[str], timeout: float = 120, memory_gib: float = 6.0):
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "FACESPACE_QUIET": "1",
           "MPLBACKEND": "Agg", "PYTHONPATH": str(Path(facespace.__file__).parents[1]),
           "HOME": os.environ.get("HOME", "/tmp"), "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "facespace", *argv], capture_output=True,
                          text=True, env=env, timeout=timeout,
                          preexec_fn=_limit_memory(memory_gib))


def _check_process(r, names: list[str]) -> list[str]:
    p = []
    if "Traceback" in r.stderr:
        p.append("[TRACEBACK text] on the terminal")
    if r.returncode != 2:
        p.append(f"[EXIT {r.returncode}] expected 2" if r.returncode else "[ACCEPTED] exit 0")
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("facespace: error:")]
    if r.returncode == 2 and len(lines) != 1:
        p.append(f"[LINES {len(lines)}]")
    if lines and not any(n in lines[0] for n in names):
        p.append(f"[UNNAMED] {lines[0]!r} does not name {' or '.join(names)}")
    return p


@pytest.mark.parametrize("cid", SUBPROCESS_IDS)
def test_no_traceback_reaches_the_terminal(corpus, cid):
    case = BY_ID[cid]
    out = _out_dir(corpus, "proc-" + cid)
    out.mkdir(parents=True, exist_ok=True)
    argv = case.render(corpus, out)
    r = run_subprocess(argv)
    p = _check_process(r, [q.name for q in case.offending_paths(corpus)])
    assert not p, f"{cid}: " + "; ".join(p) + f"\n  stderr: {r.stderr[-800:]!r}"


def _huge_binary_ply(fx: Fixtures, path: Path):
    data = (fx.valid / "scan.ply").read_bytes()
    n = len(fx.scan.vertices)
    head = data[:data.index(b"end_header")].replace(f"element vertex {n}".encode(),
                                                    b"element vertex 2000000000")
    path.write_bytes(head + data[data.index(b"end_header"):][:5011])


def _huge_ascii_ply(fx: Fixtures, path: Path):
    from tests.bad_inputs.make_corpus import write_ascii_ply
    write_ascii_ply(path, fx.scan.vertices[:100], None, header_vertices=2_000_000_000)


def _huge_off(fx: Fixtures, path: Path):
    path.write_text("OFF\n2000000000 2000000000 0\n" + "1 2 3\n" * 100)


@pytest.mark.parametrize("maker", [_huge_binary_ply, _huge_ascii_ply, _huge_off],
                         ids=["binary-ply", "ascii-ply", "off"])
def test_huge_promised_counts_do_not_exhaust_memory(corpus, maker):
    """A header promising two billion vertices: a one-line error, not an allocation of tens of
    GB (run under a 6 GiB address-space limit, where MemoryError would exit 3)."""
    fx = Fixtures(corpus)
    suffix = ".off" if maker is _huge_off else ".ply"
    bad = corpus.parent / "runs" / "huge" / f"huge-{maker.__name__}{suffix}"
    bad.parent.mkdir(parents=True, exist_ok=True)
    maker(fx, bad)
    out = bad.parent / "out"
    argv = [a.replace("{corpus}", str(corpus)).replace("{out}", str(out))
            for a in valid_argv("fit")]
    argv[argv.index(f"{corpus}/valid/scan.ply")] = str(bad)
    r = run_subprocess(argv, timeout=120, memory_gib=6.0)
    p = _check_process(r, [bad.name])
    assert not p, "; ".join(p) + f"\n  stderr: {r.stderr[-800:]!r}"


def test_big_duplicated_scan_no_oom_no_hang(corpus):
    """1.5 M points (the valid scan's, each about 50 times): ``fit`` either fits or refuses
    with one error line, within 150 s and 8 GiB; no traceback."""
    path = corpus / BIG.name
    if not path.exists():
        big_scan(Fixtures(corpus), path)
    out = _out_dir(corpus, BIG.id)
    out.mkdir(parents=True, exist_ok=True)
    try:
        r = run_subprocess(BIG.render(corpus, out), timeout=150, memory_gib=8.0)
    except subprocess.TimeoutExpired:
        pytest.fail("[HANG] fit on a 1.5 M-point scan ran over 150 s")
    assert "Traceback" not in r.stderr, r.stderr[-800:]
    assert r.returncode in (0, 2), f"[EXIT {r.returncode}] {r.stderr[-800:]}"
    if r.returncode == 2:
        lines = [ln for ln in r.stderr.splitlines() if ln.startswith("facespace: error:")]
        assert len(lines) == 1 and path.name in lines[0], r.stderr[-800:]


# -- unexpected errors -----------------------------------------------------------------------------
def _boom(a):
    raise RuntimeError("an internal bug")


def test_unexpected_exception_is_one_line_and_exit_1(corpus, monkeypatch, capsys):
    """Not a user error: one line, exit 1, no traceback (that needs --debug)."""
    import facespace.cli.db as db_cli
    monkeypatch.setattr(db_cli, "run_info", _boom)
    try:
        rc = main(["db", "info", str(corpus / "valid" / "db.npz")])
    except RuntimeError:
        pytest.fail("[TRACEBACK RuntimeError] an unexpected exception escaped main")
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 1, f"[EXIT {rc}] expected 1: {err!r}"
    assert len(lines) == 1 and lines[0].startswith("facespace:"), err
    assert "Traceback" not in err


def test_debug_flag_shows_the_traceback(corpus, monkeypatch, capsys):
    import facespace.cli.db as db_cli
    monkeypatch.setattr(db_cli, "run_info", _boom)
    try:
        rc = main(["--debug", "db", "info", str(corpus / "valid" / "db.npz")])
    except RuntimeError:
        return                                   # re-raised: Python prints the traceback
    except SystemExit as e:
        pytest.fail(f"[EXIT {e.code}] no global --debug flag: {capsys.readouterr().err!r}")
    err = capsys.readouterr().err
    assert "Traceback" in err and "an internal bug" in err, err
    assert rc == 1
