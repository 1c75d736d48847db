"""One look shared by every static figure (and the rerun views): colours of materials, corner
kinds, paths, estimators and matcher methods; how figures are made and saved.

Matplotlib is imported only inside the functions, so importing this module stays cheap (the
rerun sink and the snapshot reader take their colours from here too).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

MATERIAL_COLOURS = {"wall": "#222222", "glass": "#3b8fd9", "absorber": "#b5651d"}
MATERIAL_STYLES = {"wall": "-", "glass": "--", "absorber": "-."}
PATH_COLOURS = {"true": "#1a9850", "odometry": "#d73027", "estimate": "#4575b4"}
CORNER_COLOURS = {"convex": "#e41a1c", "concave": "#377eb8", "ending": "#ff7f00"}
# ending corners: one marker per EndingReason value (diktiometric.lasmap.views.EndingReason)
ENDING_MARKERS = {"occluded": "x", "no_echo": "s", "field_of_view": "D", "depth_jump": "^"}
LASER_COLOUR = "#7b3294"
LASER_MAP_COLOUR = "#cfb0e8"  # the cells hit so far: a pale laser colour, under the walls
SONAR_COLOUR = "#41ab5d"
TRUTH_COLOUR = "#000000"  # true corners, markers of the known answer
TRUE_WALL_COLOUR = "#999999"  # the true room drawn under an estimate
SENSOR_COLOUR = "#000000"
# one colour per estimator of the views integration (diktiometric.evaluation.merging)
# (the paper's literal WLS and the all-C++ factor graph are the variants run beside them)
ESTIMATOR_COLOURS = {
    "classical": "#d62728",
    "wls": "#2ca02c",
    "factor_graph": "#9467bd",
    "wls_paper_literal": "#bcbd22",
    "factor_graph_cpp": "#17becf",
}
ESTIMATOR_LABELS = {
    "classical": "classical fusion",
    "wls": "paper WLS",
    "factor_graph": "factor graph",
    "wls_paper_literal": "paper WLS, literal: one step, widths as distances",
    "factor_graph_cpp": "factor graph, widths as distances (all C++)",
}
# the two views of Fig. 2 (a): the old extended view E and the new local view L
PLACE_COLOUR = "#1f77b4"
VIEW_COLOUR = "#ff7f0e"
# one colour per self-location method (diktiometric.evaluation.matching.METHODS)
METHOD_COLOURS = {
    "corners": "#1f77b4",
    "corners-paper": "#ff7f0e",
    "icp": "#2ca02c",
    "corners+icp": "#d62728",
}
FALLBACK_COLOURS = ("#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
GOAL_LINE_COLOUR = "#000000"  # acceptance thresholds drawn across bar charts
# occupancy and entropy maps
OCCUPANCY_CMAP = "gray_r"
ENTROPY_CMAP = "magma"
TARGET_COLOUR = "#00e000"  # SONMAP exploration targets (on the dark entropy map)
REACHABLE_COLOURS = {True: "#2ca02c", False: "#d62728"}  # planner goals reachable or not
# the diktiometric map (paper Fig. 1 / Fig. 3.b): arcs by where their displacement came from;
# a loop closure the robust solve rejected is grey and dotted
ARC_COLOURS = {
    "corners": "#1f77b4",
    "icp": "#2ca02c",
    "odometry": "#d73027",
    "loop": "#9467bd",
}
ARC_STYLES = {"corners": "-", "icp": "-", "odometry": "--", "loop": "-"}
REJECTED_COLOUR = "#b0b0b0"
REJECTED_STYLE = ":"
PLACE_AXIS_COLOURS = ("#d62728", "#2ca02c")  # a place frame's x and y axes
PLACE_EXTENT_COLOUR = "#7f7f7f"  # dashed outline of a place's extent
CURRENT_PLACE_COLOUR = "#ffbf00"  # the place the robot is located in
# the negotiation (Proposal Mechanism): proposals by proposer, the chosen one, vetoes
PROPOSER_COLOURS = {"LASMAP": "#e7298a", "SONMAP": "#1b9e77", "EXPLORER": "#7570b3"}
CHOSEN_COLOUR = "#00c000"
VETO_COLOUR = "#d62728"
COUNTER_COLOUR = "#ff7f00"  # the arrow from a vetoed proposal to its counter-proposal
PLANNED_PATH_COLOUR = "#00a0ff"
COVERAGE_COLOURS = {
    "negotiated": "#1f77b4",
    "lasmap": "#e7298a",
    "sonmap": "#1b9e77",
    "frontier": "#ff7f0e",
}
FIGSIZE_IN = (9.0, 6.5)
DPI = 130
LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8}


def proposer_colour(name: str, k: int = 0) -> str:
    """The colour of a proposing agent; an unknown one takes the k-th fallback colour."""
    return PROPOSER_COLOURS.get(name, FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)])


def coverage_colour(name: str, k: int = 0) -> str:
    """The colour of an exploration strategy's curve; an unknown one takes a fallback."""
    return COVERAGE_COLOURS.get(name, FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)])


def method_colour(name: str, k: int = 0) -> str:
    """The colour of a matcher method; an unknown name takes the k-th fallback colour."""
    return METHOD_COLOURS.get(name, FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)])


def _pyplot():
    import matplotlib

    # Agg: figures are files, no display needed (a forced switch would break an open GUI)
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def new_figure(figsize: tuple[float, float] = FIGSIZE_IN) -> tuple[Any, Any]:
    """A (figure, axes) pair on the Agg backend for a map in metres: equal aspect, light grid."""
    fig, ax = _pyplot().subplots(figsize=figsize, dpi=DPI)
    style_map_axes(ax)
    return fig, ax


def new_panels(
    nrows: int,
    ncols: int,
    figsize: tuple[float, float],
    maps: bool = True,
    **subplots_kw: Any,
) -> tuple[Any, Any]:
    """A (figure, axes array) of several panels; ``maps`` styles every panel as a map in
    metres (equal aspect, grid, x/y labels), otherwise only a light grid."""
    fig, axes = _pyplot().subplots(
        nrows, ncols, figsize=figsize, dpi=DPI, squeeze=False, **subplots_kw
    )
    for ax in axes.ravel():
        if maps:
            style_map_axes(ax)
        else:
            ax.grid(True, lw=0.3, alpha=0.5)
    return fig, axes


def style_map_axes(ax: Any, frame: str | None = None) -> None:
    """Equal aspect, light grid and metre labels (naming ``frame`` when given)."""
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    where = f", {frame} frame" if frame else ""
    ax.set_xlabel(f"x [m{where}]")
    ax.set_ylabel(f"y [m{where}]")


def legend_outside(ax: Any) -> None:
    """The legend right of the axes (maps keep their whole area)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**LEGEND)


def save_figure(fig: Any, path: str | Path, tight: bool = True) -> Path:
    """Save atomically (a reader never sees half a file; the suffix picks the format) and close
    the figure. ``tight`` crops to the drawn content; without it the image is exactly the
    figure's size times its dpi."""
    plt = _pyplot()
    from diktiometric.results import atomic_path

    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, bbox_inches="tight" if tight else None)
    finally:
        plt.close(fig)
    return Path(path)


# rerun live views use the same look: the same colours as 8-bit RGB
ROBOT_COLOURS = {"true": PATH_COLOURS["true"], "odometry": PATH_COLOURS["odometry"]}
EDGE_COLOUR = "#444444"


def rgb(hex_colour: str) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b) in 0..255."""
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
