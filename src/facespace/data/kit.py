"""The embedded default face kit (derived from ICT-FaceKit, MIT licence).

The kit is built by ``tools/build_face_kit.py`` and ships inside the package
(``facespace/data/kit/face_kit.npz``, with ``LICENSE-ICT-FaceKit.txt`` and
``CREDITS-ICT-FaceKit.md``). All lengths are in millimetres; +x is the subject's left, +y up,
+z out of the face.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib import resources

import numpy as np

from ..errors import FacespaceError
from .template import Template


@dataclass(frozen=True, eq=False)
class FaceKit:
    """Generative face data on the template and on the full head.

    Attributes
    ----------
    template : Template
        The narrow face area (6706 vertices, 13 120 triangles).
    identity_modes : ndarray, shape (100, n, 3)
        mm per unit weight; identity weights are standard normal.
    expression_modes : ndarray, shape (53, n, 3)
        ARKit-style blendshape deltas, mm at weight 1 (sculpted on the generic neutral).
    expression_names : tuple of str
    head_vertices : ndarray, shape (N, 3)
        Full-head neutral (face, head and neck, mouth socket, eye sockets, gums and tongue,
        teeth, eyeballs); its first ``n`` vertices are the template.
    head_triangles : ndarray, shape (T, 3)
    head_vertex_region, head_triangle_region : ndarray of int8
        Index into ``head_region_names``.
    head_region_names : tuple of str
    head_identity_modes_ext, head_expression_modes_ext : ndarray, float16, shape (k, N - n, 3)
        Modes of the head vertices beyond the template.
    """

    template: Template
    identity_modes: np.ndarray
    expression_modes: np.ndarray
    expression_names: tuple[str, ...]
    head_vertices: np.ndarray
    head_triangles: np.ndarray
    head_vertex_region: np.ndarray
    head_triangle_region: np.ndarray
    head_region_names: tuple[str, ...]
    head_identity_modes_ext: np.ndarray
    head_expression_modes_ext: np.ndarray

    def expression_index(self, name: str) -> int:
        """Index of a blendshape by its ARKit name."""
        try:
            return self.expression_names.index(name)
        except ValueError:
            raise FacespaceError(f"unknown blendshape {name!r}") from None

    def face(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None
             ) -> np.ndarray:
        """Additive kit face on the template: neutral + identity + blendshapes, shape (n, 3)."""
        v = self.template.vertices.copy()
        if identity is not None:
            w = np.asarray(identity, float)
            v += np.tensordot(w, self.identity_modes[: len(w)], 1)
        if expression is not None:
            v += np.tensordot(np.asarray(expression, float), self.expression_modes, 1)
        return v

    def head(self, identity: np.ndarray | None = None, expression: np.ndarray | None = None
             ) -> np.ndarray:
        """Additive kit geometry of the full head, shape (N, 3) in mm."""
        n = self.template.n_vertices
        v = self.head_vertices.astype(np.float64)
        v[:n] = self.face(identity, expression)
        if identity is not None:
            w = np.asarray(identity, float)
            v[n:] += np.tensordot(w, self.head_identity_modes_ext[: len(w)].astype(np.float32), 1)
        if expression is not None:
            v[n:] += np.tensordot(np.asarray(expression, float),
                                  self.head_expression_modes_ext.astype(np.float32), 1)
        return v


def kit_path():
    """Path of the embedded kit file."""
    return resources.files("facespace.data") / "kit" / "face_kit.npz"


@functools.lru_cache(maxsize=1)
def load_kit() -> FaceKit:
    """Load the embedded default kit (cached; arrays are read-only)."""
    with resources.as_file(kit_path()) as p, np.load(p) as z:
        a = {k: z[k] for k in z.files}
    template = Template.from_arrays(a)
    for k in a:
        a[k].setflags(write=False)
    return FaceKit(
        template=template,
        identity_modes=a["identity_modes"],
        expression_modes=a["expression_modes"],
        expression_names=tuple(map(str, a["expression_names"])),
        head_vertices=a["head_vertices"],
        head_triangles=a["head_triangles"],
        head_vertex_region=a["head_vertex_region"],
        head_triangle_region=a["head_triangle_region"],
        head_region_names=tuple(map(str, a["head_region_names"])),
        head_identity_modes_ext=a["head_identity_modes_ext"],
        head_expression_modes_ext=a["head_expression_modes_ext"],
    )


def default_template() -> Template:
    """The template of the embedded ICT-FaceKit face (MIT licence): the default topology.

    Returns
    -------
    Template
        ``vertices`` (6706, 3) mm, ``triangles`` (13 120, 3), named landmarks, regions, UVs,
        boundary loops.

    Examples
    --------
    >>> import facespace as fs
    >>> tpl = fs.default_template()
    >>> tpl.n_vertices, "nose_tip" in tpl.landmarks
    (6706, True)
    """
    return load_kit().template
