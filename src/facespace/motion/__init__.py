"""Analyses of registered motion: morphing, synthesis, scan animation, expression recognition.

Thesis §4.4 (methods) and §4.5.4-4.5.7 (results). Registered sequences are identity
coefficients ``w2`` (m2,) and expression curves ``w3,i`` (F, m3) of a multilinear model.
"""
from .recognition import (
                          DEFAULT_CLASSES,
                          LandmarkExpressionClassifier,
                          confusion_matrix,
                          default_landmarks,
                          feature_noise_covariance,
                          landmarks_from_vertices,
                          model_space_database,
                          recognize_registrations,
                          sequence_apex,
)
from .registrations import (
                          RegisteredSequence,
                          expression_name,
                          frame_coefficients,
                          load_registered_sequence,
                          select_by_expression,
)
from .synthesis import (
                          AnimationResult,
                          CombinedPCA,
                          animate_scan,
                          apex_expression,
                          identity_distance,
                          identity_weights,
                          morph,
                          morph_coefficients,
                          temporally_register,
)

__all__ = ["AnimationResult", "CombinedPCA", "DEFAULT_CLASSES", "LandmarkExpressionClassifier",
           "RegisteredSequence", "animate_scan", "apex_expression", "confusion_matrix",
           "default_landmarks", "expression_name", "feature_noise_covariance",
           "frame_coefficients", "identity_distance",
           "identity_weights", "landmarks_from_vertices", "load_registered_sequence", "morph",
           "model_space_database", "morph_coefficients", "recognize_registrations",
           "select_by_expression", "sequence_apex", "temporally_register"]
