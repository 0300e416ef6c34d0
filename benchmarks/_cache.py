"""Pickle cache of the benchmarks' synthetic data (``benchmarks/.cache/``, not committed)."""
from __future__ import annotations

import pickle
from pathlib import Path

CACHE = Path(__file__).parent / ".cache"


def cached(name: str, make):
    """The object cached under ``name``, made by ``make()`` the first time."""
    CACHE.mkdir(exist_ok=True)
    p = CACHE / name
    if p.exists():
        with open(p, "rb") as fh:
            return pickle.load(fh)
    obj = make()
    with open(p, "wb") as fh:
        pickle.dump(obj, fh)
    return obj
