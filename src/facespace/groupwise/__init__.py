"""Groupwise correspondence optimisation of registered databases (thesis chapter 6)."""
from .energy import BiLaplacianEnergy, CompactnessEnergy
from .optimize import CorrespondenceOptions, CorrespondenceResult, optimize_correspondence

__all__ = ["BiLaplacianEnergy", "CompactnessEnergy", "CorrespondenceOptions",
           "CorrespondenceResult", "optimize_correspondence"]
