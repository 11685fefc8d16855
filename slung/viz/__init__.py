"""Figures of plans and flights: dashboard, animation, tracking plots.

Every function returns a :class:`matplotlib.figure.Figure` (or writes a file) and never
calls ``show()``.
"""

from .animation import animate
from .dashboard import (
    ANIMATION_FORMATS,
    derived_signals,
    draw_vehicle,
    normalize_limits,
    paths_3d,
    plan_figure,
    time_series,
)
from .report_plots import paths_figure, tracking_error_figure
from .tracking import error_plots, samples_from_simulation, tracking_errors

__all__ = ["animate", "derived_signals", "draw_vehicle", "normalize_limits", "paths_3d",
           "plan_figure", "time_series", "paths_figure", "tracking_error_figure",
           "error_plots", "samples_from_simulation", "tracking_errors", "ANIMATION_FORMATS"]
