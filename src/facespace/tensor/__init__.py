"""Tensor algebra and Tucker decompositions."""
from .core import fold, mode_dot, multi_mode_dot, unfold
from .tucker import Tucker2, hooi, hosvd, ranks_for_variance

__all__ = ["Tucker2", "fold", "hooi", "hosvd", "mode_dot", "multi_mode_dot",
           "ranks_for_variance", "unfold"]
