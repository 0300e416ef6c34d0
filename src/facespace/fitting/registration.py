"""One entry point for registering a 4D sequence with any model: :func:`register_sequence`.

Global multilinear models register the whole sequence at once (thesis §4.3,
:func:`facespace.fitting.sequence.register_sequence`); multilinear wavelet models track it
frame by frame (thesis §5.2.2, :func:`facespace.fitting.wavelet.register_sequence_wavelet`).
Both return a :class:`SequenceResult` whose :meth:`~SequenceResult.to_json` is the
``registration.json`` that ``facespace register-sequence`` writes, and whose
:meth:`~SequenceResult.write` writes the whole registration folder.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..errors import FacespaceError
from ..io.atomic import write_json
from ..io.landmarks import read_landmarks
from ..io.meshes import write_mesh
from ..io.sequences import SequenceFrame, load_sequence_frames, write_registration_arrays
from ..models.multilinear import MultilinearModel
from ..models.wavelet import MultilinearWaveletModel
from .engine import build_options
from .result import options_dict
from .sequence import SequenceOptions, landmarks_of_faces
from .sequence import register_sequence as _register_global
from .wavelet import WaveletFitOptions, register_sequence_wavelet

#: The thesis's constants of the sequence registration (§4.5.2: w_L = 0.2 in the initial fits,
#: 0 in the sequence, w_T = 10⁴, 6 + 3 multi-resolution steps, L-BFGS only, fixed poses).
THESIS_SEQUENCE = {"temporal_weight": 1e4, "landmark_weight": 0.0, "init_landmark_weight": 0.2,
                   "coarse_iterations": 6, "fine_iterations": 3, "refine_poses": False,
                   "block_sweeps": 0, "max_evaluations": 200, "prior_identity": 0.0,
                   "prior_expression": 0.0, "box_identity": 1.0, "box_expression": 1.0,
                   "landmark_covariance": "isotropic", "init_landmark_covariance": "isotropic"}

#: The thesis's constants of the wavelet sequence tracking (§5.2.2: w_T = 1, landmark init).
THESIS_WAVELET_SEQUENCE = {"temporal_weight": 1.0, "init": "landmarks",
                           "regularize_deviation": False, "coarse_stride": 1}


@dataclass
class SequenceResult:
    """A registered sequence, the same type for every model kind.

    Attributes
    ----------
    registration : SequenceRegistration or WaveletSequenceRegistration
        The fit itself: ``vertices`` (F, n, 3) per frame in template topology and each scan's
        frame (mm), ``scan_to_model`` poses, coefficients, ``distance_mm`` per frame.
    frame_names : list of str
        One name per frame.
    kind : str
        Model kind.
    preset : str
        ``"default"`` or ``"thesis"``.
    options : dict
        The options the registration ran with.
    sequence, landmarks_dir, model : str
        Where the inputs came from (file names; empty where they were given as objects).
    meta : dict
        ``sequence.json`` of the sequence folder, where there is one.
    """

    registration: Any
    frame_names: list
    kind: str
    preset: str
    options: dict
    sequence: str = ""
    landmarks_dir: str = ""
    model: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def vertices(self) -> np.ndarray:
        """(F, n, 3) fitted faces in each scan's frame, mm."""
        return self.registration.vertices

    @property
    def seconds(self) -> float:
        return float(self.registration.seconds)

    @property
    def identity(self) -> np.ndarray:
        """Identity coefficients (m2,) of a global model ((K, m2) for a wavelet model)."""
        return self.registration.identity

    @property
    def expression(self) -> np.ndarray:
        """Expression curve (F, m3) of a global model ((F, K, m3) for a wavelet model)."""
        return self.registration.expression

    @property
    def distance_median_mm(self) -> float:
        """Median over frames of the median fit-to-scan distance (mm)."""
        return float(np.median([d["median"] for d in self.registration.distance_mm]))

    def landmarks(self, template) -> list[dict]:
        """The registered faces' landmarks: per frame, name -> (3,) mm in the scan's frame (the
        template's named landmark vertices of the fitted face). On the benchmark sequences
        these are closer to the truth than the tracked landmarks the registration started
        from (BENCHMARKS.md, faces in motion)."""
        return landmarks_of_faces(template, self.vertices)

    def to_json(self) -> dict:
        """Exactly what ``registration.json`` (and ``register-sequence --json``) holds."""
        return {"sequence": self.sequence, "landmarks_dir": self.landmarks_dir,
                "model": self.model, "frame_names": list(self.frame_names),
                "kind": self.kind, "preset": self.preset, "options": self.options,
                **self.registration.report()}

    def write(self, out_dir: str | os.PathLike, triangles: np.ndarray,
              json_path: str | os.PathLike | None = None) -> Path:
        """Write the registration folder: one ``<frame>.ply`` per frame, ``registration.npz``
        and ``registration.json`` (last: it marks the folder complete); all atomic.

        Parameters
        ----------
        out_dir : path
        triangles : ndarray, shape (t, 3)
            The model template's triangles.
        json_path : path, optional
            Also write the report here.
        """
        outp = Path(out_dir)
        reg = self.registration
        for name, v in zip(self.frame_names, reg.vertices):
            write_mesh(outp / f"{name}.ply", v, triangles)
        if self.kind == "multilinear":
            identity, expression = reg.identity, reg.expression
        else:
            identity, expression = np.zeros(0), np.zeros((len(self.frame_names), 0))
        write_registration_arrays(outp, identity, expression, reg.scan_to_model,
                                  list(self.frame_names), str(self.meta.get("expression", "")),
                                  str(self.meta.get("identity_id", "")), reg.variant)
        rep = self.to_json()
        if json_path:
            write_json(json_path, rep)
        write_json(outp / "registration.json", rep)
        return outp


def _frames(frames: Any, landmarks: Any, known) -> tuple[dict, list[SequenceFrame], str, str]:
    """Frames from a sequence folder, a simulated sequence or a list; landmarks from a folder,
    a list of dicts (one per frame) or the frames' own."""
    if isinstance(frames, (str, os.PathLike)):
        if landmarks is None and (Path(frames) / "simulated_landmarks").is_dir():
            landmarks = Path(frames) / "simulated_landmarks"        # as `synth sequence` writes
        lm_dir = landmarks if isinstance(landmarks, (str, os.PathLike)) else None
        meta, out = load_sequence_frames(frames, lm_dir, known)
        if landmarks is not None and lm_dir is None:
            out = _with_landmarks(out, landmarks)
        return meta, out, str(frames), str(lm_dir or "")
    scans = getattr(frames, "scans", frames)
    out = []
    for k, f in enumerate(scans):
        if isinstance(f, SequenceFrame):
            out.append(f)
            continue
        if not hasattr(f, "vertices"):
            raise FacespaceError(f"frame {k} is a {type(f).__name__}, not a scan")
        out.append(SequenceFrame(np.asarray(f.vertices, float), getattr(f, "triangles", None),
                                 dict(getattr(f, "landmarks", None) or {}),
                                 str(getattr(f, "name", "") or f"frame_{k:04d}")))
    if isinstance(landmarks, (str, os.PathLike)):
        d = Path(landmarks)
        if not d.is_dir():
            raise FacespaceError("not a folder (expected landmark files <frame>.lmk.txt)", d)
        out = [replace(f, landmarks=read_landmarks(d / f"{f.name}.lmk.txt", known)
                       if (d / f"{f.name}.lmk.txt").exists() else {}) for f in out]
        return {}, out, "", str(d)
    if landmarks is not None:
        out = _with_landmarks(out, landmarks)
    return {}, out, "", ""


def _with_landmarks(frames: list[SequenceFrame], landmarks: Sequence[Mapping]) -> list:
    if len(landmarks) != len(frames):
        raise FacespaceError(f"{len(landmarks)} landmark sets for {len(frames)} frames")
    return [replace(f, landmarks={k: np.asarray(v, float) for k, v in lm.items()})
            for f, lm in zip(frames, landmarks)]


def sequence_options(model, preset: str = "default", options=None, **overrides):
    """The option object for registering a sequence with ``model``: the preset's values, then
    ``overrides`` (fields of :class:`SequenceOptions` for a global model, of
    :class:`WaveletFitOptions` for a wavelet model)."""
    if isinstance(model, MultilinearWaveletModel):
        cls, thesis = WaveletFitOptions, THESIS_WAVELET_SEQUENCE
    elif isinstance(model, MultilinearModel):
        cls, thesis = SequenceOptions, THESIS_SEQUENCE
    else:
        raise FacespaceError(f"cannot register a sequence with a {type(model).__name__} (use a "
                             "multilinear or multilinear wavelet model)")
    return build_options(cls, thesis, preset, options, overrides)


def register_sequence(model, frames: Any, landmarks: Any = None, *, preset: str = "default",
                      options=None, progress: Callable[[str, int, int], None] | None = None,
                      model_name: str = "", **overrides) -> SequenceResult:
    """Register a 4D sequence with a multilinear or multilinear wavelet model.

    Parameters
    ----------
    model : MultilinearModel or MultilinearWaveletModel
    frames : path, simulated sequence, or list of scans / SequenceFrame
        A sequence folder (``sequence.json`` or sorted mesh files), the result of
        :func:`facespace.simulate_sequence`, or scans in temporal order (mm, any pose).
    landmarks : path or list of dict, optional
        A folder of ``<frame>.lmk.txt`` files, or one dict per frame (name -> (3,) mm);
        default: a sequence folder's ``simulated_landmarks/`` (where ``facespace synth
        sequence`` writes them), else the frames' own landmarks. At least the first frame
        needs three.
    preset : {"default", "thesis"}
        ``"thesis"``: every constant as in the thesis (w_T = 10⁴, fixed poses, L-BFGS only;
        wavelet models: the thesis's initialisation and regulariser).
    options : SequenceOptions or WaveletFitOptions, optional
    progress : callable(stage, done, total), optional
    model_name : str
        Recorded in the report.
    **overrides
        Single options, e.g. ``temporal_weight=3000.0`` or ``variant="base"``.

    Returns
    -------
    SequenceResult

    Examples
    --------
    >>> import facespace as fs
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> model = fs.build_model(db, identity_components=3, expression_components=3)
    >>> seq = fs.simulate_sequence(db, identity=1, expression="surprise", frames=4, seed=2)
    >>> reg = fs.register_sequence(model, seq, coarse_iterations=1, fine_iterations=1)
    >>> reg.vertices.shape[:2] == (4, model.template.n_vertices)
    True
    >>> reg.to_json()["preset"]
    'default'
    """
    opt = sequence_options(model, preset, options, **overrides)
    meta, fr, seq_name, lm_name = _frames(frames, landmarks, model.template.landmark_names)
    if not fr:
        raise FacespaceError("sequence has no frames", seq_name or None)
    if not any(f.landmarks for f in fr):
        raise FacespaceError("no landmarks for any frame: pass landmarks (a folder of "
                             "<frame>.lmk.txt, e.g. from `facespace landmarks`)", seq_name or None)
    if isinstance(model, MultilinearWaveletModel):
        reg = register_sequence_wavelet(model, fr, opt, progress=progress)
        kind = model.kind
    else:
        opt.validate()
        reg = _register_global(model, fr, opt, progress)
        kind = "multilinear"
    return SequenceResult(reg, [f.name or f"frame_{k:04d}" for k, f in enumerate(fr)], kind,
                          preset, options_dict(opt), seq_name, lm_name, model_name, meta)


__all__ = ["SequenceResult", "THESIS_SEQUENCE", "THESIS_WAVELET_SEQUENCE", "register_sequence",
           "sequence_options"]
