import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("FACESPACE_QUIET", "1")


@pytest.fixture(scope="session")
def kit():
    from facespace.data import load_kit
    return load_kit()


@pytest.fixture(scope="session")
def small_db():
    """8 identities x 7 expressions (neutral + 6 apex), seeded: the calibrated world's people
    and performances, in true correspondence (``drift_mm=0``), so that vertex errors against
    the ground truth measure the algorithms under test, not the registration drift a model
    trained on drifted shapes inherits (that is measured in ``benchmarks/``, and in the
    tests of the drift itself)."""
    from facespace.synth import synthesize_population
    return synthesize_population(8, 1, seed=5, drift_mm=0)


@pytest.fixture(scope="session")
def tiny_db(small_db):
    """6 identities x 4 expressions cut out of the small population."""
    return small_db.subset(range(6), [0, 2, 4, 6])


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def corpus_dir(tmp_path_factory):
    """A bad-input corpus folder holding the small valid fixtures (``valid/``) of
    ``tests/bad_inputs/make_corpus.py``; tests add the bad files they need with
    ``build_corpus(corpus_dir, only=...)``. Its parent folder holds nothing else but the runs'
    output folders (``runs/``), so a snapshot of it shows what a run wrote outside its own."""
    from tests.bad_inputs.make_corpus import build_valid
    d = tmp_path_factory.mktemp("bad_inputs") / "corpus"
    build_valid(d)
    return d
