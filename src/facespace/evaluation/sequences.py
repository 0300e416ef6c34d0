"""Evaluation of registered sequences against ground truth (thesis §4.5.2, Figs. 4.9, 4.11).

Per sequence: the vertex error of every registered frame against the ground-truth face in
template topology (scan frame), the movement of corresponding vertices between consecutive
frames (temporal coherence, Fig. 4.11; measured in the model frame, i.e. with each frame's rigid
head pose removed, so that it is the face that moves, not the head), the same movement of the
ground truth for reference, and, where landmarks were predicted, their error against the true
landmarks.

The model oracle (issue #11 §5): per frame, the least-squares projection of that frame's
ground-truth face onto the model used for the registration after the best rigid alignment
(:func:`facespace.fitting.evaluation.oracle_projections`, all frames in one batch, started from
the registration's poses, which only makes it converge sooner), the floor of
any registration's vertex error with that model. A sequence counts as *registered successfully*
when its median vertex error (over all vertices of all frames) is within ``oracle_factor``
(1.5) × the median vertex error of its per-frame oracles (pooled the same way). Where no
oracle is available (a wavelet model registered the sequence), and as the reported extra
``registered_absolute``, the old absolute rule applies: a median vertex error of at most
``success_mm`` (1.5 mm).
"""
from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from ..errors import FacespaceError
from ..fitting.evaluation import ORACLE_MODELS, error_summary, oracle_projections
from ..geometry.rigid import RigidTransform
from ..io.landmarks import read_landmarks
from ..io.meshes import read_mesh
from ..io.sequences import frame_stem, read_registration, read_sequence_meta, rigid_from_matrix
from ..landmarks.evaluation import landmark_errors
from ..models import default_model_path, load_model

SUCCESS_MM = 1.5
ORACLE_FACTOR = 1.5
LANDMARK_SUCCESS_MM = 5.0


@functools.lru_cache(maxsize=2)
def _load(path: str):
    """A model file, loaded once per process for the registrations that share it."""
    return load_model(path)


def registration_model(reg: dict, model=None):
    """The model for the oracle of a registration (see :func:`evaluate_registration`).

    ``model`` itself if it is a model; a model file (``"default"``: the shipped one); else the
    model file recorded in ``registration.json`` (a recorded file that is missing is an error:
    pass the model), else, where none is recorded, the shipped default. Returns
    ``(model, source)`` with ``source`` the file name (None for a given model).
    """
    if model is not None and not isinstance(model, (str, Path)):
        return model, None
    if model is None:
        model = (reg.get("report") or {}).get("model") or "default"
        if model != "default" and not Path(model).is_file():
            raise FacespaceError("the model recorded in registration.json is not found: pass "
                                 "the model for the oracle", model)
    path = str(default_model_path()) if str(model) == "default" else str(model)
    return _load(path), path


def consecutive_movement(frames: np.ndarray) -> np.ndarray:
    """Distances of corresponding vertices between consecutive frames, (F−1, n) mm."""
    f = np.asarray(frames, float)
    return np.linalg.norm(np.diff(f, axis=0), axis=2)


def landmark_frame_errors(predicted: list[dict], truth: list[dict],
                          threshold_mm: float = LANDMARK_SUCCESS_MM) -> dict:
    """Per-landmark errors over frames and the fraction of frames with all within threshold.

    Each frame is scored by :func:`facespace.landmarks.tracking.landmark_errors`; landmarks
    missing from a prediction count as failures of that frame.
    """

    errs: dict[str, list[float]] = {}
    ok = []
    for p, t in zip(predicted, truth):
        if not t:
            ok.append(False)
            continue
        if not any(k in p for k in t):
            ok.append(False)
            continue
        e = landmark_errors(p, t, threshold_mm)
        for k, v in e["per_landmark"].items():
            errs.setdefault(k, []).append(v)
        ok.append(e["success"] and not e["missing"])
    allv = np.concatenate([np.asarray(v) for v in errs.values()]) if errs else np.zeros(0)
    return {"median": float(np.median(allv)) if len(allv) else float("nan"),
            "mean": float(allv.mean()) if len(allv) else float("nan"),
            "success_rate": float(np.mean(ok)) if ok else float("nan"),
            "per_landmark": {k: float(np.median(v)) for k, v in errs.items()}}


def evaluate_registration(reg_dir: str | Path, gt_dir: str | Path,
                          landmarks_dir: str | Path | None = None,
                          success_mm: float = SUCCESS_MM, *, model=None,
                          oracle_factor: float = ORACLE_FACTOR, oracle: bool = True) -> dict:
    """Errors of one registered sequence against its ground-truth sequence folder.

    Parameters
    ----------
    reg_dir : path
        A registration folder (``register-sequence --out``).
    gt_dir : path
        Its sequence folder with ground truth (``synth sequence --out``).
    landmarks_dir : path, optional
        Predicted landmarks (default: the folder the registration used).
    success_mm : float
        The absolute rule's threshold on the median vertex error (mm).
    model : MultilinearModel, PCAModel, path or "default", optional
        The model of the oracle, which should be the one that registered the sequence. Default:
        the model file recorded in ``registration.json`` (``model``) where it exists, else the
        shipped default model. A model without oracle (a wavelet model) gives none.
    oracle_factor : float
        A sequence is registered when its median vertex error is at most this × its oracle's.
    oracle : bool
        Compute the oracle (False: the absolute rule only, no model is loaded).

    Returns
    -------
    dict
        JSON-ready: ``vertex_error_mm``, ``consecutive_frame_movement_mm``,
        ``ground_truth_movement_mm`` (each median, mean, p90, fraction_below_1mm; mm),
        ``per_frame_median_vertex_error_mm``; with an oracle ``oracle_vertex_error_mm`` (pooled
        over frames and vertices), ``per_frame_median_oracle_vertex_error_mm`` and
        ``oracle_model`` (its file); ``registered`` (bool, by the rule of ``registered_rule``:
        ``"oracle"`` or ``"absolute"``), ``registered_absolute`` (median ≤ ``success_mm``)
        and, when ``landmarks_dir`` (or the one recorded in the registration) holds predicted
        landmarks, ``landmark_error_mm``. The raw arrays are under ``_arrays`` (dropped from
        JSON).
    """
    if not (np.isfinite(oracle_factor) and oracle_factor > 0):
        raise FacespaceError(f"the oracle factor must be positive, got {oracle_factor}")
    reg = read_registration(reg_dir)
    meta = read_sequence_meta(gt_dir)
    gt_frames = {frame_stem(f): f for f in meta["frames"]}
    missing = [f for f in reg["frames"] if f not in gt_frames]
    if missing:
        raise FacespaceError(f"frames {missing[:3]} of the registration are not in the ground "
                             "truth sequence", gt_dir)
    if not all("ground_truth" in gt_frames[f] for f in reg["frames"]):
        raise FacespaceError("sequence.json lists no ground truth per frame", gt_dir)
    fits, truths, fit_model, gt_model = [], [], [], []
    for k, name in enumerate(reg["frames"]):
        fit = read_mesh(reg["meshes"][k]).vertices
        gt = read_mesh(Path(gt_dir) / gt_frames[name]["ground_truth"]).vertices
        if fit.shape != gt.shape:
            raise FacespaceError(f"frame {name}: registration has {len(fit)} vertices, ground "
                                 f"truth {len(gt)} (different topology)", reg["meshes"][k])
        fits.append(fit)
        truths.append(gt)
        fit_model.append(rigid_from_matrix(reg["scan_to_model"][k]).apply(fit))
        pose = gt_frames[name].get("pose")
        if pose is not None:
            gt_model.append(RigidTransform.from_dict(pose).inverse().apply(gt))
    fits, truths = np.stack(fits), np.stack(truths)
    err = np.linalg.norm(fits - truths, axis=2)                       # (F, n)
    move = consecutive_movement(np.stack(fit_model))
    out = {"registration": str(reg_dir), "ground_truth": str(gt_dir),
           "expression": reg.get("expression_label") or meta.get("expression", ""),
           "subject": reg.get("subject", ""), "variant": reg.get("variant", ""),
           "frames": len(fits), "seconds": reg["report"].get("seconds"),
           "vertex_error_mm": error_summary(err.ravel()),
           "per_frame_median_vertex_error_mm": np.median(err, axis=1).tolist(),
           "consecutive_frame_movement_mm": error_summary(move.ravel())}
    gt_move = None
    if len(gt_model) == len(fits):
        gt_move = consecutive_movement(np.stack(gt_model))
        out["ground_truth_movement_mm"] = error_summary(gt_move.ravel())
    med = out["vertex_error_mm"]["median"]
    out["registered_absolute"] = bool(med <= success_mm)
    oracle_err = None
    mdl, source = registration_model(reg, model) if oracle else (None, None)
    if isinstance(mdl, ORACLE_MODELS):
        if mdl.template.n_vertices != truths.shape[1]:
            raise FacespaceError(f"the oracle's model has {mdl.template.n_vertices} vertices, "
                                 f"the ground truth {truths.shape[1]}", source)
        m2 = getattr(mdl, "n_identity_components", None)
        m3 = getattr(mdl, "n_expression_components", None)
        w2, w3 = np.shape(reg["identity"]), np.shape(reg["expression"])
        recorded = model is None and (reg.get("report") or {}).get("model")
        if recorded and m2 is not None and w2[0] and (w2 != (m2,) or w3[1:] != (m3,)):
            raise FacespaceError(f"registration has identity {w2} and expression {w3}, its "
                                 f"model {m2} and {m3} components (registered with another "
                                 "model?)", Path(reg_dir) / "registration.npz")
        start = np.asarray(reg["scan_to_model"], float)                # (F, 4, 4)
        proj, _, _ = oracle_projections(mdl, truths, poses=(start[:, :3, :3], start[:, :3, 3]))
        oracle_err = np.linalg.norm(proj - truths, axis=2)             # (F, n)
        out["oracle_model"] = source
        out["oracle_vertex_error_mm"] = error_summary(oracle_err.ravel())
        out["per_frame_median_oracle_vertex_error_mm"] = np.median(oracle_err, axis=1).tolist()
        out["registered"] = bool(med <= oracle_factor * out["oracle_vertex_error_mm"]["median"])
        out["registered_rule"] = "oracle"
    else:
        out["registered"] = out["registered_absolute"]
        out["registered_rule"] = "absolute"
    lm_dir = landmarks_dir or reg["report"].get("landmarks_dir")
    if lm_dir and Path(lm_dir).is_dir():
        pred, true = [], []
        for name in reg["frames"]:
            g = gt_frames[name].get("landmarks_ground_truth")
            p = Path(lm_dir) / f"{name}.lmk.txt"
            if g is None or not (Path(gt_dir) / g).exists():
                continue
            true.append(read_landmarks(Path(gt_dir) / g))
            pred.append(read_landmarks(p) if p.exists() else {})
        if true:
            out["landmark_error_mm"] = landmark_frame_errors(pred, true)
    out["_arrays"] = {"vertex_error": err, "movement": move, "ground_truth_movement": gt_move,
                      "oracle_vertex_error": oracle_err}
    return out


def summarise(results: list[dict]) -> dict:
    """The ``summary`` of ``evaluate-sequences``: pooled errors over all sequences.

    ``registered_fraction`` counts each sequence by its ``registered`` (the oracle rule where
    it has an oracle), ``registered_fraction_absolute`` by the absolute rule;
    ``oracle_vertex_error_mm`` pools the oracles' per-vertex errors of the sequences that have
    one (mm).
    """
    if not results:
        raise FacespaceError("no sequences to summarise")
    err = np.concatenate([r["_arrays"]["vertex_error"].ravel() for r in results])
    move = np.concatenate([r["_arrays"]["movement"].ravel() for r in results])
    orc = [r["_arrays"].get("oracle_vertex_error") for r in results]
    orc = [o.ravel() for o in orc if o is not None]
    s = {"sequences": len(results),
         "vertex_error_mm": error_summary(err),
         "consecutive_frame_movement_mm": error_summary(move),
         "registered_fraction": float(np.mean([r["registered"] for r in results])),
         "registered_fraction_absolute": float(np.mean([r.get("registered_absolute",
                                                              r["registered"])
                                                        for r in results])),
         "per_sequence_median_vertex_error_mm": {
             "median": float(np.median([r["vertex_error_mm"]["median"] for r in results]))}}
    if orc:
        s["oracle_vertex_error_mm"] = error_summary(np.concatenate(orc))
        s["sequences_with_oracle"] = len(orc)
    gtm = [r["ground_truth_movement_mm"] for r in results if "ground_truth_movement_mm" in r]
    if gtm:
        s["ground_truth_movement_mm"] = {
            "fraction_below_1mm": float(np.mean([g["fraction_below_1mm"] for g in gtm]))}
    lms = [r["landmark_error_mm"] for r in results if "landmark_error_mm" in r]
    if lms:
        s["landmark_error_mm"] = {"median": float(np.median([m["median"] for m in lms])),
                                  "success_rate": float(np.mean([m["success_rate"]
                                                                 for m in lms]))}
    variants = sorted({r.get("variant", "") for r in results} - {""})
    if variants:
        s["success_by_variant"] = {
            v: {"registered": int(sum(r["registered"] for r in results if r["variant"] == v)),
                "registered_absolute": int(sum(r.get("registered_absolute", r["registered"])
                                               for r in results if r["variant"] == v)),
                "sequences": int(sum(r["variant"] == v for r in results))} for v in variants}
    secs = [r["seconds"] for r in results if r.get("seconds") is not None]
    if secs:
        s["seconds"] = {"median": float(np.median(secs)), "total": float(np.sum(secs))}
    return s


def evaluate_sequences(registrations, ground_truths, landmarks=None,
                       success_mm: float = SUCCESS_MM, *, model=None,
                       oracle_factor: float = ORACLE_FACTOR) -> dict:
    """``facespace evaluate-sequences``: every registration against its ground truth, pooled.

    Parameters
    ----------
    registrations, ground_truths : sequences of paths
        Registration folders and their sequence folders, one each, in the same order.
    landmarks : sequence of paths, optional
        One predicted-landmark folder per registration.
    success_mm, model, oracle_factor
        As :func:`evaluate_registration`.

    Returns
    -------
    dict
        ``summary`` (:func:`summarise`) and ``sequences`` (the per-sequence reports without
        their raw arrays); the pooled raw arrays, for pictures
        (:func:`facespace.viz.plots.plot_sequence_evaluation`), under ``_arrays``
        (``vertex_error`` (ΣF, n), ``movement`` and ``ground_truth_movement`` (flat, or
        None where a sequence lacks its true poses); mm; not for JSON).
    """
    registrations, ground_truths = list(registrations), list(ground_truths)
    if len(ground_truths) != len(registrations):
        raise FacespaceError(f"{len(registrations)} registrations but {len(ground_truths)} "
                             "ground-truth folders (give one per registration, same order)")
    if landmarks and len(landmarks) != len(registrations):
        raise FacespaceError("give one landmarks folder per registration")
    results = [evaluate_registration(reg, gt, landmarks[k] if landmarks else None, success_mm,
                                     model=model, oracle_factor=oracle_factor)
               for k, (reg, gt) in enumerate(zip(registrations, ground_truths))]
    gtm = [r["_arrays"]["ground_truth_movement"] for r in results]
    arrays = {"vertex_error": np.concatenate([r["_arrays"]["vertex_error"] for r in results]),
              "movement": np.concatenate([r["_arrays"]["movement"].ravel() for r in results]),
              "ground_truth_movement": (np.concatenate([g.ravel() for g in gtm])
                                        if all(g is not None for g in gtm) else None)}
    return {"summary": summarise(results),
            "sequences": [{k: v for k, v in r.items() if k != "_arrays"} for r in results],
            "_arrays": arrays}
