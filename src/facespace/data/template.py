"""The template: the shared topology of all registered faces."""
from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FacespaceError
from ..geometry.parameterization import boundary_loops, flipped_triangle_count, loop_length, \
    rectangle_uv
from ..io.landmarks import is_index_file, read_landmark_indices, read_landmarks
from ..io.meshes import read_mesh
from ..io.npzfile import file_format, load_value, require, write_versioned
from ..io.validate import read_text
from ..io.validate import MIN_FULL_FACE_EXTENT_MM, unit_problem


FORMAT = "facespace-template"
VERSION = 1

#: The landmark vocabulary (subject's left/right): the author's 13 plus nasion and brows.
LANDMARK_NAMES = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer",
                  "nose_tip", "right_alar", "left_alar", "subnasale", "right_mouth_corner",
                  "left_mouth_corner", "upper_lip_center", "lower_lip_center", "chin", "nasion",
                  "right_brow_outer", "right_brow_inner", "left_brow_inner", "left_brow_outer")
#: The landmarks that move little with expression (thesis §4.3.2).
RIGID_LANDMARKS = ("right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer",
                   "nose_tip", "right_alar", "left_alar", "subnasale")
_MOUTH = ("right_mouth_corner", "left_mouth_corner", "upper_lip_center", "lower_lip_center")
_EYES = {"left_eye": ("left_eye_inner", "left_eye_outer"),
         "right_eye": ("right_eye_inner", "right_eye_outer")}


def _mesh_arrays(mesh: Any) -> tuple[np.ndarray, np.ndarray, str | None]:
    name = None
    if isinstance(mesh, (str, os.PathLike)):
        name = str(mesh)
        mesh = read_mesh(mesh)
    if isinstance(mesh, tuple) and len(mesh) == 2:
        v, t = mesh
    else:
        v = getattr(mesh, "vertices", None)
        t = getattr(mesh, "triangles", getattr(mesh, "faces", None))
    if v is None or t is None or len(t) == 0:
        raise FacespaceError("a template needs a triangle mesh (vertices and triangles)", name)
    v = np.asarray(v, np.float64)
    t = np.asarray(t, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
        raise FacespaceError("a template needs vertices (n, 3) and triangles (t, 3)", name)
    if not np.isfinite(v).all() or t.min() < 0 or t.max() >= len(v):
        raise FacespaceError("template mesh: non-finite vertices or triangle indices out of "
                             "range", name)
    return v, t, name


def _landmark_vertices(landmarks: Any, v: np.ndarray) -> dict[str, int]:
    """Name -> vertex index from indices, coordinates (snapped) or a file."""
    if landmarks is None:
        return {}
    source = None
    if isinstance(landmarks, (str, os.PathLike)):
        source = str(landmarks)
        landmarks = read_landmark_indices(landmarks, len(v)) if is_index_file(landmarks) \
            else read_landmarks(landmarks)
    out, far = {}, []
    for k, x in dict(landmarks).items():
        a = np.asarray(x)
        if a.shape == () and a.dtype.kind in "iu":
            if not 0 <= int(a) < len(v):
                raise FacespaceError(f"landmark {k!r}: vertex {int(a)} out of range", source)
            out[str(k)] = int(a)
        elif a.shape == (3,) and np.isfinite(a.astype(float)).all():
            d = np.linalg.norm(v - a.astype(float), axis=1)
            out[str(k)] = int(np.argmin(d))
            far.append(float(d.min()))
        else:
            raise FacespaceError(f"landmark {k!r} must be a vertex index or 3 coordinates",
                                 source)
    if far:
        if max(far) > 10.0:
            raise FacespaceError(f"a landmark lies {max(far):.1f} mm from the nearest vertex "
                                 "(landmarks of another mesh, or other units?)", source)
        warnings.warn(f"{source or 'landmarks'}: snapped {len(far)} landmarks to the nearest "
                      f"vertices (at most {max(far):.2f} mm, median {np.median(far):.2f} mm)",
                      stacklevel=3)
    return out


def _read_values(x: Any, shape: tuple[int, int], what: str) -> np.ndarray:
    """An (n, k) float array given as an array or a whitespace text file."""
    source = None
    if isinstance(x, (str, os.PathLike)):
        source = str(x)
        rows = [ln.split("#", 1)[0].split() for ln in read_text(x, f"{what} file").splitlines()]
        try:
            x = np.array([[float(t) for t in r] for r in rows if r], float)
        except ValueError:
            raise FacespaceError(f"{what} file holds non-numbers", source) from None
    a = np.asarray(x, float)
    if a.shape != shape or not np.isfinite(a).all():
        raise FacespaceError(f"{what} must be finite {shape}, got {a.shape}", source)
    return a


def _read_loop(x: Any, n: int, what: str) -> np.ndarray:
    source = None
    if isinstance(x, (str, os.PathLike)):
        source = str(x)
        toks = read_text(x, f"{what} file").split()
        try:
            x = [int(t) for t in toks]
        except ValueError:
            raise FacespaceError(f"{what} file holds non-integers", source) from None
    a = np.asarray(x, np.int64).reshape(-1)
    if len(a) < 3 or a.min() < 0 or a.max() >= n or len(np.unique(a)) != len(a):
        raise FacespaceError(f"{what}: needs at least 3 distinct vertex indices in 0..{n - 1}",
                             source)
    return a.astype(np.int32)


def _loops(v, t, lm, outer, mouth, mouth_loop, name) -> dict[str, np.ndarray]:
    """Named boundary loops: given, or from the topology (see :meth:`Template.from_mesh`)."""
    found = boundary_loops(t)
    if not found:
        raise FacespaceError("the mesh has no boundary: a face template is an open surface",
                             name)
    loops = {}
    if outer is not None:
        loops["outer"] = _read_loop(outer, len(v), "outer boundary")
    else:
        found.sort(key=lambda lp: loop_length(v, lp), reverse=True)
        loops["outer"] = found[0]
    rest = [lp for lp in found if set(lp.tolist()) != set(loops["outer"].tolist())]
    if mouth is not None:
        loops["mouth"] = _read_loop(mouth, len(v), "mouth boundary")
        rest = [lp for lp in rest if set(lp.tolist()) != set(loops["mouth"].tolist())]
    elif mouth_loop is not None:
        if not 0 <= mouth_loop < len(rest):
            raise FacespaceError(f"mouth loop {mouth_loop}: the mesh has {len(rest)} inner "
                                 "boundary loops", name)
        loops["mouth"] = rest.pop(mouth_loop)
    for loop_name, keys in (("mouth", _MOUTH), *_EYES.items()):
        have = [lm[k] for k in keys if k in lm]
        if loop_name in loops or not have or not rest:
            continue
        centre = v[have].mean(0)
        k = int(np.argmin([np.linalg.norm(v[lp].mean(0) - centre) for lp in rest]))
        loops[loop_name] = rest.pop(k)
    for k, lp in enumerate(rest):
        loops[f"loop_{k + 1}"] = lp
    return loops


def _frozen(a, dtype=None) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Template:
    """Topology and annotations shared by every face of a registered database.

    Attributes
    ----------
    vertices : ndarray, shape (n, 3)
        Reference positions in mm (the kit's generic neutral); used for rendering and as a
        default shape. Registered faces have their own positions with this topology.
    triangles : ndarray of int32, shape (t, 3)
        Counter-clockwise seen from outside (normals point out of the face, +z).
    uv : ndarray, shape (n, 2)
        Per-vertex texture coordinates (an injective 2D parameterisation of the face).
    boundary_loops : dict str -> ndarray of int32
        Ordered vertex loops of the mesh boundary: ``outer``, ``mouth``, ``left_eye``,
        ``right_eye`` (subject's left/right).
    landmarks : dict str -> int
        Named landmark vertices (subject's left/right), e.g. ``nose_tip``.
    multipie68 : ndarray of int32, shape (68,)
        Vertex of each Multi-PIE / iBUG 68-point landmark.
    rigid_landmarks : tuple of str
        The landmarks that move little with expression (thesis section 4.3.2): eye corners, nose
        tip, alae and subnasale.
    region_names : tuple of str
        Semantic regions (forehead, eyes, nose, mouth, chin, cheeks).
    vertex_region : ndarray of int8, shape (n,)
        Index into ``region_names`` for each vertex.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    uv: np.ndarray
    boundary_loops: Mapping[str, np.ndarray]
    landmarks: Mapping[str, int]
    multipie68: np.ndarray
    rigid_landmarks: tuple[str, ...]
    region_names: tuple[str, ...]
    vertex_region: np.ndarray
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "vertices", _frozen(self.vertices, np.float64))
        set_(self, "triangles", _frozen(self.triangles, np.int32))
        set_(self, "uv", _frozen(self.uv, np.float64))
        set_(self, "multipie68", _frozen(self.multipie68, np.int32))
        set_(self, "vertex_region", _frozen(self.vertex_region, np.int8))
        set_(self, "boundary_loops",
             {str(k): _frozen(v, np.int32) for k, v in self.boundary_loops.items()})
        set_(self, "landmarks", {str(k): int(v) for k, v in self.landmarks.items()})
        set_(self, "rigid_landmarks", tuple(str(s) for s in self.rigid_landmarks))
        set_(self, "region_names", tuple(str(s) for s in self.region_names))
        n = len(self.vertices)
        if self.vertices.shape != (n, 3) or self.triangles.ndim != 2 \
                or self.triangles.shape[1] != 3:
            raise FacespaceError("template: vertices must be (n, 3) and triangles (t, 3)")
        if n < 3 or not np.isfinite(self.vertices).all():
            raise FacespaceError("template: needs at least 3 finite vertices")
        problem = unit_problem(float(np.ptp(self.vertices, axis=0).max()),
                               MIN_FULL_FACE_EXTENT_MM)
        if problem:
            raise FacespaceError(f"template: {problem}")
        if self.uv.shape != (n, 2) or not np.isfinite(self.uv).all():
            raise FacespaceError(f"template: uv must be finite (n, 2) = ({n}, 2), got "
                                 f"{self.uv.shape}")
        if self.vertex_region.shape != (n,) or (n and (
                self.vertex_region.min() < 0
                or self.vertex_region.max() >= max(1, len(self.region_names)))):
            raise FacespaceError("template: vertex regions must be (n,) indices of the region "
                                 "names")
        if self.multipie68.shape not in ((68,), (0,)):
            raise FacespaceError(f"template: multipie68 must be (68,) (or empty), got "
                                 f"{self.multipie68.shape}")
        for what, idx in [("triangle", self.triangles), ("Multi-PIE landmark", self.multipie68),
                          ("landmark", np.array(list(self.landmarks.values()), np.int64)),
                          *[(f"boundary loop {k!r}", v) for k, v in self.boundary_loops.items()]]:
            if idx.size and (idx.min() < 0 or idx.max() >= n):
                raise FacespaceError(f"template: {what} vertex index out of range")
        for k in self.rigid_landmarks:
            if k not in self.landmarks:
                raise FacespaceError(f"template: rigid landmark {k!r} is not a named landmark")

    @property
    def n_vertices(self) -> int:
        """Number of vertices ``n``."""
        return len(self.vertices)

    @property
    def landmark_names(self) -> tuple[str, ...]:
        """Named landmarks followed by the Multi-PIE names ``mp68_00`` .. ``mp68_67``."""
        return tuple(self.landmarks) + tuple(f"mp68_{i:02d}" for i in range(len(self.multipie68)))

    def landmark_index(self, name: str) -> int:
        """Vertex index of a named landmark (``nose_tip``) or a Multi-PIE one (``mp68_30``)."""
        if name in self.landmarks:
            return self.landmarks[name]
        if name.startswith("mp68_"):
            try:
                k = int(name[5:])
            except ValueError:
                k = -1
            if 0 <= k < len(self.multipie68):
                return int(self.multipie68[k])
        raise FacespaceError(f"unknown landmark name {name!r} (known: {', '.join(self.landmarks)}, "
                             "mp68_00..mp68_67)")

    def landmark_indices(self, names: Iterable[str] | None = None) -> np.ndarray:
        """Vertex indices of several landmarks (default: all named ones), shape (L,)."""
        names = list(self.landmarks) if names is None else list(names)
        return np.array([self.landmark_index(k) for k in names], dtype=np.int64)

    def region_mask(self, name: str) -> np.ndarray:
        """Boolean vertex mask of one semantic region, shape (n,)."""
        if name not in self.region_names:
            raise FacespaceError(f"unknown region {name!r} (known: {', '.join(self.region_names)})")
        return self.vertex_region == self.region_names.index(name)

    @property
    def boundary_vertices(self) -> np.ndarray:
        """All vertices on any boundary loop, sorted."""
        return np.unique(np.concatenate(list(self.boundary_loops.values())))

    # -- plain-array (de)serialisation, used inside database and model files -----------------
    def to_arrays(self, prefix: str = "template_") -> dict[str, np.ndarray]:
        """Plain arrays describing the template (no pickle needed)."""
        loops = list(self.boundary_loops.items())
        p = prefix
        return {
            p + "vertices": self.vertices.astype(np.float32),
            p + "triangles": self.triangles,
            p + "uv": self.uv.astype(np.float32),
            p + "loop_names": np.array([k for k, _ in loops], dtype=str),
            p + "loop_offsets": np.cumsum([0] + [len(v) for _, v in loops]).astype(np.int32),
            p + "loop_vertices": (np.concatenate([v for _, v in loops]) if loops
                                  else np.zeros(0, np.int32)),
            p + "landmark_names": np.array(list(self.landmarks), dtype=str),
            p + "landmark_vertices": np.array(list(self.landmarks.values()), dtype=np.int32),
            p + "landmarks_multipie68": self.multipie68,
            p + "rigid_landmarks": np.array(self.rigid_landmarks, dtype=str),
            p + "region_names": np.array(self.region_names, dtype=str),
            p + "vertex_region": self.vertex_region,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "template_") -> "Template":
        """Inverse of :meth:`to_arrays`."""
        p = prefix
        names = require(arrays, p + "loop_names", kind="U", shape=(None,))
        off = require(arrays, p + "loop_offsets", kind="i", shape=(len(names) + 1,))
        lv = require(arrays, p + "loop_vertices", kind="i", shape=(None,))
        if off[0] != 0 or (np.diff(off) < 0).any() or off[-1] != len(lv):
            raise FacespaceError(f"array {p + 'loop_offsets'!r} does not partition the loop "
                                 "vertices")
        loops = {str(k): lv[off[i]:off[i + 1]] for i, k in enumerate(names)}
        lm_names = require(arrays, p + "landmark_names", kind="U", shape=(None,))
        lm_vertices = require(arrays, p + "landmark_vertices", kind="i", shape=(len(lm_names),))
        return cls(
            vertices=require(arrays, p + "vertices", shape=(None, 3)),
            triangles=require(arrays, p + "triangles", kind="i", shape=(None, 3)),
            uv=require(arrays, p + "uv", shape=(None, 2)),
            boundary_loops=loops,
            landmarks=dict(zip(map(str, lm_names), map(int, lm_vertices))),
            multipie68=require(arrays, p + "landmarks_multipie68", kind="i", shape=(None,)),
            rigid_landmarks=tuple(map(str, require(arrays, p + "rigid_landmarks", kind="U",
                                                   shape=(None,)))),
            region_names=tuple(map(str, require(arrays, p + "region_names", kind="U",
                                                shape=(None,)))),
            vertex_region=require(arrays, p + "vertex_region", kind="i", shape=(None,)),
        )

    # -- templates of any registered topology (issue #13) -----------------------------------
    @classmethod
    def from_mesh(cls, mesh: Any, landmarks: Any = None, uv: Any = None,
                  regions: Any = None, *, outer_boundary: Any = None,
                  mouth_boundary: Any = None, mouth_loop: int | None = None) -> "Template":
        """A template from any registered face mesh (thesis: the methods hold for any
        registered database; the kit's template is only the default).

        Parameters
        ----------
        mesh : path, Mesh, trimesh.Trimesh or (vertices (n, 3) mm, triangles (t, 3))
            An open triangle mesh, frontal (+z out of the face, +y up).
        landmarks : dict or path, optional
            Name -> vertex index, or name -> (3,) mm (snapped to the nearest vertex, the
            distances reported in a warning); a file of ``name index`` lines, or any landmark
            file :func:`~facespace.io.read_landmarks` reads (coordinates, snapped). Names from
            :data:`LANDMARK_NAMES` (and ``mp68_00`` .. ``mp68_67``: all 68 or none).
        uv : ndarray (n, 2) or path, optional
            Texture coordinates (a ``u v`` per line, as the author's
            ``TextureCoordinates.txt``); default a fold-free chart with the outer loop on a
            rectangle (:func:`~facespace.geometry.parameterization.rectangle_uv`).
        regions : sequence of str (n,), optional
            A region name per vertex; default one region ``face``.
        outer_boundary, mouth_boundary : array of int or path, optional
            Ordered loops (the author's ``OuterBoundaryIndices.txt`` /
            ``InnerBoundaryIndices.txt``); default from the topology: the longest loop is
            ``outer``, the mouth the loop nearest the mouth landmarks (or ``mouth_loop``: the
            index among the other loops, longest first), the eyes those nearest the eye
            landmarks.

        Returns
        -------
        Template
        """
        v, t, name = _mesh_arrays(mesh)
        n = len(v)
        lm = _landmark_vertices(landmarks, v)
        mp = [f"mp68_{i:02d}" for i in range(68)]
        have_mp = [k for k in mp if k in lm]
        if have_mp and len(have_mp) != 68:
            raise FacespaceError(f"{len(have_mp)} of the 68 Multi-PIE landmarks given: all or "
                                 "none", name)
        multipie = np.array([lm.pop(k) for k in mp], np.int32) if have_mp else np.zeros(0, int)
        bad = [k for k in lm if k not in LANDMARK_NAMES]
        if bad:
            raise FacespaceError(f"unknown landmark name(s) {', '.join(bad[:4])} (known: "
                                 f"{', '.join(LANDMARK_NAMES)}, mp68_00..mp68_67)", name)
        loops = _loops(v, t, lm, outer_boundary, mouth_boundary, mouth_loop, name)
        if uv is None:
            uv = rectangle_uv(v, t, loops["outer"])
        else:
            uv = _read_values(uv, (n, 2), "uv")
            if flipped_triangle_count(uv, t):
                raise FacespaceError("the given UVs fold (flipped triangles)", name)
        if regions is None:
            names, per_vertex = ("face",), np.zeros(n, np.int8)
        else:
            labels = np.asarray(regions).astype(str)
            if labels.shape != (n,):
                raise FacespaceError(f"regions must be one label per vertex ({n}), got "
                                     f"{labels.shape}", name)
            names_arr, per_vertex = np.unique(labels, return_inverse=True)
            names = tuple(map(str, names_arr))
        return cls(vertices=v, triangles=t, uv=uv, boundary_loops=loops, landmarks=lm,
                   multipie68=multipie, rigid_landmarks=tuple(k for k in RIGID_LANDMARKS
                                                              if k in lm),
                   region_names=names, vertex_region=per_vertex.astype(np.int8))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the template (``.npz`` of plain arrays, format ``facespace-template``)."""
        return write_versioned(path, FORMAT, VERSION, self.to_arrays())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Template":
        """A template file, or the template inside a model or database file."""
        fmt = file_format(path)
        if fmt == FORMAT:
            return load_value(path, FORMAT, VERSION, cls.from_arrays)
        if fmt.startswith("facespace-") and fmt != FORMAT:
            return load_value(path, fmt, 10 ** 6, cls.from_arrays,
                              nonfinite=("shapes", "gt_"))
        raise FacespaceError(f"not a template, model or database file (format {fmt!r})", path)

    def same_topology(self, other: "Template") -> bool:
        """True if both templates have the same vertex count and triangles."""
        return (self.n_vertices == other.n_vertices
                and np.array_equal(self.triangles, other.triangles))
