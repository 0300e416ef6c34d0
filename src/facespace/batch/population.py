"""Synthetic databases registered the real way.

:func:`registered_population`: scan every face, fit the template to the scan.
:func:`landmark_corrected_population`: the drifted registrations corrected with the faces'
annotated landmarks.

``facespace synth population --registered-by nicp``: every true face of a
:func:`~facespace.synth.population.synthesize_population` (made without artificial drift) is
scanned with the virtual scanner (:func:`~facespace.synth.scans.simulate_scan`) and registered
with our optimal-step non-rigid ICP (:func:`~facespace.fitting.engine.register_template`,
Amberg et al. 2007; thesis §3.3), guided by the scan's noisy landmarks. The registration, taken
back to the model frame with the scan's known pose, becomes the database shape; the true face is
kept as ``ground_truth["gt_shapes"]``, so the drift and the errors that template fitting
really leaves can be measured (thesis ch. 6 starts from such a database).
"""
from __future__ import annotations

import json
from collections.abc import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..data.kit import default_template
from ..fitting.engine import register_template
from ..groupwise.landmark_drift import DriftCorrectionOptions, correct_drift
from ..synth.annotation import annotate_database
from ..synth.population import synthesize_population
from ..synth.scans import simulate_scan


def registered_population(identities: int = 30, intensities: int = 4, seed: int = 0, *,
                          preset: str = "3dmd", scan_seed: int | None = None,
                          progress: Callable[[int, int], None] | None = None,
                          **options) -> FaceDatabase:
    """A population whose shapes are NICP registrations of simulated scans of the true faces.

    Parameters
    ----------
    identities, intensities, seed : int
        As in :func:`~facespace.synth.population.synthesize_population`.
    preset : str
        Scanner preset of the scans (``"3dmd"``, ``"di3d"``, ``"kinect"``).
    scan_seed : int, optional
        Seed of the scans (default ``seed``); scan ``(i, e)`` uses
        ``scan_seed·100003 + i·97 + e``.
    progress : callable(done, total), optional
        Called after each registration.
    **options
        Further :class:`~facespace.synth.population.PopulationSpec` fields; ``drift_mm`` is
        forced to 0 (the drift is the registration's own).

    Returns
    -------
    FaceDatabase
        Registered shapes (I, E, n, 3) mm in the model frame; ground truth as the population's
        plus ``gt_shapes`` (the true faces), ``registration_distance_mm`` (I, E) (median
        scan-to-registration distance of each NICP) and ``registered_by = "nicp"``.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.registered_population(identities=1, intensities=1, seed=0,
    ...                               expressions=("surprise",))             # doctest: +SKIP
    >>> db.shapes.shape, db.ground_truth["gt_shapes"].shape                  # doctest: +SKIP
    ((1, 2, 6706, 3), (1, 2, 6706, 3))
    """
    options["drift_mm"] = 0.0
    truth = synthesize_population(identities, intensities, seed, **options)
    template = default_template()
    base = seed if scan_seed is None else scan_seed
    shapes = np.empty(truth.shapes.shape, np.float32)
    distance = np.zeros(truth.shapes.shape[:2])
    total = truth.n_identities * truth.n_expressions
    done = 0
    for i in range(truth.n_identities):
        for e, label in enumerate(truth.expression_labels):
            scan = simulate_scan(truth, i, label, preset=preset,
                                 seed=base * 100003 + i * 97 + e)
            res = register_template(template, scan)
            shapes[i, e] = scan.pose.inverse().apply(res.vertices)
            distance[i, e] = float(res.distance_mm["median"])
            done += 1
            if progress:
                progress(done, total)
    gt = dict(truth.ground_truth)
    gt["gt_shapes"] = np.asarray(truth.shapes, np.float32)
    gt["registration_distance_mm"] = distance
    gt["registered_by"] = np.array("nicp")
    spec = json.loads(str(gt["population_spec"]))
    spec.update(registered_by="nicp", scan_preset=preset, scan_seed=base)
    gt["population_spec"] = np.array(json.dumps(spec))
    return FaceDatabase(shapes, truth.present, truth.identity_ids, truth.expression_names,
                        truth.expression_intensities, truth.template, gt)


def landmark_corrected_population(identities: int = 30, intensities: int = 4, seed: int = 0, *,
                                  landmark_set: str = "all", annotation_seed: int | None = None,
                                  correction: DriftCorrectionOptions | None = None,
                                  progress: Callable[[int, int], None] | None = None,
                                  **options) -> FaceDatabase:
    """A drifted population whose registrations were corrected with annotated landmarks.

    Every face of :func:`~facespace.synth.population.synthesize_population` (with its
    registration drift) gets manual-style landmark annotations
    (:func:`~facespace.synth.annotation.annotate_database`: the true landmarks plus the
    documented annotation noise), and :func:`~facespace.groupwise.correct_drift` slides the
    drift they reveal out of the registration — what one does with a real database that comes
    with landmarks (BU-3DFE: 83 per scan). About 0.1 s per face.

    Parameters
    ----------
    identities, intensities, seed : int
        As in :func:`~facespace.synth.population.synthesize_population`.
    landmark_set : {"all", "named", "mp68"}
        The annotated landmarks.
    annotation_seed : int, optional
        Seed of the annotation noise (default ``seed``).
    correction : DriftCorrectionOptions, optional
    progress : callable(done, total), optional
        Called after each corrected face.
    **options
        Further :class:`~facespace.synth.population.PopulationSpec` fields (``drift_mm`` …).

    Returns
    -------
    FaceDatabase
        Corrected shapes (I, E, n, 3) mm; ground truth as the population's (``gt_shapes`` the
        true faces) plus ``registered_by = "landmarks"``, ``annotated_landmarks``
        (I, E, L, 3) mm and ``annotated_landmark_names`` (L,).
    """
    db = synthesize_population(identities, intensities, seed, **options)
    base = seed if annotation_seed is None else annotation_seed
    names, annotated = annotate_database(db, landmark_set, seed=base)
    fixed = correct_drift(db, names, annotated, correction, progress)
    gt = dict(fixed.ground_truth)
    gt["registered_by"] = np.array("landmarks")
    gt["annotated_landmarks"] = annotated.astype(np.float32)
    gt["annotated_landmark_names"] = np.array(names)
    spec = json.loads(str(gt["population_spec"]))
    spec.update(registered_by="landmarks", landmark_set=landmark_set, annotation_seed=base)
    gt["population_spec"] = np.array(json.dumps(spec))
    return FaceDatabase(fixed.shapes, fixed.present, fixed.identity_ids,
                        fixed.expression_names, fixed.expression_intensities, fixed.template,
                        gt)
