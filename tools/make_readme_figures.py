#!/usr/bin/env python
"""Render the README figures (simulated scans beside their ground truth) into docs/."""
from __future__ import annotations

import sys
from pathlib import Path

root = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(root / "src"))

from facespace.synth import synthesize_population  # noqa: E402
from facespace.synth.scanner import simulate_scan  # noqa: E402
from facespace.viz import Panel, render_panels  # noqa: E402
from facespace.viz.scans import render_scan  # noqa: E402


def main() -> None:
    db = synthesize_population(6, 2, seed=3)
    i, j = 5, db.expression_index("happiness_2")
    gt = db.ground_truth
    true = gt["gt_shapes"][i, j]                       # the true surface (shapes are drifted)
    args = (true, gt["identity_coefficients"][i], gt["expression_weights"][i, j])
    tri = db.template.triangles
    panels = [Panel(true, tri, title="ground truth (template)", view="three-quarter")]
    for preset in ("3dmd", "di3d", "kinect"):
        s = simulate_scan(*args, preset=preset, seed=7)
        back = s.pose.inverse()
        panels.append(Panel(back.apply(s.vertices), s.triangles,
                            title=f"{preset}: {len(s.vertices)} vertices", view="three-quarter"))
    render_panels(panels, root / "docs/scanner_presets.png", ncols=4)
    panels = []
    for occ in ("hand-mouth", "hand-eye", "glasses", "hair"):
        s = simulate_scan(*args, preset="3dmd", seed=7, occlusion=occ)
        panels.append(Panel(s.pose.inverse().apply(s.vertices), s.triangles, title=occ))
    render_panels(panels, root / "docs/scanner_occlusions.png", ncols=4)
    # where each scanner loses data (issue #11): the true surface shows red through the holes
    for preset in ("3dmd", "di3d", "kinect"):
        s = simulate_scan(*args, preset=preset, seed=7)
        back = s.pose.inverse()
        render_scan(root / f"docs/scan_holes_{preset}.png", back.apply(s.vertices), s.triangles,
                    true, tri, title=f"{preset}: holes where the scanner loses data")


if __name__ == "__main__":
    main()
