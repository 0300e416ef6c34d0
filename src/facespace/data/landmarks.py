"""Anthropometric definitions of the template's landmarks and their annotation uncertainty.

Each named landmark of the template gets the definition an anthropometrist would use
(Farkas, *Anthropometry of the Head and Face*, 2nd ed., 1994: ``ex``, ``en``, ``n``, ``prn``,
``al``, ``sn``, ``ch``, ``ls``, ``li``, ``pg``), and :func:`definition_vertices` picks, on a
neutral face in template topology, the vertex that the definition picks geometrically. The
eyebrow ends are not Farkas landmarks: they are texture landmarks of the iBUG / Multi-PIE
68-point scheme (Sagonas et al. 2013, points 17, 21, 22, 26), defined by the hair of the
eyebrow, which the geometry does not carry; their geometric pick is a documented proxy (the
supraorbital ridge above the eye corner).

:data:`ANNOTATION_NOISE` gives, for each of the 68 Multi-PIE points (and so for the named
landmarks, each of which is one of them), the standard deviations of a careful manual
annotation: along the local contour, across it (both in the tangent plane) and along the
surface normal, in mm. Contour points whose position along a smooth contour is not fixed by
any feature (jaw line, eyebrows, chin, nose ridge) slide 2-3 mm; sharp features (eye
corners, mouth corners) ~0.7 mm. The values are this project's choice (not measurements),
set to the pattern that manual 3D landmarking shows: sub-millimetre spread at sharp
features (canthi, commissures), several millimetres along smooth contours (chin, jaw,
eyebrows), and little spread along the normal (a click lands on the surface).

Coordinates: the model frame of the template (x = subject's left, y = up, z = anterior),
mm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FacespaceError
from ..geometry.mesh import vertex_normals
from .template import Template


@dataclass(frozen=True)
class LandmarkDefinition:
    """One landmark's anthropometric definition.

    Attributes
    ----------
    name : str
        Template landmark name (``nose_tip``).
    code : str
        Farkas (1994) code (``prn``; ``-`` for the iBUG eyebrow ends).
    mp68 : int
        The Multi-PIE / iBUG 68-point index of the same point.
    definition : str
        The textual definition.
    rule : str
        How :func:`definition_vertices` picks it on a mesh.
    """

    name: str
    code: str
    mp68: int
    definition: str
    rule: str


_D = LandmarkDefinition
#: The template's named landmarks with their definitions (Farkas 1994, pp. 21-25; iBUG 68).
LANDMARK_DEFINITIONS: dict[str, LandmarkDefinition] = {d.name: d for d in (
    _D("right_eye_outer", "ex", 36, "exocanthion: the outer (lateral) commissure of the "
       "palpebral fissure", "right eye boundary loop vertex with the smallest x"),
    _D("right_eye_inner", "en", 39, "endocanthion: the inner (medial) commissure of the "
       "palpebral fissure", "right eye boundary loop vertex with the largest x"),
    _D("left_eye_inner", "en", 42, "endocanthion (left)",
       "left eye boundary loop vertex with the smallest x"),
    _D("left_eye_outer", "ex", 45, "exocanthion (left)",
       "left eye boundary loop vertex with the largest x"),
    _D("nose_tip", "prn", 30, "pronasale: the most protruded (anterior) point of the nasal "
       "tip", "nose-region vertex with the largest z"),
    _D("right_alar", "al", 31, "alare: the most lateral point on the alar contour",
       "nose-region vertex with the smallest x between the levels of sn and prn whose "
       "normal is turned >= 60 degrees from frontal (the alar side wall, not the cheek)"),
    _D("left_alar", "al", 35, "alare (left)",
       "nose-region vertex with the largest x between the levels of sn and prn"),
    _D("subnasale", "sn", 33, "subnasale: the midpoint of the angle at the columella base "
       "where the lower border of the nasal septum meets the upper lip",
       "midline vertex between prn and ls farthest behind the chord prn-ls"),
    _D("right_mouth_corner", "ch", 48, "cheilion: the point at the lateral commissure of the "
       "mouth", "mouth boundary loop vertex with the smallest x"),
    _D("left_mouth_corner", "ch", 54, "cheilion (left)",
       "mouth boundary loop vertex with the largest x"),
    _D("upper_lip_center", "ls", 51, "labrale superius: the midpoint of the upper vermilion "
       "line", "midline vertex between the columella (15 mm below prn) and the mouth with the "
       "largest z (the vermilion "
       "border is colour, not geometry: its geometric proxy is the most anterior upper-lip "
       "point)"),
    _D("lower_lip_center", "li", 57, "labrale inferius: the midpoint of the lower vermilion "
       "line", "midline vertex between the mouth and sublabiale with the largest z"),
    _D("chin", "pg", 8, "pogonion: the most anterior midpoint of the chin (soft tissue)",
       "midline vertex below sublabiale (the deepest point of the labiomental fold) with the "
       "largest z"),
    _D("nasion", "n", 27, "nasion: the point in the midline of both the nasal root and the "
       "nasofrontal suture (soft tissue: the deepest point of the nasofrontal angle)",
       "midline vertex between glabella (the most anterior midline point 10-40 mm above en) "
       "and prn with the smallest z"),
    _D("right_brow_outer", "-", 17, "lateral end of the eyebrow (iBUG 68 point 17; texture)",
       "proxy (aesthetic canon: the lateral brow end lies on the line from the ala through "
       "the lateral canthus, at about the medial end's height): the vertex nearest, in the "
       "frontal plane, to where the line al-ex reaches the height of the medial end"),
    _D("right_brow_inner", "-", 21, "medial end of the eyebrow (iBUG 68 point 21; texture)",
       "proxy (the medial brow end lies above the medial canthus, on the supraorbital "
       "ridge): the most anterior vertex within 2 mm of the vertical line through en, "
       "10-35 mm above it"),
    _D("left_brow_inner", "-", 22, "medial end of the eyebrow (iBUG 68 point 22; texture)",
       "proxy: as right_brow_inner, above the left en"),
    _D("left_brow_outer", "-", 26, "lateral end of the eyebrow (iBUG 68 point 26; texture)",
       "proxy: as right_brow_outer, above the left ex"),
)}


@dataclass(frozen=True)
class AnnotationNoise:
    """Standard deviations (mm) of a manual annotation of one landmark.

    ``along`` is along the local contour (direction from the previous to the next point of
    its Multi-PIE chain, or a fixed model-frame axis), ``across`` the other tangent
    direction, ``normal`` along the surface normal.
    """

    along: float
    across: float
    normal: float


def _noise_table() -> tuple[AnnotationNoise, ...]:
    n = [None] * 68
    for k in range(17):                      # jaw contour: slides along and across
        n[k] = AnnotationNoise(3.0, 2.0, 0.3)
    n[8] = AnnotationNoise(2.5, 1.5, 0.3)    # pogonion / menton region: along the profile
    for k in range(17, 27):                  # eyebrows (hair: ends and arcs poorly defined)
        n[k] = AnnotationNoise(3.0, 1.5, 0.3)
    for k in range(27, 31):                  # nasal ridge: along the profile
        n[k] = AnnotationNoise(2.0, 0.7, 0.3)
    n[27] = AnnotationNoise(1.5, 0.7, 0.3)   # nasion
    n[30] = AnnotationNoise(1.2, 1.0, 0.3)   # pronasale
    for k in range(31, 36):                  # lower nose, alae
        n[k] = AnnotationNoise(1.0, 0.8, 0.3)
    n[33] = AnnotationNoise(0.8, 0.6, 0.3)   # subnasale
    for k in range(36, 48):                  # eyelid margins
        n[k] = AnnotationNoise(1.0, 0.5, 0.2)
    for k in (36, 39, 42, 45):               # eye corners (ex, en)
        n[k] = AnnotationNoise(0.7, 0.5, 0.2)
    for k in range(48, 68):                  # lip contours
        n[k] = AnnotationNoise(1.2, 0.7, 0.3)
    for k in (48, 54, 60, 64):               # mouth corners (ch)
        n[k] = AnnotationNoise(0.8, 0.6, 0.3)
    return tuple(n)


#: Annotation noise of the 68 Multi-PIE points (index = point number), mm:
#:
#: ========================  =====  ======  ======
#: points                    along  across  normal
#: ========================  =====  ======  ======
#: jaw contour 0-16          3.0    2.0     0.3
#: chin 8 (pg)               2.5    1.5     0.3
#: eyebrows 17-26            3.0    1.5     0.3
#: nasal ridge 28-29         2.0    0.7     0.3
#: nasion 27 (n)             1.5    0.7     0.3
#: nose tip 30 (prn)         1.2    1.0     0.3
#: lower nose 31-35 (al)     1.0    0.8     0.3
#: subnasale 33 (sn)         0.8    0.6     0.3
#: eyelids 37-38, 40-41 ...  1.0    0.5     0.2
#: eye corners (ex, en)      0.7    0.5     0.2
#: lips 49-53, 55-59 ...     1.2    0.7     0.3
#: mouth corners (ch)        0.8    0.6     0.3
#: ========================  =====  ======  ======
ANNOTATION_NOISE: tuple[AnnotationNoise, ...] = _noise_table()

#: Chains of the 68-point scheme (closed loops marked True): the contour directions.
MP68_CHAINS: tuple[tuple[range, bool], ...] = (
    (range(0, 17), False), (range(17, 22), False), (range(22, 27), False),
    (range(27, 31), False), (range(31, 36), False), (range(36, 42), True),
    (range(42, 48), True), (range(48, 60), True), (range(60, 68), True))
#: Points whose contour direction is the model-frame vertical (profile points on the midline).
_VERTICAL = (8, 27, 28, 29, 30, 33)


def landmark_set_names(template: Template, landmark_set: str = "named") -> tuple[str, ...]:
    """Landmark names of a set.

    Parameters
    ----------
    template : Template
    landmark_set : {"named", "mp68", "all"}
        ``named``: the template's named landmarks; ``mp68``: ``mp68_00`` .. ``mp68_67``
        (:meth:`Template.landmark_index` names); ``all``: both.

    Returns
    -------
    tuple of str
    """
    named = tuple(template.landmarks)
    mp = tuple(f"mp68_{k:02d}" for k in range(68))
    sets = {"named": named, "mp68": mp, "all": named + mp}
    if landmark_set not in sets:
        raise FacespaceError(f"unknown landmark set {landmark_set!r} (known: named, mp68, all)")
    return sets[landmark_set]


def mp68_number(template: Template, name: str) -> int:
    """The Multi-PIE point number of a landmark name (named landmarks: their iBUG twin)."""
    if name in LANDMARK_DEFINITIONS:
        return LANDMARK_DEFINITIONS[name].mp68
    if name.startswith("mp68_"):
        template.landmark_index(name)            # validates the name
        return int(name[5:])
    raise FacespaceError(f"landmark {name!r} has no Multi-PIE number")


def documented_noise(names: tuple[str, ...]) -> list[int]:
    """Positions of the names among ``names`` whose annotation uncertainty is documented (the
    named landmarks of :data:`LANDMARK_DEFINITIONS` and the ``mp68_XX`` points), i.e. those
    :func:`annotation_frames` can be asked for; a landmark of one's own template is not."""
    return [k for k, n in enumerate(names) if n in LANDMARK_DEFINITIONS or n.startswith("mp68_")]


def annotation_frames(face: np.ndarray, template: Template, names: tuple[str, ...]
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Local frames and noise sds of landmarks on a face.

    Parameters
    ----------
    face : ndarray, shape (n, 3)
        Face in template topology, mm (any rigid pose: directions come from the face itself;
        without the template's Multi-PIE points the contour direction is the face's largest
        principal axis).
    template : Template
    names : tuple of str
        Landmark names (named or ``mp68_XX``).

    Returns
    -------
    frames : ndarray, shape (L, 3, 3)
        Rows: unit ``along`` (contour direction, tangent), ``across`` (tangent) and
        ``normal`` directions.
    sds : ndarray, shape (L, 3)
        Standard deviations along those rows, mm (:data:`ANNOTATION_NOISE`).
    """
    face = np.asarray(face, float)
    normals = vertex_normals(face, template.triangles)
    if len(template.multipie68) == 68:
        mp = face[template.multipie68]
        # model-frame "up" of this face: from the chin (8) to the nasion (27)
        up = mp[27] - mp[8]
        up /= np.linalg.norm(up)
        contour = np.zeros((68, 3))
        for chain, closed in MP68_CHAINS:
            idx = np.array(chain)
            nxt = np.roll(idx, -1) if closed else np.append(idx[1:], idx[-1])
            prv = np.roll(idx, 1) if closed else np.insert(idx[:-1], 0, idx[0])
            contour[idx] = mp[nxt] - mp[prv]
        contour[list(_VERTICAL)] = up
    else:
        # a template without the Multi-PIE points (one's own topology): no contours; the
        # "along" direction is the face's vertical (its largest principal axis)
        c = face - face.mean(0)
        up = np.linalg.svd(c, full_matrices=False)[2][0]
        contour = np.tile(up, (68, 1))
    frames, sds = [], []
    for name in names:
        k = mp68_number(template, name)
        nrm = normals[template.landmark_index(name)]
        t = contour[k] - (contour[k] @ nrm) * nrm
        if np.linalg.norm(t) < 1e-9:
            t = np.cross(nrm, [1.0, 0.0, 0.0])
        t /= np.linalg.norm(t)
        frames.append(np.stack([t, np.cross(nrm, t), nrm]))
        s = ANNOTATION_NOISE[k]
        sds.append((s.along, s.across, s.normal))
    return np.array(frames).reshape(-1, 3, 3), np.array(sds, float).reshape(-1, 3)


# -- geometric picks -----------------------------------------------------------------------------
def _behind(chord: np.ndarray) -> np.ndarray:
    """Unit normal of a midline chord (in the y-z plane) pointing backwards (-z)."""
    n = np.array([0.0, chord[2], -chord[1]])
    n /= np.linalg.norm(n)
    return -n if n[2] > 0 else n


def _midline(template: Template, tol_mm: float = 0.5) -> np.ndarray:
    """Template vertices on the symmetry plane (topological midline), sorted top to bottom."""
    return np.nonzero(np.abs(template.vertices[:, 0]) < tol_mm)[0]


def definition_vertices(face: np.ndarray, template: Template) -> dict[str, int]:
    """The vertex each landmark definition picks on a neutral face.

    Parameters
    ----------
    face : ndarray, shape (n, 3)
        A neutral face in template topology in the model frame (x = subject's left, y = up,
        z = anterior), mm.
    template : Template

    Returns
    -------
    dict str -> int
        Vertex index per named landmark of :data:`LANDMARK_DEFINITIONS` (the rules are in
        each definition's ``rule``).
    """
    f = np.asarray(face, float)
    if f.shape != (template.n_vertices, 3):
        raise FacespaceError(f"face must have shape ({template.n_vertices}, 3)")
    x, y, z = f[:, 0], f[:, 1], f[:, 2]
    loops = template.boundary_loops
    out: dict[str, int] = {}
    for side, loop in (("right", loops["right_eye"]), ("left", loops["left_eye"])):
        lateral = loop[np.argmin(x[loop])] if side == "right" else loop[np.argmax(x[loop])]
        medial = loop[np.argmax(x[loop])] if side == "right" else loop[np.argmin(x[loop])]
        out[f"{side}_eye_outer"], out[f"{side}_eye_inner"] = int(lateral), int(medial)
    mouth = loops["mouth"]
    out["right_mouth_corner"] = int(mouth[np.argmin(x[mouth])])
    out["left_mouth_corner"] = int(mouth[np.argmax(x[mouth])])
    nose = np.nonzero(template.region_mask("nose"))[0]
    prn = int(nose[np.argmax(z[nose])])
    out["nose_tip"] = prn
    mid = _midline(template)
    mouth_top = y[mouth].max()
    mouth_bottom = y[mouth].min()
    # labrale superius: most anterior midline point of the upper lip (below the columella)
    upper = mid[(y[mid] < y[prn] - 15.0) & (y[mid] > mouth_top)]
    ls = int(upper[np.argmax(z[upper])])
    out["upper_lip_center"] = ls
    # subnasale: midline between prn and ls, farthest behind the chord prn-ls
    seg = mid[(y[mid] < y[prn]) & (y[mid] > y[ls])]
    sn = int(seg[np.argmax((f[seg] - f[prn]) @ _behind(f[ls] - f[prn]))])
    out["subnasale"] = sn
    # alare: most lateral point of the alar wing's side wall (normal turned >= 60 degrees
    # from frontal) between the levels of sn and prn
    normals = vertex_normals(f, template.triangles)
    wing = nose[(y[nose] > y[sn]) & (y[nose] < y[prn]) & (normals[nose, 2] < 0.5)]
    out["right_alar"] = int(wing[np.argmin(x[wing])])
    out["left_alar"] = int(wing[np.argmax(x[wing])])
    # lower lip, sublabiale, pogonion
    below = mid[y[mid] < mouth_bottom]
    lower_lip = below[y[below] > mouth_bottom - 15.0]
    li = int(lower_lip[np.argmax(z[lower_lip])])
    out["lower_lip_center"] = li
    # sublabiale: deepest point of the labiomental fold (farthest behind the chord li-chin)
    chin_zone = below[y[below] < y[li] - 10.0]
    pg_guess = chin_zone[np.argmax(z[chin_zone])]
    seg = below[(y[below] < y[li]) & (y[below] > y[pg_guess])]
    sl = seg[np.argmax((f[seg] - f[li]) @ _behind(f[pg_guess] - f[li]))] if len(seg) else li
    chin = below[y[below] < y[sl]]
    out["chin"] = int(chin[np.argmax(z[chin])])
    # nasion: deepest midline point between glabella and pronasale
    en_y = 0.5 * (y[out["left_eye_inner"]] + y[out["right_eye_inner"]])
    brow_zone = mid[(y[mid] > en_y + 10.0) & (y[mid] < en_y + 40.0)]     # glabella zone
    gl = brow_zone[np.argmax(z[brow_zone])]
    root = mid[(y[mid] < y[gl]) & (y[mid] > y[prn])]
    out["nasion"] = int(root[np.argmin(z[root])])
    # eyebrow ends (proxy, aesthetic canon): the medial end on the supraorbital ridge above
    # en; the lateral end where the line from al through ex reaches the medial end's height
    for side in ("right", "left"):
        c = f[out[f"{side}_eye_inner"]]
        col = np.nonzero((np.abs(x - c[0]) < 2.0) & (y > c[1] + 10.0) & (y < c[1] + 35.0))[0]
        inner = int(col[np.argmax(z[col])])
        out[f"{side}_brow_inner"] = inner
        a, e = f[out[f"{side}_alar"], :2], f[out[f"{side}_eye_outer"], :2]
        s = (y[inner] - a[1]) / (e[1] - a[1])
        target = a + s * (e - a)
        upper_face = np.nonzero(y > e[1])[0]
        out[f"{side}_brow_outer"] = int(upper_face[np.argmin(
            np.linalg.norm(f[upper_face, :2] - target, axis=1))])
    return {k: out[k] for k in LANDMARK_DEFINITIONS}


__all__ = ["ANNOTATION_NOISE", "AnnotationNoise", "LANDMARK_DEFINITIONS", "LandmarkDefinition",
           "documented_noise",
           "MP68_CHAINS", "annotation_frames", "definition_vertices", "landmark_set_names",
           "mp68_number"]
