"""Landmark-based facial expression recognition (thesis §4.4.4, §4.5.7; Mpiperis et al. 2008).

The thesis evaluates its spatial and temporal registration by classifying registered motion
sequences at their apex frame (the midpoint of the arc-length-resampled expression curve) with
a static recogniser trained on a registered static database (BU-3DFE): a sparse set of landmark
positions, the distance between two faces is the sum of squared distances of corresponding
landmarks, and classes are chosen by maximum likelihood (Mpiperis, Malassiotis and Strintzis
2008, "Bilinear models for 3-D face and facial expression recognition", IEEE TIFS 3(3)).

Here each class is a Gaussian with an isotropic covariance ``σ_c² I`` around its mean landmark
configuration, so the log-likelihood is a function of exactly that distance:
``log p(x | c) = −‖x − μ_c‖² / (2σ_c²) − (3L/2) log(2πσ_c²)`` (σ_c² estimated per class on the
training data). Configurations are rigidly aligned (Procrustes, Kabsch) to the mean training
configuration on landmarks that move little with expression.

facespace departure (option ``relative_to_neutral``, default on): the features are the landmark
*displacements* from the same subject's neutral face (the training database has a neutral of
every subject; at test time the registered sequence gives it, as the model reconstruction of
its identity in the neutral expression ``w3^ne`` or its first frame), which factors the
subject's identity out of the features. ``relative_to_neutral=False`` is the thesis' method.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..data.database import FaceDatabase
from ..data.template import Template
from ..errors import FacespaceError
from ..geometry.rigid import kabsch
from ..models.multilinear import MultilinearModel
from .registrations import RegisteredSequence, expression_name, load_registered_sequence
from .synthesis import _check_coefficients, apex_expression

__all__ = ["DEFAULT_CLASSES", "LandmarkExpressionClassifier", "MP68_STABLE", "confusion_matrix",
           "default_landmarks", "landmarks_from_vertices",
           "recognition_tables", "recognize_registrations", "sequence_apex", "TABLE_4_1_CLASSES",
           "APEX_RULES", "NEUTRAL_RULES", "TRAINING_RULES", "feature_noise_covariance",
           "model_space_database"]

#: The expression subset of thesis Table 4.1.
DEFAULT_CLASSES = ("anger", "happiness", "surprise")
#: Multi-PIE 68 points that move little with expression: nose bridge and base (27-35) and the
#: eye corners (36, 39, 42, 45); used for the rigid alignment by default.
MP68_STABLE = (27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 39, 42, 45)


def default_landmarks() -> tuple[str, ...]:
    """The default sparse landmark set: the 68 Multi-PIE / iBUG points ``mp68_00..mp68_67``
    (jaw line, brows, nose, eyes, outer and inner lip contours)."""
    return tuple(f"mp68_{i:02d}" for i in range(68))


def landmarks_from_vertices(template: Template, vertices: np.ndarray,
                            names: Sequence[str] | None = None) -> np.ndarray:
    """Read landmarks off registered faces at the template's landmark vertices.

    ``vertices`` (..., n, 3) in template topology gives (..., L, 3) mm; ``names`` default to
    :func:`default_landmarks`.
    """
    v = np.asarray(vertices, float)
    if v.ndim < 2 or v.shape[-2:] != (template.n_vertices, 3):
        raise FacespaceError(f"faces must be (..., {template.n_vertices}, 3) in template "
                             f"topology, got {v.shape}")
    return v[..., template.landmark_indices(default_landmarks() if names is None else names), :]


def training_levels(intensities: Sequence[int | str] | str | None
                    ) -> tuple[int, ...] | str | None:
    """Normalise the classifier's training ``intensities``: ``None`` or ``"apex"`` (each class's
    highest level), ``"all"`` (also one-element sequences ``["all"]``, ``["apex"]``, as a
    command line gives them) or integer levels (ints or their decimal strings)."""
    if intensities is None:
        return None
    if isinstance(intensities, str):
        intensities = [intensities]
    values = list(intensities)
    if values == ["all"]:
        return "all"
    if values == ["apex"]:
        return None
    try:
        levels = tuple(int(k) for k in values)
    except (TypeError, ValueError):
        levels = None
    if not levels or any(isinstance(k, float) and k != int(k) for k in values):
        raise FacespaceError(f"intensities takes integer levels, 'all' or 'apex', got "
                             f"{' '.join(map(str, values)) or 'nothing'}")
    return levels


def _apply(r: np.ndarray, t: np.ndarray, x: np.ndarray) -> np.ndarray:
    return np.einsum("nij,nkj->nki", r, x) + t[:, None]


@dataclass(frozen=True, eq=False)
class LandmarkExpressionClassifier:
    """Maximum-likelihood expression classifier on sparse landmarks (thesis §4.4.4).

    Build with :meth:`fit`; classify with :meth:`predict`.

    Attributes
    ----------
    classes : tuple of str
        Expression names, in the order of the rows of ``means_``.
    landmark_names : tuple of str
        The ``L`` landmarks expected by :meth:`predict`, in this order.
    alignment_names : tuple of str
        The subset used for the rigid alignment.
    relative_to_neutral : bool
        Features are displacements from the subject's neutral landmarks (facespace) rather
        than absolute aligned positions (thesis).
    intensities : tuple of tuple of int
        Training intensity levels used for each class.
    reference_ : ndarray, shape (L, 3)
        Procrustes target: mean aligned (neutral, in relative mode) training configuration, mm.
    means_ : ndarray, shape (C, L, 3)
        Class means of the features, mm.
    variances_ : ndarray, shape (C, L)
        Isotropic per-coordinate variance ``σ_cl²`` of each class and landmark, mm² (equal
        along a row without ``per_landmark_variance``, equal down a column with
        ``pooled_variance``).
    counts_ : ndarray of int, shape (C,)
        Training faces per class.
    precision_ : ndarray, shape (3L, 3L), or None
        With ``full_covariance``: the inverse of the pooled within-class covariance of the
        flattened features (shrunk towards ``variances_``), 1/mm²; else None.
    """

    classes: tuple[str, ...]
    landmark_names: tuple[str, ...]
    alignment_names: tuple[str, ...]
    relative_to_neutral: bool
    intensities: tuple[tuple[int, ...], ...]
    reference_: np.ndarray
    means_: np.ndarray
    variances_: np.ndarray
    counts_: np.ndarray
    precision_: np.ndarray | None = None

    # -- training ----------------------------------------------------------------------------
    @classmethod
    def fit(cls, db: FaceDatabase, classes: Sequence[str] = DEFAULT_CLASSES,
            landmarks: Sequence[str] | None = None, *,
            alignment_landmarks: Sequence[str] | None = None,
            relative_to_neutral: bool = True,
            intensities: Sequence[int] | str | None = "all",
            pooled_variance: bool = True, per_landmark_variance: bool = False,
            full_covariance: bool = False, shrinkage: float = 0.1,
            noise_covariance: np.ndarray | None = None,
            min_variance: float = 1e-8) -> "LandmarkExpressionClassifier":
        """Train on a registered static database (thesis: BU-3DFE).

        Parameters
        ----------
        db : FaceDatabase
            Registered faces ``(I, E, n, 3)``; missing shapes are skipped.
        classes : sequence of str
            Expression names (``db.expression_names``), at least two.
        landmarks : sequence of str, optional
            Landmark names (template vocabulary or ``mp68_XX``); default
            :func:`default_landmarks` (the 68 Multi-PIE points).
        alignment_landmarks : sequence of str, optional
            Subset of ``landmarks`` for the rigid alignment (at least 3). Default: the stable
            Multi-PIE points :data:`MP68_STABLE` among ``landmarks``, else the template's rigid
            landmarks among them, else all of ``landmarks``.
        relative_to_neutral : bool
            Use displacements from the subject's neutral face (default; needs a neutral
            expression in ``db``) instead of absolute positions (thesis).
        intensities : sequence of int, 'all', 'apex' or None
            Training intensity levels (see :func:`training_levels`): by default every level;
            ``None`` or ``'apex'``: only the highest level of each class.
        pooled_variance : bool
            One variance shared by all classes (then the rule is the nearest class mean in
            summed squared landmark distance; the default) instead of one per class.
            Validation (72 sequences of 12 people, ``benchmarks/validate_defaults.py
            recognition``): pooled, every level and the model's neutral 86.1 / 91.7 % on the
            two triplets of Table 4.1, per-class variance, apex only and the first frame (the
            previous defaults) 72.2 / 69.4 %.
        per_landmark_variance : bool
            One variance per landmark (pooled over the classes with ``pooled_variance``), so
            that landmarks varying more within a class (brows, chin, jaw contour) count less,
            instead of one for all landmarks (default). Validation, with pooled variance, every
            level and the model's neutral: on 72 sequences 88.9 / 94.4 % vs 86.1 / 91.7 %, on
            144 (24 validation people) 86.1 / 86.1 % vs 84.7 / 87.5 % — a tie, so the simpler
            rule stays the default.
        full_covariance : bool
            One full covariance of all landmark coordinates, pooled over the classes
            (linear discriminant analysis: landmarks that move together, e.g. along the jaw,
            count once), shrunk towards the isotropic pooled variance by ``shrinkage``
            (Ledoit-Wolf style ``(1 − λ) Σ + λ σ² I``), instead of independent landmarks.
            Needs ``pooled_variance``. Measured worse on validation sequences (324 of
            them, ``benchmarks/validate_defaults.py recognition``: −13 to −20 points on
            happiness/sadness/surprise): the training faces' within-class covariance, over
            every intensity level, is mostly how strongly the expression is performed.
        shrinkage : float
            ``λ`` in [0, 1] of ``full_covariance``.
        noise_covariance : ndarray, shape (3L, 3L), optional
            With ``full_covariance``: the covariance (mm²) of the errors that registration adds
            to the features (:func:`feature_noise_covariance`), added to the within-class
            covariance, so that directions in which registered faces scatter count less
            (facespace). On the true apex faces of 180 validation sequences the full
            covariance recognised every one, on their registrations 12–33 points fewer: the
            training faces' within-class covariance is small exactly where registration errors
            are large. With the noise added (estimated on other validation people, training on
            :func:`model_space_database`) 93–98 % and 90–92 % on the two triplets of Table 4.1,
            against the defaults' 93.3 / 86.7 % (``benchmarks/validate_defaults.py
            recognition``); on the test people, the noise from all validation registrations,
            94.4 / 84.4 % against 88.9 / 86.7 % (``benchmarks/bench_sequences.py --only
            recognition``; BENCHMARKS.md): better on one triplet, worse on the other, so it is
            an option, not the default.
        min_variance : float
            Floor of ``σ_cl²`` in mm².

        Returns
        -------
        LandmarkExpressionClassifier

        Examples
        --------
        >>> clf = LandmarkExpressionClassifier.fit(db)                      # doctest: +SKIP
        >>> x = clf.landmarks_of(db.template, faces)         # (N, 68, 3)    # doctest: +SKIP
        >>> clf.predict(x, clf.landmarks_of(db.template, neutral_faces))  # doctest: +SKIP
        array(['surprise', 'anger', ...], dtype='<U9')
        """
        classes = tuple(map(str, classes))
        if full_covariance and not pooled_variance:
            raise FacespaceError("full_covariance is pooled over the classes: it needs "
                                 "pooled_variance")
        if not 0.0 <= shrinkage <= 1.0:
            raise FacespaceError(f"shrinkage must be in [0, 1], got {shrinkage}")
        if noise_covariance is not None and not full_covariance:
            raise FacespaceError("noise_covariance is added to the full covariance: it needs "
                                 "full_covariance")
        if len(classes) < 2 or len(set(classes)) != len(classes):
            raise FacespaceError(f"need at least two distinct classes, got {list(classes)}")
        unknown = [c for c in classes if c not in db.expression_names]
        if unknown:
            raise FacespaceError(f"expression(s) {', '.join(unknown)} not in the database "
                                 f"(have: {', '.join(sorted(set(db.expression_names)))})")
        tpl = db.template
        names = tuple(default_landmarks() if landmarks is None else map(str, landmarks))
        tpl.landmark_indices(names)                                    # validates the names
        align = _alignment_names(tpl, names, alignment_landmarks)
        ne = db.neutral_index
        if relative_to_neutral and ne is None:
            raise FacespaceError("relative_to_neutral needs a 'neutral' expression in the "
                                 "database")
        names_arr = np.array(db.expression_names)
        levels = training_levels(intensities)
        levels_used, cols = [], []
        for c in classes:
            js = np.flatnonzero(names_arr == c)
            have = db.expression_intensities[js]
            if levels is None:
                want = {int(have.max())}
            elif levels == "all":
                want = set(map(int, have))
            else:
                want = set(levels)
            sel = js[np.isin(have, sorted(want))]
            if len(sel) == 0:
                raise FacespaceError(f"no {c!r} faces at intensity {sorted(want)} in the "
                                     f"database (have {sorted(set(map(int, have)))})")
            levels_used.append(tuple(sorted(int(k) for k in db.expression_intensities[sel])))
            cols.append(sel)
        idx = tpl.landmark_indices(names)
        lm = db.shapes[:, :, idx].astype(np.float64)                   # (I, E, L, 3)
        ok = db.present if ne is None or not relative_to_neutral \
            else db.present & db.present[:, ne:ne + 1]
        faces, labels, neutrals = [], [], []
        for k, sel in enumerate(cols):
            ii, jj = np.nonzero(ok[:, sel])
            faces.append(lm[ii, sel[jj]])
            labels.append(np.full(len(ii), k))
            if relative_to_neutral:
                neutrals.append(lm[ii, ne])
        x, y = np.concatenate(faces), np.concatenate(labels)
        counts = np.bincount(y, minlength=len(classes))
        if (counts == 0).any():
            raise FacespaceError("no training faces for "
                                 f"{', '.join(c for c, n in zip(classes, counts) if n == 0)}")
        a_idx = np.array([names.index(k) for k in align])
        base = np.concatenate(neutrals) if relative_to_neutral else x
        reference = _procrustes_mean(base, a_idx)
        proto = cls(classes, names, align, bool(relative_to_neutral),
                    tuple(levels_used), reference, np.zeros((len(classes),) + x.shape[1:]),
                    np.ones(len(classes)), counts)
        f = proto._features(x, np.concatenate(neutrals) if relative_to_neutral else None)
        means = np.stack([f[y == k].mean(0) for k in range(len(classes))])
        sq = ((f - means[y]) ** 2).sum(2)                               # (N, L) mm²
        if not per_landmark_variance:
            sq = np.repeat(sq.mean(1, keepdims=True), len(names), axis=1)
        if pooled_variance:
            var = np.repeat(sq.mean(0)[None] / 3, len(classes), axis=0)
        else:
            var = np.stack([sq[y == k].mean(0) / 3 for k in range(len(classes))])
        var = np.maximum(var, min_variance)
        precision = None
        if full_covariance:
            r = (f - means[y]).reshape(len(f), -1)                    # (N, 3L) mm
            cov = r.T @ r / len(r)
            target = np.repeat(var[0], 3)                              # σ² per coordinate
            cov = (1 - shrinkage) * cov + shrinkage * np.diag(target)
            if noise_covariance is not None:
                noise = np.asarray(noise_covariance, float)
                if noise.shape != cov.shape or not np.isfinite(noise).all():
                    raise FacespaceError(f"noise_covariance must be a finite {cov.shape} "
                                         f"array for {len(names)} landmarks, got shape "
                                         f"{noise.shape}")
                cov = cov + 0.5 * (noise + noise.T)
            precision = np.linalg.inv(cov + min_variance * np.eye(len(cov)))
        return cls(classes, names, align, bool(relative_to_neutral), tuple(levels_used),
                   reference, means, var, counts, precision)

    # -- features ----------------------------------------------------------------------------
    @property
    def _alignment_index(self) -> np.ndarray:
        return np.array([self.landmark_names.index(k) for k in self.alignment_names])

    def _check(self, x, what) -> np.ndarray:
        x = np.asarray(x, float)
        if x.ndim == 2:
            x = x[None]
        shape = (len(self.landmark_names), 3)
        if x.ndim != 3 or x.shape[1:] != shape:
            raise FacespaceError(f"{what} must be (N, {shape[0]}, 3) in the order of "
                                 f"landmark_names, got {x.shape}")
        if not np.isfinite(x).all():
            raise FacespaceError(f"{what} contain NaN or infinite coordinates")
        return x

    def _features(self, landmarks: np.ndarray, neutral: np.ndarray | None) -> np.ndarray:
        """Aligned features (N, L, 3): positions, or displacements from the neutral."""
        a = self._alignment_index
        if not self.relative_to_neutral:
            r, t, _ = kabsch(landmarks[:, a], self.reference_[a])
            return _apply(r, t, landmarks)
        # expression onto the subject's own neutral, then the displacement into the mean frame
        re, te, _ = kabsch(landmarks[:, a], neutral[:, a])
        disp = _apply(re, te, landmarks) - neutral
        rn, _, _ = kabsch(neutral[:, a], self.reference_[a])
        return np.einsum("nij,nkj->nki", rn, disp)

    def features(self, landmarks: np.ndarray, neutral_landmarks: np.ndarray | None = None
                 ) -> np.ndarray:
        """The classifier's features of landmark sets (N, L, 3) mm, shape (N, L, 3)."""
        x = self._check(landmarks, "landmarks")
        n = None
        if self.relative_to_neutral:
            if neutral_landmarks is None:
                raise FacespaceError("this classifier uses displacements from the neutral "
                                     "face: give the subjects' neutral landmarks")
            n = self._check(neutral_landmarks, "neutral landmarks")
            if len(n) == 1 and len(x) > 1:
                n = np.repeat(n, len(x), axis=0)
            if len(n) != len(x):
                raise FacespaceError(f"{len(x)} landmark sets but {len(n)} neutral sets")
        return self._features(x, n)

    # -- classification ----------------------------------------------------------------------
    def log_likelihoods(self, landmarks: np.ndarray,
                        neutral_landmarks: np.ndarray | None = None) -> np.ndarray:
        """Gaussian log-likelihood of each class, shape (N, C).

        ``log p(x | c) = Σ_l [−D_cl / (2σ_cl²) − (3/2) log(2πσ_cl²)]`` with ``D_cl`` the
        squared distance (mm²) of landmark ``l`` of the features from the class mean; with
        ``full_covariance`` ``−½ (x − μ_c)ᵀ Σ⁻¹ (x − μ_c) − ½ log det(2πΣ)`` over the flattened
        features.
        """
        f = self.features(landmarks, neutral_landmarks)
        if self.precision_ is not None:
            r = (f[:, None] - self.means_[None]).reshape(len(f), len(self.classes), -1)
            maha = np.einsum("nci,ij,ncj->nc", r, self.precision_, r)
            logdet = -np.linalg.slogdet(self.precision_)[1] + len(self.precision_) * np.log(
                2 * np.pi)
            return -0.5 * maha - 0.5 * logdet
        d = ((f[:, None] - self.means_[None]) ** 2).sum(3)             # (N, C, L) mm²
        var = self.variances_
        return (-(d / (2 * var[None])).sum(2)
                - 1.5 * np.log(2 * np.pi * var).sum(1)[None])

    def predict(self, landmarks: np.ndarray, neutral_landmarks: np.ndarray | None = None
                ) -> np.ndarray:
        """Maximum-likelihood class of each landmark set.

        Parameters
        ----------
        landmarks : ndarray, shape (N, L, 3) or (L, 3)
            Landmarks in mm in the order of :attr:`landmark_names` (any rigid pose).
        neutral_landmarks : ndarray, shape (N, L, 3) or (L, 3), optional
            The same subjects' neutral landmarks (required when ``relative_to_neutral``).

        Returns
        -------
        ndarray of str, shape (N,)
        """
        ll = self.log_likelihoods(landmarks, neutral_landmarks)
        return np.array(self.classes)[ll.argmax(1)]

    def landmarks_of(self, template: Template, vertices: np.ndarray) -> np.ndarray:
        """:func:`landmarks_from_vertices` with this classifier's landmark names."""
        return landmarks_from_vertices(template, vertices, self.landmark_names)

    def report(self) -> dict:
        """Training summary for JSON reports."""
        return {"classes": list(self.classes), "landmarks": list(self.landmark_names),
                "alignment_landmarks": list(self.alignment_names),
                "relative_to_neutral": self.relative_to_neutral,
                "training_intensities": {c: list(k) for c, k in zip(self.classes,
                                                                     self.intensities)},
                "training_faces": {c: int(n) for c, n in zip(self.classes, self.counts_)},
                "class_sigma_mm": {c: float(np.sqrt(v.mean())) for c, v in
                                   zip(self.classes, self.variances_)},
                "landmark_sigma_mm": {n: float(np.sqrt(v)) for n, v in
                                      zip(self.landmark_names, self.variances_.mean(0))},
                "full_covariance": self.precision_ is not None}


def _alignment_names(tpl: Template, names: tuple[str, ...], given) -> tuple[str, ...]:
    if given is not None:
        align = tuple(map(str, given))
        missing = [k for k in align if k not in names]
        if missing:
            raise FacespaceError(f"alignment landmarks {', '.join(missing)} are not among the "
                                 "classifier's landmarks")
    else:
        align = tuple(f"mp68_{i:02d}" for i in MP68_STABLE if f"mp68_{i:02d}" in names)
        if len(align) < 3:
            align = tuple(k for k in names if k in tpl.rigid_landmarks)
        if len(align) < 3:
            align = names
    if len(set(align)) < 3:
        raise FacespaceError(f"rigid alignment needs at least 3 landmarks, got {len(align)}")
    return align


def _procrustes_mean(x: np.ndarray, a: np.ndarray, iterations: int = 5) -> np.ndarray:
    """Generalised Procrustes mean (L, 3) of configurations (N, L, 3), rigid, on subset ``a``."""
    ref = x[0]
    for _ in range(iterations):
        r, t, _ = kabsch(x[:, a], ref[a])
        ref = _apply(r, t, x).mean(0)
    return ref


def feature_noise_covariance(classifier: "LandmarkExpressionClassifier",
                             landmarks: np.ndarray, neutral_landmarks: np.ndarray | None,
                             true_landmarks: np.ndarray,
                             true_neutral_landmarks: np.ndarray | None,
                             shrinkage: float = 0.3) -> np.ndarray:
    """Covariance of the feature errors that registration makes, from sequences with a known
    truth (e.g. simulated validation sequences), for ``noise_covariance``.

    The errors ``e_k = x(registered apex k) − x(true apex k)`` of the classifier's features
    (:meth:`LandmarkExpressionClassifier.features`), centred, their covariance shrunk towards
    its diagonal: ``(1 − shrinkage) C + shrinkage diag(C)`` (a few hundred sequences estimate
    a 3L × 3L matrix).

    Parameters
    ----------
    classifier : LandmarkExpressionClassifier
        Gives the features (landmarks, alignment).
    landmarks, neutral_landmarks : ndarray, shape (N, L, 3)
        The registered apex faces' landmarks and their neutral faces' (mm; neutrals needed
        when the classifier is ``relative_to_neutral``).
    true_landmarks, true_neutral_landmarks : ndarray, shape (N, L, 3)
        The same sequences' true apex and neutral landmarks (mm).
    shrinkage : float
        In [0, 1]; on the validation sequences 0.1 and 0.3 tied (five-fold and two-fold
        cross-validation over people, ``benchmarks/validate_defaults.py recognition``).

    Returns
    -------
    ndarray, shape (3L, 3L)
        mm².

    Examples
    --------
    >>> base = LandmarkExpressionClassifier.fit(db, full_covariance=True)  # doctest: +SKIP
    >>> noise = feature_noise_covariance(base, reg_apex, reg_neutral,         # doctest: +SKIP
    ...                                  true_apex, true_neutral)
    >>> clf = LandmarkExpressionClassifier.fit(db, full_covariance=True,      # doctest: +SKIP
    ...                                        shrinkage=0.0, noise_covariance=noise)
    """
    if not 0.0 <= shrinkage <= 1.0:
        raise FacespaceError(f"shrinkage must be in [0, 1], got {shrinkage}")
    est = classifier.features(landmarks, neutral_landmarks)
    true = classifier.features(true_landmarks, true_neutral_landmarks)
    if len(est) != len(true) or len(est) < 2:
        raise FacespaceError(f"need at least two registered faces with their truths, got "
                             f"{len(est)} and {len(true)}")
    e = (est - true).reshape(len(est), -1)
    e = e - e.mean(0)
    cov = e.T @ e / len(e)
    return (1 - shrinkage) * cov + shrinkage * np.diag(np.diag(cov))


#: What :func:`recognize_registrations` trains the classifier on: the registered training
#: ``faces`` themselves (thesis) or their projections onto the ``model`` (the space in which the
#: registered sequences' faces lie).
TRAINING_RULES = ("faces", "model")


def model_space_database(model: MultilinearModel, db: FaceDatabase) -> FaceDatabase:
    """The training faces as the model represents them, as a registered sequence's are.

    A sequence registration gives faces ``f(w2, w3,t)`` of the model: one identity, an
    expression per frame, its neutral face ``f(w2, w3^ne)``. A classifier trained on the raw
    training faces sees variation those faces cannot have (detail beyond the model's span,
    other expression directions than its ``m3``). With the default isotropic rule this ties
    with the raw faces on 180 validation sequences (93.3 / 87.8 % against 93.3 / 86.7 %); the
    noise-aware full covariance needs it (``noise_covariance`` of
    :meth:`LandmarkExpressionClassifier.fit`). Here each person's faces are projected jointly
    (:meth:`MultilinearModel.project_person`: one identity, the neutral face at ``w3^ne``) and
    replaced by their reconstructions, the neutral face by ``f(w2, w3^ne)``; a person without a
    neutral face is left out.

    Parameters
    ----------
    model : MultilinearModel
        The model the sequences are registered with (same template as ``db``).
    db : FaceDatabase
        Registered training faces in the model frame, with a neutral expression.

    Returns
    -------
    FaceDatabase
        Same layout; ``present`` false for the people left out.
    """
    ne = db.neutral_index
    if ne is None:
        raise FacespaceError("projecting a training database onto the model needs its "
                             "neutral expression")
    if db.n_vertices != model.template.n_vertices:
        raise FacespaceError(f"the database has {db.n_vertices} vertices, the model "
                             f"{model.template.n_vertices}")
    shapes = np.zeros(db.shapes.shape, np.float32)
    present = db.present & db.present[:, ne:ne + 1]
    for i in np.flatnonzero(present[:, ne]):
        cols = np.flatnonzero(present[i])
        w2, w3 = model.project_person(db.shapes[i, cols], int(np.flatnonzero(cols == ne)[0]))
        shapes[i, cols] = model.reconstruct(w2, w3)
    return FaceDatabase(shapes, present, db.identity_ids, db.expression_names,
                        db.expression_intensities, db.template)


#: How :func:`sequence_apex` picks a sequence's apex frame and its neutral face.
APEX_RULES = ("arc-length", "farthest")
NEUTRAL_RULES = ("model", "first-frame", "endpoints")


def sequence_apex(model: MultilinearModel, identity: np.ndarray, curve: np.ndarray,
                  neutral: str = "model", apex: str = "arc-length"
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Apex face and neutral face of a registered sequence, in mm (model frame).

    Parameters
    ----------
    model : MultilinearModel
    identity : ndarray, shape (m2,)
    curve : ndarray, shape (F, m3)
    neutral : {'model', 'first-frame', 'endpoints'}
        The subject's neutral face: the model's neutral expression ``w3^ne`` with the sequence's
        identity, the sequence's first frame, or the mean expression of its first and last
        frames (a sequence starts and ends neutral).
    apex : {'arc-length', 'farthest'}
        ``arc-length`` (thesis §4.4.4): the midpoint of the arc-length-resampled expression
        curve (:func:`facespace.motion.synthesis.apex_expression`); ``farthest``: the frame
        whose face lies farthest from the neutral face (root-mean-square over the vertices),
        which a blink or an uneven onset and offset — arc length that is not the expression's
        — do not shift. On 324 validation sequences (``benchmarks/validate_defaults.py
        recognition``) the classifier's defaults recognised 292 at the arc-length midpoint,
        282 at the farthest frame, 295 with the ``endpoints`` neutral (a tie: the defaults
        stay).

    Returns
    -------
    apex, neutral : ndarray, shapes (n, 3), (n, 3)
    """
    w2, c = np.asarray(identity, float), np.asarray(curve, float)
    _check_coefficients(model, w2, c)
    if neutral == "model":
        w3n = model.neutral_expression
    elif neutral == "first-frame":
        w3n = c[0]
    elif neutral == "endpoints":
        w3n = 0.5 * (c[0] + c[-1])
    else:
        raise FacespaceError(f"neutral must be one of {', '.join(NEUTRAL_RULES)}, got "
                             f"{neutral!r}")
    if apex == "arc-length":
        faces = model.reconstruct(w2, np.stack([apex_expression(c), w3n]))
        return faces[0], faces[1]
    if apex != "farthest":
        raise FacespaceError(f"apex must be one of {', '.join(APEX_RULES)}, got {apex!r}")
    frames = model.reconstruct(w2, c)                                  # (F, n, 3)
    face0 = model.reconstruct(w2, w3n)
    far = int(np.argmax(np.square(frames - face0).sum(axis=(1, 2))))
    return frames[far], face0


def confusion_matrix(true: Sequence[str], predicted: Sequence[str],
                     classes: Sequence[str]) -> np.ndarray:
    """Confusion matrix in percent, rows = true class, columns = predicted (Tables 4.1-4.2).

    Each row with samples sums to 100; a row without samples is NaN.

    Returns
    -------
    ndarray, shape (C, C)
    """
    classes = list(map(str, classes))
    t, p = np.asarray(true).astype(str), np.asarray(predicted).astype(str)
    if t.shape != p.shape or t.ndim != 1:
        raise FacespaceError(f"{t.size} true labels but {p.size} predictions")
    for what, lab in (("true", t), ("predicted", p)):
        bad = sorted(set(lab) - set(classes))
        if bad:
            raise FacespaceError(f"{what} label(s) {', '.join(bad)} not among the classes "
                                 f"{', '.join(classes)}")
    pos = {c: k for k, c in enumerate(classes)}
    counts = np.zeros((len(classes), len(classes)))
    np.add.at(counts, ([pos[x] for x in t], [pos[x] for x in p]), 1)
    rows = counts.sum(1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(rows > 0, 100.0 * counts / rows, np.nan)


def recognize_registrations(model: MultilinearModel, db: FaceDatabase | str | os.PathLike,
                            registrations: Sequence, classes: Sequence[str] = DEFAULT_CLASSES,
                            landmarks: Sequence[str] | None = None,
                            relative_to_neutral: bool = True,
                            intensities: Sequence[int] | str | None = "all",
                            pooled_variance: bool = True, per_landmark_variance: bool = False,
                            neutral: str = "model", apex: str = "arc-length",
                            full_covariance: bool = False, shrinkage: float = 0.1,
                            training: str = "faces",
                            noise_covariance: np.ndarray | None = None) -> dict:
    """Classify registered sequences by expression at their apex frame (thesis §4.4.4, §4.5.7).

    Trains a :class:`LandmarkExpressionClassifier` on the registered static database ``db``,
    classifies each sequence at its apex (:func:`sequence_apex`) and scores the sequences whose
    label is one of ``classes``.

    Parameters
    ----------
    model : MultilinearModel
        The model the sequences were registered with (same template as ``db``).
    db : FaceDatabase or path-like
        Training database (a path is loaded with :meth:`FaceDatabase.load`).
    registrations : sequence of RegisteredSequence or path-like
        Sequences, or registration folders (read with
        :func:`~facespace.motion.load_registered_sequence`).
    classes : sequence of str
        Expression classes (normalised with :func:`~facespace.motion.expression_name`).
    landmarks, relative_to_neutral, intensities, pooled_variance, per_landmark_variance
        As in :meth:`LandmarkExpressionClassifier.fit`.
    full_covariance, shrinkage
        As in :meth:`LandmarkExpressionClassifier.fit`.
    neutral : {'model', 'first-frame', 'endpoints'}
        A sequence's neutral face (see :func:`sequence_apex`): by default its identity in the
        model's neutral expression (validation: see :meth:`LandmarkExpressionClassifier.fit`).
    apex : {'arc-length', 'farthest'}
        How a sequence's apex frame is picked (see :func:`sequence_apex`).
    training : {'faces', 'model'}
        Train on the registered training faces (thesis) or on their projections onto
        ``model`` (:func:`model_space_database`), where the registered sequences' faces lie.
    noise_covariance : ndarray, shape (3L, 3L), optional
        The registration's feature noise (:func:`feature_noise_covariance`), with
        ``full_covariance`` (see :meth:`LandmarkExpressionClassifier.fit`).

    Returns
    -------
    dict
        JSON-ready: ``classes``, ``classifier`` (training summary), ``neutral``, ``apex``,
        ``sequences`` (per sequence its description, ``true``, ``predicted``, ``correct``,
        ``included`` and ``log_likelihoods``), ``confusion_matrix`` (C × C percent, rows =
        true class; rows without sequences are None), ``confusion_matrix_rows``, ``accuracy``
        (percent, None when no sequence has one of the classes), ``evaluated`` (sequences
        scored) and ``notes`` (warnings, each ``'warning: ...'`` or ``'note: ...'``).
    """
    if not isinstance(model, MultilinearModel):
        raise FacespaceError("expression recognition of registered sequences needs a "
                             "multilinear model")
    db_path = None
    if not isinstance(db, FaceDatabase):
        db_path, db = db, FaceDatabase.load(db)
    if training not in TRAINING_RULES:
        raise FacespaceError(f"training must be one of {', '.join(TRAINING_RULES)}, got "
                             f"{training!r}")
    classes = [expression_name(c) for c in classes]
    tpl = model.template
    if tpl.n_vertices != db.n_vertices:
        raise FacespaceError("the model and the database have different templates", db_path)
    if training == "model":
        db = model_space_database(model, db)
    clf = LandmarkExpressionClassifier.fit(db, classes, landmarks,
                                           relative_to_neutral=relative_to_neutral,
                                           intensities=intensities,
                                           pooled_variance=pooled_variance,
                                           per_landmark_variance=per_landmark_variance,
                                           full_covariance=full_covariance,
                                           shrinkage=shrinkage,
                                           noise_covariance=noise_covariance)
    if not np.array_equal(
            tpl.landmark_indices(clf.landmark_names),
            db.template.landmark_indices(clf.landmark_names)):
        raise FacespaceError("the model and the database have different templates", db_path)
    regs = [r if isinstance(r, RegisteredSequence) else load_registered_sequence(r, model)
            for r in registrations]
    if not regs:
        raise FacespaceError("no registered sequences to classify")
    faces, neutrals = zip(*(sequence_apex(model, r.identity, r.expression, neutral, apex)
                            for r in regs))
    lm, ln = clf.landmarks_of(tpl, np.stack(faces)), clf.landmarks_of(tpl, np.stack(neutrals))
    ll = clf.log_likelihoods(lm, ln if clf.relative_to_neutral else None)
    pred = np.array(clf.classes)[ll.argmax(1)]
    truth = [expression_name(r.label) for r in regs]
    used = np.array([t in classes for t in truth])
    rows = [{**r.describe(), "true": t, "predicted": str(p), "correct": bool(t == p),
             "included": bool(u),
             "log_likelihoods": {c: float(x) for c, x in zip(clf.classes, lr)}}
            for r, t, p, u, lr in zip(regs, truth, pred, used, ll)]
    notes = []
    if used.any():
        cm = confusion_matrix(np.array(truth)[used], pred[used], classes)
        acc = 100.0 * float((np.array(truth)[used] == pred[used]).mean())
    else:
        notes.append("warning: no sequence is labelled with one of the classes; no confusion "
                     "matrix or accuracy")
        cm, acc = np.full((len(classes), len(classes)), np.nan), None
    if (~used).any():
        notes.append(f"note: {int((~used).sum())} sequence(s) with other labels are classified "
                     "but left out of the confusion matrix")
    return {"classes": classes, "classifier": clf.report(), "neutral": neutral, "apex": apex,
            "training": training, "noise_covariance": noise_covariance is not None,
            "sequences": rows,
            "confusion_matrix": [[None if np.isnan(x) else float(x) for x in row]
                                 for row in cm],
            "confusion_matrix_rows": "true class (percent)",
            "accuracy": acc, "evaluated": int(used.sum()), "notes": notes}


#: The class sets of the thesis's Table 4.1.
TABLE_4_1_CLASSES = (("anger", "happiness", "surprise"), ("happiness", "sadness", "surprise"))


def recognition_tables(model: MultilinearModel, db: FaceDatabase | str | os.PathLike,
                       registrations: Sequence) -> dict:
    """:func:`recognize_registrations` for both class sets of the thesis's Table 4.1,
    keyed ``"anger/happiness/surprise"`` and ``"happiness/sadness/surprise"``."""
    if not isinstance(db, FaceDatabase):
        db = FaceDatabase.load(db)
    return {"/".join(c): recognize_registrations(model, db, registrations, c)
            for c in TABLE_4_1_CLASSES}
