"""facespace: statistical analysis of static and dynamic 3D faces.

Lengths are millimetres; +x is the subject's left, +y up, +z out of the face. The method follows
T. Bolkart, *Dynamic and Groupwise Statistical Analysis of 3D Faces*, PhD thesis, 2016.
"""
__version__ = "0.1.0"

from .data import FaceDatabase, Template, default_template, load_kit  # noqa: E402
from .errors import FacespaceError  # noqa: E402
from .models import MultilinearModel, PCAModel, load_model  # noqa: E402

__all__ = ["FaceDatabase", "FacespaceError", "MultilinearModel", "PCAModel", "Template",
           "__version__", "default_template", "load_kit", "load_model"]
