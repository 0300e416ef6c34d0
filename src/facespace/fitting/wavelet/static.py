"""Static fit of a wavelet model to one scan (thesis §5.2.2, static registration)."""
from __future__ import annotations

import time
import warnings

import numpy as np

from ..._threads import single_threaded
from ...errors import FacespaceError
from ..correspondences import ScanSurface
from ..result import FitResult
from ..scan import prepare_surface
from ..static import (
    FitOptions,
    align_to_reference,
    fit_multilinear_to_scan,
)
from .levels import (
    Problem,
    finish_fit,
    landmark_setup,
    model_state,
    run_levels,
    smooth_target,
)
from .operators import operators
from .options import WaveletFitOptions


@single_threaded
def fit_wavelet_to_scan(model, vertices: np.ndarray, triangles: np.ndarray | None = None,
                        landmarks: dict[str, np.ndarray] | None = None,
                        options: WaveletFitOptions | None = None,
                        surface: ScanSurface | None = None) -> FitResult:
    """Fit a multilinear (or linear) wavelet model to a scan (thesis §5.2.2, static).

    Parameters
    ----------
    model : MultilinearWaveletModel or LinearWaveletModel
    vertices, triangles : the scan, mm, any pose (triangles optional: a point cloud)
    landmarks : dict name -> (3,) mm in scan coordinates (≥ 3 for the initial alignment)
    options : WaveletFitOptions

    Returns
    -------
    FitResult
        ``identity`` / ``expression`` hold the per-coefficient parameters (K, m2) / (K, m3)
        (linear models: (K, 3) and an empty array); ``vertices`` the fit in template topology
        in the scan frame.
    """
    t0 = time.perf_counter()
    surface, notes = prepare_surface(vertices, triangles, surface)
    return fit_static(model, surface, landmarks, options or WaveletFitOptions(), notes, t0)[0]


def global_options(opt: WaveletFitOptions) -> FitOptions:
    """Options of the embedded global model's fit (facespace initialisation).

    Pinned to the settings this initialisation was validated with (issue #5/#10: landmark
    weight later 0.05, tangential pull 0.03, no Gaussian prior, an isotropic landmark term
    averaged over the landmarks),
    independent of the static
    fit's defaults, which were re-chosen for the global fit alone (issue #11)."""
    return FitOptions(estimate_scale=opt.estimate_scale, box_identity=opt.global_box,
                      box_expression=opt.global_box, max_distance_mm=opt.max_distance_mm,
                      max_angle_deg=opt.max_angle_deg, landmark_weight_later=0.05,
                      tangential_weight=0.03, prior_identity=0.0, prior_expression=0.0,
                      landmark_covariance="isotropic", landmark_reference_count=0)


def fit_static(model, surface: ScanSurface, landmarks: dict | None, opt: WaveletFitOptions,
                notes: list, t0: float) -> tuple[FitResult, FitResult | None]:
    """The static fit; also returns the global model's fit of the facespace initialisation."""
    landmarks = dict(landmarks or {})
    if not landmarks:
        raise FacespaceError("a wavelet model fit needs landmarks for its initialisation")
    opt.validate()
    opt = opt.resolved()
    ops = operators(model)
    state = model_state(model, opt)
    glob = opt.init == "global" and getattr(model, "global_model", None) is not None
    if glob:
        # facespace: fit the embedded global multilinear model, project its face onto the
        # local models (box c = init_box), refine locally
        g = fit_multilinear_to_scan(model.global_model, None, None, landmarks,
                                    global_options(opt), surface=surface)
        pose, used = g.scan_to_model, g.landmarks_used
        notes += list(g.warnings)
        tau = model.space.decompose(g.model_vertices[None])[0]
        state.solve(np.arange(len(tau)), tau, (opt.projection_box, opt.projection_box),
                    alternations=2)
    else:
        g = None
        mean_face = model.space.to_template(ops.synthesis @ state.values())
        pose, used, n2 = align_to_reference(mean_face, model.template, surface, landmarks,
                                            None, opt.estimate_scale, opt.max_distance_mm)
        notes += n2
    rows, lm_scan = landmark_setup(model, landmarks, ops)
    prob = Problem(model, ops, state, pose, rows, lm_scan,
                    smooth_target(model, ops, opt))
    levels = model.space.levels
    cache = ops.slices
    if rows is not None and opt.init_levels > 0 and not glob:
        n_init = min(opt.init_levels, levels + 1)
        run_levels(prob, surface, opt, range(n_init), [opt.init_passes] * n_init,
                    opt.init_box, opt.init_regularization_weight, True, cache=cache)
    stats = run_levels(prob, surface, opt, range(levels + 1), opt.level_passes(levels),
                        opt.box, opt.regularization_weight, False, cache=cache)
    for n_ in notes:
        warnings.warn(n_, stacklevel=3)
    return finish_fit(model, prob, surface, t0, notes, used, stats), g
