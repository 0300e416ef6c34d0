import numpy as np

from facespace.viz import render_mesh
from facespace.viz.render import view_rotation


def read_png(path):
    import matplotlib.image as mpimg
    return mpimg.imread(path)


def test_render_shaded_and_coloured(tmp_path, kit):
    t = kit.template
    p = render_mesh(tmp_path / "a.png", t.vertices, t.triangles)
    img = read_png(p)[..., :3]
    covered = (img.sum(-1) < 2.9).mean()
    assert 0.2 < covered < 0.9                       # the face fills part of the picture
    # colour map: values that rise with x put red on the image right, blue on the left
    vals = t.vertices[:, 0]
    img = read_png(render_mesh(tmp_path / "b.png", t.vertices, t.triangles, values=vals,
                               colorbar_label="x [mm]"))[..., :3]
    h, w, _ = img.shape
    row = img[h // 2, : int(w * 0.7)]
    face = row[row.sum(-1) < 2.9]
    assert face[:5, 2].mean() > face[:5, 0].mean()   # left edge bluish
    assert face[-5:, 0].mean() > face[-5:, 2].mean() # right edge reddish


def test_view_rotation_is_orthonormal():
    for v in ("front", "left", "right", "three-quarter", (15.0, -20.0)):
        r = view_rotation(v)
        assert np.allclose(r @ r.T, np.eye(3)) and np.isclose(np.linalg.det(r), 1)


def test_sequence_movement_plot_is_labelled_movement(tmp_path, monkeypatch):
    from facespace.viz import plots

    figures = []
    make = plots._figure

    def keep(*a, **k):
        figures.append(make(*a, **k))
        return figures[-1]

    monkeypatch.setattr(plots, "_figure", keep)
    n = 10
    arrays = {"vertex_error": np.full((3, n), 0.5), "movement": np.full(2 * n, 0.2),
              "ground_truth_movement": np.full(2 * n, 0.1)}
    # a template of another vertex count: no median-error rendering, the two curves only
    pngs = plots.plot_sequence_evaluation(arrays, tmp_path / "eval", np.zeros((n + 1, 3)),
                                          np.zeros((0, 3), int), 1)
    assert len(pngs) == 2 and (tmp_path / "eval_movement.png").exists()
    labels = [f.axes[0].get_xlabel() for f in figures]
    assert labels == ["error [mm]", "consecutive-frame movement [mm]"]
