"""One entry point for fitting any model to a scan: :func:`fit`.

The scan is prepared once (:func:`prepare_scan`: validation, kd-tree, normals), the options are
built from a preset and overrides (:func:`fit_options`), and the fit is chosen by the model's
type (a registry, not ``isinstance`` chains in callers). Every kind returns a
:class:`~facespace.fitting.result.FitResult`.

Presets: ``"default"`` are facespace's settings (chosen on validation scans, see
BENCHMARKS.md); ``"thesis"`` are the thesis's constants (Bolkart 2016, §4.2.1/§4.3.1 for the
global model, §5.2.2 for wavelet models).
"""
from __future__ import annotations

import os
import time
import warnings
from dataclasses import fields, replace
from typing import Any, Callable, Mapping

import numpy as np

from ..data.database import FORMAT as DATABASE_FORMAT
from ..data.database import FaceDatabase
from ..data.exchange import resolve_template
from ..data.template import LANDMARK_NAMES, Template
from ..errors import FacespaceError, about
from ..io.landmarks import read_landmarks
from ..io.npzfile import file_format
from ..io.validate import check_landmark_units
from ..models import KINDS, load_model, model_kind
from ..models.additive import AdditiveModel
from ..models.multilinear import MultilinearModel
from ..models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from .evaluation import error_summary
from .result import FitResult, options_dict
from .scan import PreparedScan, prepare_scan
from .static import FitOptions, fit_multilinear_to_scan
from .template_fit import TemplateFitOptions, TemplateFitResult, fit_template_to_scan
from .wavelet import WaveletFitOptions, fit_wavelet_to_scan

PRESETS = ("default", "thesis")

#: The thesis's constants of the static global fit (§4.2.1, §4.3.1 with F = 1; author's tool):
#: no landmark term after the first iteration, the projected-target data term, pose and shape
#: alternated.
THESIS_FIT = {"landmark_weight": 2.0, "landmark_weight_later": 0.0, "tangential_weight": None,
              "joint_pose": False, "prior_identity": 0.0, "prior_expression": 0.0,
              "box_identity": 1.0, "box_expression": 1.0, "coarse_iterations": 4,
              "fine_iterations": 3, "coarse_pgtol": 1e-3,
              "landmark_covariance": "isotropic", "landmark_reference_count": 0}

#: The thesis's constants of the wavelet fit (§5.2.2): landmark initialisation on the coarse
#: levels, ``E_R`` on ``U²(f)``, the data term on every grid point.
THESIS_WAVELET = {"init": "landmarks", "regularize_deviation": False, "coarse_stride": 1,
                  "regularization_weight": 100.0, "box": 0.5}


def landmarks_for(template: Template, landmarks: Any, scan: PreparedScan | None = None) -> dict:
    """Landmarks as a dict name -> (3,) mm: from a dict, a landmark file, or the scan's own;
    with the scan given, checked to be millimetres in the scan's coordinates
    (:func:`~facespace.io.validate.check_landmark_units`). Names outside the vocabulary
    (:data:`~facespace.data.template.LANDMARK_NAMES`, ``mp68_00`` .. ``mp68_67``) are an
    error; known names this template lacks (a template of another topology) are dropped with
    one warning."""
    source = None
    if landmarks is None:
        out = dict(scan.landmarks) if scan is not None else {}
    elif isinstance(landmarks, (str, os.PathLike)):
        source = landmarks
        out = read_landmarks(landmarks, VOCABULARY)
    elif isinstance(landmarks, Mapping):
        out = {}
        for k, v in landmarks.items():
            try:
                p = np.asarray(v, float)
            except (TypeError, ValueError):
                p = np.zeros(0)
            if p.shape != (3,) or not np.isfinite(p).all():
                raise FacespaceError(f"landmark {k!r} must be 3 finite coordinates")
            out[str(k)] = p
    else:
        raise FacespaceError(f"landmarks must be a dict or a file, got "
                             f"{type(landmarks).__name__}")
    lacking = [k for k in out if k not in set(template.landmark_names)]
    if lacking:
        warnings.warn(f"{source or 'landmarks'}: the template has no landmark(s) "
                      f"{', '.join(lacking[:6])}{' …' if len(lacking) > 6 else ''}; ignored",
                      stacklevel=2)
        out = {k: v for k, v in out.items() if k not in set(lacking)}
    if scan is not None:
        check_landmark_units(out, scan.surface.vertices, source, tree=scan.surface.tree,
                             scan_name=scan.name or None)
    return out


#: Every landmark name facespace knows.
VOCABULARY = LANDMARK_NAMES + tuple(f"mp68_{i:02d}" for i in range(68))


def build_options(cls, thesis: Mapping[str, Any], preset: str, base,
                  overrides: Mapping[str, Any]):
    """An option object of dataclass ``cls``: ``base`` (or the defaults), the ``thesis`` values
    if ``preset == "thesis"``, then ``overrides`` (unknown names are an error naming the
    known ones). The object validates itself when built."""
    if preset not in PRESETS:
        raise FacespaceError(f"unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    opt = base if base is not None else cls()
    if preset == "thesis":
        opt = replace(opt, **thesis)
    known = {f.name for f in fields(cls)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise FacespaceError(f"unknown option {bad[0]!r} for a {cls.__name__} (known: "
                             f"{', '.join(sorted(known))})")
    return replace(opt, **overrides)


def fit_options(model, preset: str = "default", options=None, **overrides):
    """The option object that fits ``model``: the preset's values, then ``overrides``.

    Parameters
    ----------
    model : MultilinearModel, AdditiveModel, MultilinearWaveletModel or LinearWaveletModel
    preset : {"default", "thesis"}
    options : FitOptions or WaveletFitOptions, optional
        Start from these instead of the class defaults.
    **overrides
        Fields of the option class (unknown names are an error).
    """
    kind = _kind(model)
    if kind in ("multilinear", "additive"):
        return build_options(FitOptions, THESIS_FIT, preset, options, overrides)
    return build_options(WaveletFitOptions, THESIS_WAVELET, preset, options, overrides)


def _kind(model) -> str:
    kind = model_kind(model) if isinstance(model, (MultilinearModel, AdditiveModel,
                                                     MultilinearWaveletModel,
                                                     LinearWaveletModel)) else None
    if kind not in _FITS:
        raise FacespaceError(f"cannot fit a {type(model).__name__} to a scan (fit takes "
                             "multilinear, additive and wavelet models; a PCA model has no "
                             "identity/expression split)")
    return kind


def _fit_global(model, prepared: PreparedScan, landmarks: dict, opt) -> FitResult:
    return fit_multilinear_to_scan(model, None, None, landmarks, opt, surface=prepared.surface)


def _fit_additive(model: AdditiveModel, prepared: PreparedScan, landmarks: dict, opt
                  ) -> FitResult:
    """The global fit of the additive model's linear form (its combined basis scaled by the
    per-component standard deviations, box ``±c σ`` per part; see
    :attr:`~facespace.models.additive.AdditiveModel.linear_form`); the result carries the
    model's own ``(w_id, w_ex)``."""
    res = fit_multilinear_to_scan(model.linear_form, None, None, landmarks, opt,
                                  surface=prepared.surface)
    res.identity, res.expression = model.coefficients_of(res.identity)
    return res


def _fit_wavelet(model, prepared: PreparedScan, landmarks: dict, opt) -> FitResult:
    return fit_wavelet_to_scan(model, None, None, landmarks, opt, surface=prepared.surface)


_FITS: dict[str, Callable] = {"multilinear": _fit_global, "additive": _fit_additive,
                              "wavelet-multilinear": _fit_wavelet,
                              "wavelet-linear": _fit_wavelet}


def fit(model, scan: Any, landmarks: Any = None, *, preset: str = "default", options=None,
        **overrides) -> FitResult:
    """Fit a face model to a scan; the same call for every model kind.

    Parameters
    ----------
    model : MultilinearModel, AdditiveModel, MultilinearWaveletModel or LinearWaveletModel
        E.g. :func:`facespace.default_model` or :func:`facespace.load_model`. An additive
        model is fitted as the multilinear model is (same options; its box is ``±c σ`` per
        component, ``c2`` for identity and ``c3`` for expression components, and
        ``prior_identity`` weights its Mahalanobis prior on all coefficients).
    scan : path, Mesh, simulated scan, (vertices, triangles), ndarray or PreparedScan
        The scan in millimetres, any pose (see :func:`prepare_scan`).
    landmarks : dict or path, optional
        Named landmarks in scan coordinates (mm); default: the scan's own (a simulated scan).
        At least three of the template's landmarks are needed for the initial alignment.
    preset : {"default", "thesis"}
        ``"thesis"`` sets every constant to the thesis's.
    options : FitOptions or WaveletFitOptions, optional
        A complete option object (the preset and overrides are applied on top).
    **overrides
        Single options, e.g. ``box_identity=3.0`` or ``regularization_weight=0.0``.

    Returns
    -------
    FitResult
        The fitted face (template topology, scan frame, mm), coefficients, pose, per-vertex
        residuals (mm), timings and warnings; ``to_json()`` is what ``facespace fit --json``
        writes.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> model = fs.build_model(db, identity_components=3, expression_components=3)
    >>> scan = fs.simulate_scan(db, identity=1, expression="happiness", seed=1)
    >>> result = fs.fit(model, scan.mesh, landmarks=scan.landmarks)
    >>> result.vertices.shape == (model.template.n_vertices, 3)
    True
    >>> result.to_json()["preset"]
    'default'
    """
    kind = _kind(model)
    opt = fit_options(model, preset, options, **overrides)
    t0 = time.perf_counter()
    prepared = prepare_scan(scan)
    t_prep = time.perf_counter() - t0 - prepared.read_seconds
    lms = landmarks_for(model.template, landmarks, prepared)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with about(input_name(landmarks, prepared)):
            res = _FITS[kind](model, prepared, lms, opt)
    notes = list(dict.fromkeys(list(prepared.notes) + list(res.warnings)
                               + [str(w.message) for w in caught]))
    if res.residuals is None:
        res.residuals = prepared.surface.tree.query(res.vertices)[0]
        res.distance_mm = error_summary(res.residuals)
    res.kind, res.preset = kind, preset
    res.options = options_dict(opt)
    res.warnings = notes
    # ``seconds`` counts the scan preparation (validation, kd-tree, normals) as the fit did
    # before the engine, not the reading of the file (``timings["read_scan"]``)
    res.timings = {"read_scan": prepared.read_seconds, "prepare_scan": t_prep,
                   "fit": res.seconds, **res.timings}
    res.seconds = t_prep + res.seconds
    for n in notes:
        warnings.warn(f"{prepared.name}: {n}" if prepared.name else n, stacklevel=2)
    return res


def register_template(template_or_model, scan: Any, landmarks: Any = None, *,
                      options: TemplateFitOptions | None = None,
                      **overrides) -> TemplateFitResult:
    """Template fitting: deform a template onto a scan by optimal-step non-rigid ICP (Amberg
    et al. 2007), guided by landmarks; the result is in template topology.

    Parameters
    ----------
    template_or_model : Template, FaceDatabase or a model
        With a model or a database, its template starts from the mean face.
    scan : path, Mesh, simulated scan, (vertices, triangles) or ndarray
        Millimetres, any pose.
    landmarks : dict or path, optional
        Named landmarks in scan coordinates (default: the scan's own).
    options : TemplateFitOptions, optional
    **overrides
        Single fields of :class:`TemplateFitOptions` (``stiffness``, ``landmark_weight`` …).

    Returns
    -------
    TemplateFitResult
        ``vertices`` (n, 3) in the scan frame, mm; ``seconds``; ``distance_mm``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> s = fs.simulate_scan(db, identity=0, expression="neutral", seed=2)
    >>> r = fs.register(fs.default_template(), s, stiffness=(50.0, 5.0))
    >>> bool(fs.evaluate_fit(r.vertices, s)["surface_error_mm"]["median"] < 1.0)
    True
    """
    if isinstance(template_or_model, Template):
        template, reference = template_or_model, None
    elif isinstance(template_or_model, FaceDatabase):
        db = template_or_model
        template = db.template
        reference = np.asarray(db.shapes[db.present], float).mean(0)
    elif hasattr(template_or_model, "template") and hasattr(template_or_model, "reconstruct"):
        template, reference = template_or_model.template, template_or_model.reconstruct()
    else:
        raise FacespaceError(f"register needs a Template, a database or a model, not a "
                             f"{type(template_or_model).__name__}")
    opt = build_options(TemplateFitOptions, {}, "default", options, overrides)
    prepared = prepare_scan(scan)
    lms = landmarks_for(template, landmarks, prepared)
    with about(input_name(landmarks, prepared)):
        return fit_template_to_scan(template, None, None, lms, opt, reference,
                                    surface=prepared.surface)


def registration_start(source: Any = None):
    """What ``register --template SOURCE`` starts from: a database file (its template, from its
    mean face), a model file (its template, from its mean face), else the template meant by
    ``source`` (a template file, a mesh, ``None``: the kit's; from the template's own shape).
    Starting from the mean face of the data registers closer to the truth than starting from
    one person's face (the template of ``db import --template first``)."""
    if isinstance(source, (str, os.PathLike)) and str(source).lower().endswith(".npz"):
        fmt = file_format(source)
        if fmt == DATABASE_FORMAT:
            return FaceDatabase.load(source)
        if fmt in {f for _, f in KINDS.values()}:
            return load_model(source)
    return resolve_template(source)


def input_name(landmarks: Any, prepared: PreparedScan) -> str | None:
    """The file an error of a fit that names none is about: the landmark file (the
    alignment's and the landmark term's problems come from it) or else the scan file."""
    if isinstance(landmarks, (str, os.PathLike)):
        return str(landmarks)
    return prepared.name or None


def scan_name(scan: Any) -> str | None:
    """The file name of a scan given as a path (else None)."""
    return str(scan) if isinstance(scan, (str, os.PathLike)) else None


__all__ = [
    "PRESETS",
    "THESIS_FIT",
    "THESIS_WAVELET",
    "PreparedScan",
    "build_options",
    "fit",
    "fit_options",
    "input_name",
    "landmarks_for",
    "prepare_scan",
    "register_template",
    "registration_start",
    "scan_name",
]
