"""FaceDatabase: the stored true correspondence (issue #11) is checked like the shapes."""
import numpy as np
import pytest

from facespace.data.database import FaceDatabase
from facespace.errors import FacespaceError


def test_ground_truth_correspondence_must_match_the_shapes(tiny_db):
    """A true correspondence of another shape, or with NaNs, is a one-line error."""
    db = tiny_db
    args = (db.present, db.identity_ids, db.expression_names, db.expression_intensities,
            db.template)
    ok = FaceDatabase(db.shapes, *args, {"gt_shapes": np.asarray(db.shapes) + 1.0})
    assert np.allclose(ok.true_shapes, np.asarray(db.shapes) + 1.0)
    assert np.array_equal(db.true_shapes, db.shapes)          # no drift: the shapes themselves
    for bad in (np.asarray(db.shapes)[:, :2], np.full(db.shapes.shape, np.nan)):
        with pytest.raises(FacespaceError, match="ground-truth shapes") as e:
            FaceDatabase(db.shapes, *args, {"gt_shapes": bad})
        assert "\n" not in str(e.value)
