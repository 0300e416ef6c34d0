"""Errors against ground truth: of single fits, of model comparisons (thesis §5.3) and of
registered sequences (§4.5.2)."""
from .fits import evaluate_fit
from .sequences import evaluate_sequences

__all__ = ["evaluate_fit", "evaluate_sequences"]
