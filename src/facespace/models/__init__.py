"""Statistical face models and their quality measures."""
from ._file import model_format
from .multilinear import MultilinearModel
from .pca import PCAModel


def load_model(path):
    """Load any facespace model file, dispatching on its ``format`` entry."""
    from ..errors import FacespaceError
    fmt = model_format(path)
    for cls, f in ((MultilinearModel, "facespace-multilinear-model"),
                   (PCAModel, "facespace-pca-model")):
        if fmt == f:
            return cls.load(path)
    raise FacespaceError(f"not a model file (format {fmt!r})", path)


__all__ = ["MultilinearModel", "PCAModel", "load_model", "model_format"]
