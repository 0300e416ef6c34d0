"""Fitting localised wavelet models to scans and sequences (thesis §5.2).

Energy (eq. 5.3) over all per-coefficient model parameters, with the scan correspondences of a
pass fixed:

    E = w_D E_D + w_L E_L + w_R E_R + w_T E_T

* ``E_D`` (eq. 5.4): mean squared distance of the valid grid vertices to their projected
  nearest neighbours on the scan (10 mm / 45° gates, scan boundary rejected);
* ``E_L`` (eq. 5.5): mean squared distance of the model landmarks to the given ones;
* ``E_R`` (eqs. 5.6–5.7): mean squared double umbrella (bi-Laplacian) over the valid grid
  stencils;
* ``E_T`` (eq. 5.8): squared vertex movement from the previous frame (sequences), averaged over
  the grid vertices so that ``w_T = 1`` weighs a millimetre of jitter like a millimetre of misfit
  (eq. 5.8 as printed is a sum, which next to the averaged E_D would freeze the motion).

Every term is quadratic in the coefficient values ``c`` (K, 3): ``w ‖A c − b‖²`` with a sparse
``A`` acting alike on x, y, z (:class:`QuadraticTerm`, value and gradient), and ``c_k`` is
bilinear in the coefficient's own ``(w2,k, w3,k)`` (eq. 5.2), so with everything but coefficient
``k`` fixed the energy is ``α_k ‖c_k − τ_k‖²`` + const. The thesis minimises these small problems
one after another with L-BFGS; here the coefficients of a level are *coloured* so that
coefficients of one colour share no vertex (nor bi-Laplacian stencil): each colour is then
solved at once, vectorised, exactly as Gauss–Seidel would, and each small problem is solved by
box-constrained alternation (w2 then w3, each a 3-variable box QP: closed form, one active-set
step, then coordinate descent from the current value, so a visit never raises the energy).

Schedules. ``init="landmarks"`` follows the thesis and the author's tools: landmarks only on
levels 0–2 × 4 passes (box c = 1, regularised), then levels 0..J with ``J + 1 − j`` passes each
(box c = 0.5), the landmark term at weight 0.5 in the first pass of a level, correspondences
recomputed every pass and the rigid pose refined after every level. ``init="global"`` (the
facespace default) fits the model file's embedded global multilinear model first, projects that
face onto the local models and refines each level once; in sequences every frame after the
first starts from a short global fit from the previous frame (identity of the local models
kept). ``E_R`` regularises the deviation from the mean face by default
(``regularize_deviation``).
"""
from .levels import run_levels
from .operators import WaveletOperators, operators
from .options import WaveletFitOptions
from .sequence import WaveletSequenceRegistration, register_sequence_wavelet
from .states import LinearState, MultilinearState
from .static import fit_wavelet_to_scan
from .terms import QuadraticTerm, WaveletObjective

__all__ = ["LinearState", "MultilinearState", "QuadraticTerm", "WaveletFitOptions",
           "WaveletObjective", "WaveletOperators", "WaveletSequenceRegistration",
           "fit_wavelet_to_scan", "operators", "register_sequence_wavelet", "run_levels"]
