"""Pickle cache of the benchmarks' synthetic data (``benchmarks/.cache/``, not committed).

Entries live in a sub-folder named after :func:`world_key`, a hash of the population defaults
and of the synthetic world's source code, so a change of the world (issue #11) never serves
data of an older one.
"""
from __future__ import annotations

import hashlib
import json
import pickle
from dataclasses import asdict
from pathlib import Path

import facespace.synth
from facespace.models import default_model_path
from facespace.synth.population import PopulationSpec, synthesize_population

CACHE = Path(__file__).parent / ".cache"


def world_key() -> str:
    """A short hash of the population defaults and of the synthetic-world source code."""
    h = hashlib.sha1(json.dumps(asdict(PopulationSpec()), sort_keys=True, default=str).encode())
    for p in sorted(Path(facespace.synth.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:10]


def source_key(package) -> str:
    """A short hash of a package's source code (e.g. ``facespace.landmarks``): for cached
    results of that code (landmark predictions), which must not outlive a change of it."""
    h = hashlib.sha1()
    for p in sorted(Path(package.__file__).parent.glob("*.py")):
        h.update(p.read_bytes())
    return h.hexdigest()[:8]


def training_database():
    """The shipped default model's training database, as ``tools/build_default_model.py``
    makes it: 100 people of seed 2016 × 25 faces, registered with the world's drift. The
    landmark model and the expression classifier of the benchmarks are trained on it too."""
    return cached("train_pop_100.pkl", lambda: synthesize_population(100, 4, seed=2016))


def model_key() -> str:
    """A short hash of the shipped default model file: for cached results of fits with it."""
    return hashlib.sha1(default_model_path().read_bytes()).hexdigest()[:8]


def cached(name: str, make):
    """The object cached under ``name`` (in this world's folder), made by ``make()`` the first
    time."""
    folder = CACHE / f"world-{world_key()}"
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    if p.exists():
        with open(p, "rb") as fh:
            return pickle.load(fh)
    obj = make()
    with open(p, "wb") as fh:
        pickle.dump(obj, fh)
    return obj
