"""``facespace synth scan``: simulated range scans with ground truth."""
from __future__ import annotations

import argparse

from ..data.database import FaceDatabase
from ..data.kit import load_kit
from ..errors import FacespaceError
from ..synth.scanner import ScanOptions
from ..synth.scans import scan_from_coefficients
from ..synth.scans import simulate_scan as simulate_database_scan
from ..reports.scans import write_simulated_scan
from ._common import console


def add_parser(synth_sub) -> None:
    p = synth_sub.add_parser(
        "scan", help="a simulated range scan of a database face, with ground truth",
        description="Put a database face on the full head (eyes, teeth, tongue), add optional "
        "occluders, and scan it with a virtual 3dMD / DI3D / Kinect scanner. Writes the scan, "
        "its landmarks (name x y z, noisy, occluded ones omitted), the clean face in template "
        "topology in scan coordinates, and the pose.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--database", help="a database with ground truth (synth population)")
    src.add_argument("--coefficients", help="JSON {\"identity\": [kit identity weights], "
                     "\"blendshapes\": {name: weight}} instead of a database face")
    p.add_argument("--identity", help="identity id or row number (with --database)")
    p.add_argument("--expression", default="neutral", help="expression name or label")
    p.add_argument("--intensity", type=int, help="intensity level (with a name)")
    p.add_argument("--preset", default="3dmd", choices=["3dmd", "di3d", "kinect"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--occlusion", choices=["hand-mouth", "hand-eye", "glasses", "hair"])
    p.add_argument("--no-pose", action="store_true", help="keep the model frame (no random pose)")
    p.add_argument("--max-rotation", type=float, default=15.0, help="degrees (default 15)")
    p.add_argument("--max-translation", type=float, default=40.0, help="mm (default 40)")
    p.add_argument("--no-crop", action="store_true", help="no random cropping of the boundary")
    p.add_argument("--no-dropouts", action="store_true")
    p.add_argument("--no-outliers", action="store_true")
    p.add_argument("--no-holes", action="store_true")
    p.add_argument("--noise-scale", type=float, default=1.0, help="multiplies the depth noise")
    p.add_argument("--no-region-losses", action="store_true",
                   help="no losses on brows, hairline, nostrils, eyes, under the jaw")
    p.add_argument("--no-shadows", action="store_true", help="no projector shadows (kinect)")
    p.add_argument("--no-quantization", action="store_true",
                   help="no depth / disparity quantisation (kinect)")
    p.add_argument("--landmark-noise", type=float, default=1.0,
                   help="multiplies the per-landmark annotation sds along the surface "
                   "(default 1: ~0.7 mm at eye corners, 2-3 mm on chin, brows, jaw; 0: exact)")
    p.add_argument("--landmark-set", default="named", choices=["named", "mp68", "all"],
                   help="named (the template's 18), mp68 (mp68_00..mp68_67) or all")
    p.add_argument("--detail-mm", type=float, default=0.0,
                   help="RMS of seeded fine skin detail added to the face along its normals, "
                   "mm (default 0: none); it is part of the ground truth")
    p.add_argument("--out", required=True, help="scan mesh (.ply or .off)")
    p.add_argument("--landmarks-out", help="landmarks (name x y z)")
    p.add_argument("--ground-truth-out", help="clean face in template topology, scan frame")
    p.add_argument("--png", help="render the scan (front, three-quarter, side; the true "
                   "surface shows red through the holes) to this PNG")
    p.add_argument("--pose-out", help="JSON with the pose and scan facts (default: next to "
                   "the scan, .pose.json)")
    p.set_defaults(func=run)


def run(a: argparse.Namespace) -> int:
    if a.coefficients:
        return _run_from_coefficients(a)
    if a.identity is None:
        raise FacespaceError("--identity is needed with --database")
    db = FaceDatabase.load(a.database)
    ident = int(a.identity) if a.identity.isdigit() else a.identity
    scan = simulate_database_scan(db, ident, a.expression, a.intensity, a.preset, a.seed,
                                  **_scan_options(a))
    _write(a, scan, db.template, {"identity": scan.info["identity"],
                                  "expression": scan.info["expression"]})
    return 0


def _run_from_coefficients(a: argparse.Namespace) -> int:
    scan = scan_from_coefficients(a.coefficients, ScanOptions(preset=a.preset, seed=a.seed,
                                                              **_scan_options(a)))
    _write(a, scan, load_kit().template, {"coefficients": str(a.coefficients)})
    return 0


def _scan_options(a: argparse.Namespace) -> dict:
    return dict(pose=not a.no_pose, max_rotation_deg=a.max_rotation,
                max_translation_mm=a.max_translation, crop=not a.no_crop,
                noise_scale=a.noise_scale, dropouts=not a.no_dropouts,
                outliers=not a.no_outliers, holes=not a.no_holes, occlusion=a.occlusion,
                landmark_noise_mm=a.landmark_noise, detail_mm=a.detail_mm,
                region_losses=not a.no_region_losses, shadows=not a.no_shadows,
                quantization=not a.no_quantization, landmark_set=a.landmark_set)


def _write(a, scan, template, source: dict) -> None:
    write_simulated_scan(scan, template, a.out, landmarks_out=a.landmarks_out,
                         ground_truth_out=a.ground_truth_out, png=a.png, pose_out=a.pose_out,
                         source=source)
    console.print(f"wrote {a.out}: {scan.info['vertices']} vertices, "
                  f"{scan.info['triangles']} triangles ({a.preset}"
                  + (f", {a.occlusion}" if a.occlusion else "") + f"); {len(scan.landmarks)} "
                  f"landmarks" + (f", {len(scan.occluded_landmarks)} occluded"
                                  if scan.occluded_landmarks else ""))
