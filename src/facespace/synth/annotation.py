"""Manual landmark annotations of a synthetic database's faces.

Real registered databases come with landmarks that people placed on every scan (BU-3DFE: 83
per face; thesis §4.1.1 trains its landmark model on them). :func:`annotate_database` gives a
synthetic database the same: each face's landmarks at its *true* correspondence
(``ground_truth["gt_shapes"]``; the registration's drift does not move what an annotator sees),
moved by the documented, anisotropic annotation noise of
:data:`facespace.data.landmarks.ANNOTATION_NOISE` (along a contour more than across it) and
kept on the true surface — the noise model of the synthetic scanner's landmarks
(:func:`facespace.synth.scanner.annotate_landmarks`).
"""
from __future__ import annotations

import numpy as np

from ..data.database import FaceDatabase
from ..data.landmarks import landmark_set_names
from ..errors import FacespaceError
from .scanner import annotate_landmarks

__all__ = ["annotate_database"]


def annotate_database(db: FaceDatabase, landmark_set: str = "all", seed: int = 0,
                      noise_scale: float = 1.0) -> tuple[tuple[str, ...], np.ndarray]:
    """Annotated landmarks of every present face of a database.

    Parameters
    ----------
    db : FaceDatabase
        Registered faces; annotated where the database stores the true correspondence, else on
        the shapes themselves.
    landmark_set : {"all", "named", "mp68"}
        Which landmarks (:func:`facespace.data.landmarks.landmark_set_names`).
    seed : int
        Seed of the annotators' noise.
    noise_scale : float
        Multiplies the documented annotation sds (0: the exact landmark vertices).

    Returns
    -------
    names : tuple of str
        Landmark names, (L,).
    landmarks : ndarray, shape (I, E, L, 3)
        Annotated positions in mm, NaN for missing shapes.

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.synth.annotation import annotate_database
    >>> db = fs.synthesize_population(2, 1, seed=3)  # doctest: +SKIP
    >>> names, lm = annotate_database(db, "named", seed=1)  # doctest: +SKIP
    >>> lm.shape  # doctest: +SKIP
    (2, 7, 18, 3)
    """
    if noise_scale < 0 or not np.isfinite(noise_scale):
        raise FacespaceError(f"noise_scale must be a finite number ≥ 0, got {noise_scale}")
    names = landmark_set_names(db.template, landmark_set)
    if not names:
        raise FacespaceError(f"the template has no landmarks of the set {landmark_set!r}")
    rng = np.random.default_rng(seed)
    truth = db.true_shapes
    out = np.full((db.n_identities, db.n_expressions, len(names), 3), np.nan)
    for i, e in zip(*np.nonzero(db.present)):
        ann = annotate_landmarks(np.asarray(truth[i, e], float), db.template, names,
                                 noise_scale, rng)
        out[i, e] = np.array([ann[k] for k in names])
    return names, out
