"""Registered motion sequences as inputs of the motion analyses (thesis §4.4).

A registered sequence is a registration folder written by ``facespace register-sequence``
(format: :mod:`facespace.io.sequences`) holding ``registration.npz`` with ``identity`` (m2,),
``expression`` (F, m3), ``scan_to_model`` (F, 4, 4), ``frames`` (F,), ``expression_label`` and
``subject``. Only the model coefficients are read here, and checked against the multilinear
model the sequence was registered with.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import FacespaceError
from ..io.npzfile import read_versioned
from ..io.sequences import REGISTRATION_FORMAT, REGISTRATION_VERSION
from ..io.validate import safe_name
from .synthesis import apex_expression

__all__ = ["RegisteredSequence", "expression_name", "frame_coefficients",
           "load_registered_sequence", "select_by_expression"]


@dataclass(frozen=True, eq=False)
class RegisteredSequence:
    """The model coefficients of one registered sequence.

    Attributes
    ----------
    path : Path
        The registration folder (or ``registration.npz`` itself) it was read from.
    identity : ndarray, shape (m2,)
        Identity coefficients (fixed over the sequence).
    expression : ndarray, shape (F, m3)
        Expression curve, one row per frame.
    frames : tuple of str
        Frame names (F,).
    label : str
        Expression label of the sequence (may be empty).
    subject : str
        Subject name (default: the folder name).
    """

    path: Path
    identity: np.ndarray            # (m2,)
    expression: np.ndarray          # (F, m3)
    frames: tuple[str, ...]
    label: str
    subject: str

    def describe(self) -> dict:
        """Summary for JSON reports: path, subject, label and frame count."""
        return {"registration": str(self.path), "subject": self.subject,
                "expression_label": self.label, "frames": len(self.frames)}


def load_registered_sequence(path: str | os.PathLike, model) -> RegisteredSequence:
    """Read ``registration.npz`` of a registered-sequence folder (or the file itself) and check
    it against the multilinear ``model`` (coefficient counts, finite values).

    Raises
    ------
    FacespaceError
        A missing or unreadable file, another file format, missing arrays, coefficients that
        do not fit the model, or frame names that do not match the frames.
    """
    p = Path(path)
    f = p / "registration.npz" if p.is_dir() else p
    if not f.exists():
        raise FacespaceError("no registration.npz (not a registered sequence)", p)
    a = read_versioned(f, REGISTRATION_FORMAT, REGISTRATION_VERSION, legacy_unversioned=True)
    for k in ("identity", "expression", "frames"):
        if k not in a:
            raise FacespaceError(f"registration lacks array {k!r}", f)
    w2, w3 = np.asarray(a["identity"], float), np.asarray(a["expression"], float)
    m2, m3 = model.n_identity_components, model.n_expression_components
    if w2.shape != (m2,) or w3.ndim != 2 or w3.shape[1] != m3 or len(w3) == 0:
        raise FacespaceError(f"registration has identity {w2.shape} and expression {w3.shape} "
                             f"but the model has m2 = {m2}, m3 = {m3} (registered with another "
                             "model?)", f)
    if not (np.isfinite(w2).all() and np.isfinite(w3).all()):
        raise FacespaceError("registration has NaN or infinite coefficients", f)
    names = a["frames"]
    if names.dtype.kind not in "US" or names.ndim != 1:
        raise FacespaceError("registration's 'frames' must be a list of frame names", f)
    frames = tuple(safe_name(str(n), f) for n in names)
    if len(frames) != len(w3):
        raise FacespaceError(f"registration has {len(frames)} frame names for {len(w3)} "
                             "frames", f)
    label = str(a["expression_label"]) if "expression_label" in a else ""
    subject = str(a["subject"]) if "subject" in a else p.stem
    return RegisteredSequence(p, w2, w3, frames, label, subject)


_ALIASES = {"angry": "anger", "happy": "happiness", "sad": "sadness", "surprised": "surprise",
            "disgusted": "disgust", "fearful": "fear", "afraid": "fear"}


def expression_name(label: str) -> str:
    """Normalised expression name of a label: lower case, ``_<level>`` dropped, common
    adjectives (``happy``) mapped to the database names (``happiness``)."""
    name = re.sub(r"_\d+$", "", label.strip().lower())
    return _ALIASES.get(name, name)


def select_by_expression(regs: Sequence[RegisteredSequence], expression: str | None
                         ) -> list[RegisteredSequence]:
    """The sequences whose label names ``expression`` (compared by :func:`expression_name`);
    all of them when ``expression`` is empty or None.

    Raises
    ------
    FacespaceError
        When none of the sequences has that expression.
    """
    if not expression:
        return list(regs)
    want = expression_name(expression)
    keep = [r for r in regs if expression_name(r.label) == want]
    if not keep:
        raise FacespaceError(f"none of the registered sequences is labelled {want!r}")
    return keep


def frame_coefficients(reg: RegisteredSequence, spec: str) -> tuple[np.ndarray, str]:
    """Expression coefficients (m3,) of one frame of a sequence and the frame's name.

    ``spec`` is a frame name, an index (negative counts from the end) or ``'apex'`` (the
    midpoint of the arc-length-resampled curve, :func:`~facespace.motion.apex_expression`).
    """
    if spec == "apex":
        return apex_expression(reg.expression), "apex"
    if spec in reg.frames:
        return reg.expression[reg.frames.index(spec)], spec
    try:
        k = int(spec)
    except ValueError:
        raise FacespaceError(f"no frame {spec!r} (give an index, a frame name or 'apex')",
                             reg.path) from None
    if not -len(reg.frames) <= k < len(reg.frames):
        raise FacespaceError(f"frame {k} out of range (0..{len(reg.frames) - 1})", reg.path)
    return reg.expression[k], reg.frames[k]
