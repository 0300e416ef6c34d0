"""Simulated scans and sequences of database subjects (the public synthesis entry points)."""
from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Callable

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError, about
from ..io.validate import read_json
from .population import face_from_coefficients
from .scanner import Scan, ScanOptions
from .scanner import simulate_scan as _scan_face
from .sequence import Sequence, SimulatedSequenceOptions, synthesize_sequence


def _label(expression: str, intensity: int | None) -> str:
    if intensity is None or expression == "neutral" or "_" in expression:
        return expression
    return f"{expression}_{intensity}"


def simulate_scan(database: FaceDatabase, identity: int | str, expression: str = "neutral",
                  intensity: int | None = None, preset: str = "3dmd", seed: int = 0,
                  **options) -> Scan:
    """Scan one shape of a synthetic database with a virtual range scanner.

    Parameters
    ----------
    database : FaceDatabase
        A database with ground truth (:func:`synthesize_population`), or any registered
        database (its faces are then the truth); one in another topology than the kit's is
        scanned face-only (see :func:`facespace.synth.scanner.simulate_scan`).
    identity : int or str
        Row or id of the subject.
    expression : str
        Expression name (``"happiness"``) or label (``"happiness_4"``).
    intensity : int, optional
        Intensity level with a name; default: the name is a full label (or ``neutral``).
        Where the database has one level, ``intensity=1`` names it.
    preset : {"3dmd", "di3d", "kinect"}
        Scanner.
    seed : int
    **options
        Fields of :class:`~facespace.synth.scanner.ScanOptions` (``occlusion="glasses"``,
        ``noise_scale``, ``pose``, ``landmark_set="mp68"`` …).

    Returns
    -------
    Scan
        ``.mesh`` (the scan), ``.landmarks`` (noisy, name -> (3,) mm), ``.ground_truth``
        ((n, 3) clean face in template topology, scan frame, mm) and ``.pose`` (model ->
        scan). Where the database stores the true surface (``ground_truth["gt_shapes"]``,
        (I, E, n, 3): the stored ``shapes`` are then drifted registrations), the true surface
        is what is scanned and what ``.ground_truth`` is.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> s = fs.simulate_scan(db, identity=1, expression="surprise", intensity=1, seed=4)
    >>> s.ground_truth.shape == (db.n_vertices, 3)
    True
    >>> len(s.mesh.vertices) > 10000
    True
    """
    i = database.identity_index(identity)
    label = _label(expression, intensity)
    if label not in database.expression_labels and intensity is not None \
            and expression in database.expression_names:
        raise FacespaceError(f"no intensity {intensity} of {expression!r} in the database "
                             f"(labels: {', '.join(database.expression_labels)})")
    j = database.expression_index(label)
    if not database.present[i, j]:
        raise FacespaceError(f"shape {database.identity_ids[i]} / {label} is missing")
    gt = database.ground_truth
    w_id = gt["identity_coefficients"][i] if "identity_coefficients" in gt else None
    w_ex = gt["expression_weights"][i, j] if "expression_weights" in gt else None
    opts = ScanOptions(preset=preset, seed=seed, **options)
    surface = database.true_shapes[i, j]
    scan = _scan_face(np.asarray(surface, float), w_id, w_ex, opts,
                      template=database.template)
    scan.info.update({"identity": database.identity_ids[i], "expression": label})
    return scan


def simulate_sequence(database: FaceDatabase, identity: int | str, expression: str,
                      frames: int = 100, preset: str = "di3d", seed: int = 0,
                      progress: Callable[[int, int], None] | None = None,
                      **options) -> Sequence:
    """Simulate a 4D sequence (neutral -> apex -> neutral) of one database subject.

    Parameters
    ----------
    database : FaceDatabase
        A database with ground truth (:func:`synthesize_population`).
    identity : int or str
    expression : str
        Expression name, e.g. ``"surprise"``.
    frames : int
    preset : {"3dmd", "di3d", "kinect"}
    seed : int
    progress : callable(done, total), optional
    **options
        Fields of :class:`~facespace.synth.sequence.SimulatedSequenceOptions` (``fast``,
        ``tongue``, ``noisy_frames``, ``return_to_neutral`` …).

    Returns
    -------
    Sequence
        ``.scans`` (also ``.frames``): one :class:`Scan` per frame, each with ``.mesh``,
        ``.landmarks``, ``.ground_truth`` and ``.pose``; ``.write(folder)`` writes the
        sequence folder.

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> seq = fs.simulate_sequence(db, identity=0, expression="happiness", frames=3, seed=1)
    >>> len(seq.frames), seq.frames[0].ground_truth.shape == (db.n_vertices, 3)
    (3, True)
    """
    opts = SimulatedSequenceOptions(frames=frames, preset=preset, seed=seed, **options)
    return synthesize_sequence(database, identity, expression, opts, progress=progress)


def scan_from_coefficients(coefficients: Mapping | str | os.PathLike,
                           options: ScanOptions | None = None) -> Scan:
    """Scan a face given by kit coefficients: a dict (or a JSON file of one) with an
    ``identity`` list (at most 100 kit identity weights) and optionally ``blendshapes`` (name ->
    weight, or all 53 weights). Problems name the file."""
    source = None
    if isinstance(coefficients, (str, os.PathLike)):
        source = coefficients
        coefficients = read_json(coefficients, "coefficients file")
    spec = dict(coefficients)
    if not isinstance(spec.get("identity"), list) or not isinstance(spec.get("blendshapes", {}),
                                                                    (dict, list)):
        raise FacespaceError("coefficients JSON needs an 'identity' list (and optionally a "
                             "'blendshapes' object)", source)
    with about(source):
        face, w_ex = face_from_coefficients(spec["identity"], spec.get("blendshapes", {}))
        w_id = np.zeros(100)
        w_id[: len(spec["identity"])] = spec["identity"]
        return _scan_face(face, w_id, w_ex, options)


__all__ = ["scan_from_coefficients", "simulate_scan", "simulate_sequence"]
