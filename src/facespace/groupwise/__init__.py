"""Groupwise correspondence optimisation of registered databases (thesis chapter 6)."""
from .energy import BiLaplacianEnergy, CompactnessEnergy

__all__ = ["BiLaplacianEnergy", "CompactnessEnergy"]
