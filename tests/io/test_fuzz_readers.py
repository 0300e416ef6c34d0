"""Issue #12, the library side: every reader, given any bytes, either raises
:class:`~facespace.errors.FacespaceError` (``MeshFormatError`` for meshes and landmarks) with
a one-line message naming the file, or returns a *valid* value (finite arrays, consistent
shapes, indices in range) -- never another exception, never a hang.

Inputs: anything-goes bytes (``st.binary()``) per reader, and valid files written by the
library's own writers, then damaged: truncated, bytes flipped, inserted or deleted; text files
with tokens replaced (``nan``, ``1e400``, huge integers, stray words) or lines dropped and
repeated; ``.npz`` files rebuilt with an array replaced (NaN/inf, another dtype or shape, an
object array, removed) or with ``version`` / ``format`` entries changed.

Examples are derandomized (the same on every run); ``FACESPACE_FUZZ_EXAMPLES`` multiplies
their number for a longer search.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, given, settings
from hypothesis import strategies as st

from facespace.errors import FacespaceError, MeshFormatError
from facespace.io import read_landmarks, read_mesh, write_landmarks, write_mesh
from facespace.io.collections import (
    read_file_collection,
    read_manifest,
    read_scan_manifest,
    read_sequence_manifest,
)
from facespace.io.meshes import Mesh
from facespace.io.npzfile import read_versioned
from facespace.io.sequences import read_registration, read_sequence_meta
from tests.bad_inputs.guards import TimeLimit, memory_ceiling, time_limit

pytestmark = pytest.mark.fuzz

SCALE = float(os.environ.get("FACESPACE_FUZZ_EXAMPLES", "1"))
READ_SECONDS = 10


def fuzz(n: int, shrink: bool = True):
    phases = (Phase.explicit, Phase.generate) + ((Phase.shrink,) if shrink else ())
    return settings(max_examples=max(1, int(n * SCALE)), deadline=None, derandomize=True,
                    database=None, phases=phases, suppress_health_check=list(HealthCheck))


# -- the property ---------------------------------------------------------------------------------
def outcome(read, names, error=FacespaceError):
    """``read()``: None if it raised ``error`` with a one-line message naming one of ``names``
    (file names), else its value; any other exception propagates (the test fails). It runs
    within a time limit and an address-space ceiling (a MemoryError beyond 4 GiB more)."""
    try:
        with memory_ceiling(4.0), time_limit(READ_SECONDS):
            value = read()
        event("read: a value")
        return value
    except error as e:
        event("read: an error")
        msg = str(e)
        assert "\n" not in msg, f"error message is not one line: {msg!r}"
        assert any(n in msg for n in names), f"error does not name {names}: {msg!r}"
        return None
    except TimeLimit:
        raise AssertionError(f"[HANG] reader ran over {READ_SECONDS} s") from None


def _finite(name: str, a) -> None:
    a = np.asarray(a)
    if a.dtype.kind in "fc":
        assert np.isfinite(a).all(), f"accepted: {name} holds NaN or infinite values"


def valid_mesh(m) -> None:
    assert isinstance(m, Mesh)
    v = m.vertices
    assert v.dtype == np.float64 and v.ndim == 2 and v.shape[1] == 3 and len(v) > 0, \
        f"accepted: vertices {v.dtype} {v.shape}"
    _finite("vertices", v)
    if m.triangles is not None:
        t = m.triangles
        assert t.dtype == np.int32 and t.ndim == 2 and t.shape[1] == 3, \
            f"accepted: triangles {t.dtype} {t.shape}"
        if len(t):
            assert t.min() >= 0 and t.max() < len(v), "accepted: face index out of range"


def valid_landmarks(lm, known=None) -> None:
    assert isinstance(lm, dict) and lm, "accepted: no landmarks"
    for k, p in lm.items():
        assert isinstance(k, str) and k, f"accepted: landmark name {k!r}"
        p = np.asarray(p)
        assert p.shape == (3,) and p.dtype.kind == "f", f"accepted: {k!r} is {p.dtype} {p.shape}"
        _finite(f"landmark {k!r}", p)
    if known is not None:
        assert set(lm) <= set(known), f"accepted unknown names {set(lm) - set(known)}"


def valid_template(t) -> None:
    n = t.n_vertices
    assert n > 0 and t.vertices.shape == (n, 3), f"accepted: template vertices {t.vertices.shape}"
    _finite("template vertices", t.vertices)
    tri = np.asarray(t.triangles)
    assert tri.ndim == 2 and tri.shape[1] == 3 and tri.dtype.kind in "iu", \
        f"accepted: template triangles {tri.dtype} {tri.shape}"
    assert tri.min() >= 0 and tri.max() < n, "accepted: template triangle index out of range"
    assert np.asarray(t.uv).shape == (n, 2), f"accepted: template uv {np.shape(t.uv)}"
    _finite("template uv", t.uv)
    for name, i in t.landmarks.items():
        assert 0 <= int(i) < n, f"accepted: template landmark {name!r} vertex {i} out of range"
    mp = np.asarray(t.multipie68)
    assert mp.dtype.kind in "iu" and (mp.size == 0 or (mp.min() >= 0 and mp.max() < n)), \
        "accepted: template Multi-PIE vertices out of range"
    for name, loop in t.boundary_loops.items():
        loop = np.asarray(loop)
        assert loop.dtype.kind in "iu" and (loop.size == 0 or (loop.min() >= 0
                                                               and loop.max() < n)), \
            f"accepted: boundary loop {name!r} out of range"
    assert np.shape(t.vertex_region) == (n,), f"accepted: vertex_region {np.shape(t.vertex_region)}"


def _deep_finite(obj, where: str, depth: int = 0, seen=None) -> None:
    """Every float array reachable from a facespace value (its attributes, dicts, nested
    facespace values) is finite."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 3:
        return
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        _finite(where, obj)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _deep_finite(v, f"{where}[{k!r}]", depth + 1, seen)
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj[:50]):
            _deep_finite(v, f"{where}[{i}]", depth + 1, seen)
    elif type(obj).__module__.startswith("facespace"):
        attrs = (vars(obj) if hasattr(obj, "__dict__") else
                 {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
                 if dataclasses.is_dataclass(obj) else {})
        for k, v in attrs.items():
            _deep_finite(v, f"{where}.{k}", depth + 1, seen)


def valid_database(db) -> None:
    s = db.shapes
    assert s.ndim == 4 and s.shape[3] == 3 and s.shape[0] >= 1 and s.shape[1] >= 1, \
        f"accepted: shapes {s.shape}"
    assert db.present.shape == s.shape[:2] and db.present.dtype == bool
    assert s.shape[2] == db.template.n_vertices
    _finite("present shapes", s[db.present])
    valid_template(db.template)
    assert len(db.identity_ids) == s.shape[0] and len(db.expression_names) == s.shape[1]
    for k, v in db.ground_truth.items():
        _finite(f"ground_truth[{k!r}]", v)


def valid_model(m) -> None:
    from facespace.models import PCAModel
    valid_template(m.template)
    _deep_finite(m, type(m).__name__)
    n = m.template.n_vertices
    shape = m.reconstruct(np.zeros(m.n_components)) if isinstance(m, PCAModel) else \
        m.reconstruct()
    shape = np.asarray(shape)
    assert shape.shape == (n, 3), f"accepted: the mean shape is {shape.shape}, template has {n}"
    _finite("the reconstructed mean shape", shape)


def valid_landmark_model(m) -> None:
    _deep_finite(m, "LandmarkModel")
    n = len(m.mean_face)
    L = len(m.names)
    assert L >= 1 and np.shape(m.mean_face) == (n, 3) and n > 0
    for name, a, rng in (("triangles", m.triangles, n), ("landmark_vertices",
                                                         m.landmark_vertices, n),
                         ("alignment_vertices", m.alignment_vertices, n),
                         ("edges", m.edges, L)):
        a = np.asarray(a)
        assert a.dtype.kind in "iu", f"accepted: {name} dtype {a.dtype}"
        assert a.size == 0 or (a.min() >= 0 and a.max() < rng), f"accepted: {name} out of range"
    assert np.shape(m.landmark_vertices) == (L,) and np.shape(m.mean_landmarks) == (L, 3), \
        "accepted: landmark arrays do not match the names"


def valid_registration(r) -> None:
    w2, w3 = np.asarray(r["identity"]), np.asarray(r["expression"])
    assert w2.ndim == 1 and w2.dtype.kind == "f", f"accepted: identity {w2.dtype} {w2.shape}"
    assert w3.ndim == 2 and len(w3) >= 1 and w3.dtype.kind == "f", \
        f"accepted: expression {w3.dtype} {w3.shape}"
    F = len(w3)
    assert np.shape(r["scan_to_model"]) == (F, 4, 4), \
        f"accepted: scan_to_model {np.shape(r['scan_to_model'])} for {F} frames"
    assert len(r["frames"]) == F, f"accepted: {len(r['frames'])} frame names for {F} frames"
    for k in ("identity", "expression", "scan_to_model"):
        _finite(k, np.asarray(r[k]))


def valid_registered_sequence(r, model) -> None:
    assert r.identity.shape == (model.n_identity_components,)
    assert r.expression.ndim == 2 and r.expression.shape[1] == model.n_expression_components
    assert len(r.frames) == len(r.expression) >= 1
    _finite("identity", r.identity)
    _finite("expression", r.expression)


# -- damage ---------------------------------------------------------------------------------------
@st.composite
def damaged_bytes(draw, data: bytes):
    """``data`` truncated / with bytes flipped, inserted or deleted (1-3 edits); offsets are
    drawn near the start and end of the file as often as anywhere."""
    for _ in range(draw(st.integers(1, 3))):
        n = len(data)
        if n == 0:
            break
        pos = draw(st.one_of(st.integers(0, n - 1), st.integers(0, min(n - 1, 400)),
                             st.integers(max(0, n - 400), n - 1)))
        op = draw(st.sampled_from(["cut", "flip", "insert", "delete"]))
        if op == "cut":
            data = data[:pos]
        elif op == "flip":
            data = data[:pos] + bytes([data[pos] ^ draw(st.integers(1, 255))]) + data[pos + 1:]
        elif op == "insert":
            data = data[:pos] + draw(st.binary(min_size=1, max_size=16)) + data[pos:]
        else:
            data = data[:pos] + data[pos + draw(st.integers(1, 64)):]
    return data


SPECIAL = ["nan", "-nan", "NaN", "inf", "-inf", "Infinity", "1e400", "-1e400", "1e308", "0",
           "-1", "-0", "3", "4", "255", "4294967296", "99999999999999999999", "", "x", "0x10",
           "1_000", "\u0663", "\x00", "#", ",", "1,5", "3 3", "\n", "end_header", "OFF", "v",
           "f", "element", "vertex", "face", "property", "list", "double", "binary", "\ufffd",
           "landmarks:", "Nose tip", "nose_tip"]


@st.composite
def damaged_text(draw, text: str):
    """``text`` with 1-3 whitespace-separated tokens replaced (special values or any short
    text), or lines dropped or repeated."""
    for _ in range(draw(st.integers(1, 3))):
        if draw(st.integers(0, 3)) == 0:
            lines = text.split("\n")
            i = draw(st.integers(0, max(0, len(lines) - 1)))
            lines = lines[:i] + lines[i + 1:] if draw(st.booleans()) else \
                lines[:i + 1] + lines[i:]
            text = "\n".join(lines)
            continue
        parts = re.split(r"(\s+)", text)
        idx = [i for i, p in enumerate(parts) if p and not p.isspace()]
        if not idx:
            break
        i = draw(st.sampled_from(idx))
        parts[i] = draw(st.one_of(st.sampled_from(SPECIAL), st.text(max_size=8)))
        text = "".join(parts)
    return text


def _encode(text: str) -> bytes:
    return text.encode("utf-8", "surrogatepass")


NPZ_OPS = ["nan", "inf", "-inf", "str", "bool", "complex", "int8", "uint64", "cut", "extra-dim",
           "scalar", "empty", "object", "remove", "transpose", "huge"]
VERSION_VALUES = [np.array(0), np.array(-1), np.array(99), np.array(2 ** 62), np.array(1.0),
                  np.array(np.nan), np.array("1"), np.array(True), np.array([1]),
                  np.array(1, dtype=object), np.array(1, dtype=np.uint8)]
FORMAT_VALUES = ["", "x" * 300, "facespace-face-database", "facespace-multilinear-model",
                 "facespace-pca-model", "facespace-landmark-model",
                 "facespace-sequence-registration", "facespace-additive-model"]


def _apply(a: np.ndarray, op: str, frac: float) -> np.ndarray | None:
    """One array edit (None: remove the array)."""
    if op == "remove":
        return None
    if op in ("nan", "inf", "-inf", "huge"):
        b = (np.array(a, dtype=a.dtype if a.dtype.kind in "fc" else float, copy=True)
             if a.dtype.kind in "fciub" else np.zeros(a.shape))
        if b.size:
            b.reshape(-1)[int(frac * (b.size - 1))] = {"nan": np.nan, "inf": np.inf,
                                                       "-inf": -np.inf, "huge": 1e300}[op]
        elif op != "huge":
            b = np.array(np.nan)
        return b
    if op == "str":
        return np.full(a.shape, "x")
    if op == "bool":
        return np.ones(a.shape, bool)
    if op == "complex":
        return np.ones(a.shape, complex) if a.dtype.kind not in "fiu" else a.astype(complex)
    if op == "int8":
        return np.zeros(a.shape, np.int8) if a.dtype.kind not in "fiu" else \
            np.nan_to_num(a.astype(float)).astype(np.int8)
    if op == "uint64":
        return np.full(a.shape, 2 ** 63, np.uint64)
    if op == "cut":
        return a.reshape(-1)[:-1] if a.ndim <= 1 and a.size else a[:-1] if a.ndim else a[None][:0]
    if op == "extra-dim":
        return a[None]
    if op == "scalar":
        return np.array(a.reshape(-1)[0]) if a.size else np.array(0)
    if op == "empty":
        return a[:0] if a.ndim else np.zeros(0)
    if op == "transpose":
        return a.T.copy() if a.ndim >= 2 else a[::-1].copy() if a.ndim else a.reshape(1)
    if op == "object":
        return np.array(a, dtype=object) if a.size < 200_000 else \
            np.array([a.reshape(-1)[0]], dtype=object)
    raise ValueError(op)


@st.composite
def npz_edits(draw, keys: list[str]):
    """1-3 edits of a stored archive: (key, op, where) with op an array edit, or a new value of
    ``version`` / ``format``."""
    edits = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["array", "array", "array", "version", "format"]))
        if kind == "version":
            edits.append(("version", "value", draw(st.sampled_from(range(len(VERSION_VALUES))))))
        elif kind == "format":
            edits.append(("format", "value", draw(st.sampled_from(FORMAT_VALUES))))
        else:
            edits.append((draw(st.sampled_from(keys)), draw(st.sampled_from(NPZ_OPS)),
                          draw(st.floats(0, 1))))
    return edits


def _edited_npz(arrays: dict, edits) -> dict:
    a = dict(arrays)
    for key, op, arg in edits:
        if op == "value":
            a[key] = VERSION_VALUES[arg] if key == "version" else np.array(arg)
        elif key in a:
            b = _apply(a[key], op, arg)
            if b is None:
                del a[key]
            else:
                a[key] = b
    return a


def _savez(path: Path, arrays: dict) -> None:
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


# -- fixtures --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """Small valid meshes and landmark files (fast to damage and read)."""
    d = tmp_path_factory.mktemp("fuzz_small")
    rng = np.random.default_rng(7)
    v = rng.uniform(-80, 80, (24, 3))
    t = rng.integers(0, 24, (30, 3))
    files = {
        "ply-bin": write_mesh(d / "m.ply", v, t),
        "ply-cloud": write_mesh(d / "c.ply", v),
        "obj": write_mesh(d / "m.obj", v, t),
        "off": write_mesh(d / "m.off", v, t),
    }
    from tests.bad_inputs.make_corpus import write_ascii_ply
    write_ascii_ply(d / "a.ply", v, t)
    files["ply-ascii"] = d / "a.ply"
    from facespace.data.kit import default_template
    from facespace.io.landmarks import THESIS_ORDER
    tpl = default_template()
    lm = {k: tpl.vertices[i].astype(float) for k, i in tpl.landmarks.items()}
    files["named"] = write_landmarks(d / "a.lmk.txt", lm)
    files["tlmk"] = write_landmarks(d / "a.tlmk", lm)
    (d / "mp68.txt").write_text("".join(" ".join(f"{x:.4f}" for x in tpl.vertices[i]) + "\n"
                                        for i in tpl.multipie68))
    files["mp68"] = d / "mp68.txt"
    (d / "t13.txt").write_text("".join(" ".join(f"{x:.4f}" for x in lm[k]) + "\n"
                                       for k in THESIS_ORDER))
    files["t13"] = d / "t13.txt"
    files["known"] = tuple(tpl.landmark_names)
    return files


@pytest.fixture(scope="module")
def npz_bases(corpus_dir):
    """Valid versioned files of every kind (from the corpus's valid fixtures)."""
    v = corpus_dir / "valid"
    return {"db": v / "db.npz", "multilinear": v / "mm.npz", "pca": v / "pca.npz",
            "additive": v / "add.npz", "wavelet-multilinear": v / "mwm.npz",
            "wavelet-linear": v / "lmpca.npz", "landmark-model": v / "lmk.npz",
            "registration": v / "reg" / "registration.npz"}


@pytest.fixture(scope="module")
def model(npz_bases):
    from facespace.models import load_model
    return load_model(npz_bases["multilinear"])


def _load(kind: str, path: Path, model=None):
    from facespace.data import FaceDatabase
    from facespace.landmarks.model import LandmarkModel
    from facespace.models import load_model
    from facespace.motion.registrations import load_registered_sequence
    if kind == "db":
        v = FaceDatabase.load(path)
        valid_database(v)
    elif kind == "landmark-model":
        v = LandmarkModel.load(path)
        valid_landmark_model(v)
    elif kind == "registration":
        v = read_registration(path.parent)
        valid_registration(v)
        r = load_registered_sequence(path.parent, model)
        valid_registered_sequence(r, model)
    else:
        v = load_model(path)
        valid_model(v)
    return v


def _fresh_dir(base: Path) -> Path:
    return Path(tempfile.mkdtemp(dir=base))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_scratch")


class Inputs:
    """The fixtures a fuzz test needs, with a short repr (hypothesis prints its arguments)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)

    def __repr__(self):
        return "<fuzz inputs>"


@pytest.fixture(scope="module")
def fx(small, npz_bases, npz_arrays, model, scratch):
    return Inputs(small=small, bases=npz_bases, arrays=npz_arrays, model=model,
                  scratch=scratch)


def test_valid_bases_are_valid(small, npz_bases, model):
    """The undamaged inputs read and pass the validity checks (the checks are not too strict)."""
    for k in ("ply-bin", "ply-cloud", "obj", "off", "ply-ascii"):
        valid_mesh(read_mesh(small[k]))
    for k in ("named", "tlmk", "mp68", "t13"):
        valid_landmarks(read_landmarks(small[k], small["known"]), small["known"])
    for kind, p in npz_bases.items():
        _load(kind, p, model)


# -- meshes ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".ply", ".obj", ".off"])
@fuzz(40)
@given(data=st.binary(max_size=600))
def test_read_mesh_any_bytes(fx, suffix, data):
    p = _fresh_dir(fx.scratch) / f"x{suffix}"
    p.write_bytes(data)
    m = outcome(lambda: read_mesh(p), [p.name], MeshFormatError)
    if m is not None:
        valid_mesh(m)


@pytest.mark.parametrize("base", ["ply-bin", "ply-ascii", "ply-cloud", "obj", "off"])
@fuzz(40)
@given(data=st.data())
def test_read_mesh_damaged_bytes(fx, base, data):
    src = fx.small[base]
    p = _fresh_dir(fx.scratch) / src.name
    p.write_bytes(data.draw(damaged_bytes(src.read_bytes()), label="damaged"))
    m = outcome(lambda: read_mesh(p), [p.name], MeshFormatError)
    if m is not None:
        valid_mesh(m)


@pytest.mark.parametrize("base", ["ply-ascii", "obj", "off"])
@fuzz(50)
@given(data=st.data())
def test_read_mesh_damaged_text(fx, base, data):
    src = fx.small[base]
    p = _fresh_dir(fx.scratch) / src.name
    p.write_bytes(_encode(data.draw(damaged_text(src.read_text()), label="damaged")))
    m = outcome(lambda: read_mesh(p), [p.name], MeshFormatError)
    if m is not None:
        valid_mesh(m)


@pytest.mark.parametrize("fmt", ["ply-ascii", "ply-bin", "off"])
@pytest.mark.parametrize("faces", [False, True], ids=["cloud", "mesh"])
@fuzz(15)
@given(extra=st.integers(1, 10 ** 6))
def test_header_promising_more_vertices_is_an_error(fx, fmt, faces, extra):
    """The case users met: a header that promises more vertices than the body holds (36801
    promised, 29440 present) is an error naming the file, whether or not faces follow."""
    from tests.bad_inputs.make_corpus import _raw_binary_ply, _raw_off, write_ascii_ply
    m = read_mesh(fx.small["ply-bin"])
    v, t = m.vertices, (m.triangles if faces else None)
    p = _fresh_dir(fx.scratch) / ("x.off" if fmt == "off" else "x.ply")
    if fmt == "ply-ascii":
        write_ascii_ply(p, v, t, header_vertices=len(v) + extra)
    elif fmt == "ply-bin":
        _raw_binary_ply(p, v, t, header_v=len(v) + extra)
    else:
        _raw_off(p, v, t, header_v=len(v) + extra)
    got = outcome(lambda: read_mesh(p), [p.name], MeshFormatError)
    assert got is None, f"accepted: the header promises {len(v) + extra} vertices, the body " \
                        f"holds {len(v)}; read {len(got.vertices)}"


# -- landmarks -------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".lmk.txt", ".txt", ".tlmk"])
@fuzz(40)
@given(data=st.binary(max_size=600))
def test_read_landmarks_any_bytes(fx, suffix, data):
    p = _fresh_dir(fx.scratch) / f"x{suffix}"
    p.write_bytes(data)
    lm = outcome(lambda: read_landmarks(p), [p.name], MeshFormatError)
    if lm is not None:
        valid_landmarks(lm)


@pytest.mark.parametrize("base", ["named", "tlmk", "mp68", "t13"])
@fuzz(40)
@given(data=st.data())
def test_read_landmarks_damaged(fx, base, data):
    src = fx.small[base]
    p = _fresh_dir(fx.scratch) / src.name
    if data.draw(st.booleans(), label="text damage"):
        p.write_bytes(_encode(data.draw(damaged_text(src.read_text()), label="damaged")))
    else:
        p.write_bytes(data.draw(damaged_bytes(src.read_bytes()), label="damaged"))
    known = fx.small["known"] if data.draw(st.booleans(), label="known") else None
    lm = outcome(lambda: read_landmarks(p, known), [p.name], MeshFormatError)
    if lm is not None:
        valid_landmarks(lm, known)


# -- versioned npz files and the values built on them ----------------------------------------------
KINDS = ["db", "multilinear", "pca", "additive", "wavelet-multilinear", "wavelet-linear",
         "landmark-model", "registration"]


def _npz_target(scratch: Path, kind: str, npz_bases) -> Path:
    d = _fresh_dir(scratch)
    if kind == "registration":          # a registration folder: its report beside the npz
        src = npz_bases["registration"].parent / "registration.json"
        (d / "registration.json").write_bytes(src.read_bytes())
        return d / "registration.npz"
    return d / npz_bases[kind].name


def _names(kind: str, p: Path) -> list[str]:
    return [p.name, p.parent.name] if kind == "registration" else [p.name]


@pytest.mark.parametrize("kind", ["db", "multilinear", "landmark-model", "registration"])
@fuzz(30)
@given(data=st.one_of(st.binary(max_size=800),
                      st.binary(max_size=800).map(lambda b: b"PK\x03\x04" + b),
                      st.binary(max_size=200).map(lambda b: b"\x93NUMPY\x01\x00" + b)))
def test_npz_any_bytes(fx, kind, data):
    p = _npz_target(fx.scratch, kind, fx.bases)
    p.write_bytes(data)
    outcome(lambda: _load(kind, p, fx.model), _names(kind, p))


@pytest.mark.parametrize("kind", KINDS)
@fuzz(20, shrink=False)
@given(data=st.data())
def test_npz_damaged_bytes(fx, kind, data):
    p = _npz_target(fx.scratch, kind, fx.bases)
    p.write_bytes(data.draw(damaged_bytes(fx.bases[kind].read_bytes()), label="damaged"))
    outcome(lambda: _load(kind, p, fx.model), _names(kind, p))


@pytest.fixture(scope="module")
def npz_arrays(npz_bases):
    out = {}
    for kind, p in npz_bases.items():
        with np.load(p) as z:
            out[kind] = {k: z[k] for k in z.files}
    return out


@pytest.mark.parametrize("kind", KINDS)
@fuzz(40, shrink=False)
@given(data=st.data())
def test_npz_edited_arrays(fx, kind, data):
    """An archive rebuilt with arrays replaced, removed, of another dtype or shape, as object
    arrays, or with another ``version`` / ``format``: an error naming the file, or a valid
    value."""
    arrays = fx.arrays[kind]
    edits = data.draw(npz_edits(sorted(arrays)), label="edits")
    p = _npz_target(fx.scratch, kind, fx.bases)
    _savez(p, _edited_npz(arrays, edits))
    outcome(lambda: _load(kind, p, fx.model), _names(kind, p))


@fuzz(30)
@given(data=st.data())
def test_read_versioned_checks_version_and_format(fx, data):
    """``read_versioned`` itself: a file it returns has the asked format and an integer version
    in 0..supported."""
    from facespace.data.database import FORMAT, VERSION
    arrays = dict(fx.arrays["registration"])
    arrays["format"] = np.array(FORMAT)
    edits = data.draw(npz_edits(["version", "format"]), label="edits")
    p = _fresh_dir(fx.scratch) / "v.npz"
    _savez(p, _edited_npz(arrays, edits))
    a = outcome(lambda: read_versioned(p, FORMAT, VERSION), [p.name])
    if a is not None:
        assert str(a["format"]) == FORMAT
        v = a["version"]
        assert v.shape == () and v.dtype.kind in "iu" and 0 <= int(v) <= VERSION, \
            f"accepted version {v!r}"


# -- text collections ------------------------------------------------------------------------------
SAFE_ID = re.compile(r"^[^/\\\x00-\x1f]+$")


def _valid_manifest(rows) -> None:
    assert rows, "accepted: no rows"
    for ident, expr, inten, path in rows:
        assert isinstance(ident, str) and ident and isinstance(expr, str) and expr
        assert isinstance(inten, int) and inten >= 0, f"accepted intensity {inten!r}"
        assert isinstance(path, Path)


def _valid_collection(res) -> None:
    n_exp, n_id, files = res
    assert n_exp >= 1 and n_id >= 1, f"accepted counts {n_exp} x {n_id}"
    assert len(files) == n_exp * n_id


def _valid_batch(rows, key: str) -> None:
    assert rows, "accepted: no rows"
    ids = [r["id"] for r in rows]
    assert len(set(ids)) == len(ids)
    for r in rows:
        assert isinstance(r["id"], str) and SAFE_ID.match(r["id"]) and r["id"] not in (".", ".."), \
            f"accepted unsafe id {r['id']!r}"
        assert isinstance(r[key], str) and r[key]


def _valid_meta(meta) -> None:
    assert isinstance(meta, dict) and isinstance(meta["frames"], list)
    assert meta["frames"], "accepted: a sequence of no frames"
    for f in meta["frames"]:
        assert isinstance(f, dict) and isinstance(f["scan"], str) and f["scan"], \
            f"accepted frame {f!r}"


COLLECTIONS = {
    "manifest.csv": (read_manifest, _valid_manifest,
                     "identity,expression,intensity,path\nId_1,Exp1,0,Id_1_Exp1.off\n"
                     "Id_2,Exp1,1,Id_2_Exp1.off\n"),
    "FileCollection.txt": (read_file_collection, _valid_collection,
                           "# expressions\n2\n# identities\n1\nId_1_Exp1.off\nId_1_Exp2.off\n"),
    "fits.csv": (read_scan_manifest, lambda r: _valid_batch(r, "scan"),
                 "id,scan,landmarks,ground_truth\na,a.ply,a.lmk.txt,g.ply\nb,b.ply,b.lmk.txt,\n"),
    "seqs.csv": (read_sequence_manifest, lambda r: _valid_batch(r, "sequence"),
                 "id,sequence,landmarks\nA,seqA,lmA\nB,seqB,\n"),
}


@pytest.mark.parametrize("name", sorted(COLLECTIONS))
@fuzz(40)
@given(data=st.binary(max_size=400))
def test_collections_any_bytes(fx, name, data):
    read, valid, _ = COLLECTIONS[name]
    p = _fresh_dir(fx.scratch) / name
    p.write_bytes(data)
    r = outcome(lambda: read(p), [p.name])
    if r is not None:
        valid(r)


@pytest.mark.parametrize("name", sorted(COLLECTIONS))
@fuzz(50)
@given(data=st.data())
def test_collections_damaged(fx, name, data):
    read, valid, text = COLLECTIONS[name]
    p = _fresh_dir(fx.scratch) / name
    if data.draw(st.booleans(), label="text damage"):
        p.write_bytes(_encode(data.draw(damaged_text(text), label="damaged")))
    else:
        p.write_bytes(data.draw(damaged_bytes(text.encode()), label="damaged"))
    r = outcome(lambda: read(p), [p.name])
    if r is not None:
        valid(r)


def test_collections_valid_bases(scratch):
    for name, (read, valid, text) in COLLECTIONS.items():
        p = _fresh_dir(scratch) / name
        p.write_text(text)
        valid(read(p))


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids,
                                                             max_size=4), max_leaves=12)


@fuzz(60)
@given(data=st.one_of(
    st.binary(max_size=300),
    JSON_VALUES.map(lambda v: json.dumps(v).encode()),
    st.lists(st.dictionaries(st.sampled_from(["scan", "ground_truth", "pose"]), JSON_VALUES,
                             max_size=3), max_size=3).map(
        lambda fr: json.dumps({"format": "facespace-sequence", "frames": fr}).encode())))
def test_read_sequence_meta(fx, data):
    d = _fresh_dir(fx.scratch)
    (d / "sequence.json").write_bytes(data)
    meta = outcome(lambda: read_sequence_meta(d), ["sequence.json", d.name])
    if meta is not None:
        _valid_meta(meta)


@fuzz(30)
@given(report=st.binary(max_size=200))
def test_read_registration_report(fx, report):
    d = _fresh_dir(fx.scratch)
    (d / "registration.npz").write_bytes(fx.bases["registration"].read_bytes())
    (d / "registration.json").write_bytes(report)
    r = outcome(lambda: read_registration(d), ["registration.json", d.name])
    if r is not None:
        valid_registration(r)
