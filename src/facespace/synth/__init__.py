"""Synthetic data with ground truth: expression recipes, deformation transfer, populations."""
from .deformation_transfer import DeformationTransfer, deformation_gradients
from .population import PopulationSpec, synthesize_population
from .recipes import EXPRESSIONS, ONE_SIDED, PROTOTYPICAL, RECIPES, recipe_for

__all__ = ["DeformationTransfer", "EXPRESSIONS", "ONE_SIDED", "PROTOTYPICAL", "PopulationSpec",
           "RECIPES", "deformation_gradients", "recipe_for", "synthesize_population"]
