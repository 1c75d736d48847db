"""Static figures (PNG, matplotlib), one look (``viz.style``). Plain data in, a file out.

One module per subject, every figure importable from here:

- ``viz.figures.run``: the world and a simulated run (``simulate`` → run.png);
- ``viz.figures.local_view``: local views, the features command's scan figure (scan_K.png);
- ``viz.figures.merging``: the views integration after the paper's Fig. 2 (fig2.png);
- ``viz.figures.matching``: the self-location evaluation (match-eval.png);
- ``viz.figures.occupancy``: SONMAP's grid, entropy and targets (grid.png);
- ``viz.figures.diktiometric_map``: the map of places after the paper's Fig. 1 / Fig. 3.b
  (map.png) and the paper's Fig. 3, world | map | grid (fig3.png);
- ``viz.figures.coverage``: coverage over distance travelled per strategy (coverage.png).

Matplotlib loads when a figure is drawn, not on import.
"""

from viz.figures.coverage import plot_coverage
from viz.figures.diktiometric_map import draw_diktiometric_map, plot_diktiometric_map, plot_fig3
from viz.figures.local_view import (
    CORNER_KIND_IDS,
    draw_ellipses,
    draw_local_view,
    plot_local_view,
    plot_scan_features,
)
from viz.figures.matching import plot_match_eval
from viz.figures.merging import plot_fig2, worst_right_angle_deg
from viz.figures.occupancy import plot_occupancy
from viz.figures.run import draw_world, plot_simulated_run

__all__ = [
    "CORNER_KIND_IDS",
    "draw_diktiometric_map",
    "draw_ellipses",
    "draw_local_view",
    "draw_world",
    "plot_coverage",
    "plot_diktiometric_map",
    "plot_fig2",
    "plot_fig3",
    "plot_local_view",
    "plot_match_eval",
    "plot_occupancy",
    "plot_scan_features",
    "plot_simulated_run",
    "worst_right_angle_deg",
]
