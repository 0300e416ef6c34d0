"""Synthetic data with ground truth: expression recipes, deformation transfer, populations."""
from .deformation_transfer import DeformationTransfer, deformation_gradients
from .population import PopulationSpec, synthesize_population
from .recipes import PROTOTYPICAL, RECIPES

__all__ = ["DeformationTransfer", "PROTOTYPICAL", "PopulationSpec", "RECIPES",
           "deformation_gradients", "synthesize_population"]
