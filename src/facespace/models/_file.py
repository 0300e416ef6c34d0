"""Versioned model files: one ``.npz`` of plain arrays with ``format`` and ``version`` entries."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..data.database import _open_npz
from ..errors import FacespaceError


def read_model_arrays(path: str | os.PathLike, fmt: str, version: int) -> dict[str, np.ndarray]:
    path = Path(path)
    with _open_npz(path, fmt) as z:
        a = {k: z[k] for k in z.files}
    if int(a.get("version", 0)) > version:
        raise FacespaceError(f"model file version {int(a['version'])} is newer than supported "
                             f"({version})", path)
    return a


def model_format(path: str | os.PathLike) -> str:
    """The ``format`` entry of a facespace file."""
    path = Path(path)
    if not path.exists():
        raise FacespaceError("no such file", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "format" not in z.files:
                raise FacespaceError("not a facespace model file (no 'format' entry)", path)
            return str(z["format"])
    except FacespaceError:
        raise
    except Exception as e:
        raise FacespaceError(f"not a readable .npz file ({type(e).__name__})", path) from None
