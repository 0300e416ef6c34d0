"""The six prototypical expressions as recipes of the kit's ARKit blendshapes.

Each recipe lists blendshape weights for the apex (intensity 1.0) of a prototypical expression,
built from its FACS action units (Ekman & Friesen's EMFACS prototypes; ARKit ↔ AU mapping of
the ICT-FaceKit documentation). ``_L``/``_R`` are the subject's left/right and always come in
pairs, so asymmetry can be added per person.

=========== ====================================== =============================================
expression  action units                           blendshapes (apex weight)
=========== ====================================== =============================================
anger       AU4 brow lowerer, AU5 upper lid        browDown .9, eyeWide .25, eyeSquint .5,
            raiser, AU7 lid tightener, AU23/24     mouthPress .6, mouthFrown .3, noseSneer .2,
            lip tightener / pressor                mouthShrugLower .3
disgust     AU9 nose wrinkler, AU10 upper lip      noseSneer .9, mouthUpperUp .6,
            raiser, AU15 lip corner depressor,     mouthShrugUpper .3, mouthFrown .4,
            AU16 lower lip depressor, AU4          mouthLowerDown .3, browDown .4,
                                                   cheekSquint .4
fear        AU1+2 brow raiser, AU4, AU5, AU7,      browInnerUp .8, browOuterUp .4, browDown .25,
            AU20 lip stretcher, AU26 jaw drop      eyeWide .8, mouthStretch .7, jawOpen .25
happiness   AU6 cheek raiser, AU12 lip corner      mouthSmile .9, cheekSquint .6, eyeSquint .3,
            puller (AU25 lips part)                mouthDimple .2, jawOpen .08
sadness     AU1 inner brow raiser, AU4, AU15,      browInnerUp .8, browDown .3, mouthFrown .8,
            AU17 chin raiser                       mouthShrugLower .4, mouthPress .2,
                                                   eyeSquint .15
surprise    AU1+2, AU5, AU26/27 jaw drop           browInnerUp .9, browOuterUp .9, eyeWide .9,
                                                   jawOpen .45, mouthFunnel .1
=========== ====================================== =============================================

One-sided (asymmetric) variants ``"<expression>-left"`` and ``"<expression>-right"`` (e.g.
``happiness-left``, listed in :data:`ONE_SIDED`) use the same recipe with only the ``_L`` (or
``_R``) half of each split pair; central blendshapes (``jawOpen``, ``mouthFunnel``, ...) keep
their weight. They are not separate table rows: :func:`recipe_for` derives them.
"""
from __future__ import annotations

from ..errors import FacespaceError

PROTOTYPICAL = ("anger", "disgust", "fear", "happiness", "sadness", "surprise")

#: Side of a one-sided expression name -> suffix of the kit blendshapes it keeps.
SIDES: dict[str, str] = {"left": "_L", "right": "_R"}

#: The twelve one-sided expressions, ``anger-left``, ``anger-right``, ... (subject's side).
ONE_SIDED: tuple[str, ...] = tuple(f"{e}-{s}" for e in PROTOTYPICAL for s in SIDES)

#: Every expression name that :func:`recipe_for` accepts.
EXPRESSIONS: tuple[str, ...] = PROTOTYPICAL + ONE_SIDED

#: Apex blendshape weights; a name without side suffix means both ``_L`` and ``_R`` if the kit
#: has the split pair, else the single (central) blendshape.
RECIPES: dict[str, dict[str, float]] = {
    "anger": {"browDown": 0.9, "eyeWide": 0.25, "eyeSquint": 0.5, "mouthPress": 0.6,
              "mouthFrown": 0.3, "noseSneer": 0.2, "mouthShrugLower": 0.3},
    "disgust": {"noseSneer": 0.9, "mouthUpperUp": 0.6, "mouthShrugUpper": 0.3,
                "mouthFrown": 0.4, "mouthLowerDown": 0.3, "browDown": 0.4, "cheekSquint": 0.4},
    "fear": {"browInnerUp": 0.8, "browOuterUp": 0.4, "browDown": 0.25, "eyeWide": 0.8,
             "mouthStretch": 0.7, "jawOpen": 0.25},
    "happiness": {"mouthSmile": 0.9, "cheekSquint": 0.6, "eyeSquint": 0.3, "mouthDimple": 0.2,
                  "jawOpen": 0.08},
    "sadness": {"browInnerUp": 0.8, "browDown": 0.3, "mouthFrown": 0.8, "mouthShrugLower": 0.4,
                "mouthPress": 0.2, "eyeSquint": 0.15},
    "surprise": {"browInnerUp": 0.9, "browOuterUp": 0.9, "eyeWide": 0.9, "jawOpen": 0.45,
                 "mouthFunnel": 0.1},
}


#: Secondary action units that some people add to an expression and others omit, with the
#: probability that a person shows each (drawn once per person and expression). The entries are
#: part of :data:`RECIPES` (at their apex weight there); an entry absent here is shown by
#: everyone. The probabilities follow the observation that prototypical displays are
#: incomplete in most people: in posed and spontaneous happiness the Duchenne squint (AU6/7) is
#: shown by roughly half to two thirds of people, the jaw drop (AU26/27) of surprise by most but
#: not all, and anger with pressed lips (AU23/24) versus parted lips splits the population
#: (Ekman & Friesen 1978; Matsumoto et al. 2008, "Facial expressions of emotion", Handbook of
#: Emotions, on the incomplete and variable AU combinations of real displays).
OPTIONAL: dict[str, dict[str, float]] = {
    "anger": {"mouthPress": 0.55, "mouthFrown": 0.5, "mouthShrugLower": 0.4, "eyeWide": 0.5},
    "disgust": {"cheekSquint": 0.6, "mouthFrown": 0.5, "mouthLowerDown": 0.5,
                "mouthShrugUpper": 0.5, "browDown": 0.7},
    "fear": {"mouthStretch": 0.7, "jawOpen": 0.5, "browDown": 0.5},
    "happiness": {"eyeSquint": 0.6, "cheekSquint": 0.75, "jawOpen": 0.5, "mouthDimple": 0.5},
    "sadness": {"browDown": 0.6, "mouthShrugLower": 0.6, "mouthPress": 0.4, "eyeSquint": 0.5},
    "surprise": {"jawOpen": 0.7, "mouthFunnel": 0.5},
}


def expand_recipe(recipe: dict[str, float], names: tuple[str, ...], side: str | None = None
                  ) -> dict[str, float]:
    """Map recipe entries to kit blendshape names (``browDown`` -> ``browDown_L``, ``_R``).

    Parameters
    ----------
    recipe : dict
        Recipe entry -> apex weight (unitless, 0..1), e.g. ``RECIPES["happiness"]``.
    names : tuple of str
        The kit's blendshape names (``FaceKit.expression_names``).
    side : {None, "left", "right"}
        ``None``: both halves of every split pair. ``"left"`` / ``"right"``: only the ``_L`` /
        ``_R`` half (an entry that names the other side explicitly is dropped); central
        blendshapes are kept either way.

    Returns
    -------
    dict
        Kit blendshape name -> weight.
    """
    if side is not None and side not in SIDES:
        raise FacespaceError(f"unknown side {side!r} (known: {', '.join(SIDES)})")
    keep = tuple(SIDES.values()) if side is None else (SIDES[side],)
    other = tuple(x for x in SIDES.values() if x not in keep)
    out: dict[str, float] = {}
    for k, w in recipe.items():
        if f"{k}_L" in names and f"{k}_R" in names:
            for suffix in keep:
                out[f"{k}{suffix}"] = w
        elif k in names:
            if not k.endswith(other):
                out[k] = w
        else:
            raise KeyError(f"blendshape {k!r} not in the kit")
    return out


def split_expression(name: str) -> tuple[str, str | None]:
    """Prototypical expression and side of an expression name.

    ``"happiness"`` -> ``("happiness", None)``, ``"happiness-left"`` -> ``("happiness",
    "left")``. Raises :class:`~facespace.errors.FacespaceError` for a name not in
    :data:`EXPRESSIONS`.
    """
    if name not in EXPRESSIONS:
        raise FacespaceError(f"unknown expression {name!r} (known: {', '.join(EXPRESSIONS)})")
    base, _, side = name.partition("-")
    return base, side or None


def recipe_for(name: str, names: tuple[str, ...]) -> dict[str, float]:
    """Kit blendshape weights at the apex of a prototypical or one-sided expression.

    Parameters
    ----------
    name : str
        One of :data:`EXPRESSIONS` (``"surprise"``, ``"happiness-left"``, ...).
    names : tuple of str
        The kit's blendshape names.

    Returns
    -------
    dict
        Kit blendshape name -> apex weight (unitless).
    """
    base, side = split_expression(name)
    return expand_recipe(RECIPES[base], names, side)


def optional_probabilities(name: str, names: tuple[str, ...]) -> dict[str, float]:
    """Kit blendshape -> probability that a person shows it, for the optional entries of an
    expression (:data:`OPTIONAL`); the two halves of a split pair share one draw (see
    :func:`action_unit`). Blendshapes not listed are always shown."""
    base, _ = split_expression(name)
    table = OPTIONAL.get(base, {})
    out = {}
    for k in recipe_for(name, names):
        au = action_unit(k)
        if au in table:
            out[k] = table[au]
    return out


def action_unit(blendshape: str) -> str:
    """The action unit (recipe entry) of a kit blendshape: ``browDown_L`` -> ``browDown``."""
    return blendshape[:-2] if blendshape.endswith(("_L", "_R")) else blendshape


def recipe_blendshapes(names: tuple[str, ...]) -> list[str]:
    """All kit blendshapes used by any recipe, in kit order.

    One-sided expressions use subsets of their two-sided recipe's blendshapes, so they add
    nothing here (deformation transfer of this set covers them); they are included anyway.
    """
    used: set[str] = set()
    for e in EXPRESSIONS:
        used |= set(recipe_for(e, names))
    return [n for n in names if n in used]
