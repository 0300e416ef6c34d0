"""Tracking a sequence with a multilinear wavelet model (thesis §5.2.2, dynamic)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from ..._threads import single_threaded
from ...errors import FacespaceError, about
from ...geometry.rigid import RigidTransform
from ...models.wavelet import MultilinearWaveletModel
from ..scan import prepare_surface
from ..static import (
    fit_multilinear_to_scan,
)
from .levels import (
    Problem,
    finish_fit,
    grid_positions,
    landmark_setup,
    run_levels,
    smooth_target,
)
from .operators import operators
from .options import WaveletFitOptions
from .states import MultilinearState
from .static import fit_static, global_options


@dataclass
class WaveletSequenceRegistration:
    """A sequence registered with a multilinear wavelet model (thesis §5.2.2, dynamic)."""

    identity: np.ndarray                 # (K, m2), fixed after the first frame
    expression: np.ndarray               # (F, K, m3)
    scan_to_model: list[RigidTransform]
    vertices: np.ndarray                 # (F, n, 3) scan frames
    model_vertices: np.ndarray           # (F, n, 3) model frame
    seconds: float
    distance_mm: list[dict]
    variant: str = "wavelet"
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    def report(self) -> dict:
        return {"variant": self.variant, "seconds": self.seconds, "frames": len(self.vertices),
                "seconds_per_frame": self.seconds / max(len(self.vertices), 1),
                "scan_to_model": [p.as_dict() for p in self.scan_to_model],
                "distance_to_scan_mm": self.distance_mm, "timings": self.timings,
                "warnings": self.warnings}


@single_threaded
def register_sequence_wavelet(model: MultilinearWaveletModel, frames: Sequence,
                              options: WaveletFitOptions | None = None,
                              sequence_passes: tuple[int, ...] | None = (1, 1, 1, 1, 1, 1),
                              progress: Callable[[str, int, int], None] | None = None
                              ) -> WaveletSequenceRegistration:
    """Track a sequence (thesis §5.2.2): identity and expression fitted to the first frame,
    then per frame the expression only, started from the previous frame, with ``E_T``
    (``w_T = options.temporal_weight``, thesis 1) towards the previous frame's surface.

    ``frames``: objects with ``vertices``, ``triangles``, ``landmarks`` (as
    :class:`~facespace.fitting.sequence.SequenceFrame`). ``sequence_passes``: passes per level
    for the frames after the first (default one per level).
    """
    if not isinstance(model, MultilinearWaveletModel):
        raise FacespaceError("sequence registration needs a multilinear wavelet model")
    opt = options or WaveletFitOptions()
    t0 = time.perf_counter()
    if not frames:
        raise FacespaceError("sequence has no frames")
    ops = operators(model)
    cache = ops.slices
    first = frames[0]
    with about(first.path or None, f"frame {first.name or 0}"):
        surface0, notes0 = prepare_surface(first.vertices, first.triangles)
    res0, g = fit_static(model, surface0, first.landmarks, opt, notes0, t0)
    state = MultilinearState(model, res0.identity, res0.expression)
    pose = res0.scan_to_model
    out_v, out_m, poses, dists = [res0.vertices], [res0.model_vertices], [pose], \
        [res0.distance_mm]
    expr = [state.w3.copy()]
    notes = list(res0.warnings)
    opt = opt.resolved()
    seq_opt = replace(opt, passes=sequence_passes) if sequence_passes is not None else opt
    levels = model.space.levels
    glob = g is not None
    if glob:
        # later frames: a short global fit from the previous frame (landmarks not re-fitted)
        gopt = replace(global_options(opt), coarse_iterations=3, fine_iterations=0,
                       landmark_iterations=0)
        gstart = (g.identity, g.expression)
    everything = np.arange(model.space.size)
    for f in range(1, len(frames)):
        if progress:
            progress("frames", f, len(frames))
        fr = frames[f]
        with about(fr.path or None, f"frame {fr.name or f}"):
            surface, n_ = prepare_surface(fr.vertices, fr.triangles)
        _, prev = grid_positions(state, ops)
        if glob:
            # facespace: the global model tracks the frame from the previous one (a few
            # iterations); its face, projected onto the expression parameters of the local
            # models (identity kept), starts the local refinement
            g = fit_multilinear_to_scan(model.global_model, None, None, fr.landmarks, gopt,
                                        init=pose, start=gstart, surface=surface)
            gstart, pose = (g.identity, g.expression), g.scan_to_model
            tau = model.space.decompose(g.model_vertices[None])[0]
            state.solve(everything, tau, (opt.projection_box, opt.projection_box),
                        fix_identity=True)
        rows, lm_scan = landmark_setup(model, dict(fr.landmarks or {}), ops)
        prob = Problem(model, ops, state, pose, rows, lm_scan,
                        smooth_target(model, ops, opt))
        run_levels(prob, surface, seq_opt, range(levels + 1), seq_opt.level_passes(levels),
                    opt.box, opt.regularization_weight, False, fix_identity=True,
                    previous=prev, cache=cache)
        pose = prob.pose
        r = finish_fit(model, prob, surface, t0, n_, (), {})
        out_v.append(r.vertices)
        out_m.append(r.model_vertices)
        poses.append(pose)
        dists.append(r.distance_mm)
        expr.append(state.w3.copy())
        notes += n_
    return WaveletSequenceRegistration(state.w2.copy(), np.stack(expr), poses, np.stack(out_v),
                                       np.stack(out_m), time.perf_counter() - t0, dists,
                                       warnings=notes)
