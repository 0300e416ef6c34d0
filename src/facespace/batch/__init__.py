"""Batches on dask.distributed, resumable: the generic runner and the fit/registration jobs."""
from .jobs import fit_batch, register_batch, register_scans
from .population import landmark_corrected_population, registered_population
from .runner import BatchItem, run_batch

__all__ = ["BatchItem", "fit_batch", "landmark_corrected_population", "register_batch",
           "register_scans", "registered_population", "run_batch"]
