"""Synthetic registered population: the project's stand-in for BU-3DFE.

Identities are drawn from the kit's identity modes (weights ~ N(0, σ²I), σ = ``identity_scale``).
Every recipe blendshape is carried onto each identity by deformation transfer, so an expression
looks different on different faces (the data is multilinear, not additive). Each person performs
each expression in their own way: a per-(person, expression) *style* (each recipe weight scaled
by ``1 + style_sd·N(0,1)``), *asymmetry* (``_L`` weights × (1 + a), ``_R`` × (1 − a),
``a ~ N(0, asymmetry_sd)``) and *gain* (``exp(N(0, gain_sd))``), shared by the intensity levels of
that expression. Level ``k`` of ``K`` has intensity ``k / K`` (BU-3DFE has K = 4 levels).
Besides the six prototypical expressions, one-sided ones (``happiness-left``, see
:data:`~facespace.synth.recipes.ONE_SIDED`) can be requested with ``expressions``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..data.kit import FaceKit, load_kit
from ..errors import FacespaceError
from .deformation_transfer import DeformationTransfer, _frames, deformation_gradients
from .recipes import PROTOTYPICAL, recipe_blendshapes, recipe_for, split_expression


@dataclass(frozen=True)
class PopulationSpec:
    """Parameters of :func:`synthesize_population` (defaults documented there)."""

    identities: int = 30
    intensities: int = 4
    seed: int = 0
    expressions: tuple[str, ...] = PROTOTYPICAL
    identity_scale: float = 1.0
    identity_modes: int = 100
    style_sd: float = 0.15
    asymmetry_sd: float = 0.08
    gain_sd: float = 0.12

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


def expression_weights(spec: PopulationSpec, rng: np.random.Generator, names: tuple[str, ...]
                       ) -> tuple[list[str], np.ndarray]:
    """Blendshape weights of one person: labels and array (1 + X·K, len(names)).

    Column order: neutral, then for each expression its intensity levels 1..K.
    """
    labels = ["neutral"]
    rows = [np.zeros(len(names))]
    for expr in spec.expressions:
        recipe = recipe_for(expr, names)
        style = {k: max(0.0, 1.0 + spec.style_sd * rng.standard_normal()) for k in recipe}
        a = spec.asymmetry_sd * rng.standard_normal()
        gain = float(np.exp(spec.gain_sd * rng.standard_normal()))
        for level in range(1, spec.intensities + 1):
            w = np.zeros(len(names))
            for k, base in recipe.items():
                side = 1.0 + a if k.endswith("_L") else 1.0 - a if k.endswith("_R") else 1.0
                w[names.index(k)] = base * style[k] * side * gain * level / spec.intensities
            rows.append(np.clip(w, 0.0, 1.0))
            labels.append(f"{expr}_{level}")
    return labels, np.stack(rows)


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
        Further fields of :class:`PopulationSpec` (``identity_scale``, ``style_sd``,
        ``asymmetry_sd``, ``gain_sd``, ``expressions``, ``identity_modes``). ``expressions``
        (default the six prototypical ones, X = 6) may name any of
        :data:`~facespace.synth.recipes.EXPRESSIONS`, e.g. ``("happiness-left", "surprise")``.

    Returns
    -------
    FaceDatabase
        Shapes (I, 1 + XK, 6706, 3) in mm, and ground truth: ``identity_coefficients``
        (I, 100), ``expression_weights`` (I, E, 53) (kit blendshape activations),
        ``landmarks`` (I, E, L, 3) at the template's named landmarks and ``landmark_names``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=3, intensities=2, seed=0)
    >>> db.shapes.shape
    (3, 13, 6706, 3)
    >>> db.expression_labels[:3]
    ('neutral', 'anger_1', 'anger_2')
    """
    spec = PopulationSpec(identities=identities, intensities=intensities, seed=seed, **options)
    spec.validate()
    kit = kit or load_kit()
    tpl = kit.template
    names = kit.expression_names
    n_modes = min(spec.identity_modes, len(kit.identity_modes))
    sources = _source_gradients(kit)
    used_idx = sources[0]
    shapes, ids, weights, labels = [], [], [], None
    for i in range(spec.identities):
        rng = np.random.default_rng([spec.seed, i])
        w_id = np.zeros(len(kit.identity_modes))
        w_id[:n_modes] = spec.identity_scale * rng.standard_normal(n_modes)
        neutral, _, deltas = identity_expression_basis(w_id, kit, sources)
        labels, w = expression_weights(spec, rng, names)
        shapes.append(neutral[None] + np.tensordot(w[:, used_idx], deltas, 1))
        ids.append(w_id)
        weights.append(w)
        if progress:
            progress(i + 1, spec.identities)
    shapes = np.stack(shapes).astype(np.float32)
    enames = [lab.rsplit("_", 1)[0] if lab != "neutral" else "neutral" for lab in labels]
    eint = [0 if lab == "neutral" else int(lab.rsplit("_", 1)[1]) for lab in labels]
    lm_names = list(tpl.landmarks)
    gt = dict(
        identity_coefficients=np.stack(ids),
        expression_weights=np.stack(weights),
        landmarks=shapes[:, :, tpl.landmark_indices(lm_names)],
        landmark_names=np.array(lm_names),
        blendshape_names=np.array(names),
        seed=np.array(spec.seed),
    )
    return FaceDatabase(shapes, np.ones(shapes.shape[:2], bool),
                        [f"S{i:03d}" for i in range(spec.identities)], enames, eint, tpl, gt)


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
    ident = np.asarray(identity, float)
    if ident.ndim != 1 or len(ident) > len(w_id) or not np.isfinite(ident).all():
        raise FacespaceError(f"identity weights must be at most {len(w_id)} finite numbers")
    w_id[: len(ident)] = ident
    if isinstance(blendshapes, dict):
        w_ex = np.zeros(len(names))
        for k, v in blendshapes.items():
            w_ex[kit.expression_index(k)] = float(v)
    else:
        w_ex = np.asarray(blendshapes, float)
        if w_ex.shape != (len(names),):
            raise FacespaceError(f"blendshape weights must be {len(names)} numbers")
    neutral = kit.face(w_id)
    used = np.nonzero(w_ex)[0]
    if len(used) == 0:
        return neutral, w_ex
    base = kit.template.vertices
    dt = DeformationTransfer(neutral, kit.template.triangles)
    deltas = dt.transfer_deltas(base, kit.expression_modes[used].astype(np.float64))
    return neutral + np.tensordot(w_ex[used], deltas, 1), w_ex
