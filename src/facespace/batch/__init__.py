"""Running many items on dask.distributed, resumable."""
from .runner import BatchItem, run_batch

__all__ = ["BatchItem", "run_batch"]
