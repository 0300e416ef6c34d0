"""Landmark prediction for 3D face sequences with a Markov random field (thesis §4.1).

* :mod:`.bp` — max-product loopy belief propagation in the log domain;
* :mod:`.graph` — the anatomically meaningful landmark graph over 18 landmarks;
* :mod:`.model` — :class:`LandmarkModel`, the learned node, edge and temporal Gaussians;
* :mod:`.tracking` — label selection and sequence-wide prediction, error measures.
"""
from .bp import BPResult, labelling_score, max_product_bp
from .graph import LANDMARK_GRAPH_EDGES, LANDMARK_GRAPH_NODES
from .model import LandmarkModel
from .tracking import (
                       LandmarkTrack,
                       landmark_errors,
                       predict_sequence_landmarks,
                       track_sequence_landmarks,
)

__all__ = ["BPResult", "LANDMARK_GRAPH_EDGES", "LANDMARK_GRAPH_NODES", "LandmarkModel",
           "LandmarkTrack", "labelling_score", "landmark_errors", "max_product_bp",
           "predict_sequence_landmarks", "track_sequence_landmarks"]
