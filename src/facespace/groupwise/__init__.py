"""Groupwise correspondence optimisation of registered databases (thesis chapter 6)."""
from .energy import BiLaplacianEnergy, CompactnessEnergy
from .optimize import CorrespondenceOptions, CorrespondenceResult, optimize_correspondence
from .noise import NoisyStart, noisy_start

__all__ = ["BiLaplacianEnergy", "CompactnessEnergy", "CorrespondenceOptions",
           "CorrespondenceResult", "NoisyStart", "noisy_start", "optimize_correspondence"]
