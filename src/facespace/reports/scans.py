"""A simulated scan written with its ground truth (what ``facespace synth scan`` writes)."""
from __future__ import annotations

import os
from pathlib import Path

from ..data.template import Template
from ..io import write_landmarks, write_mesh
from ..io.atomic import write_json
from ..viz.scans import render_scan


def write_simulated_scan(scan, template: Template, out: str | os.PathLike, *,
                         landmarks_out: str | os.PathLike | None = None,
                         ground_truth_out: str | os.PathLike | None = None,
                         png: str | os.PathLike | None = None,
                         pose_out: str | os.PathLike | None = None,
                         source: dict | None = None) -> Path:
    """Write a simulated scan (:func:`facespace.synth.simulate_scan`): the mesh (scan frame,
    mm), optionally its landmarks, its true face in template topology, a rendering (the true
    surface shows through the holes), and always a JSON of the pose (model → scan), the scan
    facts, ``source`` (what it was simulated from), the occluded and the true landmarks.

    Parameters
    ----------
    scan : SimulatedScan
    template : Template
        The topology of ``scan.ground_truth``.
    out : path-like
        The scan mesh (``.ply`` or ``.off``).
    landmarks_out, ground_truth_out, png : path-like, optional
    pose_out : path-like, optional
        Default: beside ``out``, ``<stem>.pose.json``.
    source : dict, optional

    Returns
    -------
    Path
        The pose JSON written.
    """
    write_mesh(out, scan.vertices, scan.triangles)
    if landmarks_out:
        write_landmarks(landmarks_out, scan.landmarks)
    if ground_truth_out:
        write_mesh(ground_truth_out, scan.ground_truth, template.triangles)
    preset = scan.info.get("preset")
    if png:
        back = scan.pose.inverse()
        render_scan(png, back.apply(scan.vertices), scan.triangles,
                    back.apply(scan.ground_truth), template.triangles,
                    behind_mm=2.0 if preset != "kinect" else 5.0,
                    title=f"{preset}: {scan.info['vertices']} points")
    pose_path = Path(pose_out) if pose_out else Path(str(Path(out).with_suffix("")) +
                                                     ".pose.json")
    write_json(pose_path, {"model_to_scan": scan.pose.as_dict(), **scan.info, **(source or {}),
                           "occluded_landmarks": list(scan.occluded_landmarks),
                           "true_landmarks": {k: v.tolist()
                                              for k, v in scan.true_landmarks.items()}})
    return pose_path
