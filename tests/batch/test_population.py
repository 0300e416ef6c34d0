import numpy as np

from facespace.batch.population import registered_population
from facespace.fitting.evaluation import surface_errors, vertex_errors


def test_nicp_registered_population_keeps_the_true_correspondence():
    """Every face is scanned and registered with NICP: the registrations lie on the true
    surfaces but drift within them, and the true faces are stored for measuring it."""
    db = registered_population(identities=1, intensities=1, seed=0, expressions=("surprise",))
    gt = db.ground_truth
    assert db.shapes.shape == gt["gt_shapes"].shape == (1, 2, 6706, 3)
    assert str(gt["registered_by"]) == "nicp"
    tri = db.template.triangles
    for e in range(2):
        reg, true = db.shapes[0, e].astype(float), gt["gt_shapes"][0, e].astype(float)
        assert np.median(surface_errors(reg, true, tri)) < 0.5          # on the surface, mm
        drift = np.median(vertex_errors(reg, true))
        assert 0.3 < drift < 4.0                                         # but slid within it
    assert (gt["registration_distance_mm"] < 1.5).all()
