"""Landmark prediction for 3D face sequences with a Markov random field (thesis §4.1).

* :mod:`.bp` — max-product loopy belief propagation in the log domain;
* :mod:`.graph` — the anatomically meaningful landmark graph over 18 landmarks;
* :mod:`.model` — :class:`LandmarkModel`, the learned node, edge and temporal Gaussians;
* :mod:`.alignment` — the first frame aligned to the mean face (spin images, RANSAC, ICP);
* :mod:`.labels` — label sets and the potentials of a frame;
* :mod:`.shape_prior` — the point-distribution model fitted per frame (facespace improvement);
* :mod:`.tracking` — per-frame and sequence-wide prediction;
* :mod:`.evaluation` — landmark errors against the truth;
* :mod:`.prediction` — the public entry points (files and objects).
"""
from .bp import BPResult, labelling_score, max_product_bp
from .evaluation import landmark_errors
from .graph import LANDMARK_GRAPH_EDGES, LANDMARK_GRAPH_NODES
from .model import LandmarkModel
from .prediction import predict_landmarks_folder, track_landmarks, train_landmark_model
from .tracking import LandmarkTrack, predict_sequence_landmarks, track_sequence_landmarks

__all__ = ["BPResult", "LANDMARK_GRAPH_EDGES", "LANDMARK_GRAPH_NODES", "LandmarkModel",
           "LandmarkTrack", "labelling_score", "landmark_errors", "max_product_bp",
           "predict_landmarks_folder", "predict_sequence_landmarks", "track_landmarks",
           "track_sequence_landmarks", "train_landmark_model"]
