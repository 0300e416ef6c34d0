"""Synthetic registered population: the project's stand-in for BU-3DFE, made as hard as one.

Calibrated (issue #11) so that its statistics match what the thesis measured on BU-3DFE
(§4.2.2: 30 identity components hold 86 %, 7 expression components 85 % of the variance):
``style_sd``, ``capture_sd``, ``drift_mm`` and ``drift_shared`` were chosen on a validation
population (seed 555, ``benchmarks/calibrate_world.py``), where they give 84.5 % and 86.5 %;
see ``facespace synth stats`` and BENCHMARKS.md for the numbers of test populations. The drift
does most of it: without drift (``drift_mm = 0``) the same people give 94 % and 98 %. Every variation is
one a real registered database has; there is no i.i.d. per-vertex noise.

People
    Kit identity weights are Student-t with ``identity_df = 5`` degrees of freedom, scaled to
    unit variance (heavier tails than the kit's Gaussian: some faces are far from the mean), and
    every person gets **identity detail** beyond the kit's 100-mode span: a multi-scale
    displacement along the normals (:func:`~facespace.synth.fields.identity_detail`; RMS
    ``detail_mm = (0.9, 0.45, 0.2)`` mm at correlation lengths of roughly 24, 12 and 6 mm,
    ``detail_iterations = (80, 20, 5)``), strongest on nose (×1.5), chin (×1.3), cheeks and
    brows, faded to zero at the mesh boundaries, so an unseen person is not exactly
    representable by a model of others.
Performances
    Every recipe blendshape is carried onto each identity (with its detail) by deformation
    transfer, so an expression looks different on different faces. Each person performs each
    expression their own way: optional secondary AUs are shown or omitted with the documented
    probabilities of :data:`~facespace.synth.recipes.OPTIONAL` (happiness with or without the
    Duchenne squint, surprise with or without the jaw drop, anger with or without pressed
    lips …); each AU gets a log-normal gain (``style_sd = 0.35``, median 1, i.e. one person's
    AU is commonly 0.7–1.4 × another's), the expression a log-normal gain (``gain_sd = 0.15``)
    and a left/right asymmetry (``asymmetry_sd = 0.12``); every capture (intensity level) is
    posed anew, with a log-normal jitter per AU (``capture_sd = 0.5``).
Intensity levels
    Level ``K`` (the apex) shows every AU at its gain. Lower levels are **not** scaled copies:
    each AU follows its own activation curve (:func:`activation`) with an onset threshold
    ~ U(0, ``onset_max = 0.35``) of the relative intensity, a saturation point ~ U(0.75, 1) (``saturation_spread = 0.25``) and
    a log-normal exponent (``curve_sd = 0.5``), and the person's levels are shifted in time
    (``timing_sd = 0.08``), so at level 1 some AUs are still off and others nearly saturated.
Registration drift
    The stored ``shapes`` are what template fitting leaves (``drift_mm = 2.0`` mm mean): each
    shape slid within its own true surface by a smooth tangential field (correlation length
    ~30 mm, ``drift_iterations = 120``), ``drift_outer_gain = 3`` × larger at the outer
    boundary than inside, none on the mouth boundary's 1-ring, independently per shape
    (``drift_shared = 0``; a part of the variance can be shared by all shapes of a person) —
    the correspondence drift that thesis chapter 6 removes. Our own NICP, registering clean
    simulated 3dMD scans (``--registered-by nicp``), leaves more (mean vertex distance to the
    true correspondence 3.7 mm, median 3.0 mm on 8 × 7 faces, BENCHMARKS.md). The true faces are kept as ``ground_truth["gt_shapes"]``; scans and
    sequences always show the true surface. ``drift_mm = 0`` stores the true faces as shapes.

Besides the six prototypical expressions, one-sided ones (``happiness-left``, see
:data:`~facespace.synth.recipes.ONE_SIDED`) can be requested with ``expressions``.
"""
from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ..data.database import FaceDatabase
from ..data.kit import FaceKit, load_kit
from ..errors import FacespaceError, check_numbers
from ..geometry.sliding import UVLocator, apply_sliding, slide, uv_jacobians
from .deformation_transfer import DeformationTransfer, _frames, deformation_gradients
from .fields import (
    Smoother,
    drift_fields,
    drift_profile,
    identity_detail,
    ring_distance,
    smoothstep,
)
from .recipes import (
    PROTOTYPICAL,
    action_unit,
    optional_probabilities,
    recipe_blendshapes,
    recipe_for,
    split_expression,
)


@dataclass(frozen=True)
class PopulationSpec:
    """Parameters of :func:`synthesize_population` (lengths in mm; defaults documented there
    and in the module docstring)."""

    identities: int = 30
    intensities: int = 4
    seed: int = 0
    expressions: tuple[str, ...] = PROTOTYPICAL
    identity_scale: float = 1.0
    identity_modes: int = 100
    identity_df: float = 5.0
    style_sd: float = 0.35
    asymmetry_sd: float = 0.12
    gain_sd: float = 0.15
    optional_aus: bool = True
    onset_max: float = 0.35
    saturation_spread: float = 0.25
    curve_sd: float = 0.5
    timing_sd: float = 0.08
    capture_sd: float = 0.5
    detail_mm: tuple[float, float, float] = (0.9, 0.45, 0.2)
    detail_iterations: tuple[int, int, int] = (80, 20, 5)
    drift_mm: float = 2.0
    drift_shared: float = 0.0
    drift_iterations: int = 120
    drift_outer_gain: float = 3.0

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.identities < 1:
            raise FacespaceError("--identities must be at least 1")
        if not 1 <= self.intensities <= 4:
            raise FacespaceError("--intensities must be between 1 and 4 (as in BU-3DFE)")
        if isinstance(self.expressions, str) or not self.expressions:
            raise FacespaceError("expressions must be a non-empty sequence of names")
        for name in self.expressions:
            split_expression(name)           # FacespaceError listing the known names
        if len(set(self.expressions)) != len(self.expressions):
            raise FacespaceError(f"repeated expressions in {', '.join(self.expressions)}")
        check_numbers(self, nonnegative=("identity_scale", "style_sd", "asymmetry_sd",
                                          "gain_sd", "onset_max", "saturation_spread",
                                          "curve_sd", "timing_sd", "capture_sd",
                                          "drift_mm", "drift_shared"))
        if not (self.identity_df > 2 or self.identity_df == np.inf):
            raise FacespaceError(f"identity_df must be > 2 (or inf for Gaussian identities), "
                                 f"got {self.identity_df}")
        if not 0 <= self.onset_max < 1 or not 0 <= self.drift_shared <= 1 \
                or not self.onset_max < 1 - self.saturation_spread:
            raise FacespaceError("onset_max must be in [0, 1 - saturation_spread) and "
                                 "drift_shared in [0, 1]")
        if len(self.detail_mm) != len(self.detail_iterations) or any(
                not np.isfinite(a) or a < 0 for a in self.detail_mm):
            raise FacespaceError("detail_mm needs one finite RMS >= 0 per detail scale")


def activation(u: np.ndarray | float, onset: float, saturation: float, exponent: float
               ) -> np.ndarray:
    """Activation of one action unit at relative intensity ``u`` ∈ [0, 1], in [0, 1].

    ``0`` below the ``onset`` threshold, ``1`` from ``saturation`` on, and
    ``((u − onset)/(saturation − onset))^exponent`` between: an AU switches on late
    (onset), saturates early, or grows slower or faster than linearly, so a lower intensity
    level is not a scaled copy of the apex.
    """
    x = np.clip((np.asarray(u, float) - onset) / max(saturation - onset, 1e-9), 0.0, 1.0)
    return x ** exponent


def expression_weights(spec: PopulationSpec, rng: np.random.Generator, names: tuple[str, ...]
                       ) -> tuple[list[str], np.ndarray]:
    """Blendshape weights of one person: labels and array (1 + X·K, len(names)).

    Column order: neutral, then for each expression its intensity levels 1..K. Per person and
    expression: which optional AUs are shown (:data:`~facespace.synth.recipes.OPTIONAL`), a
    log-normal gain per AU (``style_sd``) and per expression (``gain_sd``), an asymmetry per
    expression (``asymmetry_sd``, ``_L`` × (1 + a), ``_R`` × (1 − a)), and per AU an
    activation curve over the levels (:func:`activation`: onset ~ U(0, ``onset_max``),
    saturation ~ U(1 − ``saturation_spread``, 1), exponent log-normal with sd ``curve_sd``, and a per-person timing
    shift of the level's relative intensity, sd ``timing_sd``), and every capture (level) a
    log-normal jitter per AU (``capture_sd``: each level is posed anew, as in BU-3DFE). Both
    halves of a split pair share AU gain, curve and jitter (up to the asymmetry).
    """
    labels = ["neutral"]
    rows = [np.zeros(len(names))]
    K = spec.intensities
    for expr in spec.expressions:
        recipe = recipe_for(expr, names)
        optional = optional_probabilities(expr, names) if spec.optional_aus else {}
        aus = sorted({action_unit(k) for k in recipe})
        au_rng = {au: rng.random(6) for au in aus}
        au_norm = {au: rng.standard_normal(2) for au in aus}
        a = spec.asymmetry_sd * rng.standard_normal()
        gain = float(np.exp(spec.gain_sd * rng.standard_normal() - spec.gain_sd ** 2 / 2))
        shift = spec.timing_sd * rng.standard_normal()
        for level in range(1, K + 1):
            w = np.zeros(len(names))
            capture = {au: float(np.exp(spec.capture_sd * z - spec.capture_sd ** 2 / 2))
                       for au, z in zip(aus, rng.standard_normal(len(aus)))}
            for k, base in recipe.items():
                au = action_unit(k)
                r, z = au_rng[au], au_norm[au]
                if k in optional and r[0] >= optional[k]:
                    continue                                   # this person omits the AU
                g = np.exp(spec.style_sd * z[0] - spec.style_sd ** 2 / 2)
                onset = spec.onset_max * r[1]
                sat = 1.0 - spec.saturation_spread * r[2]
                expo = float(np.exp(spec.curve_sd * z[1]))
                u = level / K if level == K else level / K + shift
                act = activation(u, onset, sat, expo) if level < K else 1.0
                side = 1.0 + a if k.endswith("_L") else 1.0 - a if k.endswith("_R") else 1.0
                w[names.index(k)] = base * g * side * gain * act * capture[au]
            rows.append(np.clip(w, 0.0, 1.0))
            labels.append(f"{expr}_{level}")
    return labels, np.stack(rows)


def identity_weights(spec: PopulationSpec, rng: np.random.Generator, modes: int,
                     n_modes: int) -> np.ndarray:
    """Kit identity weights (modes,) of one person: the first ``n_modes`` drawn i.i.d. with
    unit variance — Student-t with ``identity_df`` degrees of freedom (heavier tails than the
    kit's Gaussian; ``inf`` = Gaussian) — times ``identity_scale``."""
    w = np.zeros(modes)
    z = rng.standard_normal(n_modes)
    if np.isfinite(spec.identity_df):
        nu = spec.identity_df
        z = z * np.sqrt((nu - 2) / rng.chisquare(nu, n_modes))
    w[:n_modes] = spec.identity_scale * z
    return w


def _source_gradients(kit: FaceKit) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the recipe blendshapes, their deformation gradients on the generic neutral
    (k, t, 3, 3) and mean displacements (k, 3): the same for every person."""
    tpl = kit.template
    names = kit.expression_names
    used_idx = np.array([names.index(n) for n in recipe_blendshapes(names)])
    base = tpl.vertices
    rest_inv = np.linalg.inv(_frames(base, tpl.triangles))
    src_deltas = kit.expression_modes[used_idx].astype(np.float64)
    grads = np.stack([deformation_gradients(base, base + d, tpl.triangles, rest_inv)
                      for d in src_deltas])
    return used_idx, grads, src_deltas.mean(1)


def identity_expression_basis(identity: np.ndarray, kit: FaceKit | None = None,
                              sources: tuple | None = None, detail: np.ndarray | None = None
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A person's neutral face and their blendshape displacements by deformation transfer.

    Returns ``(neutral (n, 3) mm, used (k,) blendshape indices, deltas (k, n, 3) mm)``: the
    face with blendshape weights ``w`` (53,) is ``neutral + w[used] @ deltas`` (as in the
    population, so sequences of a database subject match its shapes exactly).
    """
    kit = kit or load_kit()
    used_idx, grads, mean_disp = sources or _source_gradients(kit)
    w_id = np.zeros(len(kit.identity_modes))
    ident = np.asarray(identity, float)
    w_id[:len(ident)] = ident
    neutral = kit.face(w_id)
    if detail is not None:
        neutral = neutral + detail
    dt = DeformationTransfer(neutral, kit.template.triangles)
    return neutral, used_idx, dt.apply_gradients(grads, mean_disp) - neutral


def person_basis(db: FaceDatabase, identity: int, kit: FaceKit | None = None,
                 sources: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The true (undrifted) face basis of database subject ``identity``.

    Returns ``(neutral (n, 3) mm, used (k,) blendshape indices, deltas (k, n, 3) mm)``: the
    subject's true face with kit blendshape weights ``w`` (53,) is ``neutral + w[used] @ deltas``.
    Includes the subject's identity detail beyond the kit's span
    (``ground_truth["identity_detail"]``, (I, n, 3) mm) where the database has it; the
    expression deltas are transferred onto the detailed neutral, as in the population.
    """
    gt = db.ground_truth
    if "identity_coefficients" not in gt:
        raise FacespaceError("the database has no generating coefficients (ground truth): "
                             "it was not made by `facespace synth population`")
    kit = kit or load_kit()
    detail = gt.get("identity_detail")
    return identity_expression_basis(
        np.asarray(gt["identity_coefficients"][identity], float), kit, sources,
        None if detail is None else np.asarray(detail[identity], float))


def synthesize_population(identities: int = 30, intensities: int = 4, seed: int = 0, *,
                          kit: FaceKit | None = None,
                          progress: Callable[[int, int], None] | None = None,
                          **options) -> FaceDatabase:
    """Make a registered database of ``identities`` × (neutral + X expressions × ``intensities``).

    Parameters
    ----------
    identities : int
        Number of people ``I``.
    intensities : int
        Intensity levels ``K`` per expression (1..4).
    seed : int
        Person ``i`` is generated from ``default_rng([seed, i])``, so the first people of a
        larger population equal a smaller one with the same seed.
    kit : FaceKit, optional
        Defaults to the embedded kit.
    progress : callable(done, total), optional
    **options
        Further fields of :class:`PopulationSpec` (see the module docstring for each default
        and why): ``identity_scale``, ``identity_df``, ``identity_modes``, ``style_sd``,
        ``asymmetry_sd``, ``gain_sd``, ``optional_aus``, ``onset_max``, ``curve_sd``,
        ``timing_sd``, ``detail_mm``, ``detail_iterations``, ``drift_mm``, ``drift_shared``,
        ``drift_iterations``, ``drift_outer_gain``, ``expressions``. ``expressions`` (default
        the six prototypical ones, X = 6) may name any of
        :data:`~facespace.synth.recipes.EXPRESSIONS`, e.g. ``("happiness-left", "surprise")``.

    Returns
    -------
    FaceDatabase
        Shapes (I, 1 + XK, 6706, 3) in mm — as registered, i.e. with the correspondence drift
        of ``drift_mm`` — and ground truth: ``gt_shapes`` (the same faces in true
        correspondence, only when ``drift_mm > 0``), ``identity_coefficients`` (I, 100),
        ``identity_detail`` (I, 6706, 3) mm (normal displacement of each neutral beyond the
        kit's span), ``expression_weights`` (I, E, 53) (kit blendshape activations),
        ``landmarks`` (I, E, L, 3) at the template's named landmarks of the true shapes,
        ``landmark_names``, ``drift_mm`` and ``population_spec`` (JSON of the spec).

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=3, intensities=2, seed=0)
    >>> db.shapes.shape
    (3, 13, 6706, 3)
    >>> db.expression_labels[:3]
    ('neutral', 'anger_1', 'anger_2')
    >>> db.ground_truth["gt_shapes"].shape          # the true correspondence
    (3, 13, 6706, 3)
    """
    spec = PopulationSpec(identities=identities, intensities=intensities, seed=seed, **options)
    gen = PopulationGenerator(spec, kit)
    tpl = gen.kit.template
    names = gen.kit.expression_names
    shapes, true_shapes, ids, weights, details, labels = [], [], [], [], [], None
    for i in range(spec.identities):
        person = gen.person(i)
        labels, w = person.labels, person.weights
        true = person.faces(w)                                                 # (E, n, 3)
        true_shapes.append(true.astype(np.float32))
        if spec.drift_mm > 0:
            shapes.append(gen.drifted(i, true))
        ids.append(person.identity)
        weights.append(w)
        details.append(person.detail.astype(np.float32))
        if progress:
            progress(i + 1, spec.identities)
    true_arr = np.stack(true_shapes)
    shapes_arr = np.stack(shapes).astype(np.float32) if shapes else true_arr
    enames = [lab.rsplit("_", 1)[0] if lab != "neutral" else "neutral" for lab in labels]
    eint = [0 if lab == "neutral" else int(lab.rsplit("_", 1)[1]) for lab in labels]
    lm_names = list(tpl.landmarks)
    gt = dict(
        identity_coefficients=np.stack(ids),
        identity_detail=np.stack(details),
        expression_weights=np.stack(weights),
        landmarks=true_arr[:, :, tpl.landmark_indices(lm_names)],
        landmark_names=np.array(lm_names),
        blendshape_names=np.array(names),
        seed=np.array(spec.seed),
        drift_mm=np.array(float(spec.drift_mm)),
        population_spec=np.array(json.dumps(asdict(spec))),
    )
    if shapes:
        gt["gt_shapes"] = true_arr
    return FaceDatabase(shapes_arr, np.ones(shapes_arr.shape[:2], bool),
                        [f"S{i:03d}" for i in range(spec.identities)], enames, eint, tpl, gt)


#: Second/third entropy words of the per-person identity-detail and drift generators
#: (``default_rng([seed, i, word])``): streams apart from the person's own ``[seed, i]``.
_DETAIL_STREAM = 0x1DE7A11
_DRIFT_STREAM = 0xD21F7
#: Rings over which the identity detail fades in from the mesh boundaries.
DETAIL_BOUNDARY_RINGS = 6


@dataclass(frozen=True, eq=False)
class Person:
    """One synthetic person: kit identity weights (100,), identity detail (n, 3) mm, the
    expression labels and blendshape weights (E, 53) of their performances, and their true
    face basis (``neutral`` (n, 3) mm, ``used`` (k,), ``deltas`` (k, n, 3) mm)."""

    identity: np.ndarray
    detail: np.ndarray
    labels: list[str]
    weights: np.ndarray
    neutral: np.ndarray
    used: np.ndarray
    deltas: np.ndarray

    def faces(self, weights: np.ndarray) -> np.ndarray:
        """True faces (E, n, 3) mm for blendshape weights (E, 53)."""
        return self.neutral[None] + np.tensordot(np.asarray(weights)[:, self.used],
                                                 self.deltas, 1)


class PopulationGenerator:
    """The steps of :func:`synthesize_population` for one :class:`PopulationSpec`, with the
    per-template work (deformation-transfer sources, smoothing operator, boundary fades, drift
    profile, texture-map locator) done once; ``person(i)`` and ``drifted(i, faces)`` are what
    the population is made of (also used to calibrate the world, ``benchmarks/``)."""

    def __init__(self, spec: PopulationSpec, kit: FaceKit | None = None):
        spec.validate()
        self.spec = spec
        self.kit = kit or load_kit()
        tpl = self.kit.template
        tri, n = tpl.triangles, tpl.n_vertices
        self.sources = _source_gradients(self.kit)
        self.smoother = Smoother(tri, n)
        loops = tpl.boundary_loops
        boundary = np.concatenate([np.asarray(v) for v in loops.values()]) if loops \
            else np.zeros(0, np.int64)
        self.fade = smoothstep(ring_distance(tri, n, boundary) / DETAIL_BOUNDARY_RINGS) \
            if len(boundary) else np.ones(n)
        outer = np.asarray(loops.get("outer", np.zeros(0, np.int64)))
        mouth = np.asarray(loops.get("mouth", np.zeros(0, np.int64)))
        self.profile = drift_profile(tri, n, outer, mouth, spec.drift_outer_gain)
        self._locator: UVLocator | None = None

    def person(self, i: int, spec: PopulationSpec | None = None) -> Person:
        """Person ``i`` (``default_rng([seed, i])``); ``spec`` may change the performance
        fields (the identity comes from ``self.spec``'s seed and identity fields)."""
        kit, tpl = self.kit, self.kit.template
        w_id, labels, w = self.performance(i, spec)
        detail = identity_detail(kit.face(w_id), tpl.triangles, tpl.vertex_region,
                                 tpl.region_names, self.fade,
                                 tuple(zip(self.spec.detail_iterations, self.spec.detail_mm)),
                                 self.smoother,
                                 np.random.default_rng([self.spec.seed, i, _DETAIL_STREAM]))
        neutral, used, deltas = identity_expression_basis(w_id, kit, self.sources, detail)
        return Person(w_id, detail, labels, w, neutral, used, deltas)

    def performance(self, i: int, spec: PopulationSpec | None = None
                    ) -> tuple[np.ndarray, list[str], np.ndarray]:
        """Person ``i``'s identity weights (100,), expression labels and blendshape weights
        (E, 53) — cheap, without the face basis; ``spec`` may change the performance fields."""
        kit = self.kit
        rng = np.random.default_rng([self.spec.seed, i])
        n_modes = min(self.spec.identity_modes, len(kit.identity_modes))
        w_id = identity_weights(self.spec, rng, len(kit.identity_modes), n_modes)
        labels, w = expression_weights(spec or self.spec, rng, kit.expression_names)
        return w_id, labels, w

    def drift_fields(self, i: int, count: int, neutral: np.ndarray) -> np.ndarray:
        """Person ``i``'s ``count + 1`` unit drift fields (shared first), (count + 1, n, 3)."""
        tpl = self.kit.template
        return drift_fields(neutral, tpl.triangles, self.profile, self.smoother,
                            self.spec.drift_iterations, count + 1,
                            np.random.default_rng([self.spec.seed, i, _DRIFT_STREAM]))

    def drifted(self, i: int, true: np.ndarray, drift_mm: float | None = None,
                shared: float | None = None, normalise: bool = True) -> np.ndarray:
        """Person ``i``'s faces (E, n, 3) as a template fitting registers them: each slid
        within its own true surface by a smooth tangential drift of mean length ``drift_mm``
        (a part ``shared`` of the variance common to all of the person's shapes, the rest per
        shape), constructed on the person's neutral ``true[0]`` and carried to each shape
        through the texture map (:func:`~facespace.synth.fields.slide`). ``normalise=False``
        scales the mixed unit fields by ``drift_mm`` without renormalising each shape's mean
        drift (calibration: pure shared or pure own drift)."""
        spec = self.spec
        drift_mm = spec.drift_mm if drift_mm is None else drift_mm
        shared = spec.drift_shared if shared is None else shared
        tpl = self.kit.template
        if self._locator is None:
            self._locator = UVLocator(tpl.uv, tpl.triangles)
        neutral = np.asarray(true[0], float)
        fields = self.drift_fields(i, len(true), neutral)
        jac = uv_jacobians(neutral, tpl.uv, tpl.triangles)
        out = np.empty(np.shape(true), np.float32)
        for e in range(len(true)):
            field = np.sqrt(shared) * fields[0] + np.sqrt(1 - shared) * fields[e + 1]
            if normalise:
                field *= drift_mm / max(float(np.linalg.norm(field, axis=1).mean()), 1e-300)
            else:
                field *= drift_mm
            t, lam = slide(neutral, tpl.uv, jac, self._locator, tpl.triangles, field)
            out[e] = apply_sliding(true[e], tpl.triangles, t, lam)
        return out


def face_from_coefficients(identity: np.ndarray, blendshapes: dict[str, float] | np.ndarray,
                           kit: FaceKit | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A face in template topology from kit identity weights and blendshape weights.

    Blendshapes are carried onto the identity by deformation transfer, as in the population.
    ``blendshapes`` is a dict name -> weight or an array of all 53 weights. Returns
    ``(face (n, 3) mm, blendshape weights (53,))``.
    """
    kit = kit or load_kit()
    names = kit.expression_names
    w_id = np.zeros(len(kit.identity_modes))
    try:
        ident = np.asarray(identity, float)
    except (TypeError, ValueError):
        raise FacespaceError("identity weights must be a list of numbers") from None
    if ident.ndim != 1 or len(ident) > len(w_id) or not np.isfinite(ident).all():
        raise FacespaceError(f"identity weights must be at most {len(w_id)} finite numbers")
    w_id[: len(ident)] = ident
    if isinstance(blendshapes, dict):
        w_ex = np.zeros(len(names))
        for k, v in blendshapes.items():
            if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) \
                    or not np.isfinite(v):
                raise FacespaceError(f"blendshape {str(k)[:40]!r} weight must be a finite "
                                     "number")
            w_ex[kit.expression_index(str(k))] = float(v)
    else:
        try:
            w_ex = np.asarray(blendshapes, float)
        except (TypeError, ValueError):
            raise FacespaceError("blendshape weights must be numbers") from None
        if w_ex.shape != (len(names),) or not np.isfinite(w_ex).all():
            raise FacespaceError(f"blendshape weights must be {len(names)} finite numbers")
    neutral = kit.face(w_id)
    if not np.isfinite(neutral).all():
        raise FacespaceError("identity weights give a face with non-finite coordinates (far "
                             "too large weights)")
    used = np.nonzero(w_ex)[0]
    if len(used) == 0:
        return neutral, w_ex
    base = kit.template.vertices
    dt = DeformationTransfer(neutral, kit.template.triangles)
    deltas = dt.transfer_deltas(base, kit.expression_modes[used].astype(np.float64))
    return neutral + np.tensordot(w_ex[used], deltas, 1), w_ex
