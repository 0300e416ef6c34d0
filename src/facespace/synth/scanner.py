"""Range-scanner simulator with ground truth (stand-in for 3dMD, DI3D and Kinect scans).

A face (template topology, from a database) is put on the kit's full head (eyes, teeth and
tongue show when the mouth opens), optional occluders are added (Bosphorus-style: hand over
the mouth, hand over an eye, glasses, hair over the forehead), the scene is rasterised from 1-3
virtual cameras, and every covered pixel becomes a point on its ray (exact ray/surface hit plus
depth noise along the ray). Each view is triangulated on its pixel grid; where views overlap
each surface triangle is kept from the view that sees it most frontally, so the merged scan has
no double layers. Effects, each seeded: depth noise, dropouts at grazing angles, holes,
outliers, inconsistent cropping of the outer boundary, and a random rigid pose. Optional fine
"skin detail" (``detail_mm``, :func:`add_skin_detail`) is added to the face before scanning; it
is part of the true surface, so the ground truth carries it too.

Ground truth: the clean face in template topology in scan coordinates, the pose (model -> scan)
and the true landmark positions; the written landmarks carry ~1-2 mm noise and omit occluded
ones.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..data.kit import FaceKit, load_kit
from ..errors import FacespaceError
from ..geometry.mesh import edges, vertex_normals
from ..geometry.rigid import RigidTransform
from ..io.meshes import Mesh
from .raster import Camera, look_at, rasterize, ray_hits

OCCLUSIONS = ("hand-mouth", "hand-eye", "glasses", "hair")

#: Umbrella smoothing iterations of the skin-detail field: on the template (edges ~2.7 mm) the
#: field's correlation falls to 1/2 at ~2 mm and to 0.1 at ~8 mm (features ~4-8 mm across).
DETAIL_SMOOTHING_ITERATIONS = 4
#: Second entropy word of the skin-detail generator, ``default_rng([seed, _DETAIL_STREAM])``:
#: a stream apart from the scan's own ``default_rng(seed)``.
_DETAIL_STREAM = 0x5D37A11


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
        Camera distance (perspective).
    depth_noise_mm : float
        Standard deviation of the noise along each ray.
    noise_smoothing_px : float
        Spatial correlation of the noise (stereo matching smooths it).
    grazing_cos : tuple (lo, hi)
        Points whose cosine of incidence is below ``lo`` are dropped, between ``lo`` and ``hi``
        with linearly falling probability.
    holes : int
        Mean number of random holes (missing blobs of 2-6 px radius) per view.
    outlier_fraction : float
        Points moved 3-30 mm along their ray.
    quantization_mm : float
        Depth quantisation step (0 = none).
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


PRESETS: dict[str, ScannerPreset] = {
    "3dmd": ScannerPreset("3dmd", ((-38.0, 5.0), (38.0, 5.0)), pitch_mm=1.12,
                          depth_noise_mm=0.15, grazing_cos=(0.12, 0.3), holes=0.0,
                          outlier_fraction=0.0005),
    "di3d": ScannerPreset("di3d", ((-25.0, 0.0), (25.0, 0.0)), pitch_mm=1.05,
                          depth_noise_mm=0.25, noise_smoothing_px=2.0, grazing_cos=(0.2, 0.4),
                          holes=4.0, outlier_fraction=0.001),
    "kinect": ScannerPreset("kinect", ((0.0, 0.0),), pitch_mm=2.2, distance_mm=800.0,
                            depth_noise_mm=1.5, noise_smoothing_px=1.0, grazing_cos=(0.25, 0.45),
                            holes=2.0, outlier_fraction=0.003, quantization_mm=1.0),
}


@dataclass(frozen=True)
class ScanOptions:
    """Seeded effects of :func:`simulate_scan` (defaults: mild, realistic)."""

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

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if not (np.isfinite(self.detail_mm) and self.detail_mm >= 0):
            raise FacespaceError(f"detail_mm must be a finite number >= 0, got {self.detail_mm}")
        if self.preset not in PRESETS:
            raise FacespaceError(f"unknown scanner preset {self.preset!r} "
                                 f"(known: {', '.join(PRESETS)})")
        if self.occlusion is not None and self.occlusion not in OCCLUSIONS:
            raise FacespaceError(f"unknown occlusion {self.occlusion!r} "
                                 f"(known: {', '.join(OCCLUSIONS)})")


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
    x = np.array(values, float)
    n = len(x)
    e = edges(triangles)
    i, j = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
    adj = sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    deg = np.asarray(adj.sum(1)).ravel()
    avg = sp.diags(np.divide(1.0, deg, out=np.zeros(n), where=deg > 0)) @ adj
    keep = deg == 0                      # isolated vertices keep their value
    for _ in range(iterations):
        y = avg @ x
        y[keep] = x[keep]
        x = y
    return x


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
    import trimesh
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices) * radii + center, np.asarray(s.faces)


def _capsule(a, b, radius):
    import trimesh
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


def simulate_scan(face: np.ndarray, identity: np.ndarray | None = None,
                  expression: np.ndarray | None = None, options: ScanOptions | None = None,
                  kit: FaceKit | None = None, head_motion: RigidTransform | None = None,
                  **overrides) -> Scan:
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

    Returns
    -------
    Scan
        The scan and its ground truth. With ``detail_mm > 0`` the face first gets skin detail
        (:func:`add_skin_detail`, drawn from ``default_rng([seed, _DETAIL_STREAM])`` so the
        scan's own random stream is unchanged); the detailed face is what is scanned, what the
        rest of the head is attached to, and the returned ``ground_truth`` (and true
        landmarks). ``info["detail_mm"]`` records the RMS.
    """
    opt = replace(options or ScanOptions(), **overrides)
    opt.validate()
    kit = kit or load_kit()
    tpl = kit.template
    preset = PRESETS[opt.preset]
    rng = np.random.default_rng(opt.seed)
    face = np.asarray(face, float)
    if face.shape != (tpl.n_vertices, 3) or not np.isfinite(face).all():
        raise FacespaceError(f"face must be finite with shape ({tpl.n_vertices}, 3)")
    if opt.detail_mm > 0:
        detail_rng = np.random.default_rng([opt.seed, _DETAIL_STREAM])
        face = add_skin_detail(face, tpl.triangles, opt.detail_mm, detail_rng)
    head = head_geometry(kit, face, identity, expression)
    if head_motion is not None:
        head, face = head_motion.apply(head), head_motion.apply(face)
    n_head = len(head)
    parts = [(head, kit.head_triangles)]
    if opt.occlusion:
        parts.append(occluder_geometry(opt.occlusion, face, tpl, rng))
    scene_v, scene_t = _merge(parts)
    n_head_tris = len(kit.head_triangles)
    # visible head regions: face, head and neck, mouth socket, gums/tongue, teeth, eyeballs
    tri_region = np.concatenate([kit.head_triangle_region,
                                 np.full(len(scene_t) - n_head_tris, -1, np.int8)])
    center = face.mean(0)
    per_view = []
    best_cos = np.full(len(scene_t), -np.inf)
    owner_view = -np.ones(len(scene_t), np.int64)
    for vi, (az, el) in enumerate(preset.views):
        rot, pos = look_at(center, az, el, preset.distance_mm)
        cam = Camera(rot, pos, preset.distance_mm, preset.pitch_mm,
                     int(300 / preset.pitch_mm), int(340 / preset.pitch_mm))
        rows, cols, tri = rasterize(cam, scene_v, scene_t)
        depth, rays, cos = ray_hits(cam, scene_v, scene_t, rows, cols, tri)
        keep = (cos > 0) & np.isfinite(depth)
        rows, cols, tri, depth, rays, cos = (a[keep] for a in (rows, cols, tri, depth, rays, cos))
        # how frontally this view sees each triangle (centroid direction)
        cen = scene_v[scene_t].mean(1)
        nrm = np.cross(scene_v[scene_t[:, 1]] - scene_v[scene_t[:, 0]],
                       scene_v[scene_t[:, 2]] - scene_v[scene_t[:, 0]])
        view_dir = cen - pos
        tri_cos = -(nrm * view_dir).sum(1) / np.maximum(
            np.linalg.norm(nrm, axis=1) * np.linalg.norm(view_dir, axis=1), 1e-300)
        owner = tri_cos > best_cos
        best_cos[owner] = tri_cos[owner]
        owner_view[owner] = vi
        per_view.append((vi, cam, rows, cols, tri, depth, rays, cos))
    # crop of the outer boundary: an ellipse in the face's frontal plane, random radii
    nose = face[tpl.landmarks["nose_tip"]]
    rx, ry = (rng.uniform(72, 92), rng.uniform(95, 125)) if opt.crop else (1e9, 1e9)
    cy = nose[1] + rng.uniform(0, 15) if opt.crop else 0.0
    all_v, all_t, off = [], [], 0
    for vi, cam, rows, cols, tri, depth, rays, cos in per_view:
        k = len(rows)
        keep = owner_view[tri] == vi                 # the most frontal view owns a triangle
        keep &= (tri >= n_head_tris) | (tri_region[tri] != 3)  # eye sockets are hidden anyway
        if opt.dropouts:
            lo, hi = preset.grazing_cos
            p_keep = np.clip((cos - lo) / (hi - lo), 0, 1)
            keep &= rng.random(k) < p_keep
        noise = np.zeros((cam.height, cam.width))
        sigma = preset.depth_noise_mm * opt.noise_scale
        if sigma > 0:
            noise = rng.normal(0, 1, noise.shape)
            if preset.noise_smoothing_px > 0:
                noise = gaussian_filter(noise, preset.noise_smoothing_px)
                noise /= max(noise.std(), 1e-12)
            noise *= sigma
        d = depth + noise[rows, cols]
        if preset.quantization_mm > 0:
            d = np.round(d / preset.quantization_mm) * preset.quantization_mm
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
        rel = world - [0.0, cy, 0.0]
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
    # landmarks: visible if a view's ray hits the surface near the landmark
    true_lm = {k: face[tpl.landmark_index(k)] for k in tpl.landmarks}
    occluded = []
    vt = cKDTree(verts) if len(verts) else None
    landmarks = {}
    reach = 2.5 + 2 * preset.depth_noise_mm * opt.noise_scale
    for k, p in true_lm.items():
        d, _ = vt.query(p) if vt is not None else (np.inf, 0)
        if d > reach:
            occluded.append(k)
            continue
        landmarks[k] = p + rng.normal(0, opt.landmark_noise_mm, 3)
    # random rigid pose, model -> scan
    if opt.pose:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = np.radians(rng.uniform(0, opt.max_rotation_deg))
        rot = Rotation.from_rotvec(axis * ang).as_matrix()
        tr = rng.uniform(-1, 1, 3) * opt.max_translation_mm
        pose = RigidTransform(rot, tr - rot @ center + center, 1.0)
    else:
        pose = RigidTransform()
    if head_motion is not None:
        pose_out = pose.compose(head_motion)
    else:
        pose_out = pose
    return Scan(vertices=pose.apply(verts), triangles=tris,
                landmarks={k: pose.apply(v) for k, v in landmarks.items()},
                ground_truth=pose.apply(face), pose=pose_out,
                true_landmarks={k: pose.apply(v) for k, v in true_lm.items()},
                occluded_landmarks=tuple(occluded),
                info={"preset": opt.preset, "seed": opt.seed, "occlusion": opt.occlusion,
                      "views": len(preset.views), "vertices": int(len(verts)),
                      "triangles": int(len(tris)), "head_vertices": int(n_head),
                      "detail_mm": float(opt.detail_mm)})
