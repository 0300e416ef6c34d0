import numpy as np
import pytest

from facespace.data import Template
from facespace.errors import FacespaceError


def test_template_topology(kit):
    t = kit.template
    assert t.n_vertices == 6706 and t.triangles.shape == (13120, 3)
    assert set(t.boundary_loops) == {"outer", "mouth", "left_eye", "right_eye"}
    # every boundary edge belongs to exactly one loop and loops are closed chains of edges
    e = np.sort(np.concatenate([t.triangles[:, [0, 1]], t.triangles[:, [1, 2]],
                                t.triangles[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    boundary = {tuple(x) for x in uniq[counts == 1]}
    loop_edges = set()
    for loop in t.boundary_loops.values():
        for a, b in zip(loop, np.roll(loop, -1)):
            loop_edges.add(tuple(sorted((int(a), int(b)))))
    assert loop_edges == boundary
    v = t.vertices
    assert v[t.boundary_loops["left_eye"]][:, 0].mean() > 20      # subject's left = +x
    assert v[t.boundary_loops["right_eye"]][:, 0].mean() < -20
    assert len(t.boundary_loops["outer"]) > len(t.boundary_loops["mouth"])


def test_landmark_vocabulary(kit):
    t = kit.template
    need = ("right_eye_outer right_eye_inner left_eye_inner left_eye_outer nose_tip right_alar "
            "left_alar subnasale right_mouth_corner left_mouth_corner upper_lip_center "
            "lower_lip_center chin").split()
    assert set(need) <= set(t.landmarks)
    assert t.rigid_landmarks == tuple(need[:8])
    p = {k: t.vertices[t.landmark_index(k)] for k in need}
    assert p["left_eye_outer"][0] > p["left_eye_inner"][0] > 0 > p["right_eye_inner"][0] \
        > p["right_eye_outer"][0]
    assert p["nose_tip"][2] == pytest.approx(t.vertices[:, 2].max(), abs=1.0)
    assert p["chin"][1] < p["lower_lip_center"][1] < p["upper_lip_center"][1] \
        < p["subnasale"][1] < p["nose_tip"][1]
    # outer eye corners ~ 89 mm apart on the generic neutral (kit README)
    assert np.linalg.norm(p["left_eye_outer"] - p["right_eye_outer"]) == pytest.approx(89.2, abs=1)
    assert t.landmark_index("mp68_30") == t.landmarks["nose_tip"]
    with pytest.raises(FacespaceError, match="unknown landmark"):
        t.landmark_index("third_eye")


def test_regions_and_serialisation(kit):
    t = kit.template
    assert len(t.region_names) == 8
    nose = t.region_mask("nose")
    assert nose[t.landmarks["nose_tip"]] and not nose[t.landmarks["chin"]]
    assert t.region_mask("left_eye")[t.landmarks["left_eye_outer"]]
    t2 = Template.from_arrays(t.to_arrays())
    assert t2.same_topology(t) and t2.landmarks == t.landmarks
    assert all(np.array_equal(t2.boundary_loops[k], t.boundary_loops[k]) for k in t.boundary_loops)


def test_kit_head_and_modes(kit):
    n = kit.template.n_vertices
    assert kit.identity_modes.shape == (100, n, 3) and kit.expression_modes.shape == (53, n, 3)
    head = kit.head()
    assert np.allclose(head[:n], kit.template.vertices)
    assert "Teeth" in kit.head_region_names and "Eyeball left" in kit.head_region_names
    w = np.random.default_rng(0).standard_normal(100)
    h = kit.head(w)
    # identity modes act smoothly across the template border: head vertices beyond the template
    # move like their template neighbours (float16 storage costs < 0.05 mm)
    assert np.isfinite(h).all() and np.abs(h - kit.head()).max() > 1.0
    assert kit.head_triangles.max() < len(kit.head_vertices)
