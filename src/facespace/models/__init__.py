"""Statistical face models and their quality measures."""
from importlib import resources

from ..errors import FacespaceError
from ..io.npzfile import file_format as model_format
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


def load_model(path):
    """Load any facespace model file, dispatching on its stored ``format`` entry.

    Parameters
    ----------
    path : path or "default"
        A multilinear, PCA, multilinear wavelet or linear wavelet model file (``.npz`` of plain
        arrays, no pickle); ``"default"`` is the shipped default multilinear model.

    Returns
    -------
    MultilinearModel, PCAModel, MultilinearWaveletModel or LinearWaveletModel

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
    for cls, f in ((MultilinearModel, "facespace-multilinear-model"),
                   (PCAModel, "facespace-pca-model"),
                   (MultilinearWaveletModel, "facespace-multilinear-wavelet-model"),
                   (LinearWaveletModel, "facespace-linear-wavelet-model")):
        if fmt == f:
            return cls.load(path)
    raise FacespaceError(f"not a model file (format {fmt!r})", path)


__all__ = ["LinearWaveletModel", "MultilinearModel", "MultilinearWaveletModel", "PCAModel",
           "default_model", "default_model_path", "load_model", "model_format"]
