"""Statistical face models and their quality measures."""
from importlib import resources

import numpy as np

from ..errors import FacespaceError
from ..io.npzfile import file_format as model_format
from ..io.validate import MIN_FULL_FACE_EXTENT_MM, unit_problem
from .additive import AdditiveModel
from .multilinear import MultilinearModel
from .pca import PCAModel
from .wavelet import LinearWaveletModel, MultilinearWaveletModel


def default_model_path():
    """Path of the shipped default model (30 × 7, trained on a synthetic population of the
    embedded kit by ``tools/build_default_model.py``)."""
    return resources.files("facespace.data") / "kit" / "default_model.npz"


def default_model() -> MultilinearModel:
    """The shipped default multilinear model (30 identity × 7 expression components, trained on
    100 × 25 synthetic faces of the embedded kit; template topology, mm).

    Examples
    --------
    >>> import facespace as fs
    >>> m = fs.default_model()
    >>> (m.n_identity_components, m.n_expression_components)
    (30, 7)
    """
    return MultilinearModel.load(default_model_path())


#: model kind -> (class, stored format)
KINDS = {"multilinear": (MultilinearModel, "facespace-multilinear-model"),
         "pca": (PCAModel, "facespace-pca-model"),
         "additive": (AdditiveModel, "facespace-additive-model"),
         "wavelet-multilinear": (MultilinearWaveletModel, "facespace-multilinear-wavelet-model"),
         "wavelet-linear": (LinearWaveletModel, "facespace-linear-wavelet-model")}


def model_kind(model) -> str:
    """The kind of a model value (``"multilinear"``, ``"pca"``, ``"additive"``,
    ``"wavelet-multilinear"``, ``"wavelet-linear"``)."""
    for kind, (cls, _) in KINDS.items():
        if isinstance(model, cls):
            return kind
    raise FacespaceError(f"not a facespace model: {type(model).__name__}")


def load_model(path, kinds: tuple[str, ...] | None = None):
    """Load any facespace model file, dispatching on its stored ``format`` entry.

    Parameters
    ----------
    path : path or "default"
        A multilinear, PCA, additive, multilinear wavelet or linear wavelet model file
        (``.npz`` of plain arrays, no pickle); ``"default"`` is the shipped default multilinear
        model.
    kinds : tuple of str, optional
        The kinds the caller accepts (see :data:`KINDS`); another kind is a clear error.

    Returns
    -------
    MultilinearModel, PCAModel, AdditiveModel, MultilinearWaveletModel or LinearWaveletModel

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> p = os.path.join(tempfile.mkdtemp(), "pca.npz")
    >>> _ = fs.build_model(db, kind="pca", components=4).save(p)
    >>> type(fs.load_model(p)).__name__
    'PCAModel'
    """
    if str(path) == "default":
        path = default_model_path()
    fmt = model_format(path)
    for kind, (cls, f) in KINDS.items():
        if fmt == f:
            if kinds is not None and kind not in kinds:
                raise FacespaceError(f"is a {kind} model; this needs a {' or '.join(kinds)} "
                                     "model", path)
            model = cls.load(path)
            _check_units(model, path)
            return model
    raise FacespaceError(f"not a model file (format {fmt!r})", path)


def _check_units(model, path) -> None:
    """A model whose mean face is not face-sized in millimetres is refused (e.g. a model
    trained on a database in metres, beside a template in millimetres)."""
    face = model.mean if isinstance(model, PCAModel) else model.reconstruct()
    face = np.asarray(face, float).reshape(-1, 3)
    problem = unit_problem(float(np.ptp(face, axis=0).max()), MIN_FULL_FACE_EXTENT_MM) \
        if np.isfinite(face).all() \
        else "the mean face has NaN or infinite coordinates"
    if problem:
        raise FacespaceError(f"model's mean face: {problem}", path)


__all__ = ["KINDS", "AdditiveModel", "LinearWaveletModel", "MultilinearModel", "MultilinearWaveletModel",
           "PCAModel", "default_model", "default_model_path", "load_model", "model_format",
           "model_kind"]
