"""Errors against ground truth: of single fits, of model comparisons (thesis §5.3) and of
registered sequences (§4.5.2)."""
from .fits import evaluate_fit

__all__ = ["evaluate_fit"]
