"""Groupwise multilinear correspondence optimisation, MM-MDL and PCA-MDL (thesis chapter 6).

Every shape of a complete registered database is re-parametrised within its own surface so that
``E = E_C + w_R Σ_s E_R(s)`` (eqs. 6.1–6.3; :mod:`facespace.groupwise.energy`) falls:

1. generalised Procrustes (rigid, no scale; 10 sweeps) of all shapes;
2. ``iterations`` times, every shape in a fresh random order (seeded): ``runs_per_shape``
   L-BFGS-B runs of at most ``evaluations_per_run`` evaluations over the shape's vertex
   parameters (the author's tool: 5 × 10), each followed by a rigid re-alignment (no scale) of
   the shape to the mean of the others; a run is kept if the solver converged, or stopped at
   its evaluation limit with a lower energy (the author's acceptance rule), else undone;
3. constraints: the mouth boundary's 1-ring keeps its parameters; the outer boundary's 1-ring
   moves at most ``outer_boundary_mm`` (20 mm; the author's ±0.1 of the unit square) per
   parameter coordinate; every parameter stays in the chart's box widened by ``domain_margin``
   of its size on each side (the author's [−0.2, 1.2]).

The compactness energy's Gram matrix is updated incrementally (one row per shape change). Each
finished shape is checkpointed (``checkpoint``); ``resume=True`` continues a killed run from the
last finished shape and ends with the same result as an uninterrupted run (same seed): the
checkpoint holds the parameters, the rigid motions and the energy's exact state.

Beyond the thesis: the mapping (``"mesh"`` by default, see
:mod:`facespace.groupwise.parametrization`), the PCA-MDL baseline (``method="pca"``, Davies et
al. 2002: the log-eigenvalue sum of all shapes as one mode), the true correspondence error
where the database knows it (issue #14), further regularisers (:data:`REGULARIZERS`; the
mean-value bi-Laplacian by default: the template's own sampling is regular — on validation it
removes more of the injected correspondence noise than the thesis's uniform one, which pulls
the kit's irregular mesh towards uniform sampling, away from the truth), the solver's
variables in millimetres (``scaled_parameters``: each vertex's UV × its local mm per UV unit,
a diagonal preconditioning of a chart whose scale varies 50-fold), lazy bounds
(``lazy_bounds``: each run first unconstrained, repeated within its box only where it left it —
scipy's L-BFGS-B converts every one of the 13 000 bounds in Python on each call, a third of a
shape's time, and the box is rarely reached in ten evaluations; on validation the unconstrained
first step also removes a little more noise), a compactness weight
``w_C`` (0: E_R alone, the §6.2.2 ablation) and ``parallel_shapes`` K > 1: the order taken
K shapes at a time, each optimised against the same snapshot of the others on its own
dask.distributed worker (:mod:`facespace.groupwise.parallel`), a checkpoint after every K
shapes.
"""
from __future__ import annotations

import hashlib
import json
import time
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.optimize import Bounds, minimize

from .._threads import single_threaded
from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..geometry.mesh import edges
from ..geometry.rigid import kabsch
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from .energy import THESIS_DELTA, BiLaplacianEnergy, CompactnessEnergy, umbrella_matrix
from .parallel import ShapePool
from .parametrization import MAPPINGS, make_mapping

METHODS = ("multilinear", "pca")
#: ``bilaplacian``: E_R of the shape itself with the uniform umbrella operator (eq. 6.3, the
#: thesis: uniform sampling is regular); ``mean-value``: the same with the template's mean-value
#: weights (the template's own sampling is regular); ``displacement``: E_R of the shape's move
#: from its registration (smooth re-parametrisations, any sampling); ``mean-shape``: E_R of the
#: shape's difference from the (aligned) mean of the others (sampled like the population; each
#: shape's term as of its last optimisation, while the mean moves on)
REGULARIZERS = ("bilaplacian", "mean-value", "mean-shape", "displacement")
CHECKPOINT_FORMAT = "facespace-correspondence-checkpoint"
CHECKPOINT_VERSION = 1
Progress = Callable[[int, int, int, int, float], None] | None   # iteration, of, shape, of, E
#: Names of :meth:`CorrespondenceOptions.from_preset` (``"facespace"`` = ``"default"``).
CORRESPONDENCE_PRESETS = ("default", "facespace", "thesis")


@dataclass(frozen=True)
class CorrespondenceOptions:
    """Parameters of :func:`optimize_correspondence` (thesis values unless noted)."""

    iterations: int = 15
    method: str = "multilinear"
    #: w_R (facespace: 8, chosen on validation people, ``validate_defaults.py groupwise``: with
    #: the thesis's 0.5 the shapes keep sliding into a more compact but wrong correspondence
    #: after the first few of the fifteen iterations; the thesis: 0.5, §6.2.2)
    regularization_weight: float = 8.0
    compactness_weight: float = 1.0          # w_C: 0 for E_R alone (the §6.2.2 ablation)
    regularizer: str = "mean-value"          # E_R (REGULARIZERS; the thesis's: "bilaplacian")
    mapping: str = "mesh"                    # facespace default (the thesis: "tps")
    delta: float = THESIS_DELTA              # δ2 = δ3
    runs_per_shape: int = 5                  # the author's schedule: 5 runs …
    evaluations_per_run: int = 10            # … of at most 10 evaluations
    outer_boundary_mm: float = 20.0
    domain_margin: float = 0.2
    procrustes_iterations: int = 10
    grid_resolution: int = 256               # mapping "grid"
    seed: int = 0
    factr: float = 1e7                       # the author's L-BFGS-B settings
    pgtol: float = 1e-5
    maxcor: int = 5
    parallel_shapes: int = 1                 # K shapes at once on dask workers (facespace)
    #: optimise each parameter in millimetres (its UV value × its vertex's local mm per UV
    #: unit; a diagonal change of variables, facespace) instead of raw UV units (the thesis)
    scaled_parameters: bool = True
    #: each run first without its box (scipy's L-BFGS-B spends ~70 ms of Python per call
    #: converting 13 000 bounds, a third of a shape's time; the box is rarely reached in ten
    #: evaluations) and again within it where the result leaves the box (facespace); False:
    #: always within the box (the thesis)
    lazy_bounds: bool = True

    @classmethod
    def thesis(cls, **overrides) -> "CorrespondenceOptions":
        """The thesis's method: its exact thin-plate spline map, the uniform bi-Laplacian with
        w_R = 0.5 and raw UV variables (the other fields are the thesis's values already)."""
        return cls(**{"mapping": "tps", "regularizer": "bilaplacian",
                      "regularization_weight": 0.5, "scaled_parameters": False,
                      "lazy_bounds": False, **overrides})

    @classmethod
    def from_preset(cls, preset: str = "default", **overrides) -> "CorrespondenceOptions":
        """The options of a named preset, single fields of ``overrides`` on top.

        Parameters
        ----------
        preset : {"default", "facespace", "thesis"}
            ``"default"`` (also ``"facespace"``): facespace's settings, chosen on validation
            databases; ``"thesis"``: :meth:`thesis`.
        **overrides
            Fields of :class:`CorrespondenceOptions` (unknown names are an error).
        """
        if preset not in CORRESPONDENCE_PRESETS:
            raise FacespaceError(f"unknown preset {preset!r} (known: "
                                 f"{', '.join(CORRESPONDENCE_PRESETS)})")
        known = {f.name for f in fields(cls)}
        bad = sorted(set(overrides) - known)
        if bad:
            raise FacespaceError(f"unknown option {bad[0]!r} for CorrespondenceOptions "
                                 f"(known: {', '.join(sorted(known))})")
        return cls.thesis(**overrides) if preset == "thesis" else cls(**overrides)

    def __post_init__(self) -> None:
        if self.regularizer not in REGULARIZERS:
            raise FacespaceError(f"unknown regularizer {self.regularizer!r} (known: "
                                 f"{', '.join(REGULARIZERS)})")
        if self.method not in METHODS:
            raise FacespaceError(f"unknown method {self.method!r} (known: {', '.join(METHODS)})")
        if self.mapping not in MAPPINGS:
            raise FacespaceError(f"unknown mapping {self.mapping!r} (known: "
                                 f"{', '.join(MAPPINGS)})")
        if self.iterations < 0 or self.runs_per_shape < 1 or self.evaluations_per_run < 1:
            raise FacespaceError("iterations ≥ 0, runs per shape and evaluations per run ≥ 1")
        if self.parallel_shapes < 1:
            raise FacespaceError("parallel shapes must be ≥ 1")
        if self.regularization_weight < 0 or self.compactness_weight < 0 or self.delta <= 0 \
                or self.outer_boundary_mm < 0:
            raise FacespaceError("regularization and compactness weights and outer-boundary "
                                 "slack must be ≥ 0, δ > 0")


@dataclass
class CorrespondenceResult:
    """The optimised database and the run's record.

    Attributes
    ----------
    database : FaceDatabase
        Same template, names and ground truth; each shape re-sampled within its own surface,
        in its original frame (mm).
    parameters : ndarray, shape (I, E, n, 2)
        Every vertex's parameter in the template's UV domain.
    iterations : list of dict
        ``{iteration, energy, compactness_energy, regularization_energy, seconds}``, and
        ``correspondence_error_mm`` (``{mean, median}``, mm) where the database knows its true
        correspondence; iteration 0 is the start (after Procrustes).
    options : CorrespondenceOptions
    """

    database: FaceDatabase
    parameters: np.ndarray
    iterations: list = field(default_factory=list)
    options: CorrespondenceOptions | None = None


def ring(triangles: np.ndarray, n: int, vertices: np.ndarray) -> np.ndarray:
    """``vertices`` and their mesh neighbours (the 1-ring), sorted."""
    s = umbrella_matrix(triangles, n)
    hit = np.zeros(n, bool)
    hit[np.asarray(vertices, int)] = True
    hit |= (abs(s)[np.asarray(vertices, int)].sum(0) > 0).A1
    return np.flatnonzero(hit)


def _edge_ratios(template, tiny: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The template's edges (m, 2), their 3-D over UV lengths (m,; 0 where the UV edge is
    ``≤ tiny``) and which UV edges are longer than ``tiny``."""
    e = edges(template.triangles)
    uv = np.asarray(template.uv, np.float64)
    d3 = np.linalg.norm(template.vertices[e[:, 0]] - template.vertices[e[:, 1]], axis=1)
    d2 = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    ok = d2 > tiny
    return e, np.where(ok, d3 / np.where(ok, d2, 1.0), 0.0), ok


def mm_per_uv(template) -> float:
    """Millimetres per unit of the template's parameter domain (median edge ratio)."""
    _, ratio, ok = _edge_ratios(template, 0.0)
    return float(np.median(ratio[ok]))


def local_mm_per_uv(template) -> np.ndarray:
    """Per vertex, millimetres per parameter unit (n,): the mean over its edges of the 3-D
    length over the UV length (degenerate UV edges left out; the median ratio where a vertex
    has none). On the kit's chart it spans 100–5 000 mm per unit (nostrils and eyelids
    compressed)."""
    e, ratio, ok = _edge_ratios(template, 1e-12)
    n = template.n_vertices
    total = np.bincount(e[:, 0], ratio, n) + np.bincount(e[:, 1], ratio, n)
    count = np.bincount(e[:, 0], ok, n) + np.bincount(e[:, 1], ok, n)
    out = np.full(n, float(np.median(ratio[ok])))
    out[count > 0] = total[count > 0] / count[count > 0]
    return out


def procrustes(shapes: np.ndarray, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (no scale) generalised Procrustes: rotations (N, 3, 3) and translations (N, 3)
    with ``aligned = shape @ R.T + t``."""
    x = np.asarray(shapes, np.float64)
    rot = np.tile(np.eye(3), (len(x), 1, 1))
    trans = np.zeros((len(x), 3))
    for _ in range(iterations):
        aligned = x @ rot.transpose(0, 2, 1) + trans[:, None]
        rot, trans, _ = kabsch(x, aligned.mean(0))
    return rot, trans


class _Run:
    """The state of one optimisation (what a checkpoint holds)."""

    def __init__(self, db: FaceDatabase, opt: CorrespondenceOptions,
                 initial: np.ndarray | None = None):
        if not db.is_complete:
            raise FacespaceError("correspondence optimisation needs a complete database "
                                 "(every identity in every expression)")
        tpl = db.template
        if tpl.uv is None or len(tpl.uv) != tpl.n_vertices:
            raise FacespaceError("the template has no UV parameters")
        if "outer" not in tpl.boundary_loops:
            raise FacespaceError("the template has no outer boundary loop")
        self.db, self.opt = db, opt
        self.n = tpl.n_vertices
        self.shapes = np.asarray(db.shapes, np.float64).reshape(-1, self.n, 3)
        self.count = len(self.shapes)
        uv = np.asarray(tpl.uv, np.float64)
        lo, hi = uv.min(0), uv.max(0)
        margin = opt.domain_margin * (hi - lo)
        self.box = (lo - margin, hi + margin)
        self.mapping = make_mapping(opt.mapping, uv, tpl.triangles, self.shapes, self.box,
                                    opt.grid_resolution)
        fixed = ring(tpl.triangles, self.n, tpl.boundary_loops["mouth"]) \
            if "mouth" in tpl.boundary_loops else np.zeros(0, int)
        self.free = np.setdiff1d(np.arange(self.n), fixed)
        outer = np.zeros(self.n, bool)
        outer[ring(tpl.triangles, self.n, tpl.boundary_loops["outer"])] = True
        slack = opt.outer_boundary_mm / mm_per_uv(tpl)
        lo_b = np.tile(self.box[0], (self.n, 1))
        hi_b = np.tile(self.box[1], (self.n, 1))
        lo_b[outer] = np.maximum(lo_b[outer], uv[outer] - slack)
        hi_b[outer] = np.minimum(hi_b[outer], uv[outer] + slack)
        self.bounds = Bounds(lo_b[self.free].ravel(), hi_b[self.free].ravel())
        # the solver's variables: z = α × scale (mm-like units where scaled_parameters)
        self.scale = np.repeat(local_mm_per_uv(tpl)[self.free], 2) if opt.scaled_parameters \
            else np.ones(2 * len(self.free))
        self.solver_bounds = Bounds(self.bounds.lb * self.scale, self.bounds.ub * self.scale)
        self.regulariser = BiLaplacianEnergy(
            tpl.triangles, self.n, uv=uv if opt.regularizer == "mean-value" else None)
        self.initial = None if initial is None else self._initial(initial)
        self.alpha = np.tile(uv, (self.count, 1, 1)) if initial is None else self.initial.copy()
        start = self.shapes if initial is None else np.stack(
            [self.mapping.points(q, self.alpha[q]) for q in range(self.count)])
        self.rot, self.trans = procrustes(start, opt.procrustes_iterations)
        aligned = start @ self.rot.transpose(0, 2, 1) + self.trans[:, None]
        d2, d3 = db.n_identities, db.n_expressions
        cube = aligned.reshape(d2, d3, self.n, 3)
        self.energy = CompactnessEnergy(cube, (opt.delta, opt.delta)) if opt.method == \
            "multilinear" else CompactnessEnergy.pca(cube, opt.delta)
        self.reg = np.array([self._reg(q, start[q])[0] for q in range(self.count)])
        gt = db.ground_truth.get("gt_shapes")
        self.truth = None if gt is None else np.asarray(gt, np.float64).reshape(self.shapes.shape)
        self.iteration, self.position, self.log = 1, 0, []
        self.order = self.permutation(1)

    def _initial(self, initial: np.ndarray) -> np.ndarray:
        """Validated starting parameters (N, n, 2) within the bounds."""
        a = np.asarray(initial, np.float64)
        shape = (self.db.n_identities, self.db.n_expressions, self.n, 2)
        if a.shape not in (shape, (self.count, self.n, 2)):
            raise FacespaceError(f"initial parameters must have shape {shape}, got {a.shape}")
        a = a.reshape(self.count, self.n, 2)
        if not np.isfinite(a).all():
            raise FacespaceError("the initial parameters contain NaN or infinite values")
        lo = self.bounds.lb.reshape(-1, 2)
        hi = self.bounds.ub.reshape(-1, 2)
        free = a[:, self.free]
        if (free < lo - 1e-12).any() or (free > hi + 1e-12).any():
            raise FacespaceError("initial parameters lie outside the parameter domain's box "
                                 "(or beyond the outer boundary's slack)")
        return a

    def permutation(self, iteration: int) -> np.ndarray:
        return np.random.default_rng([self.opt.seed, iteration]).permutation(self.count)

    def total(self) -> tuple[float, float, float]:
        ec = self.energy.value()
        er = float(self.reg.sum())
        return self.opt.compactness_weight * ec + self.opt.regularization_weight * er, ec, er

    def record(self, iteration: int, seconds: float) -> dict:
        """The log entry of an iteration: energies and, where the database knows its true
        correspondence, the vertices' distances to where they belong (mean, median; mm)."""
        e, ec, er = self.total()
        entry = {"iteration": iteration, "energy": e, "compactness_energy": ec,
                 "regularization_energy": er, "seconds": seconds}
        if self.truth is not None:
            d = np.linalg.norm(np.stack([self.mapping.points(q, self.alpha[q])
                                         for q in range(self.count)]) - self.truth, axis=-1)
            entry["correspondence_error_mm"] = {"mean": float(d.mean()),
                                                "median": float(np.median(d))}
        return entry

    def _reg(self, q: int, local: np.ndarray) -> tuple[float, np.ndarray]:
        """E_R of shape ``q`` at its vertices ``local`` (own frame; rotation invariant) and its
        gradient there."""
        if self.opt.regularizer == "displacement":
            return self.regulariser.value_and_gradient(local - self.shapes[q])
        if self.opt.regularizer == "mean-shape":
            r = self.rot[q]
            v, g = self.regulariser.value_and_gradient(local @ r.T + self.trans[q]
                                                       - self.others_mean(q))
            return v, g @ r
        return self.regulariser.value_and_gradient(local)

    def others_mean(self, q: int) -> np.ndarray:
        """The mean of the other shapes, aligned (n, 3) mm."""
        return ((self.energy.total - self.energy.x[q]) / (self.count - 1)).reshape(-1, 3)

    def aligned(self, q: int, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x, jac = self.mapping.points_and_jacobian(q, alpha)
        r = self.rot[q]
        return x @ r.T + self.trans[q], np.einsum("ij,njk->nik", r, jac)

    def objective(self, q: int):
        """E and ∇E of shape ``q`` as a function of the solver's variables
        (:meth:`variables`), the other shapes fixed."""
        w_r, w_c = self.opt.regularization_weight, self.opt.compactness_weight
        base = self.alpha[q].copy()
        free = self.free

        r, t = self.rot[q], self.trans[q]

        scale = self.scale

        def fun(z: np.ndarray) -> tuple[float, np.ndarray]:
            a = base.copy()
            a[free] = (z / scale).reshape(-1, 2)
            local, jac = self.mapping.points_and_jacobian(q, a)
            vc, gc = self.energy.value_and_gradient(q, local @ r.T + t)
            vr, gr = self._reg(q, local)
            g = w_c * (gc @ r) + w_r * gr                # ∂E/∂x in the shape's own frame
            ga = np.einsum("nij,ni->nj", jac, g)         # J_vᵀ ∂E/∂x_v (eq. A.1)
            return (w_c * vc + w_r * (vr + self.reg.sum() - self.reg[q]),
                    ga[free].ravel() / scale)

        return fun

    def variables(self, q: int) -> np.ndarray:
        """Shape ``q``'s free parameters as the solver's variables (2·free,): α × scale."""
        return self.alpha[q][self.free].ravel() * self.scale

    def optimise_shape(self, q: int) -> None:
        opt = self.opt
        for _ in range(opt.runs_per_shape):
            objective = self.objective(q)
            z0 = self.variables(q)
            start = objective(z0)
            f0 = start[0]

            def fun(z, objective=objective, z0=z0, start=start):
                # the solver's first call is at z0: the value above, not a second evaluation
                return (start[0], start[1].copy()) if np.array_equal(z, z0) else objective(z)

            res = self._minimize(fun, z0)
            if res.success or res.fun < f0:
                self.alpha[q][self.free] = (res.x / self.scale).reshape(-1, 2)
            # rigid re-alignment (no scale) of the shape to the mean of the others
            x, _ = self.aligned(q, self.alpha[q])
            r, t, _ = kabsch(x, self.others_mean(q))
            self.commit(q, self.alpha[q], r @ self.rot[q], r @ self.trans[q] + t)

    def _minimize(self, fun, z0: np.ndarray):
        """One L-BFGS-B run of at most ``evaluations_per_run`` evaluations from ``z0`` within
        the box (``lazy_bounds``: first without it; within it only where that result leaves
        the box)."""
        opt = self.opt
        options = {"maxfun": opt.evaluations_per_run, "maxcor": opt.maxcor,
                   "ftol": opt.factr * np.finfo(float).eps, "gtol": opt.pgtol}
        lb, ub = self.solver_bounds.lb, self.solver_bounds.ub
        if opt.lazy_bounds:
            res = minimize(fun, z0, jac=True, method="L-BFGS-B", options=options)
            if (res.x >= lb).all() and (res.x <= ub).all():
                return res
        return minimize(fun, z0, jac=True, method="L-BFGS-B", bounds=self.solver_bounds,
                        options=options)

    def commit(self, q: int, alpha: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> None:
        """Set shape ``q``'s parameters (n, 2) and rigid alignment; update the energies."""
        self.alpha[q], self.rot[q], self.trans[q] = alpha, rot, trans
        local = self.mapping.points(q, self.alpha[q])
        self.energy.update(q, local @ self.rot[q].T + self.trans[q])
        self.reg[q] = self._reg(q, local)[0]

    def optimised(self, q: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Shape ``q`` optimised against the current state, which is left as it was: its new
        parameters, rotation and translation (for :meth:`commit`, here or in a replica)."""
        e = self.energy
        i, j = divmod(q, e.d3)
        saved = (self.alpha[q].copy(), self.rot[q].copy(), self.trans[q].copy(),
                 float(self.reg[q]), e.gram.copy(), e.total.copy(), e.x[q].copy(),
                 e.y[q].copy(), e.identity_sums[i].copy(), e.expression_sums[j].copy(),
                 self.mapping.cache[q].copy() if hasattr(self.mapping, "cache") else None)
        self.optimise_shape(q)
        out = (self.alpha[q].copy(), self.rot[q].copy(), self.trans[q].copy())
        (self.alpha[q], self.rot[q], self.trans[q], self.reg[q], e.gram, e.total, e.x[q],
         e.y[q], e.identity_sums[i], e.expression_sums[j], cache) = saved
        if cache is not None:
            self.mapping.cache[q] = cache
        return out

    # -- checkpoints ------------------------------------------------------------------------
    def fingerprint(self) -> str:
        h = hashlib.sha256(np.ascontiguousarray(self.shapes, np.float64).tobytes())
        h.update(json.dumps(asdict(self.opt), sort_keys=True).encode())
        if self.initial is not None:
            h.update(np.ascontiguousarray(self.initial).tobytes())
        return h.hexdigest()

    def state(self) -> dict[str, np.ndarray]:
        """Everything the run has changed since it was built (the checkpoint's arrays)."""
        return dict(fingerprint=np.array(self.fingerprint()), alpha=self.alpha, rot=self.rot,
                    trans=self.trans, reg=self.reg, gram=self.energy.gram,
                    total=self.energy.total, x=self.energy.x, reference=self.energy.reference,
                    identity_sums=self.energy.identity_sums,
                    expression_sums=self.energy.expression_sums,
                    iteration=np.array(self.iteration), position=np.array(self.position),
                    order=self.order, log=np.array(json.dumps(self.log)),
                    **({"cache": self.mapping.cache} if hasattr(self.mapping, "cache") else {}))

    def save(self, path: Path) -> None:
        save_npz(path, format=np.array(CHECKPOINT_FORMAT), version=np.array(CHECKPOINT_VERSION),
                 **self.state())

    def restore(self, path: Path) -> None:
        self.load_state(load_value(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION,
                                   lambda a: {k: a[k] for k in a}), path)

    def load_state(self, a: dict, source: Path | None = None) -> None:
        """Take over a :meth:`state` (copies); ``source`` names it in the error."""
        if str(a["fingerprint"]) != self.fingerprint():
            raise FacespaceError("the checkpoint belongs to another database or other options",
                                 source)
        self.alpha, self.rot, self.trans = (np.array(a[k]) for k in ("alpha", "rot", "trans"))
        self.reg = np.array(a["reg"])
        self.energy.gram, self.energy.total = np.array(a["gram"]), np.array(a["total"])
        self.energy.x, self.energy.reference = np.array(a["x"]), np.array(a["reference"])
        self.energy.y = self.energy.x - self.energy.reference
        self.energy.identity_sums = np.array(a["identity_sums"])
        self.energy.expression_sums = np.array(a["expression_sums"])
        self.iteration, self.position = int(a["iteration"]), int(a["position"])
        self.order = np.array(a["order"])
        self.log = json.loads(str(a["log"]))
        if "cache" in a and hasattr(self.mapping, "cache"):
            self.mapping.cache = np.array(a["cache"])


@single_threaded
def optimize_correspondence(db: FaceDatabase, options: CorrespondenceOptions | None = None, *,
                            checkpoint: str | Path | None = None, resume: bool = False,
                            progress: Progress = None, scheduler: str | None = None,
                            initial_parameters: np.ndarray | None = None,
                            **overrides) -> CorrespondenceResult:
    """Optimise the correspondence of a complete registered database (thesis chapter 6).

    Parameters
    ----------
    db : FaceDatabase
        ``d2 × d3`` shapes (mm), a template with UVs and an outer (and mouth) boundary loop.
    options : CorrespondenceOptions, optional
        ``overrides`` replace single fields (``iterations=3``, ``method="pca"`` …).
    checkpoint : path, optional
        A folder: ``state.npz`` is written after every shape.
    resume : bool
        Continue from ``checkpoint``'s state (same database and options).
    progress : callable(iteration, iterations, shape, shapes, energy), optional
    scheduler : str, optional
        With ``parallel_shapes`` K > 1: the address of a dask scheduler to use instead of a
        local cluster of K single-threaded worker processes.
    initial_parameters : ndarray, shape (I, E, n, 2), optional
        Where every vertex starts in the template's UV domain (default: the template's UVs,
        i.e. the registration as given). The surfaces stay those of ``db``: this is the
        thesis's §6.2.3 protocol, a disturbed parametrisation of the same registered surfaces
        (:func:`facespace.groupwise.noise.parameter_noise`). The mouth 1-ring keeps its
        starting parameters.

    Returns
    -------
    CorrespondenceResult

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.groupwise import optimize_correspondence
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=2, drift_mm=1.0)
    >>> r = optimize_correspondence(db.subset(range(4), [0, 3, 6]), iterations=1,
    ...                             runs_per_shape=1, evaluations_per_run=3)
    >>> r.iterations[-1]["energy"] < r.iterations[0]["energy"]
    True
    """
    base = options or CorrespondenceOptions()
    opt = CorrespondenceOptions(**{**asdict(base), **overrides})
    run = _Run(db, opt, initial_parameters)
    state = Path(checkpoint) / "state.npz" if checkpoint else None
    if resume:
        if state is None or not state.exists():
            raise FacespaceError("--resume needs a checkpoint folder with a state.npz",
                                 checkpoint)
        run.restore(state)
    if not run.log:
        run.log.append(run.record(0, 0.0))
    t0 = time.perf_counter()
    with ExitStack() as stack:
        pool = stack.enter_context(ShapePool(run, opt.parallel_shapes, scheduler)) \
            if opt.parallel_shapes > 1 and run.iteration <= opt.iterations else None
        _schedule(run, opt, pool, state, progress, t0)
    d2, d3 = db.n_identities, db.n_expressions
    out = np.stack([run.mapping.points(q, run.alpha[q]) for q in range(run.count)])
    result_db = FaceDatabase(out.reshape(d2, d3, run.n, 3).astype(np.float32), db.present,
                             db.identity_ids, db.expression_names, db.expression_intensities,
                             db.template, db.ground_truth)
    return CorrespondenceResult(result_db, run.alpha.reshape(d2, d3, run.n, 2), run.log, opt)


def _schedule(run: _Run, opt: CorrespondenceOptions, pool: ShapePool | None,
              state: Path | None, progress: Progress, t0: float) -> None:
    """The iterations: shape by shape (or ``K`` shapes at a time on ``pool``), a checkpoint
    after each."""
    while run.iteration <= opt.iterations:
        while run.position < run.count:
            if pool is None:
                run.optimise_shape(int(run.order[run.position]))
                run.position += 1
            else:
                group = run.order[run.position:run.position + opt.parallel_shapes]
                pool.step(group)
                run.position += len(group)
            if progress:
                progress(run.iteration, opt.iterations, run.position, run.count, run.total()[0])
            if run.position == run.count:
                run.log.append(run.record(run.iteration, time.perf_counter() - t0))
                run.iteration += 1
                run.position = 0
                run.order = run.permutation(run.iteration)
            if state is not None:
                run.save(state)
            if run.position == 0:
                break


__all__ = ["METHODS", "CorrespondenceOptions", "CorrespondenceResult", "local_mm_per_uv",
           "optimize_correspondence", "procrustes"]
