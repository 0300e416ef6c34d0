"""Reading and writing meshes and point clouds (OFF, OBJ, PLY) without reordering vertices.

OFF is parsed here because the author's legacy files need it: ``OFF`` and ``COFF`` headers
(counts on the header line or the next), ``#`` comments, a trailing comma after vertex
coordinates, and polygon faces (fan-triangulated, vertex order untouched). OBJ and PLY go through
trimesh with ``process=False`` (and ``maintain_order=True``), so vertex ``i`` of the file is
vertex ``i`` of the result. Every problem raises :class:`~facespace.errors.MeshFormatError`
naming the file.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import MeshFormatError, excerpt
from .atomic import atomic_path
from .validate import MAX_MESH_BYTES, check_millimetres, existing_file, read_text  # noqa: F401

MESH_SUFFIXES = (".off", ".obj", ".ply")


@dataclass(frozen=True, eq=False)
class Mesh:
    """Vertices (n, 3) in file units (mm expected) and triangles (t, 3) or None for points."""

    vertices: np.ndarray
    triangles: np.ndarray | None = None
    colors: np.ndarray | None = None

    @property
    def is_point_cloud(self) -> bool:
        return self.triangles is None or len(self.triangles) == 0


def _check(path, vertices, triangles, allow_empty=False) -> Mesh:
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshFormatError(f"vertices must have 3 coordinates, got shape {v.shape}", path)
    if len(v) == 0 and not allow_empty:
        raise MeshFormatError("file has no vertices (empty mesh)", path)
    if not np.isfinite(v).all():
        bad = int((~np.isfinite(v).all(1)).sum())
        raise MeshFormatError(f"{bad} vertices have NaN or infinite coordinates", path)
    t = None
    if triangles is not None and len(triangles):
        t = np.asarray(triangles, dtype=np.int64)
        if t.min() < 0 or t.max() >= len(v):
            raise MeshFormatError(f"face index out of range (vertices 0..{len(v) - 1}, "
                                  f"got {int(t.min())}..{int(t.max())})", path)
        t = t.astype(np.int32)
    return Mesh(v, t)


def _fan(face: list[int]) -> list[tuple[int, int, int]]:
    return [(face[0], face[k], face[k + 1]) for k in range(1, len(face) - 1)]


def read_off(path: str | os.PathLike) -> Mesh:
    """Read an OFF / COFF file (legacy trailing commas and comments tolerated)."""
    path = Path(path)
    existing_file(path, "mesh file", MAX_MESH_BYTES, error=MeshFormatError)
    text = read_text(path, "OFF file", strict=False, error=MeshFormatError)
    rows = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if line:
            rows.append(line.split())
    if not rows:
        raise MeshFormatError("empty file", path)
    head = rows[0]
    if not head[0].upper().endswith("OFF"):
        raise MeshFormatError(f"not an OFF file (header {excerpt(head[0])})", path)
    colored = head[0].upper().startswith("C")
    rest = head[1:]
    r = 1
    if not rest:
        if len(rows) < 2:
            raise MeshFormatError("truncated file: no vertex/face counts", path)
        rest, r = rows[1], 2
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise MeshFormatError("malformed counts line (expected 'vertices faces edges')",
                              path) from None
    if nv < 0 or nf < 0:
        raise MeshFormatError("negative vertex or face count", path)
    if len(rows) < r + nv + nf:
        got_v = max(0, min(nv, len(rows) - r))
        raise MeshFormatError(f"truncated file: header promises {nv} vertices and {nf} faces, "
                              f"file ends after {got_v} vertices and "
                              f"{max(0, len(rows) - r - nv)} faces", path)
    try:
        vrows = rows[r:r + nv]
        verts = np.array([[float(x) for x in row[:3]] for row in vrows], dtype=np.float64)
        if nv and (verts.ndim != 2 or verts.shape[1] != 3):
            raise ValueError
        colors = None
        if colored and nv and all(len(row) >= 6 for row in vrows):
            colors = np.array([[float(x) for x in row[3:7]] for row in vrows])
    except ValueError:
        raise MeshFormatError("malformed vertex line (expected three numbers)", path) from None
    tris: list[tuple[int, int, int]] = []
    try:
        for row in rows[r + nv:r + nv + nf]:
            k = int(row[0])
            if k < 3 or len(row) < 1 + k:
                raise ValueError
            tris.extend(_fan([int(x) for x in row[1:1 + k]]))
    except ValueError:
        raise MeshFormatError("malformed face line (expected 'k i1 .. ik' with k >= 3)",
                              path) from None
    m = _check(path, verts.reshape(-1, 3), np.array(tris).reshape(-1, 3))
    return Mesh(m.vertices, m.triangles, colors)


def write_off(path: str | os.PathLike, vertices: np.ndarray,
              triangles: np.ndarray | None = None) -> Path:
    """Write OFF with 10 significant digits (tokens stay under the legacy 20-character limit)."""
    v = np.asarray(vertices, float)
    t = np.zeros((0, 3), int) if triangles is None else np.asarray(triangles)
    with atomic_path(path) as tmp, open(tmp, "w") as fh:
        fh.write(f"OFF\n{len(v)} {len(t)} 0\n")
        np.savetxt(fh, v, fmt="%.10g")
        if len(t):
            np.savetxt(fh, np.column_stack([np.full(len(t), 3), t]), fmt="%d")
    return Path(path)


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read a mesh or point cloud (``.off``, ``.obj``, ``.ply``), keeping vertex order.

    Parameters
    ----------
    path : path
        The file; coordinates are expected in millimetres.

    Returns
    -------
    Mesh
        ``vertices`` (n, 3) float64, ``triangles`` (t, 3) int or None for a point cloud.

    Raises
    ------
    MeshFormatError
        Missing, empty, truncated or malformed files, NaN/inf coordinates, face indices out of
        range, unknown suffixes.

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> tpl = fs.default_template()
    >>> p = fs.write_mesh(os.path.join(tempfile.mkdtemp(), "face.ply"), tpl.vertices,
    ...                   tpl.triangles)
    >>> m = fs.read_mesh(p)
    >>> m.vertices.shape == (tpl.n_vertices, 3), bool(abs(m.vertices - tpl.vertices).max() < 1e-6)
    (True, True)
    """
    path = Path(path)
    if not path.exists():
        raise MeshFormatError("no such file", path)
    if path.is_dir():
        raise MeshFormatError("is a folder, expected a mesh file", path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshFormatError(f"unknown mesh format {excerpt(suffix)} (use .off, .obj or .ply)",
                              path)
    existing_file(path, "mesh file", MAX_MESH_BYTES, error=MeshFormatError)
    if suffix == ".off":
        return read_off(path)
    if path.stat().st_size == 0:
        raise MeshFormatError("empty file", path)
    header = _ply_header(path) if suffix == ".ply" else None
    if suffix == ".obj":
        text = read_text(path, "OBJ file", strict=False, error=MeshFormatError)  # no binary
        if not text.endswith(("\n", "\r")) and not _complete_obj_line(text):
            raise MeshFormatError("truncated file: the last line is incomplete", path)
    import trimesh

    try:
        obj = trimesh.load(path, process=False, maintain_order=True, force=None)
    except Exception as e:  # trimesh raises many kinds for broken files
        raise MeshFormatError(f"cannot parse {suffix[1:].upper()} file "
                              f"({type(e).__name__}: {excerpt(str(e), 60)})", path) from None
    if isinstance(obj, trimesh.Scene):
        geoms = list(obj.geometry.values())
        if len(geoms) != 1:
            raise MeshFormatError(f"file holds {len(geoms)} geometries, expected one", path)
        obj = geoms[0]
    faces = getattr(obj, "faces", None)
    verts = getattr(obj, "vertices", None)
    if verts is None:
        raise MeshFormatError("file has no vertices", path)
    verts = np.asarray(verts)
    faces = None if faces is None else np.asarray(faces)
    if header is not None:
        nv, nf = header
        n_faces = 0 if faces is None else len(faces)
        if len(verts) != nv or n_faces < nf:
            raise MeshFormatError(f"truncated or inconsistent file: header promises {nv} "
                                  f"vertices and {nf} faces, body holds {len(verts)} vertices "
                                  f"and {n_faces} faces", path)
        if n_faces == nf:                       # triangles only: the body size is known
            _check_ply_body(path, n_faces)
    return _check(path, verts, faces)


def _complete_obj_line(text: str) -> bool:
    """Whether the last line of an OBJ file (written without a final newline) is whole: a
    vertex with three numbers, a face with three or more indices, or another statement."""
    tok = text.rsplit("\n", 1)[-1].split()
    if not tok or tok[0] not in ("v", "f", "vn", "vt"):
        return True
    try:
        if tok[0] == "f":
            return len(tok) >= 4 and all(int(t.split("/")[0]) != 0 for t in tok[1:])
        vals = [float(t) for t in tok[1:]]
        return len(vals) >= (2 if tok[0] == "vt" else 3)
    except ValueError:
        return False


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4",
              "uint": "u4", "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1",
              "int16": "i2", "uint16": "u2", "int32": "i4", "uint32": "u4", "float32": "f4",
              "float64": "f8"}


def _check_ply_body(path: Path, n_faces_read: int) -> None:
    """For a PLY whose faces were all read as triangles: the body holds exactly the header's
    elements, every face's vertex count is 3 (binary), no line is left over (ASCII)."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header")
    body_at = data.index(b"\n", end) + 1
    fmt, elements = "", []
    for line in data[:end].decode("latin-1").splitlines():
        tok = line.split()
        if tok[:1] == ["format"] and len(tok) > 1:
            fmt = tok[1]
        elif tok[:1] == ["element"] and len(tok) == 3:
            elements.append((tok[1], int(tok[2]), []))
        elif tok[:1] == ["property"] and elements:
            elements[-1][2].append(tok[1:])
    if fmt == "ascii":
        lines = sum(1 for ln in data[body_at:].splitlines() if ln.strip()
                    and not ln.lstrip().startswith(b"comment"))
        want = sum(n for _, n, _ in elements)
        if lines != want:
            raise MeshFormatError(f"inconsistent file: the header declares {want} element "
                                  f"lines, the body holds {lines}", path)
        return
    order = "<" if fmt == "binary_little_endian" else ">" if fmt == "binary_big_endian" else ""
    fields = []
    for name, n, props in elements:
        dt = []
        for k, pr in enumerate(props):
            if pr[0] == "list" and len(pr) == 4 and name == "face":
                if pr[1] not in _PLY_TYPES or pr[2] not in _PLY_TYPES:
                    return
                dt += [(f"n{k}", order + _PLY_TYPES[pr[1]]),
                       (f"i{k}", order + _PLY_TYPES[pr[2]], (3,))]
            elif len(pr) == 2 and pr[0] in _PLY_TYPES:
                dt.append((f"p{k}", order + _PLY_TYPES[pr[0]]))
            else:
                return                                  # lists elsewhere: sizes vary
        fields.append((name, n, np.dtype(dt) if dt else None))
    if not order or any(d is None for _, _, d in fields):
        return
    size = body_at + sum(n * d.itemsize for _, n, d in fields)
    if len(data) != size:
        raise MeshFormatError(f"inconsistent file: a binary body of {len(data) - body_at} "
                              f"bytes, the header's triangles need {size - body_at}", path)
    at = body_at
    for name, n, d in fields:
        if name == "face":
            rec = np.frombuffer(data, d, n, at)
            for k in (nm for nm in d.names if nm.startswith("n")):
                bad = np.flatnonzero(rec[k] != 3)
                if len(bad):
                    raise MeshFormatError(f"inconsistent file: face {int(bad[0])} declares "
                                          f"{int(rec[k][bad[0]])} vertices inside a body of "
                                          "triangles", path)
        at += n * d.itemsize


def _ply_header(path: Path) -> tuple[int, int]:
    """``(vertices, faces)`` promised by a PLY header (checked against what trimesh reads)."""
    with open(path, "rb") as fh:
        head = fh.read(65536)
    if not head.startswith(b"ply"):
        raise MeshFormatError(f"not a PLY file (starts with {excerpt(head[:12])})", path)
    end = head.find(b"end_header")
    if end < 0:
        raise MeshFormatError("PLY header has no end_header (truncated or not a PLY file)", path)
    counts = {}
    for line in head[:end].decode("latin-1").splitlines():
        tok = line.split()
        if len(tok) == 3 and tok[0] == "element":
            try:
                counts[tok[1]] = int(tok[2])
            except ValueError:
                raise MeshFormatError(f"PLY header: element {excerpt(tok[1])} has count "
                                      f"{excerpt(tok[2])}, not an integer", path) from None
            if counts[tok[1]] < 0:
                raise MeshFormatError(f"PLY header: negative {excerpt(tok[1])} count", path)
    if "vertex" not in counts:
        raise MeshFormatError("PLY header declares no vertex element", path)
    return counts["vertex"], counts.get("face", 0)


def write_mesh(path: str | os.PathLike, vertices: np.ndarray,
               triangles: np.ndarray | None = None) -> Path:
    """Write a mesh (or point cloud when ``triangles`` is None) by suffix, atomically.

    Parameters
    ----------
    path : path
        ``.off``, ``.obj`` or ``.ply`` (the suffix picks the format); parent folders are
        created; a temporary file is renamed over the target, so nothing half-written remains.
    vertices : ndarray, shape (n, 3)
        Millimetres.
    triangles : ndarray, shape (t, 3), optional

    Returns
    -------
    Path

    Examples
    --------
    >>> import numpy as np, facespace as fs, tempfile, os
    >>> p = fs.write_mesh(os.path.join(tempfile.mkdtemp(), "tri.off"),
    ...                   np.eye(3) * 10.0, np.array([[0, 1, 2]]))
    >>> fs.read_mesh(p).triangles.tolist()
    [[0, 1, 2]]
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".off":
        return write_off(path, vertices, triangles)
    if suffix not in MESH_SUFFIXES:
        raise MeshFormatError(f"unknown mesh format {suffix!r} (use .off, .obj or .ply)", path)
    v = np.asarray(vertices, float)
    has_faces = triangles is not None and len(triangles) > 0
    with atomic_path(path) as tmp:
        if suffix == ".obj":  # own writer: trimesh's keeps only 8 decimals
            with open(tmp, "w") as fh:
                np.savetxt(fh, v, fmt="v %.10g %.10g %.10g")
                if has_faces:
                    np.savetxt(fh, np.asarray(triangles) + 1, fmt="f %d %d %d")
        else:
            import trimesh

            geom = (trimesh.Trimesh(v, np.asarray(triangles), process=False) if has_faces
                    else trimesh.PointCloud(v))
            geom.export(tmp, file_type="ply")
    return path
