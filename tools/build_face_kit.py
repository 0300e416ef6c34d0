#!/usr/bin/env python
"""Build the package's embedded default face kit from ``../shared/data/ict-face-kit``.

Reproducible: run ``python tools/build_face_kit.py [--source DIR]`` from the repository root. It
writes ``src/facespace/data/kit/face_kit.npz`` and copies the ICT-FaceKit MIT licence and credits
next to it. Everything the package needs at run time comes from that file; nothing reads
``../shared`` afterwards.

What goes in (all lengths in millimetres, axes +x = subject's left, +y up, +z out of the face):

* the **template**: the narrow face area (first 6706 vertices of the kit) with its 13 120
  triangles, per-vertex UVs, boundary loops found from the topology (outer boundary, mouth,
  left eye, right eye; each ordered along the oriented boundary edges), the 68 Multi-PIE landmark
  vertices, a named landmark vocabulary and semantic regions (a documented Voronoi partition);
* the 100 identity modes (float32, one unit = one standard deviation) and the 53 expression
  blendshapes (float32, weight 1 = full target) restricted to the template;
* the **full head** for the scanner simulator: vertices of the kit's regions 0-8 (face, head and
  neck, mouth socket, eye sockets, gums and tongue, teeth, eyeballs), their triangles, and the
  identity and expression modes of the vertices beyond the template as float16 (the template
  part is the float32 data above). Helper meshes a scanner cannot see (lacrimal fluid, eye
  blend, eye occlusion, eyelashes) are left out.
"""
from __future__ import annotations

import argparse
import hashlib
import shutil
from pathlib import Path

import sys

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))
from facespace.data.template import Template  # noqa: E402
from facespace.geometry.mesh import boundary_loops  # noqa: E402

N_TEMPLATE = 6706
N_TEMPLATE_TRIANGLES = 13120
# Regions 0..8 of the kit (face .. eyeball right) are contiguous at the start of the vertex list.
N_HEAD_REGIONS = 9

# Named landmarks (subject's left/right) -> Multi-PIE 68 index. The first eight are the rigid set
# of the thesis (section 4.3.2) and the author's tools: eye corners, nose tip, alae, subnasale.
NAMED_LANDMARKS = {
    "right_eye_outer": 36,
    "right_eye_inner": 39,
    "left_eye_inner": 42,
    "left_eye_outer": 45,
    "nose_tip": 30,
    "right_alar": 31,
    "left_alar": 35,
    "subnasale": 33,
    "right_mouth_corner": 48,
    "left_mouth_corner": 54,
    "upper_lip_center": 51,
    "lower_lip_center": 57,
    "chin": 8,
    "nasion": 27,
    "right_brow_outer": 17,
    "right_brow_inner": 21,
    "left_brow_inner": 22,
    "left_brow_outer": 26,
}
RIGID_SET = [
    "right_eye_outer", "right_eye_inner", "left_eye_inner", "left_eye_outer",
    "nose_tip", "right_alar", "left_alar", "subnasale",
]


def classify_loops(loops, verts, lm68):
    """Name the loops: the longest is the outer boundary; the others go to the nearest of
    mouth (inner lip 60-67), left eye (42-47) and right eye (36-41)."""
    loops = sorted(loops, key=len, reverse=True)
    named = {"outer": loops[0]}
    centres = {
        "mouth": verts[lm68[60:68]].mean(0),
        "left_eye": verts[lm68[42:48]].mean(0),
        "right_eye": verts[lm68[36:42]].mean(0),
    }
    for loop in loops[1:]:
        c = verts[loop].mean(0)
        name = min(centres, key=lambda k: np.linalg.norm(centres[k] - c))
        if name in named:
            raise RuntimeError(f"two boundary loops are nearest to {name}")
        named[name] = loop
    missing = {"outer", "mouth", "left_eye", "right_eye"} - set(named)
    if missing:
        raise RuntimeError(f"boundary loops not found: {sorted(missing)}")
    return named


def semantic_regions(verts, lm68):
    """Voronoi partition of the template in the frontal (x, y) plane around anatomical seeds.

    Seeds (mm, from the neutral's Multi-PIE landmarks): forehead = nasion raised by 45 mm; each
    eye = centre of its six eye landmarks; nose = mean of the nose landmarks 27-35; mouth = mean of
    the lip landmarks 48-67; chin = jaw point 8 raised by 12 mm; each cheek = midpoint of the
    outer eye corner and the mouth corner, moved 15 mm outwards. A vertex belongs to the region
    of its nearest seed. Regions are used for region-wise error statistics (thesis Fig. 5.6).
    """
    p = lambda i: verts[lm68[i]]  # noqa: E731
    seeds = {
        "forehead": p(27) + np.array([0.0, 45.0, 0.0]),
        "right_eye": verts[lm68[36:42]].mean(0),
        "left_eye": verts[lm68[42:48]].mean(0),
        "nose": verts[lm68[27:36]].mean(0),
        "mouth": verts[lm68[48:68]].mean(0),
        "chin": p(8) + np.array([0.0, 12.0, 0.0]),
        "right_cheek": 0.5 * (p(36) + p(48)) + np.array([-15.0, 0.0, 0.0]),
        "left_cheek": 0.5 * (p(45) + p(54)) + np.array([15.0, 0.0, 0.0]),
    }
    names = list(seeds)
    s = np.stack([seeds[k][:2] for k in names])
    d = np.linalg.norm(verts[:, None, :2] - s[None], axis=2)
    return names, np.argmin(d, axis=1).astype(np.int8)


def build(source: Path, out_dir: Path) -> Path:
    kit = np.load(source / "ict_face_kit.npz")
    assert int(kit["narrow_face_vertex_count"]) == N_TEMPLATE
    assert int(kit["narrow_face_triangle_count"]) == N_TEMPLATE_TRIANGLES
    neutral = kit["neutral"].astype(np.float64)
    tris = kit["triangles"][:N_TEMPLATE_TRIANGLES].astype(np.int32)
    assert tris.max() < N_TEMPLATE
    verts = neutral[:N_TEMPLATE]
    lm68 = kit["landmarks_multipie68"].astype(np.int32)
    assert lm68.max() < N_TEMPLATE

    loops = classify_loops(boundary_loops(tris), verts, lm68)
    region_names, vertex_region = semantic_regions(verts, lm68)

    n_head = int(kit["region_vertex_ranges"][N_HEAD_REGIONS - 1, 1])
    t_head = int(kit["region_triangle_ranges"][N_HEAD_REGIONS - 1, 1])
    head_tris = kit["triangles"][:t_head].astype(np.int32)
    assert head_tris.max() < n_head

    ext_id = kit["identity_modes"][:, N_TEMPLATE:n_head].astype(np.float16)
    ext_ex = kit["expression_modes"][:, N_TEMPLATE:n_head].copy()
    ext_ex[np.abs(ext_ex) < 1e-3] = 0.0  # below OBJ precision: zero it so it compresses
    ext_ex = ext_ex.astype(np.float16)

    template = Template(
        vertices=verts, triangles=tris, uv=kit["uv"][:N_TEMPLATE], boundary_loops=loops,
        landmarks={k: int(lm68[i]) for k, i in NAMED_LANDMARKS.items()}, multipie68=lm68,
        rigid_landmarks=RIGID_SET, region_names=region_names, vertex_region=vertex_region)
    arrays = dict(
        format=np.array("facespace-face-kit"),
        version=np.array(1),
        source_commit=kit["source_commit"],
        **template.to_arrays(),
        landmark_multipie_index=np.array(list(NAMED_LANDMARKS.values()), dtype=np.int32),
        identity_modes=kit["identity_modes"][:, :N_TEMPLATE].astype(np.float32),
        expression_modes=kit["expression_modes"][:, :N_TEMPLATE].astype(np.float32),
        expression_names=kit["expression_names"],
        head_vertices=neutral[:n_head].astype(np.float32),
        head_triangles=head_tris,
        head_triangle_region=kit["triangle_region"][:t_head].astype(np.int8),
        head_vertex_region=kit["vertex_region"][:n_head].astype(np.int8),
        head_region_names=kit["region_names"][:N_HEAD_REGIONS],
        head_identity_modes_ext=ext_id,
        head_expression_modes_ext=ext_ex,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / "face_kit.npz"
    tmp = out.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(out)
    for name in ("LICENSE-ICT-FaceKit.txt", "CREDITS-ICT-FaceKit.md"):
        shutil.copyfile(source / name, out_dir / name)
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, sha256 {digest[:16]})")
    return out


def main() -> None:
    here = Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=here.parent / "shared/data/ict-face-kit")
    ap.add_argument("--out", type=Path, default=here / "src/facespace/data/kit")
    a = ap.parse_args()
    build(a.source, a.out)


if __name__ == "__main__":
    main()
