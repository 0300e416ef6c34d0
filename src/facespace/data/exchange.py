"""Exchange of registered databases with mesh files (see :mod:`facespace.io.collections`)."""
from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import FacespaceError
from ..io.atomic import write_text
from ..io.collections import MANIFEST_COLUMNS, collection_rows, listing_file
from ..io.landmarks import read_landmarks
from ..io.meshes import MESH_SUFFIXES, check_millimetres, read_mesh, write_mesh
from .database import FaceDatabase, expression_label
from .kit import default_template
from .template import Template

Progress = Callable[[int, int], None] | None


def import_database(source: str | os.PathLike,
                    template: Template | str | os.PathLike | None = None,
                    progress: Progress = None, template_landmarks: Any = None
                    ) -> FaceDatabase:
    """Read registered meshes into a :class:`FaceDatabase`.

    Parameters
    ----------
    source : path
        A folder (with ``manifest.csv``, ``FileCollection.txt`` or ``Id_i_Expj`` meshes), a
        manifest ``.csv`` or a file collection ``.txt``.
    template : Template, "first" or path, optional
        Topology the meshes must have: a :class:`Template`; ``"first"`` (the template built
        from the first listed mesh, :meth:`Template.from_mesh`); a template, model or database
        file; or a mesh file (a template built from it). Default: the embedded kit's.
        With ``"first"``, the author's template files next to the listing
        (``LmksAll_Indices.txt`` or ``landmarks.txt``, ``TextureCoordinates.txt``,
        ``OuterBoundaryIndices.txt``, ``InnerBoundaryIndices.txt``; :data:`TEMPLATE_FILES`)
        give its landmarks, UVs and loops.
    progress : callable(done, total), optional
    template_landmarks : dict or path, optional
        Landmarks of a template built from a mesh (``"first"`` or a mesh file): ``name index``
        lines or any landmark file (snapped to the nearest vertex).

    Returns
    -------
    FaceDatabase
        Shapes (identities, expressions, n, 3) mm; a listed file that does not exist is a
        missing shape (``present`` False).

    Examples
    --------
    >>> import facespace as fs, tempfile
    >>> db = fs.synthesize_population(identities=2, intensities=1, seed=0)
    >>> folder = tempfile.mkdtemp()
    >>> _ = fs.export_database(db, folder, fmt="ply")
    >>> back = fs.import_database(folder)
    >>> back.shapes.shape == db.shapes.shape
    True
    """
    source = Path(source)
    if not source.exists():
        raise FacespaceError("no such file or folder", source)
    rows = collection_rows(source)
    given = template is not None
    template = resolve_template(template, rows, source if source.is_dir() else source.parent,
                                template_landmarks)
    ids, exps = [], []
    for ident, name, inten, _ in rows:
        if ident not in ids:
            ids.append(ident)
        if (name, inten) not in exps:
            exps.append((name, inten))
    n = template.n_vertices
    shapes = np.full((len(ids), len(exps), n, 3), np.nan, dtype=np.float32)
    present = np.zeros((len(ids), len(exps)), bool)
    for k, (ident, name, inten, p) in enumerate(rows):
        i, j = ids.index(ident), exps.index((name, inten))
        if present[i, j]:
            raise FacespaceError(f"{ident} / {expression_label(name, inten)} is listed twice",
                                 listing_file(source))
        if p.exists():
            m = read_mesh(p)
            if len(m.vertices) != n:
                raise FacespaceError(f"has {len(m.vertices)} vertices, the template has {n} "
                                     "(wrong vertex count for the template" + (
                                         ")" if given else "; for another topology pass "
                                         "--template first, a mesh or a template file)"), p)
            check_millimetres(m.vertices, p)
            if m.triangles is not None and not np.array_equal(m.triangles, template.triangles):
                raise FacespaceError("triangles differ from the template's (mismatched "
                                     "topology)", p)
            shapes[i, j] = m.vertices
            present[i, j] = True
        if progress:
            progress(k + 1, len(rows))
    if not present.any():
        raise FacespaceError("none of the listed mesh files exists", source)
    return FaceDatabase(shapes, present, ids, [e[0] for e in exps], [e[1] for e in exps],
                        template)


#: Median distance (mm) beyond which a face's landmark file is taken to be in another frame or
#: unit than its registered shape (annotations lie within millimetres of the registration).
_LANDMARK_REACH_MM = 40.0


def import_database_landmarks(source: str | os.PathLike, db: FaceDatabase
                              ) -> tuple[tuple[str, ...], np.ndarray]:
    """Read the annotated landmarks of a database's faces, listed like its meshes.

    Parameters
    ----------
    source : path
        A ``manifest.csv`` (columns ``identity,expression,intensity,path``, paths relative to
        the manifest), a folder holding one, or the author's ``FileCollection.txt`` — whose
        files are landmark files (``name x y z`` lines or any format of
        :func:`facespace.io.read_landmarks`; names of the database's template, mm, in the
        frame of the registered shapes).
    db : FaceDatabase
        The database the landmarks belong to (rows are matched by identity and expression).

    Returns
    -------
    names : tuple of str
        The landmarks any file gives, in the template's order, (L,).
    landmarks : ndarray, shape (I, E, L, 3)
        mm; NaN where a face has no file or its file lacks that landmark.
    """
    source = Path(source)
    if not source.exists():
        raise FacespaceError("no such file or folder", source)
    rows = collection_rows(source)
    ids = {ident: i for i, ident in enumerate(db.identity_ids)}
    exps = {(name, int(inten)): j for j, (name, inten) in
            enumerate(zip(db.expression_names, db.expression_intensities))}
    known = db.template.landmark_names
    read: dict[tuple[int, int], dict[str, np.ndarray]] = {}
    for ident, name, inten, p in rows:
        if ident not in ids or (name, inten) not in exps:
            raise FacespaceError(f"lists {ident} / {expression_label(name, inten)}, which the "
                                 "database does not have", listing_file(source))
        key = ids[ident], exps[(name, inten)]
        if key in read:
            raise FacespaceError(f"{ident} / {expression_label(name, inten)} is listed twice",
                                 listing_file(source))
        if p.exists():
            lm = read_landmarks(p, known)
            if db.present[key]:
                shape = db.shapes[key]
                far = np.median([np.linalg.norm(v - shape[db.template.landmark_index(n)])
                                 for n, v in lm.items()])
                if far > _LANDMARK_REACH_MM:
                    raise FacespaceError(
                        f"landmarks lie {far:.0f} mm (median) from the registered face's "
                        "landmark vertices: another frame or not millimetres", p)
            read[key] = lm
    if not read:
        raise FacespaceError("none of the listed landmark files exists", source)
    given = set().union(*read.values())
    names = tuple(n for n in known if n in given)
    out = np.full((db.n_identities, db.n_expressions, len(names), 3), np.nan)
    for (i, j), lm in read.items():
        for k, n in enumerate(names):
            if n in lm:
                out[i, j, k] = lm[n]
    return names, out


#: files of the author's data folders that describe the template (thesis tools' names first),
#: used by ``template="first"`` when they lie next to the file collection
TEMPLATE_FILES = {"landmarks": ("LmksAll_Indices.txt", "landmarks.txt"),
                  "uv": ("TextureCoordinates.txt",),
                  "outer_boundary": ("OuterBoundaryIndices.txt",),
                  "mouth_boundary": ("InnerBoundaryIndices.txt",)}


def template_files(folder: str | os.PathLike) -> dict[str, Path]:
    """The template description files in ``folder`` (see :data:`TEMPLATE_FILES`)."""
    out = {}
    for key, names in TEMPLATE_FILES.items():
        hit = next((Path(folder) / n for n in names if (Path(folder) / n).is_file()), None)
        if hit is not None:
            out[key] = hit
    return out


def resolve_template(template: Template | str | os.PathLike | None,
                     rows: list | None = None, folder: str | os.PathLike | None = None,
                     landmarks: Any = None) -> Template:
    """The :class:`Template` meant by ``template`` (see :func:`import_database`).

    ``"first"`` and mesh files build a template (:meth:`Template.from_mesh`) with
    ``landmarks`` (a name → index/position dict or file); for ``"first"`` the files of
    :func:`template_files` in ``folder`` supply whatever is not given (landmarks, UVs,
    boundary loops)."""
    if template is None:
        return default_template()
    if isinstance(template, Template):
        return template
    if str(template) == "first":
        first = next((r[3] for r in rows or [] if Path(r[3]).exists()), None)
        if first is None:
            raise FacespaceError("--template first: none of the listed meshes exists")
        extra = template_files(folder) if folder is not None else {}
        if landmarks is not None:
            extra["landmarks"] = landmarks
        return Template.from_mesh(first, **extra)
    p = Path(template)
    if p.suffix.lower() in MESH_SUFFIXES:
        return Template.from_mesh(p, landmarks=landmarks)
    if landmarks is not None:
        raise FacespaceError("template landmarks go with --template first or a mesh; a "
                             "template file has its own", p)
    return Template.load(p)


def export_database(db: FaceDatabase, out: str | os.PathLike, fmt: str = "off",
                    progress: Progress = None) -> Path:
    """Write each present shape as ``Id_<i>_Exp<j>.<fmt>`` plus ``manifest.csv`` and the
    author's ``FileCollection.txt`` (missing shapes are listed there but not written).

    Parameters
    ----------
    db : FaceDatabase
    out : path
        Output folder.
    fmt : {"off", "obj", "ply"}
    progress : callable(done, total), optional

    Returns
    -------
    Path
        The manifest (``manifest.csv``).

    Examples
    --------
    >>> import facespace as fs, tempfile
    >>> db = fs.synthesize_population(identities=2, intensities=1, seed=0)
    >>> fs.export_database(db, tempfile.mkdtemp()).name
    'manifest.csv'
    """
    out = Path(out)
    fmt = fmt.lower().lstrip(".")
    if f".{fmt}" not in MESH_SUFFIXES:
        raise FacespaceError(f"unknown mesh format {fmt!r} (off, obj or ply)")
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(MANIFEST_COLUMNS)
    names = []
    total = int(db.present.sum())
    done = 0
    for j in range(db.n_expressions):
        for i in range(db.n_identities):
            name = f"Id_{i + 1}_Exp{j + 1}.{fmt}"
            names.append(name)
            if not db.present[i, j]:
                continue
            write_mesh(out / name, db.shapes[i, j], db.template.triangles)
            w.writerow([db.identity_ids[i], db.expression_names[j],
                        int(db.expression_intensities[j]), name])
            done += 1
            if progress:
                progress(done, total)
    write_text(out / "FileCollection.txt",
               f"{db.n_expressions} #Expressions\n{db.n_identities} #Identities\n"
               + "\n".join(names) + "\n")
    return write_text(out / "manifest.csv", buf.getvalue())
