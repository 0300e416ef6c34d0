"""Correspondence of registered databases: groupwise optimisation (thesis chapter 6) and the
landmark-guided drift correction (:mod:`.landmark_drift`)."""
from .energy import BiLaplacianEnergy, CompactnessEnergy
from .optimize import CorrespondenceOptions, CorrespondenceResult, optimize_correspondence
from .landmark_drift import DriftCorrectionOptions, correct_drift, drift_field
from .noise import NoisyStart, noisy_start

__all__ = ["BiLaplacianEnergy", "CompactnessEnergy", "CorrespondenceOptions",
           "CorrespondenceResult", "DriftCorrectionOptions", "NoisyStart",
           "correct_drift", "drift_field", "noisy_start", "optimize_correspondence"]
