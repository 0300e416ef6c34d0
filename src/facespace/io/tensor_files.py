"""The thesis author's text files of multilinear models: ``.rmm`` and the full text model.

Both are whitespace-tokenised text; ``#`` starts a comment that runs to the end of the line
(facts from the published tools, ``../shared/reference/bolkart-tools-notes.md`` §1.4):

* line 1: the number of modes ``N`` (3); then the ``N`` mode dimensions ``d1 d2 d3`` and the
  ``N`` truncated dimensions ``d1 m2 m3`` (the first mode, the ``d1 = 3n`` vertex coordinates,
  is not reduced);
* then labelled blocks, a name followed by its values between ``{`` and ``}``.

``.rmm`` ("restricted multilinear model") has four blocks: ``MultilinearModel`` (the
``d1·m2·m3`` tensor, **first index fastest**: element ``(i1, i2, i3)`` at
``i1 + d1·i2 + d1·m2·i3``), ``ModeMean`` (``m2 + m3`` values: the mean identity weights, then
the mean expression weights), ``NeutralModeMean`` (the mean identity weights, then the weights of
the neutral expression) and ``Mean`` (the ``d1`` values of the data mean).

The *full* text model has the blocks ``MultilinearModel``, one ``UMatrix`` per mode ≥ 2
(``d_i·m_i`` values, first index fastest, i.e. column after column), one ``SVector`` per mode
(its ``m_i`` singular values) and ``Mean``.

The author writes 6 significant digits; :func:`write_rmm` writes ``digits`` (default 13: every
token stays within the 20-character buffer of the author's reader; 17 is an exact round trip of
float64). This module knows tensors, not faces: :mod:`facespace.models.exchange` turns the
values into models.
"""
from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FacespaceError, excerpt
from .atomic import write_text
from .validate import read_text

_BLOCK = re.compile(r"([A-Za-z]+)\s*\{([^{}]*)\}")
#: text model files may be large (a 26 k-vertex 30 × 7 model is ~0.3 GB of text)
MAX_MODEL_TEXT_BYTES = 2 << 30
#: the author's reader copies a token into a 20-character buffer
AUTHOR_DIGITS = 13


@dataclass(frozen=True)
class TensorModelFile:
    """The values of a ``.rmm`` or full text multilinear model file.

    Attributes
    ----------
    mode_dims : tuple of int
        ``(d1, d2, d3)``: coordinates (3n), training identities, training expressions.
    truncated_dims : tuple of int
        ``(d1, m2, m3)``.
    tensor : ndarray, shape (d1, m2, m3)
        The model tensor ``M`` (centred data, mode 1 not reduced), the file's units.
    mean : ndarray, shape (d1,)
        The data mean ``x̄`` (x0, y0, z0, x1, ...).
    mode_mean, neutral_mode_mean : ndarray, shape (m2 + m3,) or None
        ``.rmm`` only: ``(w̄2, w̄3)`` and ``(w̄2, w3 of the neutral expression)``.
    u_matrices : tuple of ndarray or None
        Full model only: ``U2`` (d2, m2), ``U3`` (d3, m3).
    singular_values : tuple of ndarray or None
        Full model only: one vector per mode (m_i values).
    """

    mode_dims: tuple[int, ...]
    truncated_dims: tuple[int, ...]
    tensor: np.ndarray
    mean: np.ndarray
    mode_mean: np.ndarray | None = None
    neutral_mode_mean: np.ndarray | None = None
    u_matrices: tuple[np.ndarray, ...] | None = None
    singular_values: tuple[np.ndarray, ...] | None = None

    @property
    def kind(self) -> str:
        """``"rmm"`` or ``"full"``."""
        return "full" if self.u_matrices is not None else "rmm"


def _strip_comments(text: str) -> str:
    return "\n".join(ln.split("#", 1)[0] for ln in text.splitlines())


def _numbers(body: str, what: str, path: Path) -> np.ndarray:
    toks = body.replace(",", " ").split()
    try:
        a = np.array(toks, dtype=np.float64)
    except ValueError:
        bad = next(t for t in toks if not _is_number(t))
        raise FacespaceError(f"{what} holds a non-number {excerpt(bad)}", path) from None
    if not np.isfinite(a).all():
        raise FacespaceError(f"{what} has NaN or infinite values", path)
    return a


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _header(text: str, path: Path) -> tuple[tuple[int, ...], tuple[int, ...]]:
    head = re.sub(r"[A-Za-z]+\s*$", "", text.split("{", 1)[0])
    toks = head.split()
    try:
        vals = [int(t) for t in toks]
    except ValueError:
        raise FacespaceError("the header must be integers: the number of modes, the mode "
                             "dimensions and the truncated dimensions", path) from None
    if not vals:
        raise FacespaceError("has no header (number of modes, dimensions)", path)
    n = vals[0]
    if n != 3:
        raise FacespaceError(f"expected a 3-mode model (coordinates × identity × expression), "
                             f"the header says {n} modes", path)
    if len(vals) != 1 + 2 * n:
        raise FacespaceError(f"the header holds {len(vals) - 1} dimensions, {2 * n} expected "
                             "(mode dimensions, then truncated dimensions)", path)
    dims, trunc = tuple(vals[1:1 + n]), tuple(vals[1 + n:])
    if min(dims + trunc) < 1:
        raise FacespaceError(f"dimensions must be positive, got {dims} and {trunc}", path)
    if trunc[0] != dims[0] or dims[0] % 3:
        raise FacespaceError(f"the first mode must be the 3n vertex coordinates, kept in full "
                             f"(got {dims[0]} truncated to {trunc[0]})", path)
    if any(t > d for t, d in zip(trunc, dims)):
        raise FacespaceError(f"truncated dimensions {trunc} exceed the mode dimensions {dims}",
                             path)
    if dims[0] * trunc[1] * trunc[2] > 2 ** 31:
        raise FacespaceError(f"a {dims[0]} × {trunc[1]} × {trunc[2]} tensor is larger than "
                             "the limit of 2^31 values", path)
    return dims, trunc


def read_tensor_model(path: str | os.PathLike) -> TensorModelFile:
    """Read a ``.rmm`` or a full text multilinear model file (see the module docstring).

    Returns
    -------
    TensorModelFile
        ``kind`` ``"rmm"`` if the file has ``ModeMean`` / ``NeutralModeMean`` blocks,
        ``"full"`` if it has ``UMatrix`` blocks.

    Raises
    ------
    FacespaceError
        One line naming the file and the problem (bad header, missing or repeated block,
        wrong value count, non-numbers, NaN).
    """
    path = Path(path)
    text = _strip_comments(read_text(path, "model file", max_bytes=MAX_MODEL_TEXT_BYTES))
    dims, trunc = _header(text, path)
    d1, m2, m3 = trunc
    blocks: dict[str, list[np.ndarray]] = {}
    for name, body in _BLOCK.findall(text):
        blocks.setdefault(name, []).append(_numbers(body, f"block {excerpt(name)}", path))
    found = sum(len(v) for v in blocks.values())
    if text.count("{") != found or text.count("}") != text.count("{"):
        raise FacespaceError("unbalanced or unnamed '{ }' blocks (truncated file?)", path)

    def one(name: str, size: int) -> np.ndarray:
        got = blocks.get(name, [])
        if len(got) != 1:
            raise FacespaceError(f"needs one {name!r} block, found {len(got)}", path)
        if got[0].size != size:
            raise FacespaceError(f"block {name!r} holds {got[0].size} values, the header's "
                                 f"dimensions need {size}", path)
        return got[0]

    tensor = one("MultilinearModel", d1 * m2 * m3).reshape((d1, m2, m3), order="F")
    mean = one("Mean", d1)
    if "UMatrix" in blocks:
        us = blocks["UMatrix"]
        if len(us) != 2:
            raise FacespaceError(f"a full model needs one 'UMatrix' block per mode ≥ 2 (2), "
                                 f"found {len(us)}", path)
        mats = []
        for k, (u, d, m) in enumerate(zip(us, dims[1:], trunc[1:]), start=2):
            if u.size != d * m:
                raise FacespaceError(f"'UMatrix' of mode {k} holds {u.size} values, "
                                     f"{d} × {m} expected", path)
            mats.append(u.reshape((d, m), order="F"))
        sv = blocks.get("SVector", [])
        if len(sv) not in (2, 3):
            raise FacespaceError(f"a full model needs one 'SVector' block per mode, found "
                                 f"{len(sv)}", path)
        sv = sv[-2:]
        for k, (s, m) in enumerate(zip(sv, trunc[1:]), start=2):
            if s.size != m:
                raise FacespaceError(f"'SVector' of mode {k} holds {s.size} values, {m} "
                                     "expected", path)
        return TensorModelFile(dims, trunc, tensor, mean, u_matrices=tuple(mats),
                               singular_values=tuple(sv))
    return TensorModelFile(dims, trunc, tensor, mean, one("ModeMean", m2 + m3),
                           one("NeutralModeMean", m2 + m3))


def _format(values: np.ndarray, digits: int) -> str:
    flat = np.ascontiguousarray(values, np.float64).ravel(order="A")
    fmt = f"%.{int(digits)}g"
    return "\n".join([fmt] * len(flat)) % tuple(flat.tolist()) if len(flat) else ""


def write_tensor_model(path: str | os.PathLike, model: TensorModelFile,
                       digits: int = AUTHOR_DIGITS) -> Path:
    """Write a ``.rmm`` (``model.kind == "rmm"``) or a full text model, atomically.

    Parameters
    ----------
    digits : int
        Significant digits per value, 6..17 (default 13, within the author's reader's token
        buffer; 17 reads back bit for bit).
    """
    if not 6 <= int(digits) <= 17:
        raise FacespaceError(f"digits must be between 6 and 17, got {digits}")
    d = model.mode_dims
    t = model.truncated_dims

    def block(name: str, values: np.ndarray) -> str:
        return f"{name}\n{{\n{_format(np.asarray(values).ravel(order='F'), digits)}\n}}\n"

    header = (f"3 #number of modes\n{d[0]} {d[1]} {d[2]} #mode dimensions\n"
              f"{t[0]} {t[1]} {t[2]} #truncated mode dimensions\n")
    parts = [header, block("MultilinearModel", model.tensor)]
    if model.kind == "full":
        parts += [block("UMatrix", u) for u in model.u_matrices]
        parts += [block("SVector", s) for s in model.singular_values]
    else:
        parts += [block("ModeMean", model.mode_mean),
                  block("NeutralModeMean", model.neutral_mode_mean)]
    parts.append(block("Mean", model.mean))
    return write_text(path, "".join(parts))


__all__ = ["AUTHOR_DIGITS", "TensorModelFile", "read_tensor_model", "write_tensor_model"]
