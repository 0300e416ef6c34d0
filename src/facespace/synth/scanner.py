"""Range-scanner simulator with ground truth (stand-in for 3dMD, DI3D and Kinect scans).

A face (template topology, from a database) is put on the kit's full head (eyes, teeth and
tongue show when the mouth opens), optional occluders are added (Bosphorus-style: hand over
the mouth, hand over an eye, glasses, hair over the forehead), the head is put in its random
rigid pose in front of the fixed cameras, the scene is rasterised from 1-3 virtual cameras,
and every covered pixel becomes a point on its ray (exact ray/surface hit plus depth noise
along the ray). Because the pose is applied before rasterising, what each view sees (and so
occlusions, holes and dropouts) depends on the pose. Each view is triangulated on its pixel
grid; where views overlap each surface triangle is kept from the view that sees it most
frontally, so the merged scan has no double layers.

Effects, each seeded and switchable (:class:`ScanOptions`):

* **depth noise** along the ray, spatially correlated (stereo matching windows, the Kinect's
  correlation window) and growing with depth like a triangulation sensor's (``sd ~ z²``);
* **region losses**: per-vertex loss probabilities on anatomical regions where real systems
  lose data (eyebrows, hairline, nostrils, under the chin and jaw at grazing angles, eyes and
  eyelashes, a specular nose tip), drawn with a smooth random field so holes are blobs;
* **dropouts** at grazing incidence (correlated in the image, not salt-and-pepper);
* **projector shadows** (structured light: points the projector cannot see are lost);
* **disparity quantisation** (Kinect: depth step ``z² / c``);
* random holes, outliers, inconsistent cropping of the outer boundary, and the random pose.

Optional fine "skin detail" (``detail_mm``, :func:`add_skin_detail`) is added to the face
before scanning; it is part of the true surface, so the ground truth carries it too.

Ground truth: the clean face in template topology in scan coordinates, the pose (model -> scan)
and the true landmark positions; the returned landmarks carry anisotropic annotation noise
along the surface (:data:`facespace.data.landmarks.ANNOTATION_NOISE`) and omit occluded ones.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import trimesh
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from scipy.special import ndtr

from ..data.kit import FaceKit, load_kit
from ..data.landmarks import annotation_frames, landmark_set_names
from ..data.template import Template
from ..errors import FacespaceError
from ..geometry.mesh import vertex_normals
from ..geometry.proximity import MeshProximity
from ..geometry.rigid import RigidTransform
from ..io.meshes import Mesh
from .fields import Smoother
from .raster import Camera, look_at, rasterize, ray_hits

OCCLUSIONS = ("hand-mouth", "hand-eye", "glasses", "hair")
LANDMARK_SETS = ("named", "mp68", "all")

#: Umbrella smoothing iterations of the skin-detail field: on the template (edges ~2.7 mm) the
#: field's correlation falls to 1/2 at ~2 mm and to 0.1 at ~8 mm (features ~4-8 mm across).
DETAIL_SMOOTHING_ITERATIONS = 4
#: Second entropy word of the skin-detail generator, ``default_rng([seed, _DETAIL_STREAM])``:
#: a stream apart from the scan's own ``default_rng(seed)``.
_DETAIL_STREAM = 0x5D37A11
#: Umbrella smoothing iterations of the region-loss field on the head mesh: loss blobs a few
#: mm to ~1 cm across (the size of the patches real stereo systems lose on brows and nostrils).
LOSS_SMOOTHING_ITERATIONS = 12


@dataclass(frozen=True)
class RegionLoss:
    """Probabilities (0-1) that a scanner loses a point on each anatomical region.

    The regions are soft per-vertex memberships on the head (see :func:`region_memberships`).
    ``under_jaw`` is scaled by ``min(1, 1.5 (1 - cos))`` of the incidence angle: the
    downward-facing skin under the chin and jaw is lost where it is seen obliquely.
    """

    eyebrows: float = 0.0
    hairline: float = 0.0
    nostrils: float = 0.0
    under_jaw: float = 0.0
    eyes: float = 0.0
    eyelashes: float = 0.0
    nose_tip: float = 0.0

    def __post_init__(self) -> None:
        for k, v in self.__dict__.items():
            if not (0.0 <= v <= 1.0):
                raise FacespaceError(f"region loss {k} must be a probability, got {v}")


@dataclass(frozen=True)
class ScannerPreset:
    """Scanner characteristics (lengths in mm).

    Attributes
    ----------
    views : tuple of (azimuth°, elevation°)
        Camera directions around the face.
    pitch_mm : float
        Pixel size on the face (sampling density).
    distance_mm : float
        Camera distance (perspective), also the reference depth of ``depth_noise_mm``.
    depth_noise_mm : float
        Standard deviation of the noise along each ray at ``distance_mm``.
    noise_model : {"stereo", "kinect"}
        How the noise sd grows with the camera depth ``z``: ``stereo``: triangulation,
        ``sd = depth_noise_mm (z / distance_mm)²``; ``kinect``: the axial noise model of
        Nguyen, Izadi & Lovell (3DIMPVT 2012), ``sd = 1.2 mm + 1.9 mm ((z - 400 mm) / 1 m)²``
        (1.5 mm at 0.8 m); ``depth_noise_mm`` is then ignored.
    noise_smoothing_px : float
        Spatial correlation of the noise (Gaussian sd in pixels; stereo matching and the
        Kinect's correlation window smooth it).
    grazing_cos : tuple (lo, hi)
        Points whose cosine of incidence is below ``lo`` are dropped, between ``lo`` and ``hi``
        with linearly falling probability (drawn with a correlated field: ragged edges, not
        salt-and-pepper).
    holes : int
        Mean number of random holes (missing blobs of 2-6 px radius) per view.
    outlier_fraction : float
        Points moved 3-30 mm along their ray.
    quantization_mm : float
        Uniform depth quantisation step (0 = none).
    disparity_constant_mm : float
        Disparity quantisation ``c = f b / Δd`` (focal length in px × baseline / disparity
        step in px): camera depth becomes ``c / round(c / z)``, a step of ``z² / c``
        (0 = none).
    projector_baseline_mm : float
        Structured light: offset of the projector from the camera along the image x axis;
        points the projector cannot see (shadows beside the nose) are lost (0 = none).
    loss : RegionLoss
        Region loss probabilities.
    """

    name: str
    views: tuple[tuple[float, float], ...]
    pitch_mm: float
    distance_mm: float = 700.0
    depth_noise_mm: float = 0.15
    noise_smoothing_px: float = 0.0
    grazing_cos: tuple[float, float] = (0.15, 0.35)
    holes: float = 0.0
    outlier_fraction: float = 0.0
    quantization_mm: float = 0.0
    max_edge_factor: float = 4.0
    noise_model: str = "stereo"
    disparity_constant_mm: float = 0.0
    projector_baseline_mm: float = 0.0
    loss: RegionLoss = RegionLoss()

    def noise_sd(self, z_mm: np.ndarray) -> np.ndarray:
        """Depth-noise standard deviation (mm) at camera depths ``z_mm`` (k,)."""
        z = np.asarray(z_mm, float)
        if self.noise_model == "kinect":
            return 1.2 + 1.9 * ((z - 400.0) / 1000.0) ** 2
        return self.depth_noise_mm * (z / self.distance_mm) ** 2


PRESETS: dict[str, ScannerPreset] = {
    # 3dMDface: two pods (±38°) of active stereo with a projected random speckle pattern and
    # flash; 3dMD quotes a geometric accuracy of < 0.2 mm RMS. Losses (as seen in 3dMD data,
    # e.g. BU-3DFE / BU-4DFE): hair of the brows and hairline (dark, no texture, the pattern
    # scatters), nostrils (not lit by either pod), sclera and cornea (wet, specular), eyelashes,
    # under the chin and jaw (seen at grazing angles from both pods).
    "3dmd": ScannerPreset(
        "3dmd", ((-38.0, 5.0), (38.0, 5.0)), pitch_mm=1.12, depth_noise_mm=0.15,
        noise_smoothing_px=1.5, grazing_cos=(0.12, 0.3), holes=0.0, outlier_fraction=0.0005,
        loss=RegionLoss(eyebrows=0.3, hairline=0.8, nostrils=0.8, under_jaw=0.5, eyes=0.6,
                        eyelashes=0.3, nose_tip=0.0)),
    # DI3D / Dimensional Imaging: passive stereo (no projected pattern, matching on the skin's
    # own texture) under flash: texture-poor and specular regions fail more than with 3dMD -
    # brows and hairline, nostrils, eyes, and the flash highlight on the (oily) nose tip.
    "di3d": ScannerPreset(
        "di3d", ((-25.0, 0.0), (25.0, 0.0)), pitch_mm=1.05, depth_noise_mm=0.25,
        noise_smoothing_px=2.0, grazing_cos=(0.2, 0.4), holes=4.0, outlier_fraction=0.001,
        loss=RegionLoss(eyebrows=0.45, hairline=0.85, nostrils=0.85, under_jaw=0.6, eyes=0.8,
                        eyelashes=0.4, nose_tip=0.25)),
    # Kinect v1: IR structured light, 640x480 depth at 58° HFOV (f ~ 580 px), projector-camera
    # baseline 75 mm, disparity in 1/8 px steps (c = 580 px · 75 mm · 8 = 348 000 mm: a 1.8 mm
    # step at 0.8 m, 7 cm at 5 m as measured by Khoshelham & Oude Elberink, Sensors 2012),
    # axial noise after Nguyen et al. 2012, a 9x9 correlation window (smooth noise, lost
    # detail), shadows of the projector, dark (IR-absorbing) hair, specular eyes, ragged
    # depth edges.
    "kinect": ScannerPreset(
        "kinect", ((0.0, 0.0),), pitch_mm=2.2, distance_mm=800.0, depth_noise_mm=1.5,
        noise_model="kinect", noise_smoothing_px=1.0, grazing_cos=(0.25, 0.45), holes=2.0,
        outlier_fraction=0.003, disparity_constant_mm=348_000.0, projector_baseline_mm=75.0,
        loss=RegionLoss(eyebrows=0.25, hairline=0.85, nostrils=0.8, under_jaw=0.4, eyes=0.5,
                        eyelashes=0.2, nose_tip=0.0)),
}


@dataclass(frozen=True)
class ScanOptions:
    """Seeded effects of :func:`simulate_scan` (defaults: mild, realistic).

    ``pose`` (random rigid pose, applied to the head before rasterising), ``crop``,
    ``dropouts`` (grazing angles), ``outliers``, ``holes`` (random blobs), ``region_losses``
    (the preset's :class:`RegionLoss`), ``shadows`` (structured-light projector shadows),
    ``quantization`` (depth / disparity steps) switch single effects; ``noise_scale``
    multiplies the depth noise. ``landmark_set`` is ``named`` (the template's named
    landmarks), ``mp68`` (``mp68_00`` .. ``mp68_67``) or ``all``; ``landmark_noise_mm``
    multiplies the per-landmark annotation sds of
    :data:`facespace.data.landmarks.ANNOTATION_NOISE` (1 = the table's values in mm, 0 = exact
    landmarks).
    """

    preset: str = "3dmd"
    seed: int = 0
    pose: bool = True
    max_rotation_deg: float = 15.0
    max_translation_mm: float = 40.0
    crop: bool = True
    noise_scale: float = 1.0
    dropouts: bool = True
    outliers: bool = True
    holes: bool = True
    occlusion: str | None = None
    landmark_noise_mm: float = 1.0
    detail_mm: float = 0.0              # RMS of the skin detail along normals (0 = none)
    region_losses: bool = True
    shadows: bool = True
    quantization: bool = True
    landmark_set: str = "named"

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if not (np.isfinite(self.detail_mm) and self.detail_mm >= 0):
            raise FacespaceError(f"detail_mm must be a finite number >= 0, got {self.detail_mm}")
        if not (np.isfinite(self.landmark_noise_mm) and self.landmark_noise_mm >= 0):
            raise FacespaceError("landmark_noise_mm must be a finite number >= 0, got "
                                 f"{self.landmark_noise_mm}")
        if self.preset not in PRESETS:
            raise FacespaceError(f"unknown scanner preset {self.preset!r} "
                                 f"(known: {', '.join(PRESETS)})")
        if self.occlusion is not None and self.occlusion not in OCCLUSIONS:
            raise FacespaceError(f"unknown occlusion {self.occlusion!r} "
                                 f"(known: {', '.join(OCCLUSIONS)})")
        if self.landmark_set not in LANDMARK_SETS:
            raise FacespaceError(f"unknown landmark set {self.landmark_set!r} "
                                 f"(known: {', '.join(LANDMARK_SETS)})")


@dataclass
class Scan:
    """A simulated scan and its ground truth (all in scan coordinates, mm)."""

    vertices: np.ndarray
    triangles: np.ndarray
    landmarks: dict[str, np.ndarray]
    ground_truth: np.ndarray                 # (n, 3) clean face, template topology
    pose: RigidTransform                     # model frame -> scan frame
    true_landmarks: dict[str, np.ndarray] = field(default_factory=dict)
    occluded_landmarks: tuple[str, ...] = ()
    info: dict = field(default_factory=dict)

    @property
    def mesh(self) -> Mesh:
        """The scan as a :class:`~facespace.io.meshes.Mesh` (mm, scan frame)."""
        return Mesh(self.vertices, self.triangles)


# -- skin detail ---------------------------------------------------------------------------------
def umbrella_smooth(values: np.ndarray, triangles: np.ndarray, iterations: int) -> np.ndarray:
    """Uniform umbrella smoothing of a per-vertex field: ``iterations`` times, each vertex gets
    the mean of its mesh neighbours.

    Parameters
    ----------
    values : ndarray, shape (n,) or (n, d)
        Per-vertex values.
    triangles : ndarray, shape (t, 3)
        Mesh connectivity (vertex indices < n).
    iterations : int
        Number of averaging steps (0 returns a copy).

    Returns
    -------
    ndarray, same shape as ``values``
    """
    x = np.asarray(values, float)
    return Smoother(triangles, len(x)).smooth(x, iterations)


def skin_detail_field(triangles: np.ndarray, n_vertices: int, rms_mm: float,
                      rng: np.random.Generator,
                      iterations: int = DETAIL_SMOOTHING_ITERATIONS) -> np.ndarray:
    """A random band-limited scalar field on a mesh: "skin detail" heights.

    N(0, 1) per vertex, smoothed by ``iterations`` of :func:`umbrella_smooth`, made zero-mean
    and scaled so that its RMS over the vertices is ``rms_mm``.

    Parameters
    ----------
    triangles : ndarray, shape (t, 3)
        Mesh connectivity (the template's).
    n_vertices : int
        Number of vertices ``n``.
    rms_mm : float
        RMS of the field, mm.
    rng : numpy.random.Generator
        Draws the ``n`` normal values.
    iterations : int
        Smoothing steps; the default gives features ~4-8 mm across on the template.

    Returns
    -------
    ndarray, shape (n,)
        Heights in mm.
    """
    h = umbrella_smooth(rng.standard_normal(n_vertices), triangles, iterations)
    h -= h.mean()
    rms = float(np.sqrt(np.mean(h * h)))
    return h * (rms_mm / rms) if rms > 0 else np.zeros(n_vertices)


def add_skin_detail(face: np.ndarray, triangles: np.ndarray, rms_mm: float,
                    rng: np.random.Generator,
                    iterations: int = DETAIL_SMOOTHING_ITERATIONS) -> np.ndarray:
    """The face with fine random detail: each vertex moved along its vertex normal by a
    :func:`skin_detail_field` height.

    Parameters
    ----------
    face : ndarray, shape (n, 3)
        Vertices, mm (template topology).
    triangles : ndarray, shape (t, 3)
        Template triangles.
    rms_mm : float
        RMS of the normal displacement, mm (0 returns a copy).
    rng : numpy.random.Generator
        Source of the random field.
    iterations : int
        Umbrella smoothing steps of the field.

    Returns
    -------
    ndarray, shape (n, 3)
        Displaced vertices, mm; ``(out - face) · normal`` has RMS ``rms_mm``.
    """
    face = np.asarray(face, float)
    if rms_mm <= 0:
        return face.copy()
    h = skin_detail_field(triangles, len(face), rms_mm, rng, iterations)
    return face + h[:, None] * vertex_normals(face, triangles)


# -- scene ---------------------------------------------------------------------------------------
def head_geometry(kit: FaceKit, face: np.ndarray, identity: np.ndarray | None,
                  expression: np.ndarray | None, blend_mm: float = 15.0) -> np.ndarray:
    """Full-head vertices (N, 3) whose template part is ``face``.

    The rest of the head comes from the kit's additive model with the same identity and
    expression weights; the difference between ``face`` and the additive face at the template's
    boundary vertices is carried into the rest of the head with a Gaussian fall-off
    (``blend_mm``), so there is no seam.
    """
    tpl = kit.template
    n = tpl.n_vertices
    head = kit.head(identity, expression)
    diff = np.asarray(face, float) - head[:n]
    bnd = tpl.boundary_vertices
    d, j = cKDTree(head[bnd]).query(head[n:])
    head[n:] += diff[bnd][j] * np.exp(-0.5 * (d / blend_mm) ** 2)[:, None]
    head[:n] = face
    return head


def _ellipsoid(center, radii, subdivisions=3):
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices) * radii + center, np.asarray(s.faces)


def _capsule(a, b, radius):
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    c = trimesh.creation.capsule(height=length, radius=radius, count=[10, 10])
    v = np.asarray(c.vertices)
    v[:, 2] -= v[:, 2].min() + radius   # axis from z = 0 to z = length, caps beyond
    z = np.array([0, 0, 1.0])
    axis = (b - a) / max(length, 1e-9)
    rot = Rotation.align_vectors([axis], [z])[0].as_matrix()
    return v @ rot.T + a, np.asarray(c.faces)


def _merge(parts):
    vs, ts, off = [], [], 0
    for v, t in parts:
        vs.append(v)
        ts.append(t + off)
        off += len(v)
    return np.vstack(vs), np.vstack(ts)


def occluder_geometry(kind: str, face: np.ndarray, template, rng) -> tuple[np.ndarray, np.ndarray]:
    """Occluding geometry (vertices, triangles) in the face's frame, Bosphorus-style."""
    lm = {k: face[template.landmark_index(k)] for k in template.landmarks}
    normals = vertex_normals(face, template.triangles)
    if kind in ("hand-mouth", "hand-eye"):
        if kind == "hand-mouth":
            c = 0.5 * (lm["left_mouth_corner"] + lm["right_mouth_corner"])
            c = c + np.array([rng.normal(0, 5), rng.normal(-5, 4), 28.0])
        else:
            side = "left" if rng.random() < 0.5 else "right"
            c = 0.5 * (lm[f"{side}_eye_outer"] + lm[f"{side}_eye_inner"])
            c = c + np.array([rng.normal(0, 4), rng.normal(0, 4), 30.0])
        palm = _ellipsoid(c, np.array([48.0, 42.0, 14.0]) * rng.uniform(0.9, 1.1, 3))
        fingers = []
        for k, dx in enumerate((-27.0, -9.0, 9.0, 27.0)):
            a = c + np.array([dx, 30.0, 4.0])
            b = a + np.array([dx * 0.15, 40.0 + 6 * (k in (1, 2)), 6.0])
            fingers.append(_capsule(a, b, 8.5))
        return _merge([palm, *fingers])
    if kind == "glasses":
        parts = []
        for side in ("left", "right"):
            c = 0.5 * (lm[f"{side}_eye_outer"] + lm[f"{side}_eye_inner"]) + [0.0, 0.0, 14.0]
            ring = []
            for a0 in np.linspace(0, 2 * np.pi, 16, endpoint=False):
                a1 = a0 + 2 * np.pi / 16
                p0 = c + [25 * np.cos(a0), 17 * np.sin(a0), 0]
                p1 = c + [25 * np.cos(a1), 17 * np.sin(a1), 0]
                ring.append(_capsule(p0, p1, 2.0))
            parts += ring
            ear = lm[f"{side}_eye_outer"] + [np.sign(lm[f"{side}_eye_outer"][0]) * 25, 0, -60]
            parts.append(_capsule(c + [np.sign(c[0]) * 25, 0, 0], ear, 1.8))
        cl = 0.5 * (lm["left_eye_inner"] + lm["right_eye_inner"]) + [0, 3.0, 16.0]
        parts.append(_capsule(cl - [8, 0, 0], cl + [8, 0, 0], 1.8))
        return _merge(parts)
    if kind == "hair":
        brow = np.mean([lm[k] for k in ("left_brow_inner", "right_brow_inner")], axis=0)
        verts = face + normals * rng.uniform(5.0, 9.0)
        sel = (face[:, 1] > brow[1] + rng.uniform(8, 16)) & (np.abs(face[:, 0]) < 70)
        # strands: stripes of random widths across x
        edges = np.cumsum(rng.uniform(4, 12, 40)) - 70
        stripe = np.searchsorted(edges, face[:, 0]) % 2 == 0
        keep = sel & stripe
        t = template.triangles
        tk = t[keep[t].all(1)]
        return verts, tk
    raise FacespaceError(f"unknown occlusion {kind!r}")


# -- region losses ---------------------------------------------------------------------------------
def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (k,) of points (k, 3) to a polyline (m, 3)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(2)
                / np.maximum((ab * ab).sum(1), 1e-12)[None], 0, 1)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - closest, axis=2).min(1)


def region_memberships(kit: FaceKit, head: np.ndarray) -> dict[str, np.ndarray]:
    """Soft memberships (0-1) of every head vertex in the regions of :class:`RegionLoss`.

    Parameters
    ----------
    kit : FaceKit
    head : ndarray, shape (N, 3)
        Full-head vertices in the model frame (x = subject's left, y = up, z = anterior), mm;
        the first ``n`` are the face in template topology.

    Returns
    -------
    dict str -> ndarray, shape (N,)
        ``eyebrows`` (within ~6 mm of the Multi-PIE brow polylines 17-21, 22-26),
        ``hairline`` (rising over 10 mm from 50 mm above the brows: trichion lies ~55-65 mm
        above glabella in adults), ``nostrils`` (within ~8 mm of the nostril centres, on
        downward-facing skin or inside), ``under_jaw`` (downward-facing skin below the mouth),
        ``eyes`` (the eyeballs), ``eyelashes`` (within ~3 mm of the eye openings), ``nose_tip``
        (within ~5 mm of pronasale).
    """
    tpl = kit.template
    n = tpl.n_vertices
    head = np.asarray(head, float)
    face = head[:n]
    mp = face[tpl.multipie68]
    nrm = vertex_normals(head, kit.head_triangles)
    d_brow = np.minimum(_polyline_distance(head, mp[17:22]), _polyline_distance(head, mp[22:27]))
    brows = np.exp(-0.5 * (d_brow / 4.0) ** 2)
    brow_y = mp[17:27, 1].max()
    hair = np.clip((head[:, 1] - (brow_y + 50.0)) / 10.0, 0, 1) * (head[:, 2] > face[:, 2].min())
    holes = [0.5 * (mp[31] + mp[33]), 0.5 * (mp[35] + mp[33])]
    d_nos = np.min([np.linalg.norm(head - c, axis=1) for c in holes], axis=0)
    down = np.clip((-nrm[:, 1] - 0.1) / 0.4, 0, 1)
    nostrils = np.exp(-0.5 * (d_nos / 6.0) ** 2) * np.maximum(down, head[:, 2] < mp[33, 2] - 4)
    jaw = down * np.clip((mp[57, 1] - head[:, 1]) / 10.0, 0, 1) \
        * np.clip((-nrm[:, 1] - 0.3) / 0.3, 0, 1)
    names = kit.head_region_names
    eyes = np.isin(kit.head_vertex_region, [names.index("Eyeball left"),
                                           names.index("Eyeball right")]).astype(float)
    loops = np.concatenate([tpl.boundary_loops["left_eye"], tpl.boundary_loops["right_eye"]])
    d_lash, _ = cKDTree(face[loops]).query(head)
    lashes = np.exp(-0.5 * (d_lash / 2.0) ** 2) * (1 - eyes)
    tip = np.exp(-0.5 * (np.linalg.norm(head - face[tpl.landmarks["nose_tip"]], axis=1)
                         / 4.0) ** 2)
    return {"eyebrows": brows, "hairline": hair.astype(float), "nostrils": nostrils,
            "under_jaw": jaw, "eyes": eyes, "eyelashes": lashes, "nose_tip": tip}


def region_loss_probability(kit: FaceKit, head: np.ndarray, loss: RegionLoss
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex loss probabilities of a preset on the head.

    Returns
    -------
    static : ndarray, shape (N,)
        ``1 - prod(1 - p_region · membership)`` over the regions except ``under_jaw``.
    jaw : ndarray, shape (N,)
        ``p_under_jaw · membership``, to be scaled by the incidence angle.
    """
    m = region_memberships(kit, head)
    keep = np.ones(len(head))
    for k, v in m.items():
        if k != "under_jaw":
            keep *= 1.0 - getattr(loss, k) * v
    return 1.0 - keep, loss.under_jaw * m["under_jaw"]


def _uniform_field(triangles: np.ndarray, n: int, rng: np.random.Generator,
                   iterations: int) -> np.ndarray:
    """A smooth random field on a mesh with (approximately) uniform(0, 1) marginals."""
    g = umbrella_smooth(rng.standard_normal(n), triangles, iterations)
    return ndtr(g / max(float(g.std()), 1e-12))


def _uniform_image(shape: tuple[int, int], rng: np.random.Generator, sigma_px: float
                   ) -> np.ndarray:
    """A smooth random image with (approximately) uniform(0, 1) marginals."""
    g = gaussian_filter(rng.standard_normal(shape), sigma_px)
    return ndtr(g / max(float(g.std()), 1e-12))


def _barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (k, 3) of points p (k, 3) in triangles (a, b, c)."""
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.where(np.abs(d00 * d11 - d01 * d01) > 1e-18, d00 * d11 - d01 * d01, 1.0)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    return np.clip(np.stack([1 - w1 - w2, w1, w2], 1), 0, 1)


# -- scanning ------------------------------------------------------------------------------------
def _grid_triangles(valid: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Two triangles per 2×2 pixel block of valid pixels (counter-clockwise seen from the
    camera, i.e. from outside the surface)."""
    a = index[:-1, :-1]
    b = index[:-1, 1:]
    c = index[1:, :-1]
    d = index[1:, 1:]
    va, vb, vc, vd = valid[:-1, :-1], valid[:-1, 1:], valid[1:, :-1], valid[1:, 1:]
    t1 = np.stack([a, b, d], -1)[va & vb & vd]
    t2 = np.stack([a, d, c], -1)[va & vd & vc]
    return np.vstack([t1, t2])


def _random_pose(rng: np.random.Generator, opt: ScanOptions, center: np.ndarray
                 ) -> RigidTransform:
    """A random rigid pose: rotation about ``center`` by at most ``max_rotation_deg``, then a
    translation of at most ``max_translation_mm`` per axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.radians(rng.uniform(0, opt.max_rotation_deg))
    rot = Rotation.from_rotvec(axis * ang).as_matrix()
    tr = rng.uniform(-1, 1, 3) * opt.max_translation_mm
    return RigidTransform(rot, tr - rot @ center + center, 1.0)


def _shadowed(cam: Camera, baseline_mm: float, scene_v: np.ndarray, scene_t: np.ndarray,
              world: np.ndarray) -> np.ndarray:
    """Which world points (k, 3) a projector ``baseline_mm`` beside the camera cannot see."""
    proj = Camera(cam.rotation, cam.position + baseline_mm * cam.rotation[0], cam.distance,
                  cam.pitch, cam.width, cam.height)
    rows, cols, tri = rasterize(proj, scene_v, scene_t)
    depth, rays, _ = ray_hits(proj, scene_v, scene_t, rows, cols, tri)
    zbuf = np.full((proj.height, proj.width), np.inf)
    ok = np.isfinite(depth)
    zbuf[rows[ok], cols[ok]] = depth[ok] * rays[ok, 2]
    pc = proj.to_camera(world)
    uv = np.rint(proj.project(pc)).astype(np.int64)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < proj.width) & (uv[:, 1] >= 0) \
        & (uv[:, 1] < proj.height)
    z_seen = np.full(len(world), -np.inf)
    z_seen[inside] = zbuf[uv[inside, 1], uv[inside, 0]]
    return ~inside | (pc[:, 2] > z_seen + 2.0 + 2.0 * cam.pitch)


def annotate_landmarks(face: np.ndarray, template, names: tuple[str, ...], scale: float,
                       rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Annotated landmarks: true positions moved in the tangent plane (anisotropic sds of
    :data:`facespace.data.landmarks.ANNOTATION_NOISE`), projected back onto the true surface,
    then moved by the small normal sd (mm)."""
    idx = template.landmark_indices(names)
    true = face[idx]
    frames, sds = annotation_frames(face, template, names)
    z = rng.standard_normal((len(names), 3)) * sds * scale
    moved = true + z[:, 0, None] * frames[:, 0] + z[:, 1, None] * frames[:, 1]
    if scale > 0:
        _, moved, _ = MeshProximity(face, template.triangles).query(moved)
    moved = moved + z[:, 2, None] * frames[:, 2]
    return {k: moved[i] for i, k in enumerate(names)}


def simulate_scan(face: np.ndarray, identity: np.ndarray | None = None,
                  expression: np.ndarray | None = None, options: ScanOptions | None = None,
                  kit: FaceKit | None = None, head_motion: RigidTransform | None = None,
                  template: Template | None = None, **overrides) -> Scan:
    """Scan a face with a virtual range scanner.

    Parameters
    ----------
    face : ndarray, shape (n, 3)
        The face in template topology, mm (e.g. a database shape).
    identity, expression : ndarray, optional
        Kit identity weights (100,) and blendshape weights (53,) that generated ``face``; used to
        build the rest of the head (teeth, tongue, eyes, neck). Database ground truth has both.
    options : ScanOptions
        Preset and effects; ``overrides`` replace single fields.
    head_motion : RigidTransform, optional
        A rigid motion of the head in front of the (fixed) cameras, applied before scanning,
        so that what the views see changes with it (4D sequences). It is part of the returned
        ``pose``.
    template : Template, optional
        The topology of ``face`` (default: the kit's). A face in another topology (a database
        of one's own) is scanned alone: there is no head, teeth or eyes around it and no
        anatomical region losses (they need the kit's anatomy); ``info["scene"]`` says
        ``"face"`` instead of ``"head"``. The crop is centred on its ``nose_tip`` landmark
        (else its most forward vertex).

    Returns
    -------
    Scan
        The scan and its ground truth, all in scan coordinates (mm). The random pose (with
        ``pose=True``) and ``head_motion`` are applied to the head before rasterising; the
        fixed cameras look at the un-moved face centre, so what is visible depends on them.
        ``pose`` maps the model frame to the scan frame (``pose ∘ head_motion``);
        ``ground_truth = pose.apply(face)``. ``landmarks`` (the ``landmark_set``) carry
        annotation noise along the surface and omit landmarks the scan does not see (listed
        in ``occluded_landmarks``). With ``detail_mm > 0`` the face first gets skin detail
        (:func:`add_skin_detail`, drawn from ``default_rng([seed, _DETAIL_STREAM])``); the
        detailed face is what is scanned and the returned ``ground_truth``.
        ``info["detail_mm"]`` records the RMS.
    """
    opt = replace(options or ScanOptions(), **overrides)
    opt.validate()
    kit = kit or load_kit()
    tpl = template if template is not None else kit.template
    on_head = tpl.same_topology(kit.template)
    preset = PRESETS[opt.preset]
    rng = np.random.default_rng(opt.seed)
    face = np.asarray(face, float)
    if face.shape != (tpl.n_vertices, 3) or not np.isfinite(face).all():
        raise FacespaceError(f"face must be finite with shape ({tpl.n_vertices}, 3)")
    if opt.detail_mm > 0:
        detail_rng = np.random.default_rng([opt.seed, _DETAIL_STREAM])
        face = add_skin_detail(face, tpl.triangles, opt.detail_mm, detail_rng)
    if on_head:
        head_model = head_geometry(kit, face, identity, expression)
        head_triangles, head_region = kit.head_triangles, kit.head_triangle_region
    else:                    # the face alone: region 0 (face) everywhere
        head_model, head_triangles = face, tpl.triangles
        head_region = np.zeros(len(tpl.triangles), np.int8)
    moved = head_motion or RigidTransform()
    center = face.mean(0)                # the fixed cameras look at the un-moved face centre
    pose = _random_pose(rng, opt, center) if opt.pose else RigidTransform()
    total = pose.compose(moved)                          # model -> scan
    head, face_model = total.apply(head_model), face
    face = head[:tpl.n_vertices]
    n_head = len(head)
    parts = [(head, head_triangles)]
    if opt.occlusion:
        occ_v, occ_t = occluder_geometry(opt.occlusion, face_model, tpl, rng)
        parts.append((total.apply(occ_v), occ_t))
    scene_v, scene_t = _merge(parts)
    n_head_tris = len(head_triangles)
    # visible head regions: face, head and neck, mouth socket, gums/tongue, teeth, eyeballs
    tri_region = np.concatenate([head_region,
                                 np.full(len(scene_t) - n_head_tris, -1, np.int8)])
    # region losses: per-vertex probabilities (model-frame anatomy) and one smooth field on
    # the surface shared by all views (the cause is the surface, not the view)
    region_losses = opt.region_losses and on_head
    if region_losses:
        p_static, p_jaw = region_loss_probability(kit, head_model, preset.loss)
        u_loss = _uniform_field(head_triangles, n_head, rng, LOSS_SMOOTHING_ITERATIONS)
    per_view = []
    best_cos = np.full(len(scene_t), -np.inf)
    owner_view = -np.ones(len(scene_t), np.int64)
    cen = scene_v[scene_t].mean(1)
    nrm = np.cross(scene_v[scene_t[:, 1]] - scene_v[scene_t[:, 0]],
                   scene_v[scene_t[:, 2]] - scene_v[scene_t[:, 0]])
    for vi, (az, el) in enumerate(preset.views):
        rot, pos = look_at(center, az, el, preset.distance_mm)
        cam = Camera(rot, pos, preset.distance_mm, preset.pitch_mm,
                     int(300 / preset.pitch_mm), int(340 / preset.pitch_mm))
        rows, cols, tri = rasterize(cam, scene_v, scene_t)
        depth, rays, cos = ray_hits(cam, scene_v, scene_t, rows, cols, tri)
        keep = (cos > 0) & np.isfinite(depth)
        rows, cols, tri, depth, rays, cos = (a[keep] for a in (rows, cols, tri, depth, rays, cos))
        # how frontally this view sees each triangle (centroid direction)
        view_dir = cen - pos
        tri_cos = -(nrm * view_dir).sum(1) / np.maximum(
            np.linalg.norm(nrm, axis=1) * np.linalg.norm(view_dir, axis=1), 1e-300)
        owner = tri_cos > best_cos
        best_cos[owner] = tri_cos[owner]
        owner_view[owner] = vi
        per_view.append((vi, cam, rows, cols, tri, depth, rays, cos))
    # crop of the outer boundary: an ellipse in the face's frontal plane (model frame), random
    # radii, so it stays centred on the posed face
    nose = face_model[tpl.landmarks["nose_tip"]] if "nose_tip" in tpl.landmarks \
        else face_model[np.argmax(face_model[:, 2])]
    rx, ry = (rng.uniform(72, 92), rng.uniform(95, 125)) if opt.crop else (1e9, 1e9)
    cy = nose[1] + rng.uniform(0, 15) if opt.crop else 0.0
    to_model = total.inverse()
    all_v, all_t, off = [], [], 0
    lost = {"region": 0, "shadow": 0, "grazing": 0}
    for vi, cam, rows, cols, tri, depth, rays, cos in per_view:
        k = len(rows)
        true_world = cam.to_world(rays * depth[:, None])
        keep = owner_view[tri] == vi                 # the most frontal view owns a triangle
        keep &= (tri >= n_head_tris) | (tri_region[tri] != 3)  # eye sockets are hidden anyway
        if opt.dropouts:
            lo, hi = preset.grazing_cos
            p_keep = np.clip((cos - lo) / (hi - lo), 0, 1)
            u = _uniform_image((cam.height, cam.width), rng, 1.5)[rows, cols]
            drop = ~(u < p_keep)
            lost["grazing"] += int((drop & keep).sum())
            keep &= ~drop
        if region_losses:
            head_hit = tri < n_head_tris
            t = scene_t[tri[head_hit]]
            w = _barycentric(true_world[head_hit], scene_v[t[:, 0]], scene_v[t[:, 1]],
                             scene_v[t[:, 2]])
            p = (w * p_static[t]).sum(1)
            pj = (w * p_jaw[t]).sum(1) * np.clip(1.5 * (1 - cos[head_hit]), 0, 1)
            p = 1 - (1 - p) * (1 - pj)
            drop = np.zeros(k, bool)
            drop[head_hit] = (w * u_loss[t]).sum(1) < p
            lost["region"] += int((drop & keep).sum())
            keep &= ~drop
        if opt.shadows and preset.projector_baseline_mm > 0:
            drop = _shadowed(cam, preset.projector_baseline_mm, scene_v, scene_t, true_world)
            lost["shadow"] += int((drop & keep).sum())
            keep &= ~drop
        noise = np.zeros((cam.height, cam.width))
        if opt.noise_scale > 0:
            noise = rng.normal(0, 1, noise.shape)
            if preset.noise_smoothing_px > 0:
                noise = gaussian_filter(noise, preset.noise_smoothing_px)
                noise /= max(noise.std(), 1e-12)
        z_cam = depth * rays[:, 2]
        d = depth + noise[rows, cols] * preset.noise_sd(z_cam) * opt.noise_scale
        if opt.quantization and preset.quantization_mm > 0:
            d = np.round(d / preset.quantization_mm) * preset.quantization_mm
        if opt.quantization and preset.disparity_constant_mm > 0:
            c = preset.disparity_constant_mm
            zq = c / np.maximum(np.round(c / (d * rays[:, 2])), 1.0)
            d = zq / rays[:, 2]
        if opt.outliers and preset.outlier_fraction > 0:
            o = rng.random(k) < preset.outlier_fraction
            d[o] += rng.choice([-1, 1], o.sum()) * rng.uniform(3, 30, o.sum())
        if opt.holes and preset.holes > 0:
            hole = np.zeros((cam.height, cam.width), bool)
            yy, xx = np.mgrid[:cam.height, :cam.width]
            for _ in range(rng.poisson(preset.holes)):
                i = rng.integers(len(rows))
                r = rng.uniform(2, 6)
                hole |= (yy - rows[i]) ** 2 + (xx - cols[i]) ** 2 < r * r
            keep &= ~hole[rows, cols]
        world = cam.to_world(rays * d[:, None])
        rel = to_model.apply(true_world) - [0.0, cy, 0.0]
        keep &= (rel[:, 0] / rx) ** 2 + (rel[:, 1] / ry) ** 2 <= 1.0
        valid = np.zeros((cam.height, cam.width), bool)
        valid[rows[keep], cols[keep]] = True
        index = -np.ones((cam.height, cam.width), np.int64)
        index[rows[keep], cols[keep]] = np.arange(keep.sum())
        pts = world[keep]
        t = _grid_triangles(valid, index)
        if len(t):
            e = np.stack([pts[t[:, 1]] - pts[t[:, 0]], pts[t[:, 2]] - pts[t[:, 1]],
                          pts[t[:, 0]] - pts[t[:, 2]]], 1)
            longest = np.linalg.norm(e, axis=2).max(1)
            t = t[longest < preset.max_edge_factor * preset.pitch_mm]
        # the grid runs along +x (cols) and +y (rows) in the camera; flip to face the camera
        t = t[:, [0, 2, 1]]
        all_v.append(pts)
        all_t.append(t + off)
        off += len(pts)
    verts = np.vstack(all_v)
    tris = np.vstack(all_t) if all_t else np.zeros((0, 3), np.int64)
    used = np.zeros(len(verts), bool)
    used[tris.ravel()] = True
    remap = -np.ones(len(verts), np.int64)
    remap[used] = np.arange(used.sum())
    verts, tris = verts[used], remap[tris]
    # landmarks: visible if the scan has a point near the true landmark
    names = landmark_set_names(tpl, opt.landmark_set)
    true_lm = {k: face[tpl.landmark_index(k)] for k in names}
    noisy = annotate_landmarks(face, tpl, names, opt.landmark_noise_mm, rng)
    vt = cKDTree(verts) if len(verts) else None
    reach = 2.5 + 2 * float(preset.noise_sd(np.array(preset.distance_mm))) * opt.noise_scale
    occluded, landmarks = [], {}
    for k, p in true_lm.items():
        d, _ = vt.query(p) if vt is not None else (np.inf, 0)
        if d > reach:
            occluded.append(k)
        else:
            landmarks[k] = noisy[k]
    return Scan(vertices=verts, triangles=tris, landmarks=landmarks,
                ground_truth=face.copy(), pose=total, true_landmarks=true_lm,
                occluded_landmarks=tuple(occluded),
                info={"preset": opt.preset, "seed": opt.seed, "occlusion": opt.occlusion,
                      "views": len(preset.views), "vertices": int(len(verts)),
                      "triangles": int(len(tris)), "head_vertices": int(n_head),
                      "detail_mm": float(opt.detail_mm), "landmark_set": opt.landmark_set,
                      "scene": "head" if on_head else "face",
                      "lost_points": lost})
