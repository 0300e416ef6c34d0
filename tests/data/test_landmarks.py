"""Anthropometric landmark definitions and annotation noise."""
import numpy as np
import pytest

from facespace.data import load_kit
from facespace.data.landmarks import (ANNOTATION_NOISE, LANDMARK_DEFINITIONS, annotation_frames,
                                      definition_vertices, landmark_set_names)
from facespace.errors import FacespaceError


def test_every_named_landmark_has_a_definition(kit):
    tpl = kit.template
    assert set(LANDMARK_DEFINITIONS) == set(tpl.landmarks)
    for name, d in LANDMARK_DEFINITIONS.items():
        # each named landmark is the template's Multi-PIE twin
        assert tpl.landmarks[name] == tpl.multipie68[d.mp68]
    codes = {d.code for d in LANDMARK_DEFINITIONS.values()}
    assert {"ex", "en", "n", "prn", "al", "sn", "ch", "ls", "li", "pg"} <= codes
    assert len(ANNOTATION_NOISE) == 68


def test_definition_vertices_on_the_mean_face(kit):
    tpl = kit.template
    v = tpl.vertices
    d = definition_vertices(v, tpl)
    x, y, z = v.T
    # pronasale is the most anterior nose point; pogonion the most anterior chin point
    assert z[d["nose_tip"]] == z[tpl.region_mask("nose")].max()
    assert z[d["chin"]] > z[tpl.landmarks["chin"]]
    # symmetric mean face: left/right picks mirror each other
    for side in ("eye_outer", "eye_inner", "alar", "mouth_corner", "brow_inner", "brow_outer"):
        a, b = v[d[f"left_{side}"]], v[d[f"right_{side}"]]
        assert np.allclose(a * [-1, 1, 1], b, atol=0.5), side
    # order along the profile: n above prn above sn above ls above li above pg
    ys = [y[d[k]] for k in ("nasion", "nose_tip", "subnasale", "upper_lip_center",
                            "lower_lip_center", "chin")]
    assert all(a > b for a, b in zip(ys, ys[1:]))
    # en medial of ex; al lateral of the template's nostril points
    assert abs(x[d["left_eye_inner"]]) < abs(x[d["left_eye_outer"]])
    assert abs(x[d["left_alar"]]) > abs(x[tpl.landmarks["left_alar"]])
    # nasion: the deepest midline point between glabella and pronasale
    assert z[d["nasion"]] < z[d["nose_tip"]] - 20


def test_annotation_frames_are_orthonormal_and_tangent(kit):
    tpl = kit.template
    names = landmark_set_names(tpl, "all")
    assert len(names) == 18 + 68
    frames, sds = annotation_frames(tpl.vertices, tpl, names)
    assert np.allclose(np.einsum("lij,lkj->lik", frames, frames), np.eye(3)[None], atol=1e-9)
    assert (sds[:, 2] < sds[:, 0]).all()
    with pytest.raises(FacespaceError, match="landmark set"):
        landmark_set_names(tpl, "dlib")
