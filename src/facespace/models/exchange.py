"""Models in and out of the thesis author's file formats.

* ``.rmm`` (restricted multilinear model, text) ↔ :class:`MultilinearModel`: the tensor, the
  mean weights, the neutral expression's weights and the data mean. It does not hold the training
  coefficients: an imported model knows their means and the training size, and their spread
  follows from the orthonormal columns of the HOSVD factors (``MultilinearModel.identity_std``).
  Its eigenvalues are those of the kept components, read off the tensor (for a HOSVD tensor the
  mode-2 Gram matrix ``M_(2) M_(2)ᵀ`` is the diagonal of the kept squared singular values).
* the full text model (``MultilinearModel``, ``UMatrix``, ``SVector``, ``Mean``) → a
  :class:`MultilinearModel` with its training coefficients (export too, for completeness).
* ``.lmm`` (multilinear wavelet model, binary) ↔ :class:`MultilinearWaveletModel`: the grid, the
  synthesis operator (checked against facespace's linear or cubic lifting basis), the per
  coefficient tensors, means and mean weights. The format has no neutral expression (the import
  uses the mean weights) and no global model (fits of an imported model start from the mean).

File layouts: :mod:`facespace.io.tensor_files` and :mod:`facespace.io.wavelet_files` (facts from
``../shared/reference/bolkart-tools-notes.md`` §1.4). The author's models are in metres; pass
``units="m"`` to import them in millimetres.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..data.database import FORMAT as DATABASE_FORMAT
from ..data.database import FaceDatabase
from ..data.exchange import resolve_template
from ..data.template import Template
from ..errors import FacespaceError
from ..io.npzfile import file_format
from ..io.tensor_files import AUTHOR_DIGITS, TensorModelFile, read_tensor_model, write_tensor_model
from ..io.validate import MIN_FULL_FACE_EXTENT_MM, existing_file, unit_problem
from ..io.wavelet_files import WaveletModelFile, read_wavelet_model, write_wavelet_model
from . import KINDS, load_model
from .multilinear import MultilinearModel
from .wavelet import MultilinearWaveletModel, WaveletSpace, _precompute_colours

#: length units of imported files → factor to millimetres
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
#: export formats per model class
EXPORT_FORMATS = {"rmm": MultilinearModel, "full": MultilinearModel,
                  "lmm": MultilinearWaveletModel}


def _scale(units: str) -> float:
    if units not in UNITS:
        raise FacespaceError(f"unknown units {units!r} (known: {', '.join(UNITS)})")
    return UNITS[units]


def multilinear_from_file(values: TensorModelFile, template: Template, *, units: str = "mm",
                          neutral_expression: int | None = None) -> MultilinearModel:
    """A :class:`MultilinearModel` from the values of a ``.rmm`` or full text model file.

    Parameters
    ----------
    values : TensorModelFile
    template : Template
        With ``d1 / 3`` vertices, the topology of the model.
    units : {'mm', 'cm', 'm'}
        Length unit of the file (tensor and mean are scaled to millimetres).
    neutral_expression : int, optional
        Full models only: the row of ``U3`` that is the neutral expression (default: none, the
        mean expression weights stand in, as for databases without a neutral face).
    """
    k = _scale(units)
    d1, d2, d3 = values.mode_dims
    _, m2, m3 = values.truncated_dims
    if d1 != 3 * template.n_vertices:
        raise FacespaceError(f"the model has {d1 // 3} vertices, the template "
                             f"{template.n_vertices}")
    vertex = (values.tensor * k).reshape(d1 // 3, 3, m2, m3)
    mean = (values.mean * k).reshape(-1, 3)
    flat = vertex.reshape(d1, m2, m3)
    if values.kind == "full":
        u2, u3 = values.u_matrices
        s2, s3 = values.singular_values
        if neutral_expression is not None and not 0 <= neutral_expression < d3:
            raise FacespaceError(f"neutral expression {neutral_expression} is not one of the "
                                 f"{d3} training expressions")
        neutral = u3[neutral_expression] if neutral_expression is not None else u3.mean(0)
        return MultilinearModel(mean, None, u2, u3, u2.mean(0), u3.mean(0), neutral,
                                (s2 * k) ** 2 / d3, (s3 * k) ** 2 / d2, "hosvd", template,
                                vertex_tensor=vertex)
    if neutral_expression is not None:
        raise FacespaceError("a .rmm file stores its neutral expression's weights; "
                             "neutral_expression applies to full models only")
    w = values.mode_mean
    g2 = np.einsum("iab,icb->ac", flat, flat)
    g3 = np.einsum("iab,iac->bc", flat, flat)
    eig2 = np.sort(np.linalg.eigvalsh(g2))[::-1].clip(0) / d3
    eig3 = np.sort(np.linalg.eigvalsh(g3))[::-1].clip(0) / d2
    return MultilinearModel(mean, None, np.zeros((0, m2)), np.zeros((0, m3)), w[:m2], w[m2:],
                            values.neutral_mode_mean[m2:], eig2, eig3, "hosvd", template,
                            vertex_tensor=vertex, training_size=(d2, d3))


def multilinear_to_file(model: MultilinearModel, kind: str = "rmm") -> TensorModelFile:
    """The values of ``model`` for a ``.rmm`` (``kind="rmm"``) or full text model file (mm).

    Full models need the training coefficients; their singular values are
    ``sqrt(eigenvalue × d)`` of the kept components."""
    n = model.template.n_vertices
    m2, m3 = model.n_identity_components, model.n_expression_components
    d2, d3 = model.training_shape
    tensor = model.vertex_tensor.reshape(3 * n, m2, m3)
    dims, trunc = (3 * n, d2, d3), (3 * n, m2, m3)
    mean = model.mean.reshape(-1)
    if kind == "full":
        if not model.has_training_coefficients:
            raise FacespaceError("a full text model needs the training coefficients, which "
                                 "this model (imported from .rmm) does not have")
        sv = (np.sqrt(np.asarray(model.identity_eigenvalues[:m2]) * d3),
              np.sqrt(np.asarray(model.expression_eigenvalues[:m3]) * d2))
        return TensorModelFile(dims, trunc, tensor, mean,
                               u_matrices=(model.identity_coefficients,
                                           model.expression_coefficients),
                               singular_values=sv)
    if kind != "rmm":
        raise FacespaceError(f"unknown text model kind {kind!r} (rmm or full)")
    return TensorModelFile(dims, trunc, tensor, mean,
                           np.concatenate([model.identity_mean, model.expression_mean]),
                           np.concatenate([model.identity_mean, model.neutral_expression]))


def wavelet_to_file(model: MultilinearWaveletModel) -> WaveletModelFile:
    """The values of a multilinear wavelet model for a ``.lmm`` file (mm).

    The singular values written are the HOSVD's all-orthogonality slice norms of each
    coefficient's core (``‖M_k[:, a, :]‖`` for mode 2, ``‖M_k[:, :, b]‖`` for mode 3; unused by
    fitting)."""
    sp_ = model.space
    h, w = sp_.transform.shape
    core = np.asarray(model.core, np.float64)
    sv = np.concatenate([np.sqrt((core ** 2).sum(axis=(1, 3))),
                         np.sqrt((core ** 2).sum(axis=(1, 2)))], 1)
    return WaveletModelFile(tuple(sp_.base), sp_.levels + 1, (w, h), sp_.synthesis,
                            tuple(model.training_shape), core, sv,
                            np.asarray(model.mean, np.float64),
                            np.concatenate([model.identity_mean, model.expression_mean], 1))


def wavelet_from_file(values: WaveletModelFile, template: Template, *, units: str = "mm",
                      reference: np.ndarray | None = None,
                      global_model: MultilinearModel | None = None
                      ) -> MultilinearWaveletModel:
    """A :class:`MultilinearWaveletModel` on ``template``'s UVs from the values of a ``.lmm``.

    The synthesis operator of the file must be facespace's linear or cubic lifting basis on the
    file's grid (the basis is recognised from it).

    Parameters
    ----------
    reference : ndarray, shape (n, 3), optional
        The training mean face (mm) for the grid → template map: it shapes the template
        vertices no grid point sees (eyelids, inner lips). Default: the model's mean grid mapped
        with the template's own shape as the prior (those vertices then keep the template's
        local shape).
    global_model : MultilinearModel, optional
        A global model of the same training data for the fit's initialisation (e.g. the
        author's ``.rmm`` of the same database); without it a fit starts from the landmarks
        alone, as the author's tools.
    """
    k = _scale(units)
    levels = values.levels - 1
    basis = None
    for name in ("linear", "cubic"):
        space = WaveletSpace(template, template.vertices, tuple(values.base), levels, name)
        ours = space.synthesis
        if ours.shape == values.synthesis.shape:
            diff = abs(ours - values.synthesis).max() if ours.nnz else 0.0
            if diff <= 1e-9 * max(abs(ours).max(), 1.0):
                basis = name
                break
    if basis is None:
        raise FacespaceError("the file's synthesis operator is neither facespace's linear nor "
                             "its cubic lifting basis on the same grid")
    m2 = values.core.shape[2]
    w = values.mean_weights
    mean = values.mean * k
    if reference is None:
        reference = space.to_template(space.reconstruct_grid(mean))
    space = WaveletSpace(template, np.asarray(reference, float), space.base, space.levels, basis)
    if global_model is not None and not global_model.template.same_topology(template):
        raise FacespaceError("the global model's topology differs from the template's")
    model = MultilinearWaveletModel(space, mean, values.core * k, w[:, :m2], w[:, m2:],
                                    w[:, m2:], tuple(values.training_shape),
                                    global_model=global_model)
    _precompute_colours(model.space)
    return model


def mean_face(path: str | os.PathLike) -> np.ndarray | None:
    """The training mean face (n, 3) mm stored in a database or model file, else None (a
    template file)."""
    fmt = file_format(path)
    if fmt == DATABASE_FORMAT:
        db = FaceDatabase.load(path)
        return np.asarray(db.shapes[db.present], float).mean(0)
    if fmt == KINDS["multilinear"][1]:
        return np.asarray(load_model(path).mean, float)
    if fmt in (KINDS["wavelet-multilinear"][1], KINDS["wavelet-linear"][1]):
        return np.asarray(load_model(path).space.reference, float)
    return None


def import_model(path: str | os.PathLike, template: Template | str | os.PathLike | None = None,
                 *, units: str = "mm", neutral_expression: int | None = None,
                 reference: np.ndarray | None = None,
                 global_model: MultilinearModel | str | os.PathLike | None = None
                 ) -> MultilinearModel | MultilinearWaveletModel:
    """Read one of the author's model files: ``.lmm`` (binary wavelet model) by its suffix,
    otherwise a ``.rmm`` or full text multilinear model (recognised by its blocks).

    Parameters
    ----------
    path : path
    template : Template or path, optional
        The topology (and, for ``.lmm``, the UV chart) the model was trained in: a
        :class:`Template`, or a template, model or database file (default: the kit's). A
        database or model file also gives ``.lmm`` its reference face (:func:`mean_face`).
    units : {'mm', 'cm', 'm'}
        Length unit of the file (the author's models are in metres).
    neutral_expression : int, optional
        Full text models: the training expression that is neutral.
    reference : ndarray (n, 3), optional
        ``.lmm``: the training mean face, mm (see :func:`wavelet_from_file`).
    global_model : MultilinearModel or path, optional
        ``.lmm``: a global multilinear model of the same data for the fit's initialisation
        (a facespace model file or a ``.rmm`` / full text model, read with ``units``).

    Errors name the file.

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> db = fs.synthesize_population(identities=4, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=3, expression_components=2)
    >>> p = os.path.join(tempfile.mkdtemp(), "m.rmm")
    >>> _ = fs.export_model(m, p, "rmm", digits=17)
    >>> m2 = fs.import_model(p, m.template)
    >>> bool(np.array_equal(m2.reconstruct(), m.reconstruct()))
    True
    """
    path = Path(path)
    if not isinstance(template, Template):
        if template is not None and reference is None and Path(template).suffix == ".npz" \
                and path.suffix.lower() == ".lmm":
            reference = mean_face(template)
        template = resolve_template(template)
    if global_model is not None and not isinstance(global_model, MultilinearModel):
        g = Path(global_model)
        global_model = load_model(g, ("multilinear",)) if g.suffix == ".npz" \
            else import_model(g, template, units=units)
    try:
        if path.suffix.lower() == ".lmm":
            model = wavelet_from_file(read_wavelet_model(path), template, units=units,
                                      reference=reference, global_model=global_model)
        else:
            existing_file(path, "model file")
            model = multilinear_from_file(read_tensor_model(path), template, units=units,
                                          neutral_expression=neutral_expression)
    except FacespaceError as e:
        if e.path is None:
            raise FacespaceError(e.problem, path) from None
        raise
    extent = float(np.ptp(model.reconstruct(), axis=0).max())
    problem = unit_problem(extent, MIN_FULL_FACE_EXTENT_MM)
    if problem:
        raise FacespaceError(f"model's mean face read as {units}: {problem} (the author's "
                             "models are in metres: units='m')", path)
    return model


def export_model(model, path: str | os.PathLike, fmt: str | None = None,
                 digits: int = AUTHOR_DIGITS) -> Path:
    """Write ``model`` in one of the author's formats, atomically (units: mm).

    Parameters
    ----------
    model : MultilinearModel (``fmt`` ``"rmm"`` or ``"full"``) or MultilinearWaveletModel
        (``"lmm"``).
    fmt : {'rmm', 'full', 'lmm'}, optional
        Default: ``"lmm"`` for wavelet models, else ``"rmm"``.
    digits : int
        Significant digits of the text formats (default 13: within the author's reader's
        20-character tokens; 17: bit-exact round trip).

    Examples
    --------
    >>> import facespace as fs, tempfile, os
    >>> db = fs.synthesize_population(identities=3, intensities=1, seed=0)
    >>> m = fs.build_model(db, identity_components=2, expression_components=2)
    >>> p = fs.export_model(m, os.path.join(tempfile.mkdtemp(), "m.rmm"))
    >>> open(p).readline().split()[0]
    '3'
    """
    if fmt is None:
        fmt = "lmm" if isinstance(model, MultilinearWaveletModel) else "rmm"
    if fmt not in EXPORT_FORMATS:
        raise FacespaceError(f"unknown model format {fmt!r} (known: {', '.join(EXPORT_FORMATS)})")
    if not isinstance(model, EXPORT_FORMATS[fmt]):
        raise FacespaceError(f"the {fmt} format holds a {EXPORT_FORMATS[fmt].__name__}, not a "
                             f"{type(model).__name__}")
    if fmt == "lmm":
        return write_wavelet_model(path, wavelet_to_file(model))
    return write_tensor_model(path, multilinear_to_file(model, fmt), digits)


__all__ = ["EXPORT_FORMATS", "UNITS", "export_model", "import_model", "multilinear_from_file",
           "multilinear_to_file", "wavelet_from_file", "wavelet_to_file"]
