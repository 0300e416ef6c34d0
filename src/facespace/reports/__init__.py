"""The library's jobs written as folders of files — JSON reports, meshes and pictures (PNG,
GIF): what each ``facespace`` command writes, one call each.

The only layer below the command line that draws (with :mod:`facespace.viz`); the analyses
themselves live in the layers below and return values.
"""
from . import summaries
from .demo import DemoResult, run_demo
from .groupwise import (
    correspondence_pictures,
    write_correspondence_optimization,
    write_correspondence_report,
    write_drift_correction,
)
from .models import write_model_evaluation, write_variation_pictures
from .motion import Pictures, write_animation, write_morph, write_recognition, write_synthesis
from .population import write_population_stats
from .scans import write_simulated_scan
from .sequences import write_sequence_evaluation

__all__ = ["write_simulated_scan", "DemoResult", "Pictures", "correspondence_pictures", "run_demo", "summaries",
           "write_animation",
           "write_correspondence_optimization", "write_correspondence_report",
           "write_drift_correction",
           "write_model_evaluation", "write_morph",
           "write_population_stats", "write_recognition", "write_sequence_evaluation",
           "write_synthesis", "write_variation_pictures"]
