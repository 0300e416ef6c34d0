"""facespace: statistical analysis of static and dynamic 3D faces.

Lengths are millimetres; +x is the subject's left, +y up, +z out of the face. The method follows
T. Bolkart, *Dynamic and Groupwise Statistical Analysis of 3D Faces*, PhD thesis, 2016.

Everything the command line does is a call here::

    import facespace as fs
    db = fs.synthesize_population(identities=12, intensities=1, seed=1)
    model = fs.build_model(db, identity_components=8, expression_components=7)
    scan = fs.simulate_scan(db, identity=2, expression="happiness", intensity=1, seed=3)
    result = fs.fit(model, scan.mesh, landmarks=scan.landmarks)
    print(fs.evaluate_fit(result, scan.ground_truth)["vertex_error_mm"]["median"])
"""
__version__ = "0.1.0"

from .batch import (  # noqa: E402
    fit_batch,
    landmark_corrected_population,
    register_batch,
    register_scans,
    registered_population,
)
from .data import (  # noqa: E402
    FaceDatabase,
    Template,
    default_template,
    export_database,
    import_database,
    load_kit,
)
from .errors import FacespaceError  # noqa: E402
from .evaluation import evaluate_fit, evaluate_sequences  # noqa: E402
from .evaluation.population import population_stats  # noqa: E402
from .fitting.align import AlignResult, align  # noqa: E402
from .fitting.engine import fit, fit_options, prepare_scan  # noqa: E402
from .fitting.engine import register_template as register  # noqa: E402
from .fitting.registration import SequenceResult, register_sequence  # noqa: E402
from .fitting.result import FitResult  # noqa: E402
from .io import read_landmarks, read_mesh, write_landmarks, write_mesh  # noqa: E402
from .landmarks.prediction import track_landmarks, train_landmark_model  # noqa: E402
from .models import (  # noqa: E402
    AdditiveModel,
    LinearWaveletModel,
    MultilinearModel,
    MultilinearWaveletModel,
    PCAModel,
    default_model,
    load_model,
)
from .models.build import build_model, evaluate_model  # noqa: E402
from .models.exchange import export_model, import_model  # noqa: E402
from .groupwise import optimize_correspondence  # noqa: E402
from .synth import synthesize_population  # noqa: E402
from .synth.scans import simulate_scan, simulate_sequence  # noqa: E402


def load_database(path) -> FaceDatabase:
    """Load a registered database file (``.npz``, no pickle).

    Parameters
    ----------
    path : path
        A file written by ``FaceDatabase.save`` / ``facespace synth population`` /
        ``facespace db import``.

    Returns
    -------
    FaceDatabase
        ``shapes`` (identities, expressions, n, 3) mm, ``present``, names and template.

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> db = fs.synthesize_population(identities=2, intensities=1, seed=0)
    >>> p = os.path.join(tempfile.mkdtemp(), "db.npz")
    >>> _ = db.save(p)
    >>> fs.load_database(p).shapes.shape == db.shapes.shape
    True
    """
    return FaceDatabase.load(path)


__all__ = ["AdditiveModel", "AlignResult", "FaceDatabase", "FacespaceError", "FitResult",
           "LinearWaveletModel", "MultilinearModel", "MultilinearWaveletModel", "PCAModel",
           "SequenceResult", "Template", "__version__", "align", "build_model", "default_model",
           "default_template", "evaluate_fit", "evaluate_model", "evaluate_sequences",
           "export_database", "export_model", "fit", "fit_batch", "fit_options", "import_database", "import_model", "landmark_corrected_population",
           "load_database", "load_kit",
           "load_model", "optimize_correspondence", "population_stats", "prepare_scan", "read_landmarks", "read_mesh",
           "register", "register_batch", "register_scans", "register_sequence",
           "registered_population", "simulate_scan", "simulate_sequence",
           "synthesize_population", "track_landmarks", "train_landmark_model",
           "write_landmarks", "write_mesh"]
