"""A deterministic corpus of malformed inputs for every reading command (issue #12).

Run as a script to write the whole corpus (default ``tests/bad_inputs/corpus/``, gitignored)::

    PYTHONPATH=src python tests/bad_inputs/make_corpus.py [OUT_DIR] [--big]

or import it: :func:`list_cases` gives every :class:`Case` without touching the disk,
:func:`build_corpus` writes the valid fixtures and the bad files (all, or only those a list of
cases needs) and returns the cases.

Layout of a corpus folder::

    valid/       small valid inputs (a 4-person database, a 2 x 2 multilinear model, a scan
                 with landmarks, a 4-frame sequence and its registration, a landmark model, ...)
    scan/ lmk/ db/ model/ lmkmodel/ reg/ seq/ gtseq/ lmkdir/ source/ manifest/ coef/ evalfit/
                 the bad inputs, one file (or folder) each
    outside.ply  a valid scan that a hostile sequence.json points at from ``seq/<case>/``
    ESCAPED/     where a hostile absolute id would write (must stay empty)

A :class:`Case` is one command run on one bad input, every other input valid. Its ``argv`` is
templated: ``{corpus}`` is the corpus folder, ``{out}`` the run's own output folder. Its
``offending`` paths are the files the one error line must name (any of them). ``expect`` is
``"error"`` (exit 2, one ``facespace: error:`` line naming the file) or ``"contained"`` (hostile
names: a clear exit-2 error, or a run that writes nothing outside ``{out}``).

Everything is seeded: the same corpus, byte for byte, on every run.
"""
from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import os
import shutil
import sys
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

# -- commands -------------------------------------------------------------------------------
#: Every reading command with valid inputs: ``@ROLE`` tokens are the inputs a case may replace,
#: ``{out}`` the run's output folder. Options keep every run small and fast.
COMMANDS: dict[str, tuple[str, ...]] = {
    "synth scan": ("synth", "scan", "--database", "@DB", "--identity", "1", "--expression",
                   "happiness", "--intensity", "1", "--seed", "7", "--out", "{out}/s.ply"),
    "synth scan --coefficients": ("synth", "scan", "--coefficients", "@COEF", "--no-pose",
                                  "--out", "{out}/c.ply"),
    "synth sequence": ("synth", "sequence", "--database", "@DB", "--identity", "1",
                       "--expression", "surprise", "--frames", "3", "--out", "{out}/seq"),
    "synth stats": ("synth", "stats", "@DB", "--json", "{out}/st.json", "--no-comparison"),
    "model build": ("model", "build", "@DB", "--identity-components", "2",
                    "--expression-components", "2", "--out", "{out}/m.npz"),
    "model evaluate": ("model", "evaluate", "@MODEL", "@DB", "--json", "{out}/q.json",
                       "--specificity-samples", "20", "--curve-samples", "5", "--curve-points",
                       "2"),
    "model show": ("model", "show", "@MODEL", "--out", "{out}/show", "--components", "1"),
    "model export": ("model", "export", "@MODEL", "--out", "{out}/m.rmm"),
    "optimize-correspondence": ("optimize-correspondence", "@DB", "--iterations", "1",
                                "--runs-per-shape", "1", "--evaluations-per-run", "2",
                                "--out", "{out}/opt.npz"),
    "db import": ("db", "import", "@SOURCE", "--out", "{out}/db.npz"),
    "db export": ("db", "export", "@DB", "--out", "{out}/exp"),
    "db info": ("db", "info", "@DB"),
    "db correct-drift": ("db", "correct-drift", "@DB", "--landmarks", "@DBLMKS", "--out",
                         "{out}/fixed.npz", "--json", "{out}/fix.json"),
    "align": ("align", "@SCAN", "--landmarks", "@LMK", "--model", "@MODEL", "--out",
              "{out}/a.ply", "--json", "{out}/a.json"),
    "fit": ("fit", "@MODEL", "@SCAN", "--landmarks", "@LMK", "--out", "{out}/f.ply", "--json",
            "{out}/f.json", "--coarse-iterations", "1", "--fine-iterations", "1"),
    "evaluate-fit": ("evaluate-fit", "@FIT", "--ground-truth", "@GT", "--scan", "@SCAN",
                     "--model", "@MODEL", "--fit-json", "@FITJSON", "--json", "{out}/e.json"),
    "fit-batch": ("fit-batch", "@MODEL", "@FITMANIFEST", "--out", "{out}/fb", "--workers", "1",
                  "--coarse-iterations", "1", "--fine-iterations", "1"),
    "register": ("register", "@SCAN", "--landmarks", "@LMK", "--out", "{out}/r.ply"),
    "register manifest": ("register", "@REGMANIFEST", "--out", "{out}/regdb.npz", "--workers",
                          "1"),
    "landmarks train": ("landmarks", "train", "@DB", "--out", "{out}/lm.npz"),
    "landmarks": ("landmarks", "@SEQ", "--model", "@LMKMODEL", "--out", "{out}/lp"),
    "register-sequence": ("register-sequence", "@MODEL", "@SEQ", "--landmarks", "@LMKDIR",
                          "--out", "{out}/reg", "--json", "{out}/reg.json",
                          "--coarse-iterations", "1", "--fine-iterations", "1"),
    "register-batch": ("register-batch", "@MODEL", "@SEQMANIFEST", "--out", "{out}/rb",
                       "--workers", "1", "--coarse-iterations", "1", "--fine-iterations", "1"),
    "evaluate-sequences": ("evaluate-sequences", "@REG", "--ground-truth", "@GTSEQ", "--json",
                           "{out}/es.json"),
    "morph": ("morph", "@MODEL", "@REG", "0", "@REG2", "apex", "--out", "{out}/morph",
              "--frames", "2", "--gif-size", "32", "--strip-frames", "1"),
    "synthesize-motion": ("synthesize-motion", "@MODEL", "@REG", "@REG2", "--out",
                          "{out}/syn", "--frames", "2", "--gif-size", "32", "--strip-frames",
                          "1", "--sigmas", "0"),
    "animate": ("animate", "@MODEL", "@SCAN", "--landmarks", "@LMK", "@REG", "--out",
                "{out}/anim", "--gif-size", "32", "--strip-frames", "1", "--coarse-iterations",
                "1", "--fine-iterations", "1"),
    "recognize": ("recognize", "@MODEL", "@DB", "@REG", "--json", "{out}/rec.json"),
    "evaluate-models": ("evaluate-models", "--database", "@DB", "--mwm", "@MWM", "--lmpca",
                        "@LMPCA", "--out", "{out}/em", "--json",
                        "{out}/em.json", "--scans", "1", "--conditions", "noisy",
                        "--test-identities", "1"),
}

#: The valid input of every role.
DEFAULTS: dict[str, str] = {
    "DB": "valid/db.npz", "MODEL": "valid/mm.npz", "SCAN": "valid/scan.ply",
    "LMK": "valid/scan.lmk.txt", "COEF": "valid/coef.json", "SOURCE": "valid/export",
    "FIT": "valid/fit.ply", "GT": "valid/gt.ply", "FITJSON": "valid/fit.json",
    "FITMANIFEST": "valid/fits.csv", "REGMANIFEST": "valid/reg.csv",
    "SEQMANIFEST": "valid/seqs.csv", "SEQ": "valid/seq", "LMKDIR": "valid/seq/simulated_landmarks",
    "LMKMODEL": "valid/lmk.npz", "REG": "valid/reg", "REG2": "valid/reg2", "GTSEQ": "valid/seq",
    "MWM": "valid/mwm.npz", "LMPCA": "valid/lmpca.npz", "DBLMKS": "valid/lmks.csv",
}

#: Commands that read each role.
CONSUMERS: dict[str, tuple[str, ...]] = {
    role: tuple(c for c, argv in COMMANDS.items() if f"@{role}" in argv) for role in DEFAULTS
}
CONSUMERS["REG2"] = ()          # REG covers the registration readers

#: Commands whose valid run is slow: only these kinds of damage reach them (a bad input the
#: command wrongly accepts costs its full run).
SLOW: dict[str, frozenset[str]] = {
    "evaluate-models": frozenset({"empty", "truncated", "nan-inf", "missing-key", "format",
                                  "shape-dtype"}),
    "register manifest": frozenset({"garbage", "missing-key", "empty", "shape-dtype",
                                    "hostile"}),
    "synth sequence": frozenset({"empty", "truncated", "nan-inf", "object-array"}),
    "optimize-correspondence": frozenset({"empty", "truncated", "nan-inf", "object-array",
                                          "missing-key", "format"}),
}


@dataclass(frozen=True)
class Case:
    """One command on one bad input (every other input valid)."""

    name: str                    # the bad input's name (unique per role)
    command: str                 # a key of COMMANDS
    kind: str                    # class of damage: truncated, byte-flip, nan-inf, units, ...
    argv: tuple[str, ...]        # templated with {corpus} and {out}
    offending: tuple[str, ...]   # templated paths; the error line must name one of them
    expect: str = "error"        # "error" or "contained"
    priority: bool = False       # always run (cases seen by users)
    big: bool = False            # the 1.5 M-point scan: built on request only

    @property
    def id(self) -> str:
        return f"{self.command}|{self.name}"

    def render(self, corpus: str | os.PathLike, out: str | os.PathLike) -> list[str]:
        return [_fill(a, corpus, out) for a in self.argv]

    def offending_paths(self, corpus: str | os.PathLike) -> list[Path]:
        return [Path(_fill(p, corpus, "")) for p in self.offending]


def _fill(s: str, corpus, out) -> str:
    return s.replace("{corpus}", str(corpus)).replace("{out}", str(out))


# -- bad inputs --------------------------------------------------------------------------------
Maker = Callable[["Fixtures", Path], None]


@dataclass(frozen=True)
class Bad:
    """A bad input: ``rel`` (a file or folder in the corpus) plays ``role``."""

    rel: str
    role: str
    kind: str
    make: Maker
    offending: tuple[str, ...] = ()      # default: (rel,)
    extra: tuple[tuple[str, str], ...] = ()   # other roles it replaces: (role, rel)
    commands: tuple[str, ...] | None = None   # default: CONSUMERS[role]
    expect: str = "error"
    priority: bool = False
    big: bool = False


class Fixtures:
    """The valid inputs of a corpus folder, read lazily (and cached)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.valid = self.root / "valid"

    @functools.cached_property
    def scan(self):
        from facespace.io import read_mesh
        return read_mesh(self.valid / "scan.ply")

    @functools.cached_property
    def gt(self):
        from facespace.io import read_mesh
        return read_mesh(self.valid / "gt.ply")

    @functools.cached_property
    def landmarks(self) -> dict:
        from facespace.io import read_landmarks
        return read_landmarks(self.valid / "scan.lmk.txt")

    def bytes(self, rel: str) -> bytes:
        return (self.valid / rel).read_bytes()

    def arrays(self, rel: str) -> dict:
        with np.load(self.valid / rel, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}


# ---- generic byte / text damage ----------------------------------------------------------------
def _rng(*key) -> np.random.Generator:
    return np.random.default_rng([zlib.crc32(str(k).encode()) for k in key])


def _ply_header_end(data: bytes) -> int:
    return data.index(b"end_header") + len(b"end_header\n")


def _off_header_end(data: bytes) -> int:
    return data.index(b"\n", data.index(b"\n") + 1) + 1


def _text_cut(data: bytes, offset: int) -> bytes:
    """Cut a text file inside the line holding ``offset``, just after its first token: a line
    left with too few fields (never a whole line, never a shortened number)."""
    start = data.rfind(b"\n", 0, offset) + 1
    line_end = data.find(b"\n", start)
    line = data[start:line_end if line_end >= 0 else len(data)]
    tok = len(line) - len(line.lstrip()) + len(line.split()[0]) if line.split() else 0
    return data[:start + tok + 1]


def _write_cut(src_rel: str, frac: float, text: bool, header: Callable | None = None,
               delta: int = 0) -> Maker:
    def make(fx: Fixtures, path: Path):
        data = fx.bytes(src_rel)
        if header is not None:
            off = header(data) + delta
        else:
            off = max(1, int(len(data) * frac))
        if text and header is None:
            # past the header of a PLY / OFF file: cut inside a body line
            out = _text_cut(data, off)
        else:
            out = data[:off]
        path.write_bytes(out)
    return make


def _token_positions(data: bytes, start: int, numeric: bool = True) -> np.ndarray:
    arr = np.frombuffer(data, np.uint8)
    pos = np.arange(start, len(arr))
    sel = arr[start:]
    if numeric:
        keep = (sel >= ord("0")) & (sel <= ord("9"))
    else:
        keep = (sel > 32) & (sel < 127)
    return pos[keep]


def _write_text_flips(src_rel: str, count: int, region: str, seed: str,
                      header: Callable | None = None) -> Maker:
    """Set the high bit of ``count`` bytes inside tokens (digits in the body, any token byte in
    the header): the text is no longer what it was, detectably (an invalid UTF-8 byte)."""
    def make(fx: Fixtures, path: Path):
        data = bytearray(fx.bytes(src_rel))
        h = header(bytes(data)) if header else 0
        if region == "header":
            cand = _header_positions(bytes(data[:h]))
        else:
            cand = _token_positions(bytes(data), h)
        rng = _rng(seed, src_rel, count, region)
        for p in rng.choice(cand, size=min(count, len(cand)), replace=False):
            data[p] |= 0x80
        path.write_bytes(bytes(data))
    return make


def _header_positions(head: bytes) -> np.ndarray:
    """Token bytes of the header lines that matter: PLY ``element`` / ``property`` lines (not
    comments, whose damage is harmless), or the counts line of an OFF file."""
    pos, at = [], 0
    for line in head.split(b"\n"):
        if line.startswith((b"element", b"property")) or (at > 0 and head.startswith(b"OFF")):
            pos += [at + i for i, ch in enumerate(line) if 32 < ch < 127]
        at += len(line) + 1
    return np.array(pos)


def _garbage(seed: str, size: int, prefix: bytes = b"") -> Maker:
    def make(fx: Fixtures, path: Path):
        rng = _rng("garbage", seed, size)
        path.write_bytes(prefix + rng.integers(0, 256, size, dtype=np.uint8).tobytes())
    return make


def _literal(content: bytes | str) -> Maker:
    def make(fx: Fixtures, path: Path):
        path.write_bytes(content.encode() if isinstance(content, str) else content)
    return make


# ---- meshes ------------------------------------------------------------------------------------
def write_ascii_ply(path: Path, vertices: np.ndarray, faces: np.ndarray | None = None,
                    header_vertices: int | None = None, header_faces: int | None = None) -> None:
    """An ASCII PLY written by hand, so that its header can lie."""
    v = np.asarray(vertices, float)
    nv = len(v) if header_vertices is None else header_vertices
    lines = ["ply", "format ascii 1.0", f"element vertex {nv}", "property float x",
             "property float y", "property float z"]
    if faces is not None:
        nf = len(faces) if header_faces is None else header_faces
        lines += [f"element face {nf}", "property list uchar int vertex_indices"]
    lines.append("end_header")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
        np.savetxt(fh, v, fmt="%.6f")
        if faces is not None and len(faces):
            np.savetxt(fh, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")


def _mesh_edit(fmt: str, vertices: Callable[[np.ndarray], np.ndarray] | None = None,
               faces: Callable[[np.ndarray], np.ndarray] | None = None,
               src: str = "scan") -> Maker:
    """Write the valid scan (or ground truth) with edited vertices/faces in ``fmt``."""
    def make(fx: Fixtures, path: Path):
        from facespace.io import write_mesh
        m = fx.scan if src == "scan" else fx.gt
        v = m.vertices.copy() if vertices is None else vertices(m.vertices.copy())
        t = None if m.triangles is None else m.triangles.copy()
        if faces is not None:
            t = faces(t)
        if fmt == "ply-ascii":
            write_ascii_ply(path, v, t)
        elif fmt == "ply-bin":
            _raw_binary_ply(path, v, t)
        elif fmt == "obj":
            with open(path, "w") as fh:
                np.savetxt(fh, v, fmt="v %.10g %.10g %.10g")
                if t is not None:
                    np.savetxt(fh, t + 1, fmt="f %d %d %d")
        else:
            write_mesh(path, v, t) if fmt != "off" else _raw_off(path, v, t)
    return make


def _raw_off(path: Path, v: np.ndarray, t: np.ndarray | None, header_v: int | None = None,
             header_f: int | None = None) -> None:
    t = np.zeros((0, 3), int) if t is None else t
    with open(path, "w") as fh:
        fh.write(f"OFF\n{len(v) if header_v is None else header_v} "
                 f"{len(t) if header_f is None else header_f} 0\n")
        np.savetxt(fh, v, fmt="%.10g")
        if len(t):
            np.savetxt(fh, np.column_stack([np.full(len(t), 3), t]), fmt="%d")


def _raw_binary_ply(path: Path, v: np.ndarray, t: np.ndarray | None,
                    header_v: int | None = None) -> None:
    hdr = ["ply", "format binary_little_endian 1.0",
           f"element vertex {len(v) if header_v is None else header_v}",
           "property float x", "property float y", "property float z"]
    if t is not None and len(t):
        hdr += [f"element face {len(t)}", "property list uchar int vertex_indices"]
    hdr.append("end_header")
    body = np.asarray(v, "<f4").tobytes()
    if t is not None and len(t):
        rec = np.zeros(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        rec["n"], rec["i"] = 3, t
        body += rec.tobytes()
    path.write_bytes(("\n".join(hdr) + "\n").encode() + body)


def _binary_ply_patch(patch: Callable[[bytearray, int, int, int], None]) -> Maker:
    """Patch the valid binary scan: ``patch(data, header_end, n_vertices, n_faces)``."""
    def make(fx: Fixtures, path: Path):
        data = bytearray(fx.bytes("scan.ply"))
        h = _ply_header_end(bytes(data))
        nv = len(fx.scan.vertices)
        nf = len(fx.scan.triangles)
        patch(data, h, nv, nf)
        path.write_bytes(bytes(data))
    return make


def _set_face_bytes(kind: str):
    def patch(data: bytearray, h: int, nv: int, nf: int):
        f0 = h + 12 * nv                            # the faces: (uchar, 3 x int32) records
        k = nf // 2
        rec = f0 + 13 * k
        if kind == "count":
            data[rec] = 0xFF                         # a face "of 255 vertices"
        else:
            data[rec + 1:rec + 5] = np.array([nv + 1000], "<i4").tobytes()
    return patch


def _ascii_nonfinite(src_rel: str, token: str, header: Callable | None, prefix: str = "") -> Maker:
    """Replace the first coordinate of the middle vertex line by ``token``."""
    def make(fx: Fixtures, path: Path):
        text = fx.bytes(src_rel).decode()
        h = header(text.encode()) if header else 0
        head, body = text[:h], text[h:]
        lines = body.split("\n")
        vlines = [i for i, ln in enumerate(lines) if ln.startswith(prefix) and ln.strip()
                  and (not prefix or ln.split()[0] == prefix.strip())]
        i = vlines[len(vlines) // 4]
        toks = lines[i].split()
        toks[1 if prefix else 0] = token
        lines[i] = " ".join(toks)
        path.write_text(head + "\n".join(lines))
    return make


def _tiny(n: int) -> Maker:
    def make(fx: Fixtures, path: Path):
        v = fx.scan.vertices
        idx = np.linspace(0, len(v) - 1, n).astype(int)
        write_ascii_ply(path, v[idx])
    return make


def _same_point(fx: Fixtures, path: Path):
    write_ascii_ply(path, np.repeat(fx.scan.vertices[:1], 2000, axis=0))


def _user_ply(fx: Fixtures, path: Path):
    """The case seen by users: the header promises 36801 vertices, the body holds 29440 vertex
    lines and no faces."""
    write_ascii_ply(path, fx.scan.vertices[:29440], None, header_vertices=36801)


def _user_off(fx: Fixtures, path: Path):
    _raw_off(path, fx.scan.vertices[:29440], None, header_v=36801, header_f=0)


def _short_binary(fx: Fixtures, path: Path):
    """Binary PLY whose header promises 1000 more vertices than its body holds (no faces)."""
    _raw_binary_ply(path, fx.scan.vertices, None, header_v=len(fx.scan.vertices) + 1000)


def _ascii_more_faces(fx: Fixtures, path: Path):
    write_ascii_ply(path, fx.scan.vertices, fx.scan.triangles,
                    header_faces=len(fx.scan.triangles) + 500)


def big_scan(fx: Fixtures, path: Path):
    """1.5 M points: every point of the valid scan about 50 times (a binary point cloud)."""
    from facespace.io import write_mesh
    v = np.repeat(fx.scan.vertices, -(-1_500_000 // len(fx.scan.vertices)), axis=0)[:1_500_000]
    write_mesh(path, v)


# ---- landmarks ---------------------------------------------------------------------------------
def _lmk_write(fmt: str, edit: Callable[[dict], dict] | None = None) -> Maker:
    """The valid scan's landmarks (edited) in ``fmt``: named, mp68, t13 or tlmk."""
    def make(fx: Fixtures, path: Path):
        lm = _lmk_values(fx, fmt)
        if edit is not None:
            lm = edit(lm)
        _lmk_dump(path, lm, fmt)
    return make


def _lmk_values(fx: Fixtures, fmt: str) -> dict:
    from facespace.data.kit import default_template
    from facespace.io.landmarks import THESIS_ORDER
    tpl = default_template()
    if fmt == "named":
        return {k: np.asarray(v, float) for k, v in fx.landmarks.items()}
    if fmt == "mp68":
        return {f"mp68_{i:02d}": fx.gt.vertices[j] for i, j in enumerate(tpl.multipie68)}
    return {k: fx.gt.vertices[tpl.landmarks[k]] for k in THESIS_ORDER}   # t13, tlmk


def _lmk_dump(path: Path, lm: dict, fmt: str) -> None:
    from facespace.io.landmarks import TLMK_NAMES
    if fmt == "named":
        path.write_text("".join(f"{k} {_fmt3(v)}\n" for k, v in lm.items()))
    elif fmt in ("mp68", "t13"):
        path.write_text("".join(f"{_fmt3(v)}\n" for v in lm.values()))
    else:
        inv = {v: k for k, v in TLMK_NAMES.items()}
        lines = ["# Specified 3D Landmark File", f"{len(lm)} landmarks:"]
        for k, v in lm.items():
            lines += [inv.get(k, k), _fmt3(v)]
        path.write_text("\n".join(lines) + "\n")


def _fmt3(v) -> str:
    return " ".join(str(x) if isinstance(x, str) else f"{float(x):.6f}" for x in v)


def _scale_values(f: float):
    return lambda lm: {k: np.asarray(v, float) * f for k, v in lm.items()}


def _set_value(token: str, which: int = 2):
    def edit(lm):
        lm = dict(lm)
        k = list(lm)[which]
        lm[k] = [token, lm[k][1], lm[k][2]]
        return lm
    return edit


def _tlmk_count(fx: Fixtures, path: Path, promised: int, kept: int):
    from facespace.io.landmarks import TLMK_NAMES
    lm = _lmk_values(fx, "tlmk")
    inv = {v: k for k, v in TLMK_NAMES.items()}
    items = list(lm.items())[:kept]
    lines = ["# Specified 3D Landmark File", f"{promised} landmarks:"]
    for k, v in items:
        lines += [inv[k], _fmt3(v)]
    path.write_text("\n".join(lines) + "\n")


# ---- npz files -----------------------------------------------------------------------------------
def _npz_edit(src_rel: str, edit: Callable[[dict], dict], compress: bool = False) -> Maker:
    """Rebuild a valid ``.npz`` with ``edit(arrays)`` (pickle allowed: object arrays)."""
    def make(fx: Fixtures, path: Path):
        a = edit(fx.arrays(src_rel))
        with open(path, "wb") as fh:
            (np.savez_compressed if compress else np.savez)(fh, **a)
    return make


def _set(key: str, fn: Callable[[np.ndarray], np.ndarray]):
    def edit(a):
        a = dict(a)
        a[key] = fn(a[key])
        return a
    return edit


def _drop(*keys: str):
    def edit(a):
        return {k: v for k, v in a.items() if k not in keys}
    return edit


def _put(key: str, value):
    def edit(a):
        a = dict(a)
        a[key] = value
        return a
    return edit


def _nan_at(value=np.nan, index: int | None = None):
    def fn(x):
        y = np.array(x, dtype=np.result_type(x.dtype, np.float32) if x.dtype.kind in "iub"
                     else x.dtype, copy=True)
        flat = y.reshape(-1)
        flat[len(flat) // 3 if index is None else index] = value
        return y
    return fn


def _npz_member_flip(src_rel: str, member: str, where: str) -> Maker:
    """Flip one byte inside a member of a valid (uncompressed) npz: in its ``.npy`` header or
    in the middle of its data (both covered by the zip CRC)."""
    def make(fx: Fixtures, path: Path):
        data = bytearray(fx.bytes(src_rel))
        with zipfile.ZipFile(io.BytesIO(bytes(data))) as z:
            info = z.getinfo(member + ".npy")
        h = info.header_offset
        n_name = int.from_bytes(data[h + 26:h + 28], "little")
        n_extra = int.from_bytes(data[h + 28:h + 30], "little")
        start = h + 30 + n_name + n_extra
        pos = start + 12 if where == "header" else start + info.compress_size // 2
        data[pos] ^= 0x5A
        path.write_bytes(bytes(data))
    return make


def _npz_cut(src_rel: str, frac: float | None = None, from_end: int | None = None) -> Maker:
    def make(fx: Fixtures, path: Path):
        data = fx.bytes(src_rel)
        off = len(data) - from_end if from_end is not None else max(1, int(len(data) * frac))
        path.write_bytes(data[:off])
    return make


def _npy_file(fx: Fixtures, path: Path):
    with open(path, "wb") as fh:
        np.save(fh, np.zeros((3, 3)))


# ---- folders -------------------------------------------------------------------------------------
def _link_tree(src: Path, dst: Path, skip: Iterable[str] = ()) -> None:
    """``dst`` mirrors ``src``: sub-folders recreated, files symlinked (copied if links fail),
    except the names in ``skip``."""
    skip = set(skip)
    dst.mkdir(parents=True, exist_ok=True)
    for p in sorted(src.iterdir()):
        if p.name in skip:
            continue
        q = dst / p.name
        if p.is_dir():
            _link_tree(p, q)
        else:
            try:
                os.symlink(p, q)
            except OSError:
                shutil.copy2(p, q)


def _reg_folder(edit_npz: Callable[[dict], dict] | None = None,
                npz_maker: Maker | None = None, json_bytes: bytes | None = None,
                drop_npz: bool = False) -> Maker:
    """A copy of the valid registration folder with its registration.npz / .json replaced."""
    def make(fx: Fixtures, path: Path):
        _link_tree(fx.valid / "reg", path, skip=("registration.npz", "registration.json"))
        if json_bytes is None:
            os.symlink(fx.valid / "reg" / "registration.json", path / "registration.json")
        else:
            (path / "registration.json").write_bytes(json_bytes)
        if drop_npz:
            return
        if npz_maker is not None:
            npz_maker(fx, path / "registration.npz")
        elif edit_npz is not None:
            _npz_edit("reg/registration.npz", edit_npz)(fx, path / "registration.npz")
        else:
            os.symlink(fx.valid / "reg" / "registration.npz", path / "registration.npz")
    return make


def _seq_folder(meta_edit: Callable[[dict], dict] | None = None, meta_bytes: bytes | None = None,
                frame_maker: Maker | None = None, frame: str = "frame_0001.ply",
                no_meta: bool = False, empty: bool = False, gt_maker: Maker | None = None,
                gt_name: str = "frame_0001.ply") -> Maker:
    """A copy of the valid sequence folder with sequence.json or one frame replaced."""
    def make(fx: Fixtures, path: Path):
        if empty:
            path.mkdir(parents=True, exist_ok=True)
            return
        skip = {"sequence.json"}
        if frame_maker is not None:
            skip.add(frame)
        if gt_maker is not None:
            skip.add("ground_truth")
        _link_tree(fx.valid / "seq", path, skip=skip)
        if frame_maker is not None:
            frame_maker(fx, path / frame)
        if gt_maker is not None:
            _link_tree(fx.valid / "seq" / "ground_truth", path / "ground_truth", skip={gt_name})
            gt_maker(fx, path / "ground_truth" / gt_name)
        if no_meta:
            return
        meta = json.loads((fx.valid / "seq" / "sequence.json").read_text())
        if meta_bytes is not None:
            (path / "sequence.json").write_bytes(meta_bytes)
        else:
            (path / "sequence.json").write_text(json.dumps(meta_edit(meta) if meta_edit
                                                           else meta))
    return make


def _frames(fn: Callable[[list], list]):
    def edit(meta):
        meta = dict(meta)
        meta["frames"] = fn([dict(f) for f in meta["frames"]])
        return meta
    return edit


def _lmkdir(name: str, maker: Maker) -> Maker:
    def make(fx: Fixtures, path: Path):
        _link_tree(fx.valid / "seq" / "simulated_landmarks", path, skip={name})
        maker(fx, path / name)
    return make


def _lmk_from(rel_in_valid: str, edit: Callable[[str], str]) -> Maker:
    def make(fx: Fixtures, path: Path):
        path.write_text(edit((fx.valid / rel_in_valid).read_text()))
    return make


def _source_folder(manifest: bytes | str | None = None, collection: bytes | str | None = None,
                   mesh_maker: Maker | None = None, mesh: str = "Id_1_Exp1.off",
                   keep_manifest: bool = True, keep_meshes: bool = True) -> Maker:
    """A copy of the valid exported folder (4 meshes, manifest.csv, FileCollection.txt)."""
    def make(fx: Fixtures, path: Path):
        skip = set()
        if manifest is not None or not keep_manifest:
            skip.add("manifest.csv")
        if collection is not None:
            skip.add("FileCollection.txt")
        if mesh_maker is not None:
            skip.add(mesh)
        if not keep_meshes:
            skip |= {p.name for p in (fx.valid / "export").iterdir() if p.suffix == ".off"}
        _link_tree(fx.valid / "export", path, skip=skip)
        for name, content in (("manifest.csv", manifest), ("FileCollection.txt", collection)):
            if content is not None:
                (path / name).write_bytes(content.encode() if isinstance(content, str)
                                          else content)
        if mesh_maker is not None:
            mesh_maker(fx, path / mesh)
    return make


def _off_of_gt(edit: Callable[[np.ndarray], np.ndarray] | None = None, cut: float | None = None,
               drop_vertices: int = 0) -> Maker:
    """An ``Id_*`` mesh of the exported folder: the first shape, edited."""
    def make(fx: Fixtures, path: Path):
        from facespace.io import read_mesh
        m = read_mesh(fx.valid / "export" / "Id_1_Exp1.off")
        v = m.vertices if edit is None else edit(m.vertices.copy())
        t = m.triangles
        if drop_vertices:
            v = v[:-drop_vertices]
            t = t[(t < len(v)).all(1)]
        _raw_off(path, v, t)
        if cut is not None:
            data = path.read_bytes()
            path.write_bytes(_text_cut(data, int(len(data) * cut)))
    return make


def _csv(rows: list[list[str]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


HOSTILE_IDS = {
    "parent-escape": "../../../escape",
    "absolute": "{corpus}/ESCAPED/abs",
    "slash": "a/b",
    "dotdot": "..",
    "dot": ".",
    "backslash": "..\\..\\escape",
    "nul": "nul\x00id",
    "newline": "new\nline",
    "tilde": "~",
}


def _manifest(rows: list[list[str]], encoding: str = "utf-8") -> Maker:
    def make(fx: Fixtures, path: Path):
        path.write_bytes(_fill(_csv(rows), fx.root, "").encode(encoding))
    return make


# -- the list ------------------------------------------------------------------------------------
SCAN_BASES = {"ply-bin": "scan.ply", "ply-ascii": "scan_ascii.ply", "obj": "scan.obj",
              "off": "scan.off"}
LMK_BASES = {"named": "scan.lmk.txt", "mp68": "scan.mp68.txt", "t13": "scan.t13.txt",
             "tlmk": "scan.tlmk"}


def _bads() -> list[Bad]:
    out: list[Bad] = []

    def add(rel, role, kind, make, **kw):
        out.append(Bad(rel, role, kind, make, **kw))

    # ---- scans (fit, align, register, animate, evaluate-fit --scan) ----
    for tag, src in SCAN_BASES.items():
        suffix = Path(src).suffix
        text = tag != "ply-bin"
        hdr = _ply_header_end if tag.startswith("ply") else _off_header_end if tag == "off" \
            else None
        for frac in (0.01, 0.1, 0.5, 0.9, 0.999):
            add(f"scan/{tag}-cut-{frac:g}{suffix}", "SCAN", "truncated",
                _write_cut(src, frac, text))
        if hdr is not None:
            add(f"scan/{tag}-cut-in-header{suffix}", "SCAN", "truncated",
                _write_cut(src, 0, False, hdr, -4))
            add(f"scan/{tag}-cut-after-header{suffix}", "SCAN", "truncated",
                _write_cut(src, 0, text, hdr, 7 if not text else 0))
        if text:
            add(f"scan/{tag}-flip-1{suffix}", "SCAN", "byte-flip",
                _write_text_flips(src, 1, "body", "s1", hdr))
            add(f"scan/{tag}-flip-16{suffix}", "SCAN", "byte-flip",
                _write_text_flips(src, 16, "body", "s16", hdr))
            if hdr is not None:
                add(f"scan/{tag}-flip-header{suffix}", "SCAN", "byte-flip",
                    _write_text_flips(src, 2, "header", "sh", hdr))
            prefix = "v " if tag == "obj" else ""
            for tok in ("nan", "inf"):
                add(f"scan/{tag}-{tok}{suffix}", "SCAN", "nan-inf",
                    _ascii_nonfinite(src, tok, hdr, prefix))
        else:
            add(f"scan/{tag}-flip-face-count{suffix}", "SCAN", "byte-flip",
                _binary_ply_patch(_set_face_bytes("count")))
            add(f"scan/{tag}-flip-face-index{suffix}", "SCAN", "byte-flip",
                _binary_ply_patch(_set_face_bytes("index")))
            add(f"scan/{tag}-flip-header{suffix}", "SCAN", "byte-flip",
                _write_text_flips(src, 2, "header", "sh", hdr))
            for tok, val in (("nan", np.nan), ("inf", np.inf)):
                add(f"scan/{tag}-{tok}{suffix}", "SCAN", "nan-inf",
                    _mesh_edit("ply-bin", vertices=lambda v, val=val: _put_value(v, val)))
    for unit, f in (("metres", 1e-3), ("centimetres", 0.1)):
        for fmt, suffix in (("ply-bin", ".ply"), ("off", ".off")):
            add(f"scan/{fmt}-{unit}{suffix}", "SCAN", "units",
                _mesh_edit(fmt, vertices=lambda v, f=f: v * f))
        # scan and landmarks both in the wrong unit
        add(f"scan/both-{unit}.ply", "SCAN", "units",
            _mesh_edit("ply-bin", vertices=lambda v, f=f: v * f),
            extra=(("LMK", f"lmk/both-{unit}.lmk.txt"),),
            offending=(f"scan/both-{unit}.ply", f"lmk/both-{unit}.lmk.txt"),
            commands=("fit", "align", "register", "animate"))
    add("scan/user-36801-header-29440-lines.ply", "SCAN", "counts", _user_ply, priority=True)
    add("scan/user-36801-header-29440-lines.off", "SCAN", "counts", _user_off, priority=True)
    add("scan/binary-header-more-vertices.ply", "SCAN", "counts", _short_binary)
    add("scan/ascii-header-more-faces.ply", "SCAN", "counts", _ascii_more_faces)
    add("scan/ascii-face-index-out-of-range.ply", "SCAN", "counts",
        _mesh_edit("ply-ascii", faces=lambda t: _put_value(t, len(t) * 7)))
    add("scan/obj-face-index-out-of-range.obj", "SCAN", "counts",
        _mesh_edit("obj", faces=lambda t: _put_value(t, 10 ** 7)))
    add("scan/off-face-index-negative.off", "SCAN", "counts",
        _mesh_edit("off", faces=lambda t: _put_value(t, -5)))
    for suffix in (".ply", ".obj", ".off"):
        add(f"scan/zero-bytes{suffix}", "SCAN", "empty", _literal(b""))
        add(f"scan/binary-garbage{suffix}", "SCAN", "garbage", _garbage(suffix, 4096))
    add("scan/whitespace-only.off", "SCAN", "empty", _literal("\n\n   \n"))
    add("scan/ply-magic-then-garbage.ply", "SCAN", "garbage", _garbage("pm", 2048, b"ply\n"))
    add("scan/text-garbage.obj", "SCAN", "garbage",
        _literal("this is not a mesh\nv one two three\n"))
    for n in (2, 3, 10):
        add(f"scan/tiny-{n}-points.ply", "SCAN", "tiny", _tiny(n))
    add("scan/one-point-repeated.ply", "SCAN", "tiny", _same_point)
    add("scan/big-1.5M-duplicated-points.ply", "SCAN", "big", big_scan, big=True,
        commands=("fit",), expect="contained")

    # ---- landmark files (fit, align, register, animate) ----
    for tag, src in LMK_BASES.items():
        suffix = ".tlmk" if tag == "tlmk" else ".txt"
        for frac in (0.1, 0.5, 0.9):
            add(f"lmk/{tag}-cut-{frac:g}{suffix}", "LMK", "truncated",
                _write_cut(src, frac, True))
        for n in (1, 5):
            add(f"lmk/{tag}-flip-{n}{suffix}", "LMK", "byte-flip",
                _write_text_flips(src, n, "body", f"l{n}"))
        for tok in ("nan", "inf"):
            add(f"lmk/{tag}-{tok}{suffix}", "LMK", "nan-inf", _lmk_write(tag, _set_value(tok)))
        add(f"lmk/{tag}-metres{suffix}", "LMK", "units", _lmk_write(tag, _scale_values(1e-3)))
    add("lmk/named-centimetres.txt", "LMK", "units", _lmk_write("named", _scale_values(0.1)))
    for unit, f in (("metres", 1e-3), ("centimetres", 0.1)):
        add(f"lmk/both-{unit}.lmk.txt", "LMK", "units", _lmk_write("named", _scale_values(f)),
            commands=())                              # made for scan/both-<unit>.ply
    add("lmk/tlmk-promises-13-has-12.tlmk", "LMK", "counts",
        lambda fx, p: _tlmk_count(fx, p, 13, 12))
    add("lmk/tlmk-promises-5-has-13.tlmk", "LMK", "counts",
        lambda fx, p: _tlmk_count(fx, p, 5, 13))
    add("lmk/tlmk-promises-minus-1.tlmk", "LMK", "counts",
        lambda fx, p: _tlmk_count(fx, p, -1, 13))
    add("lmk/mp68-67-rows.txt", "LMK", "counts",
        _lmk_write("mp68", lambda lm: dict(list(lm.items())[:67])))
    add("lmk/t13-12-rows.txt", "LMK", "counts",
        _lmk_write("t13", lambda lm: dict(list(lm.items())[:12])))
    add("lmk/named-five-fields.txt", "LMK", "counts",
        _lmk_from("scan.lmk.txt", lambda t: t.replace("\n", " 1.0\n", 1)))
    add("lmk/named-unknown-name.txt", "LMK", "names",
        _lmk_from("scan.lmk.txt", lambda t: "third_eye 0 0 90\n" + t))
    add("lmk/named-duplicate-name.txt", "LMK", "names",
        _lmk_from("scan.lmk.txt", lambda t: t + t.splitlines()[0] + "\n"))
    add("lmk/tlmk-unknown-label.tlmk", "LMK", "names",
        _lmk_from("scan.tlmk", lambda t: t.replace("Nose tip", "Nose top")))
    add("lmk/zero-bytes.lmk.txt", "LMK", "empty", _literal(b""))
    add("lmk/zero-bytes.tlmk", "LMK", "empty", _literal(b""))
    add("lmk/comments-only.lmk.txt", "LMK", "empty", _literal("# nothing here\n#\n"))
    add("lmk/binary-garbage.lmk.txt", "LMK", "garbage", _garbage("lmk", 1024))
    add("lmk/binary-garbage.tlmk", "LMK", "garbage", _garbage("tlmk", 1024))

    # ---- databases ----
    db = "db.npz"
    _npz_common(add, "db", db, "DB", big_member="shapes", float_key="shapes",
                missing="present", fmt_other="facespace-pca-model")
    add("db/nan-in-present-shape.npz", "DB", "nan-inf", _npz_edit(db, _set("shapes", _nan_at())))
    add("db/inf-in-present-shape.npz", "DB", "nan-inf",
        _npz_edit(db, _set("shapes", _nan_at(np.inf))))
    add("db/shapes-in-metres.npz", "DB", "units",
        _npz_edit(db, _set("shapes", lambda s: s * np.float32(1e-3))))
    add("db/shapes-in-centimetres.npz", "DB", "units",
        _npz_edit(db, _set("shapes", lambda s: s * np.float32(0.1))))
    add("db/shapes-missing-a-vertex.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("shapes", lambda s: s[:, :, :-1])))
    add("db/shapes-as-strings.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("shapes", lambda s: s[:1, :1, :2].astype(str))))
    add("db/present-wrong-shape.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("present", lambda p: p[:, :-1])))
    add("db/intensities-as-floats-nan.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("expression_intensities", lambda x: np.full(x.shape, np.nan))))
    add("db/template-triangle-out-of-range.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("template_triangles", lambda t: _put_value(t, 10 ** 6))))
    add("db/template-landmark-out-of-range.npz", "DB", "shape-dtype",
        _npz_edit(db, _set("template_landmark_vertices", lambda t: _put_value(t, 10 ** 6))))
    add("db/object-identity-ids.npz", "DB", "object-array",
        _npz_edit(db, _set("identity_ids", lambda x: x.astype(object))))

    # ---- models ----
    mm = "mm.npz"
    _npz_common(add, "model", mm, "MODEL", big_member="vertex_tensor", float_key="mean",
                missing="mean", fmt_other="facespace-face-database")
    add("model/nan-in-mean.npz", "MODEL", "nan-inf", _npz_edit(mm, _set("mean", _nan_at())))
    add("model/inf-in-tensor.npz", "MODEL", "nan-inf",
        _npz_edit(mm, _set("vertex_tensor", _nan_at(np.inf))))
    add("model/nan-in-gram.npz", "MODEL", "nan-inf", _npz_edit(mm, _set("gram", _nan_at())))
    add("model/nan-in-eigenvalues.npz", "MODEL", "nan-inf",
        _npz_edit(mm, _set("identity_eigenvalues", _nan_at(index=0))))
    add("model/in-metres.npz", "MODEL", "units",
        _npz_edit(mm, lambda a: {**a, "mean": a["mean"] * 1e-3,
                                 "vertex_tensor": a["vertex_tensor"] * 1e-3,
                                 "gram": a["gram"] * 1e-6}))
    add("model/mean-too-short.npz", "MODEL", "shape-dtype",
        _npz_edit(mm, _set("mean", lambda m: m[:-1])))
    add("model/tensor-wrong-shape.npz", "MODEL", "shape-dtype",
        _npz_edit(mm, _set("vertex_tensor", lambda t: t[:, :, :1])))
    add("model/mean-as-strings.npz", "MODEL", "shape-dtype",
        _npz_edit(mm, _set("mean", lambda m: m[:5].astype(str))))
    add("model/template-triangle-out-of-range.npz", "MODEL", "shape-dtype",
        _npz_edit(mm, _set("template_triangles", lambda t: _put_value(t, 10 ** 6))))
    add("model/object-method.npz", "MODEL", "object-array",
        _npz_edit(mm, _set("method", lambda x: np.array(str(x), dtype=object))))
    add("model/pca-nan-mean.npz", "MODEL", "nan-inf", _npz_edit("pca.npz", _set("mean",
                                                                             _nan_at())),
        commands=("fit", "align", "model evaluate", "model show"))
    add("model/pca-for-multilinear-only.npz", "MODEL", "format",
        lambda fx, p: shutil.copy(fx.valid / "pca.npz", p),
        commands=("morph", "synthesize-motion", "animate", "recognize"))

    # ---- wavelet models (evaluate-models --mwm / --lmpca, fit) ----
    add("mwm/cut-0.5.npz", "MWM", "truncated", _npz_cut("mwm.npz", 0.5))
    add("mwm/nan-in-core.npz", "MWM", "nan-inf", _npz_edit("mwm.npz", _set("core", _nan_at())))
    add("mwm/a-multilinear-model.npz", "MWM", "format",
        lambda fx, p: shutil.copy(fx.valid / "mm.npz", p))
    add("mwm/no-core.npz", "MWM", "missing-key", _npz_edit("mwm.npz", _drop("core")))
    # a damaged size: 40 refinements of the wavelet grid (an allocation of exabytes)
    add("model/wavelet-levels-40.npz", "MODEL", "shape-dtype",
        _npz_edit("mwm.npz", _put("wavelet_levels", np.array(40))), commands=("fit",))
    # (a 2 x 2 wavelet model is valid input: it once crashed the fit, fixed, and is tested in
    # tests/fitting/test_qp.py)
    for name, kind in (("nan-in-core", "nan-inf"), ("cut-0.5", "truncated")):          # the same, given to fit
        add(f"model/wavelet-{name}.npz", "MODEL", kind,
            lambda fx, p, name=name: _mwm_bad(fx, p, name), commands=("fit",))
    add("lmpca/nan-in-basis.npz", "LMPCA", "nan-inf",
        _npz_edit("lmpca.npz", _set("basis", _nan_at())))
    add("lmpca/a-multilinear-model.npz", "LMPCA", "format",
        lambda fx, p: shutil.copy(fx.valid / "mm.npz", p))
    add("lmpca/no-basis.npz", "LMPCA", "missing-key", _npz_edit("lmpca.npz", _drop("basis")))

    # ---- landmark models ----
    lk = "lmk.npz"
    _npz_common(add, "lmkmodel", lk, "LMKMODEL", big_member="pdm_basis", float_key="mean_face",
                missing="edges", fmt_other="facespace-face-database", few=True)
    add("lmkmodel/nan-mean-face.npz", "LMKMODEL", "nan-inf",
        _npz_edit(lk, _set("mean_face", _nan_at())))
    add("lmkmodel/inf-descriptor-cov.npz", "LMKMODEL", "nan-inf",
        _npz_edit(lk, _set("descriptor_cov", _nan_at(np.inf))))
    add("lmkmodel/triangle-out-of-range.npz", "LMKMODEL", "shape-dtype",
        _npz_edit(lk, _set("triangles", lambda t: _put_value(t, 10 ** 6))))
    add("lmkmodel/landmark-vertex-out-of-range.npz", "LMKMODEL", "shape-dtype",
        _npz_edit(lk, _set("landmark_vertices", lambda t: _put_value(t, 10 ** 6))))
    add("lmkmodel/edge-out-of-range.npz", "LMKMODEL", "shape-dtype",
        _npz_edit(lk, _set("edges", lambda t: _put_value(t, 99))))
    add("lmkmodel/names-shorter.npz", "LMKMODEL", "shape-dtype",
        _npz_edit(lk, _set("names", lambda t: t[:-1])))
    add("lmkmodel/a-database.npz", "LMKMODEL", "format",
        lambda fx, p: shutil.copy(fx.valid / "db.npz", p))

    # ---- registration folders (evaluate-sequences, morph, synthesize-motion, animate,
    #      recognize) ----
    rn = "reg/registration.npz"
    for frac in (0.05, 0.5, 0.95):
        add(f"reg/cut-{frac:g}", "REG", "truncated", _reg_folder(npz_maker=_npz_cut(rn, frac)),
            offending=(f"reg/cut-{frac:g}/registration.npz",))
    add("reg/flip-data", "REG", "byte-flip",
        _reg_folder(npz_maker=_npz_member_flip(rn, "scan_to_model", "data")),
        offending=("reg/flip-data/registration.npz",))
    add("reg/flip-npy-header", "REG", "byte-flip",
        _reg_folder(npz_maker=_npz_member_flip(rn, "expression", "header")),
        offending=("reg/flip-npy-header/registration.npz",))
    for name, kind, edit in (
            ("nan-expression", "nan-inf", _set("expression", _nan_at())),
            ("inf-identity", "nan-inf", _set("identity", _nan_at(np.inf, 0))),
            ("nan-scan-to-model", "nan-inf", _set("scan_to_model", _nan_at())),
            ("object-frames", "object-array", _set("frames", lambda x: x.astype(object))),
            ("no-frames", "missing-key", _drop("frames")),
            ("no-identity", "missing-key", _drop("identity")),
            ("no-expression", "missing-key", _drop("expression")),
            ("version-string", "version", _put("version", np.array("1"))),
            ("version-99", "version", _put("version", np.array(99))),
            ("frames-count-mismatch", "shape-dtype", _set("frames", lambda x: x[:-1])),
            ("identity-too-long", "shape-dtype", _set("identity", lambda x: np.r_[x, 0.0])),
            ("expression-1d", "shape-dtype", _set("expression", lambda x: x[:, 0])),
            ("format-model", "format", _put("format", np.array("facespace-multilinear-model"))),
    ):
        add(f"reg/{name}", "REG", kind, _reg_folder(edit),
            offending=(f"reg/{name}/registration.npz",))
    add("reg/zero-byte-npz", "REG", "empty", _reg_folder(npz_maker=_literal(b"")),
        offending=("reg/zero-byte-npz/registration.npz",))
    add("reg/garbage-npz", "REG", "garbage", _reg_folder(npz_maker=_garbage("reg", 3000)),
        offending=("reg/garbage-npz/registration.npz",))
    add("reg/no-npz", "REG", "missing-key", _reg_folder(drop_npz=True),
        offending=("reg/no-npz",))
    add("reg/json-invalid", "REG", "json", _reg_folder(json_bytes=b'{"frames": 4, "sec'),
        offending=("reg/json-invalid/registration.json",), commands=("evaluate-sequences",))
    add("reg/json-binary", "REG", "json",
        _reg_folder(json_bytes=bytes(range(256)) * 4),
        offending=("reg/json-binary/registration.json",), commands=("evaluate-sequences",))

    # ---- sequence folders (register-sequence, landmarks) ----
    for name, kind, kw, off in (
            ("json-invalid", "json", dict(meta_bytes=b'{"frames": [{"scan": "frame_'),
             "sequence.json"),
            ("json-binary", "json", dict(meta_bytes=bytes(range(256)) * 8), "sequence.json"),
            ("json-frames-not-list", "json", dict(meta_edit=lambda m: {**m, "frames": 4}),
             "sequence.json"),
            ("json-frames-empty", "json", dict(meta_edit=lambda m: {**m, "frames": []}),
             "sequence.json"),
            ("json-top-level-list", "json", dict(meta_bytes=b"[1, 2, 3]"), "sequence.json"),
            ("json-scan-not-string", "json",
             dict(meta_edit=_frames(lambda fr: [{**f, "scan": 7} for f in fr])),
             "sequence.json"),
            ("json-frame-file-missing", "missing-key",
             dict(meta_edit=_frames(lambda fr: fr + [{"scan": "frame_9999.ply"}])),
             "frame_9999.ply"),
            ("frame-truncated", "truncated",
             dict(frame_maker=_write_cut("seq/frame_0001.ply", 0.5, False)), "frame_0001.ply"),
            ("frame-nan", "nan-inf",
             dict(frame_maker=_mesh_edit("ply-bin", vertices=lambda v: _put_value(v, np.nan))),
             "frame_0001.ply"),
            ("frame-metres", "units",
             dict(frame_maker=_mesh_edit("ply-bin", vertices=lambda v: v * 1e-3)),
             "frame_0001.ply"),
            ("frame-zero-bytes", "empty", dict(frame_maker=_literal(b"")), "frame_0001.ply"),
            ("empty-folder", "empty", dict(empty=True), ""),
    ):
        rel = f"seq/{name}"
        add(rel, "SEQ", kind, _seq_folder(**kw), offending=(f"{rel}/{off}" if off else rel,))
    add("seq/hostile-frame-outside", "SEQ", "hostile",
        _seq_folder(meta_edit=_frames(lambda fr: [{**f, "scan": "../../outside.ply"}
                                                  if i == 1 else f for i, f in enumerate(fr)])),
        offending=("seq/hostile-frame-outside/sequence.json",), expect="contained")
    # ground-truth sequence folders (evaluate-sequences --ground-truth)
    add("gtseq/gt-truncated", "GTSEQ", "truncated",
        _seq_folder(gt_maker=_write_cut("seq/ground_truth/frame_0001.ply", 0.5, False)),
        offending=("gtseq/gt-truncated/ground_truth/frame_0001.ply",))
    add("gtseq/gt-wrong-vertex-count", "GTSEQ", "shape-dtype",
        _seq_folder(gt_maker=lambda fx, p: _raw_binary_ply(p, fx.gt.vertices[:-10], None)),
        offending=("gtseq/gt-wrong-vertex-count/ground_truth/frame_0001.ply",))
    add("gtseq/gt-nan", "GTSEQ", "nan-inf",
        _seq_folder(gt_maker=_mesh_edit("ply-bin", lambda v: _put_value(v, np.nan), src="gt")),
        offending=("gtseq/gt-nan/ground_truth/frame_0001.ply",))
    add("gtseq/json-invalid", "GTSEQ", "json", _seq_folder(meta_bytes=b"{{{"),
        offending=("gtseq/json-invalid/sequence.json",))
    # landmark folders (register-sequence --landmarks)
    lname = "frame_0001.lmk.txt"
    for name, kind, maker in (
            ("cut", "truncated", _write_cut(f"seq/simulated_landmarks/{lname}", 0.5, True)),
            ("garbage", "garbage", _garbage("ld", 512)),
            ("nan", "nan-inf", _lmk_from(f"seq/simulated_landmarks/{lname}",
                                         lambda t: t.replace(t.split()[1], "nan", 1))),
            ("metres", "units", _lmk_scaled_file(f"seq/simulated_landmarks/{lname}", 1e-3)),
    ):
        add(f"lmkdir/{name}", "LMKDIR", kind, _lmkdir(lname, maker),
            offending=(f"lmkdir/{name}/{lname}",))
    add("lmkdir/is-a-file", "LMKDIR", "garbage", _literal("not a folder\n"))

    # ---- db import sources ----
    ok_rows = [["identity", "expression", "intensity", "path"],
               ["Id_1", "Exp1", "0", "Id_1_Exp1.off"]]
    for name, kind, kw, off in (
            ("manifest-binary", "garbage", dict(manifest=bytes(range(256)) * 8),
             "manifest.csv"),
            ("manifest-missing-column", "missing-key",
             dict(manifest="identity,expression,path\nId_1,Exp1,Id_1_Exp1.off\n"),
             "manifest.csv"),
            ("manifest-intensity-not-int", "shape-dtype",
             dict(manifest="identity,expression,intensity,path\nId_1,Exp1,high,Id_1_Exp1.off\n"),
             "manifest.csv"),
            ("manifest-header-only", "empty",
             dict(manifest="identity,expression,intensity,path\n"), "manifest.csv"),
            ("manifest-zero-bytes", "empty", dict(manifest=b""), "manifest.csv"),
            ("manifest-listed-twice", "counts",
             dict(manifest=_csv(ok_rows + [ok_rows[1]])), "manifest.csv"),
            ("mesh-truncated", "truncated", dict(mesh_maker=_off_of_gt(cut=0.5)),
             "Id_1_Exp1.off"),
            ("mesh-nan", "nan-inf",
             dict(mesh_maker=_off_of_gt(lambda v: _put_value(v, np.nan))), "Id_1_Exp1.off"),
            ("mesh-metres", "units", dict(mesh_maker=_off_of_gt(lambda v: v * 1e-3)),
             "Id_1_Exp1.off"),
            ("mesh-wrong-vertex-count", "shape-dtype",
             dict(mesh_maker=_off_of_gt(drop_vertices=5)), "Id_1_Exp1.off"),
            ("mesh-garbage", "garbage", dict(mesh_maker=_garbage("mg", 2048)), "Id_1_Exp1.off"),
            ("collection-binary", "garbage",
             dict(keep_manifest=False, collection=bytes(range(256)) * 8), "FileCollection.txt"),
            ("collection-wrong-counts", "counts",
             dict(keep_manifest=False, collection="2\n3\nId_1_Exp1.off\n"),
             "FileCollection.txt"),
            ("collection-negative-counts", "counts",
             dict(keep_manifest=False, collection="-1\n-1\nId_1_Exp1.off\n"),
             "FileCollection.txt"),
            ("collection-counts-not-numbers", "counts",
             dict(keep_manifest=False, collection="two\nthree\nId_1_Exp1.off\n"),
             "FileCollection.txt"),
            ("collection-zero-bytes", "empty", dict(keep_manifest=False, collection=b""),
             "FileCollection.txt"),
    ):
        rel = f"source/{name}"
        add(rel, "SOURCE", kind, _source_folder(**kw), offending=(f"{rel}/{off}",))
    add("source/no-meshes", "SOURCE", "empty",
        lambda fx, p: p.mkdir(parents=True, exist_ok=True), offending=("source/no-meshes",))
    add("source/only-id-mesh-truncated", "SOURCE", "truncated",
        lambda fx, p: (p.mkdir(parents=True, exist_ok=True),
                       _off_of_gt(cut=0.3)(fx, p / "Id_1_Exp1.off")),
        offending=("source/only-id-mesh-truncated/Id_1_Exp1.off",))
    add("source/direct-manifest-binary.csv", "SOURCE", "garbage", _garbage("dm", 1500))
    add("source/direct-collection-binary.txt", "SOURCE", "garbage", _garbage("dc", 1500))
    add("source/direct-collection-utf16.txt", "SOURCE", "garbage",
        _literal("1\n1\nId_1_Exp1.off\n".encode("utf-16")))

    # ---- batch manifests ----
    v = "{corpus}/valid"
    for role, header, row, name in (
            ("FITMANIFEST", ["id", "scan", "landmarks"],
             ["{id}", f"{v}/scan.ply", f"{v}/scan.lmk.txt"], "fits"),
            ("REGMANIFEST", ["id", "scan", "landmarks", "identity", "expression", "intensity"],
             ["{id}", f"{v}/scan.ply", f"{v}/scan.lmk.txt", "S001", "happiness", "1"], "reg"),
            ("SEQMANIFEST", ["id", "sequence", "landmarks"],
             ["{id}", f"{v}/seq", f"{v}/seq/simulated_landmarks"], "seqs"),
    ):
        base = f"manifest/{name}"
        add(f"{base}-binary.csv", role, "garbage", _garbage(name, 2000))
        add(f"{base}-zero-bytes.csv", role, "empty", _literal(b""))
        add(f"{base}-header-only.csv", role, "empty", _manifest([header]))
        plain = [c.replace("{id}", "x") for c in row]
        add(f"{base}-utf16.csv", role, "garbage", _manifest([header, plain], "utf-16"))
        # without its second column (scan / sequence)
        add(f"{base}-missing-column.csv", role, "missing-key",
            _manifest([header[:1] + header[2:], plain[:1] + plain[2:]]))
        add(f"{base}-repeated-ids.csv", role, "counts",
            _manifest([header] + [[c.replace("{id}", "twin") for c in row]] * 2))
        for hname, hid in HOSTILE_IDS.items():
            add(f"{base}-hostile-{hname}.csv", role, "hostile",
                _manifest([header, [c.replace("{id}", hid) for c in row]]),
                expect="contained")
    add("manifest/reg-intensity-not-int.csv", "REGMANIFEST", "shape-dtype",
        _manifest([["scan", "landmarks", "identity", "expression", "intensity"],
                   [f"{v}/scan.ply", f"{v}/scan.lmk.txt", "S001", "happiness", "high"]]))
    # ---- a database's landmark manifest (db correct-drift) ----
    lm_header = ["identity", "expression", "intensity", "path"]
    lm_row = ["S001", "neutral", "0", "lmks/S001_0.lmk.txt"]
    add("manifest/lmks-binary.csv", "DBLMKS", "garbage", _garbage("lmks", 2000))
    add("manifest/lmks-zero-bytes.csv", "DBLMKS", "empty", _literal(b""))
    add("manifest/lmks-header-only.csv", "DBLMKS", "empty", _manifest([lm_header]))
    add("manifest/lmks-missing-column.csv", "DBLMKS", "missing-key",
        _manifest([lm_header[:3], lm_row[:3]]))
    add("manifest/lmks-unknown-identity.csv", "DBLMKS", "counts",
        _manifest([lm_header, ["nobody"] + lm_row[1:]]))
    add("manifest/lmks-no-file-exists.csv", "DBLMKS", "empty",
        _manifest([lm_header, lm_row[:3] + ["nowhere.lmk.txt"]]))
    add("manifest/fits-empty-scan.csv", "FITMANIFEST", "empty",
        _manifest([["id", "scan", "landmarks"], ["a", "", f"{v}/scan.lmk.txt"]]))

    # ---- coefficients (synth scan --coefficients) ----
    for name, kind, content in (
            ("invalid-json", "json", '{"identity": [0.5, '),
            ("binary", "garbage", bytes(range(256)) * 2),
            ("top-level-list", "json", "[0.5, 1.0]"),
            ("identity-not-list", "shape-dtype", '{"identity": "tall"}'),
            ("identity-strings", "shape-dtype", '{"identity": ["a", "b"]}'),
            ("identity-too-long", "shape-dtype", json.dumps({"identity": [0.1] * 1000})),
            ("identity-nested", "shape-dtype", '{"identity": [[1, 2], [3, 4]]}'),
            ("identity-nan", "nan-inf", '{"identity": [NaN, 0.2]}'),
            ("identity-infinity", "nan-inf", '{"identity": [Infinity]}'),
            ("identity-huge", "nan-inf", '{"identity": [1e308, -1e308]}'),
            ("blendshapes-nan", "nan-inf", '{"identity": [0.5], "blendshapes": {"jawOpen": NaN}}'),
            ("blendshapes-unknown", "names",
             '{"identity": [0.5], "blendshapes": {"thirdEyeOpen": 1}}'),
            ("blendshapes-not-dict", "shape-dtype", '{"identity": [0.5], "blendshapes": [1, 2]}'),
    ):
        add(f"coef/{name}.json", "COEF", kind, _literal(content))

    # ---- evaluate-fit inputs ----
    add("evalfit/fit-truncated.ply", "FIT", "truncated", _write_cut("fit.ply", 0.5, False))
    add("evalfit/fit-is-the-scan.ply", "FIT", "shape-dtype",
        lambda fx, p: shutil.copy(fx.valid / "scan.ply", p))
    add("evalfit/fit-nan.ply", "FIT", "nan-inf",
        _mesh_edit("ply-bin", lambda v: _put_value(v, np.nan), src="gt"))
    add("evalfit/gt-truncated.ply", "GT", "truncated", _write_cut("gt.ply", 0.5, False))
    add("evalfit/gt-wrong-vertex-count.ply", "GT", "shape-dtype",
        lambda fx, p: _raw_binary_ply(p, fx.gt.vertices[:-10], None))
    add("evalfit/gt-metres.ply", "GT", "units",
        _mesh_edit("ply-bin", lambda v: v * 1e-3, src="gt"))
    add("evalfit/fit-json-invalid.json", "FITJSON", "json", _literal('{"options": {"box'))
    add("evalfit/fit-json-binary.json", "FITJSON", "garbage", _garbage("fj", 600))
    add("evalfit/fit-json-options-not-dict.json", "FITJSON", "json",
        _literal('{"options": 5}'))
    add("evalfit/fit-json-box-string.json", "FITJSON", "shape-dtype",
        _literal('{"options": {"box_identity": "wide", "box_expression": null}}'))
    return out


def _put_value(a: np.ndarray, value) -> np.ndarray:
    a = np.array(a, dtype=float if isinstance(value, float) else a.dtype, copy=True)
    a.reshape(-1)[a.size // 2] = value
    return a


def _build_model(fx: Fixtures, path: Path, kind: str, *args, **kw) -> None:
    from facespace.data import FaceDatabase
    from facespace.models.build import build_model
    build_model(FaceDatabase.load(fx.valid / "db.npz"), kind, *args, **kw).save(path)


def _mwm_bad(fx: Fixtures, path: Path, name: str) -> None:
    if name == "nan-in-core":
        _npz_edit("mwm.npz", _set("core", _nan_at()))(fx, path)
    elif name == "cut-0.5":
        _npz_cut("mwm.npz", 0.5)(fx, path)
    else:
        _build_model(fx, path, "wavelet-multilinear", 2, 2, wavelet_levels=2)


def _lmk_scaled_file(src_rel: str, f: float) -> Maker:
    def make(fx: Fixtures, path: Path):
        from facespace.io import read_landmarks, write_landmarks
        lm = read_landmarks(fx.valid / src_rel)
        write_landmarks(path, {k: v * f for k, v in lm.items()})
    return make


def _npz_common(add, folder: str, src: str, role: str, big_member: str, float_key: str,
                missing: str, fmt_other: str, few: bool = False) -> None:
    """The damage every versioned npz gets: truncations, flips, empty and garbage files, a bare
    .npy, object arrays, version and format entries, a missing array."""
    fracs = (0.001, 0.5, 0.999) if few else (0.001, 0.3, 0.7, 0.999)
    for frac in fracs:
        add(f"{folder}/cut-{frac:g}.npz", role, "truncated", _npz_cut(src, frac))
    add(f"{folder}/cut-central-directory.npz", role, "truncated", _npz_cut(src, from_end=30))
    add(f"{folder}/flip-data.npz", role, "byte-flip", _npz_member_flip(src, big_member, "data"))
    add(f"{folder}/flip-npy-header.npz", role, "byte-flip",
        _npz_member_flip(src, big_member, "header"))
    if not few:
        add(f"{folder}/flip-version-member.npz", role, "byte-flip",
            _npz_member_flip(src, "version", "data"))
    add(f"{folder}/zero-bytes.npz", role, "empty", _literal(b""))
    add(f"{folder}/garbage.npz", role, "garbage", _garbage(folder, 5000))
    add(f"{folder}/zip-magic-then-garbage.npz", role, "garbage",
        _garbage(folder + "z", 5000, b"PK\x03\x04"))
    add(f"{folder}/a-bare-npy.npz", role, "format", _npy_file)
    add(f"{folder}/object-{float_key}.npz", role, "object-array",
        _npz_edit(src, _set(float_key, lambda x: x.astype(object))))
    add(f"{folder}/object-version.npz", role, "object-array",
        _npz_edit(src, _put("version", np.array(1, dtype=object))))
    add(f"{folder}/no-version.npz", role, "version", _npz_edit(src, _drop("version")))
    add(f"{folder}/version-float.npz", role, "version",
        _npz_edit(src, _put("version", np.array(1.5))))
    add(f"{folder}/version-string.npz", role, "version",
        _npz_edit(src, _put("version", np.array("1"))))
    add(f"{folder}/version-99.npz", role, "version", _npz_edit(src, _put("version",
                                                                         np.array(99))))
    if not few:
        add(f"{folder}/version-array.npz", role, "version",
            _npz_edit(src, _put("version", np.array([1, 1]))))
        add(f"{folder}/version-negative.npz", role, "version",
            _npz_edit(src, _put("version", np.array(-3))))
    add(f"{folder}/format-other.npz", role, "format",
        _npz_edit(src, _put("format", np.array(fmt_other))))
    add(f"{folder}/format-missing.npz", role, "format", _npz_edit(src, _drop("format")))
    add(f"{folder}/format-bytes.npz", role, "format",
        _npz_edit(src, _put("format", np.frombuffer(b"\xff\xfe\x00", np.uint8))))
    add(f"{folder}/no-{missing}.npz", role, "missing-key", _npz_edit(src, _drop(missing)))
    add(f"{folder}/compressed-then-cut.npz", role, "truncated",
        lambda fx, p: (_npz_edit(src, lambda a: a, compress=True)(fx, p),
                       p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])))


# -- expansion into cases -------------------------------------------------------------------------
def list_cases(big: bool = False) -> list[Case]:
    """Every case, in a fixed order (no disk access)."""
    cases = []
    for b in _bads():
        if b.big and not big:
            continue
        cmds = CONSUMERS[b.role] if b.commands is None else b.commands
        for c in cmds:
            if c in SLOW and b.kind not in SLOW[c]:
                continue
            subs = {b.role: b.rel, **dict(b.extra)}
            argv = []
            for a in COMMANDS[c]:
                if a.startswith("@"):
                    role = a[1:]
                    a = "{corpus}/" + (subs.get(role) or DEFAULTS[role])
                argv.append(a)
            off = tuple("{corpus}/" + p for p in (b.offending or (b.rel,)))
            cases.append(Case(b.rel, c, b.kind, tuple(argv), off, b.expect, b.priority, b.big))
    return cases


def valid_argv(command: str) -> list[str]:
    """The command on valid inputs only (templated like a case)."""
    return ["{corpus}/" + DEFAULTS[a[1:]] if a.startswith("@") else a for a in COMMANDS[command]]


def sample_cases(cases: list[Case], n: int, seed: int = 0) -> list[Case]:
    """A deterministic stratified sample: every priority case, then round-robin over the
    commands, each taking the next of its damage kinds in turn (groups shuffled with
    ``seed``), until ``n`` cases."""
    import random
    rnd = random.Random(seed)
    chosen = [c for c in cases if c.priority]
    groups: dict[str, dict[str, list[Case]]] = {}
    for c in cases:
        if not c.priority:
            groups.setdefault(c.command, {}).setdefault(c.kind, []).append(c)
    queues = {}
    for cmd in sorted(groups):
        kinds = sorted(groups[cmd])
        rnd.shuffle(kinds)
        for k in kinds:
            rnd.shuffle(groups[cmd][k])
        # this command's cases: first one of each kind, then the second of each, ...
        depth = max(len(g) for g in groups[cmd].values())
        queues[cmd] = [groups[cmd][k][d] for d in range(depth) for k in kinds
                       if d < len(groups[cmd][k])]
    d = 0
    while len(chosen) < n and any(len(q) > d for q in queues.values()):
        for cmd in sorted(queues):
            if len(chosen) < n and len(queues[cmd]) > d:
                chosen.append(queues[cmd][d])
        d += 1
    return chosen


# -- building -----------------------------------------------------------------------------------
def _main_ok(argv: list) -> None:
    from facespace.cli.main import main
    rc = main([str(a) for a in argv])
    if rc != 0:
        raise RuntimeError(f"building a valid fixture failed: facespace {' '.join(map(str, argv))}"
                           f" -> {rc}")


def build_valid(root: str | os.PathLike) -> Path:
    """Write the small valid inputs into ``root/valid`` (skipped if complete)."""
    os.environ.setdefault("FACESPACE_QUIET", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    v = Path(root) / "valid"
    if (v / "DONE").exists():
        return v
    if v.exists():
        shutil.rmtree(v)
    v.mkdir(parents=True)
    from facespace.data.exchange import export_database
    from facespace.io import read_mesh, write_mesh
    from facespace.models.build import build_model
    from facespace.synth import synthesize_population
    db = synthesize_population(4, 1, seed=5, drift_mm=0)
    db.save(v / "db.npz")
    build_model(db, "multilinear", 2, 2).save(v / "mm.npz")
    build_model(db, "pca", components=3).save(v / "pca.npz")
    build_model(db, "additive", 2, 2).save(v / "add.npz")
    build_model(db, "wavelet-multilinear", 3, 3, wavelet_levels=2).save(v / "mwm.npz")
    build_model(db, "local-multiple-pca", wavelet_levels=2).save(v / "lmpca.npz")
    export_database(db.subset([0, 1], [0, 1]), v / "export", "off")
    _main_ok(["synth", "scan", "--database", v / "db.npz", "--identity", "1", "--expression",
              "happiness", "--intensity", "1", "--seed", "7", "--out", v / "scan.ply",
              "--landmarks-out", v / "scan.lmk.txt", "--ground-truth-out", v / "gt.ply"])
    scan = read_mesh(v / "scan.ply")
    write_ascii_ply(v / "scan_ascii.ply", scan.vertices, scan.triangles)
    write_mesh(v / "scan.obj", scan.vertices, scan.triangles)
    write_mesh(v / "scan.off", scan.vertices, scan.triangles)
    fx = Fixtures(root)
    for fmt, name in (("mp68", "scan.mp68.txt"), ("t13", "scan.t13.txt"),
                      ("tlmk", "scan.tlmk")):
        _lmk_dump(v / name, _lmk_values(fx, fmt), fmt)
    (v / "coef.json").write_text(json.dumps({"identity": [0.5, -1.0, 0.3],
                                             "blendshapes": {"jawOpen": 0.3}}))
    _main_ok(["fit", v / "mm.npz", v / "scan.ply", "--landmarks", v / "scan.lmk.txt", "--out",
              v / "fit.ply", "--json", v / "fit.json", "--coarse-iterations", "1",
              "--fine-iterations", "1"])
    _main_ok(["synth", "sequence", "--database", v / "db.npz", "--identity", "1",
              "--expression", "surprise", "--frames", "4", "--seed", "1", "--out", v / "seq"])
    _main_ok(["register-sequence", v / "mm.npz", v / "seq", "--landmarks",
              v / "seq" / "simulated_landmarks", "--out", v / "reg", "--coarse-iterations", "1",
              "--fine-iterations", "1"])
    # a second registered sequence of "another person" (synthesize-motion needs two)
    _link_tree(v / "reg", v / "reg2", skip=("registration.npz",))
    with np.load(v / "reg" / "registration.npz") as z:
        a = {k: z[k] for k in z.files}
    a["identity"] = a["identity"] + 0.5 * np.abs(a["identity"]) + 0.05
    a["expression"] = a["expression"] * 1.3 + 0.02
    a["subject"] = np.array("S002")
    np.savez(v / "reg2" / "registration.npz", **a)
    _main_ok(["landmarks", "train", v / "db.npz", "--out", v / "lmk.npz"])
    (v / "fits.csv").write_text("id,scan,landmarks,ground_truth\nv,scan.ply,scan.lmk.txt,"
                                "gt.ply\n")
    (v / "reg.csv").write_text("scan,landmarks,identity,expression,intensity\n"
                               "scan.ply,scan.lmk.txt,S001,happiness,1\n")
    (v / "seqs.csv").write_text("id,sequence\nA,seq\n")
    from facespace.io import write_landmarks
    names = db.template.landmark_names
    rows = ["identity,expression,intensity,path"]
    for i in range(2):
        for j in (0, 3):
            shape = db.shapes[i, j]
            rel = f"lmks/{db.identity_ids[i]}_{j}.lmk.txt"
            (v / "lmks").mkdir(exist_ok=True)
            write_landmarks(v / rel, {n: shape[db.template.landmark_index(n)] + 0.5
                                      for n in names})
            rows.append(f"{db.identity_ids[i]},{db.expression_names[j]},"
                        f"{int(db.expression_intensities[j])},{rel}")
    (v / "lmks.csv").write_text("\n".join(rows) + "\n")
    (v / "DONE").write_text("")
    return v


def build_corpus(out_dir: str | os.PathLike = None, big: bool = False,
                 only: Iterable[Case] | None = None) -> list[Case]:
    """Write the valid fixtures and the bad inputs (those of ``only``, or all) into
    ``out_dir``; return every case (:func:`list_cases`)."""
    root = Path(out_dir or Path(__file__).parent / "corpus")
    root.mkdir(parents=True, exist_ok=True)
    build_valid(root)
    fx = Fixtures(root)
    need = None if only is None else {c.name for c in only}
    (root / "ESCAPED").mkdir(exist_ok=True)
    if not (root / "outside.ply").exists():
        shutil.copy(root / "valid" / "seq" / "frame_0001.ply", root / "outside.ply")
    for b in _bads():
        if b.big and not big and not (need and b.rel in need):
            continue
        if need is not None and b.rel not in need and not any(
                r in need for r in _extra_users(b)):
            continue
        target = root / b.rel
        if target.exists() or target.is_symlink():
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        b.make(fx, target)
    return list_cases(big=big)


@functools.lru_cache(maxsize=None)
def _extra_index() -> dict[str, tuple[str, ...]]:
    idx: dict[str, list[str]] = {}
    for b in _bads():
        for _, rel in b.extra:
            idx.setdefault(rel, []).append(b.rel)
    return {k: tuple(v) for k, v in idx.items()}


def _extra_users(b: Bad) -> tuple[str, ...]:
    """The bad inputs that use ``b`` as an extra input."""
    return _extra_index().get(b.rel, ())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", nargs="?", default=str(Path(__file__).parent / "corpus"))
    p.add_argument("--big", action="store_true", help="also the 1.5 M-point scan")
    a = p.parse_args(argv)
    cases = build_corpus(a.out, big=a.big)
    kinds: dict[str, int] = {}
    for c in cases:
        kinds[c.kind] = kinds.get(c.kind, 0) + 1
    print(f"{a.out}: {len(cases)} cases over {len({c.name for c in cases})} bad inputs; "
          + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
