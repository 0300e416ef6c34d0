"""Registered databases as mesh files: manifests and the author's file collections.

* ``manifest.csv`` with columns ``identity,expression,intensity,path`` (path relative to the
  manifest) — written by :func:`export_database` and read by :func:`import_database`;
* the author's ``FileCollection.txt``: line 1 the number of expressions E, line 2 the number of
  identities I (``#`` comments allowed), then E·I file names, **identity fastest**;
* a folder of ``Id_<i>_Exp<j>.<ext>`` files (the same naming; i, j from 1).

A listed file that does not exist is a *missing* shape (``present`` False), as in the author's
robust-learning tool.
"""
from __future__ import annotations

import csv
import io
import os
import re
from pathlib import Path

from ..errors import FacespaceError, excerpt
from .meshes import MESH_SUFFIXES
from .validate import read_text, safe_name

MANIFEST_COLUMNS = ("identity", "expression", "intensity", "path")
_ID_EXP = re.compile(r"^Id_(\d+)_Exp(\d+)$")


def read_manifest(path: str | os.PathLike) -> list[tuple[str, str, int, Path]]:
    """Rows ``(identity, expression, intensity, absolute path)`` of a manifest."""
    path = Path(path)
    reader = csv.DictReader(io.StringIO(read_text(path, "manifest")))
    try:
        fields = reader.fieldnames
    except csv.Error as e:
        raise FacespaceError(f"not a readable CSV file ({e})", path) from None
    if fields is None or not set(MANIFEST_COLUMNS) <= set(reader.fieldnames):
        raise FacespaceError(f"manifest must have columns {','.join(MANIFEST_COLUMNS)}", path)
    rows = []
    try:
        records = list(reader)
    except csv.Error as e:
        raise FacespaceError(f"not a readable CSV file ({e})", path) from None
    for i, r in enumerate(records, 2):
        if any(r.get(c) is None for c in MANIFEST_COLUMNS):
            raise FacespaceError(f"line {i}: fewer fields than the header", path)
        try:
            intensity = int(r["intensity"] or 0)
        except ValueError:
            raise FacespaceError(f"line {i}: intensity {excerpt(r['intensity'])} is not an "
                                 "integer", path) from None
        if not r["identity"] or not r["expression"] or not r["path"]:
            raise FacespaceError(f"line {i}: empty identity, expression or path", path)
        rows.append((r["identity"], r["expression"], intensity, path.parent / r["path"]))
    if not rows:
        raise FacespaceError("manifest lists no shapes", path)
    return rows


def read_file_collection(path: str | os.PathLike) -> tuple[int, int, list[Path]]:
    """``(E, I, files)`` of the author's FileCollection.txt (identity fastest)."""
    path = Path(path)
    toks = [ln.split("#", 1)[0].strip()
            for ln in read_text(path, "file collection").splitlines()]
    toks = [t for t in toks if t]
    try:
        n_exp, n_id = int(toks[0]), int(toks[1])
    except (ValueError, IndexError):
        raise FacespaceError("file collection must start with the expression and identity "
                             "counts", path) from None
    if n_exp < 1 or n_id < 1:
        raise FacespaceError(f"file collection counts must be positive, got {n_exp} "
                             f"expressions and {n_id} identities", path)
    files = [path.parent / t for t in toks[2:]]
    if len(files) != n_exp * n_id:
        raise FacespaceError(f"file collection lists {len(files)} files, expected "
                             f"{n_exp} × {n_id}", path)
    return n_exp, n_id, files


def listing_file(source: Path) -> Path:
    """The file that lists a collection: ``manifest.csv`` or ``FileCollection.txt`` of a
    folder (else the folder itself, whose file names are the listing), or ``source``."""
    source = Path(source)
    if source.is_dir():
        for name in ("manifest.csv", "FileCollection.txt"):
            if (source / name).exists():
                return source / name
    return source


def collection_rows(source: Path) -> list[tuple[str, str, int, Path]]:
    """Rows ``(identity, expression, intensity, path)`` of a folder, manifest or collection."""
    if source.is_dir():
        if (source / "manifest.csv").exists():
            return read_manifest(source / "manifest.csv")
        if (source / "FileCollection.txt").exists():
            source = source / "FileCollection.txt"
        else:
            files = [p for p in sorted(source.iterdir())
                     if p.suffix.lower() in MESH_SUFFIXES and _ID_EXP.match(p.stem)]
            if not files:
                raise FacespaceError("folder has no manifest.csv, FileCollection.txt or "
                                     "Id_<i>_Exp<j> meshes", source)
            rows = []
            for p in files:
                i, j = map(int, _ID_EXP.match(p.stem).groups())
                rows.append((f"Id_{i}", f"Exp{j}", 0, p, (j, i)))
            rows.sort(key=lambda r: r[4])
            return [r[:4] for r in rows]
    if source.suffix.lower() == ".csv":
        return read_manifest(source)
    n_exp, n_id, files = read_file_collection(source)
    rows = []
    for k, p in enumerate(files):
        j, i = divmod(k, n_id)
        rows.append((f"Id_{i + 1}", f"Exp{j + 1}", 0, p))
    return rows


def _read_csv(path: Path) -> list[dict]:
    text = read_text(path, "CSV manifest")
    try:
        return list(csv.DictReader(io.StringIO(text)))
    except csv.Error as e:
        raise FacespaceError(f"not a readable CSV file ({e})", path) from None


def read_scan_manifest(path: str | os.PathLike) -> list[dict]:
    """Rows of a batch manifest of scans: columns ``scan``, ``landmarks`` and optionally
    ``id``, ``ground_truth`` (and, for template fitting, ``identity``, ``expression``,
    ``intensity``); paths relative to the manifest become absolute, ``id`` defaults to the
    scan's file stem and must be unique and a safe file name."""
    path = Path(path)
    rows = _read_csv(path)
    if not rows or not {"scan", "landmarks"} <= set(rows[0]):
        raise FacespaceError("manifest needs columns scan,landmarks", path)
    for k, r in enumerate(rows):
        if not r.get("scan") or not r.get("landmarks"):
            raise FacespaceError(f"row {k + 2}: empty scan or landmarks", path)
        r["id"] = safe_name(r.get("id") or Path(r["scan"]).stem, path)
        for c in ("scan", "landmarks", "ground_truth"):
            if r.get(c):
                r[c] = str(path.parent / r[c])
        r["row"] = k
    ids = [r["id"] for r in rows]
    if len(set(ids)) != len(ids):
        raise FacespaceError("manifest has repeated ids", path)
    return rows


def read_sequence_manifest(path: str | os.PathLike) -> list[dict]:
    """Rows of a batch manifest of sequences: column ``sequence`` (a sequence folder) and
    optionally ``landmarks`` (a landmark folder; default the sequence's
    ``simulated_landmarks/``) and ``id`` (default the folder's name)."""
    path = Path(path)
    rows = _read_csv(path)
    if not rows or "sequence" not in rows[0]:
        raise FacespaceError("manifest needs a 'sequence' column (and optionally landmarks, "
                             "id)", path)
    for k, r in enumerate(rows):
        if not r.get("sequence"):
            raise FacespaceError(f"row {k + 2}: empty sequence", path)
        r["sequence"] = str(path.parent / r["sequence"])
        r["id"] = safe_name(r.get("id") or Path(r["sequence"]).name, path)
        if r.get("landmarks"):
            r["landmarks"] = str(path.parent / r["landmarks"])
    if len({r["id"] for r in rows}) != len(rows):
        raise FacespaceError("manifest has repeated ids", path)
    return rows
