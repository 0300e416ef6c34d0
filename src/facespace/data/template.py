"""The template: the shared topology of all registered faces."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from ..errors import FacespaceError
from ..io.npzfile import require
from ..io.validate import MIN_FULL_FACE_EXTENT_MM, unit_problem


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
        if self.multipie68.shape != (68,):
            raise FacespaceError(f"template: multipie68 must be (68,), got "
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
        return tuple(self.landmarks) + tuple(f"mp68_{i:02d}" for i in range(68))

    def landmark_index(self, name: str) -> int:
        """Vertex index of a named landmark (``nose_tip``) or a Multi-PIE one (``mp68_30``)."""
        if name in self.landmarks:
            return self.landmarks[name]
        if name.startswith("mp68_"):
            try:
                k = int(name[5:])
            except ValueError:
                k = -1
            if 0 <= k < 68:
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
            p + "loop_names": np.array([k for k, _ in loops]),
            p + "loop_offsets": np.cumsum([0] + [len(v) for _, v in loops]).astype(np.int32),
            p + "loop_vertices": (np.concatenate([v for _, v in loops]) if loops
                                  else np.zeros(0, np.int32)),
            p + "landmark_names": np.array(list(self.landmarks)),
            p + "landmark_vertices": np.array(list(self.landmarks.values()), dtype=np.int32),
            p + "landmarks_multipie68": self.multipie68,
            p + "rigid_landmarks": np.array(self.rigid_landmarks),
            p + "region_names": np.array(self.region_names),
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
            multipie68=require(arrays, p + "landmarks_multipie68", kind="i", shape=(68,)),
            rigid_landmarks=tuple(map(str, require(arrays, p + "rigid_landmarks", kind="U",
                                                   shape=(None,)))),
            region_names=tuple(map(str, require(arrays, p + "region_names", kind="U",
                                                shape=(None,)))),
            vertex_region=require(arrays, p + "vertex_region", kind="i", shape=(None,)),
        )

    def same_topology(self, other: "Template") -> bool:
        """True if both templates have the same vertex count and triangles."""
        return (self.n_vertices == other.n_vertices
                and np.array_equal(self.triangles, other.triangles))
