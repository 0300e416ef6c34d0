"""Groupwise correspondence optimisation of registered databases (thesis chapter 6)."""
from .energy import BiLaplacianEnergy, CompactnessEnergy
from .optimize import CorrespondenceOptions, CorrespondenceResult, optimize_correspondence
from .landmark_drift import DriftCorrectionOptions, correct_drift, drift_field
from .noise import NoisyStart, noisy_start

__all__ = ["BiLaplacianEnergy", "CompactnessEnergy", "CorrespondenceOptions",
           "CorrespondenceResult", "DriftCorrectionOptions", "NoisyStart",
           "correct_drift", "drift_field", "noisy_start", "optimize_correspondence"]
