"""Pictures: headless mesh renders and plots."""
from .plots import plot_quality
from .render import Panel, render_mesh, render_panels

__all__ = ["Panel", "plot_quality", "render_mesh", "render_panels"]
