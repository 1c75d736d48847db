"""SONMAP's grid (``diktiometric occupancy`` → ``grid.png``): the occupancy probability with the
planner's goals (reachable or not), and the smoothed cell entropy with the exploration targets,
both under the world's obstacles and the path that placed the sonar rings."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from viz.figures.run import draw_world
from viz.style import (
    ENTROPY_CMAP,
    OCCUPANCY_CMAP,
    PATH_COLOURS,
    REACHABLE_COLOURS,
    TARGET_COLOUR,
    new_panels,
    save_figure,
)


def _outlined(lines: list[Any]) -> None:
    """A thin light outline: dark walls must show on occupied (black) cells too."""
    import matplotlib.patheffects as pe

    for ln in lines:
        halo = pe.Stroke(linewidth=ln.get_linewidth() + 0.9, foreground="white", alpha=0.7)
        ln.set_path_effects([halo, pe.Normal()])


def draw_grid(ax: Any, grid: np.ndarray, extent_xy: tuple, cmap: str = OCCUPANCY_CMAP) -> Any:
    """A grid of values in [0, 1] (row 0 at the bottom) over ``extent_xy`` (x_min, x_max,
    y_min, y_max) [m], cell by cell; returns the image (for a colour bar)."""
    return ax.imshow(
        np.asarray(grid, dtype=float),
        origin="lower",
        extent=extent_xy,
        cmap=cmap,
        vmin=0.0,
        vmax=1.0,
        interpolation="nearest",
    )


def plot_occupancy(
    path: str | Path,
    probability: np.ndarray,
    entropy_bits: np.ndarray,
    extent_xy: tuple[float, float, float, float],
    segments_by_material: dict[str, np.ndarray] | None = None,
    path_xy: np.ndarray | None = None,
    path_kind: str = "true",
    targets: list[tuple[np.ndarray, float]] = (),
    goals: list[tuple[np.ndarray, bool]] = (),
) -> Path:
    """Two panels in the world frame [m], as a PNG.

    ``probability``, ``entropy_bits``: (H, W) grids, row 0 at the bottom, over ``extent_xy``
    (x_min, x_max, y_min, y_max); ``segments_by_material``: the true obstacles (M, 2, 2), if
    known; ``path_xy`` (N, 2): the poses that placed the rings, ``path_kind`` ("true" or
    "odometry") picking its colour; ``targets``: SONMAP targets (xy, information gain in
    bits), numbered in order; ``goals``: planner goals (xy, reachable on the grid).
    """
    # constrained layout from the start: colourbars added later take their place next to the maps
    fig, axes = new_panels(1, 2, (14.0, 5.6), layout="constrained")
    axes = axes.ravel()
    images = (
        (axes[0], probability, OCCUPANCY_CMAP, "occupancy probability", "p(occupied)"),
        (axes[1], entropy_bits, ENTROPY_CMAP, "smoothed cell entropy and SONMAP targets", "bits"),
    )
    for ax, grid, cmap, title, unit in images:
        im = draw_grid(ax, grid, extent_xy, cmap)
        ax.set_title(title)
        fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    for ax in axes:
        if segments_by_material:
            before = len(ax.lines)
            draw_world(ax, segments_by_material, lw=0.9)
            _outlined(ax.lines[before:])
        if path_xy is not None and len(path_xy):
            xy = np.asarray(path_xy, dtype=float)[:, :2]
            colour = PATH_COLOURS.get(path_kind, PATH_COLOURS["estimate"])
            ax.plot(*xy.T, "-", color=colour, lw=0.9, label=f"{path_kind} path")
    for k, (xy, gain_bits) in enumerate(targets):
        x, y = np.asarray(xy, dtype=float)[:2]
        axes[1].plot(x, y, "o", mfc="none", mec=TARGET_COLOUR, ms=9)
        axes[1].annotate(
            f"{k + 1}: {gain_bits:.0f}b",
            (x, y),
            color=TARGET_COLOUR,
            fontsize=7,
            xytext=(4, 4),
            textcoords="offset points",
        )
    for reachable in (True, False):
        at = [np.asarray(xy, dtype=float)[:2] for xy, r in goals if bool(r) is reachable]
        if at:
            axes[0].plot(
                *np.array(at).T,
                "x",
                ls="none",
                color=REACHABLE_COLOURS[reachable],
                ms=9,
                mew=2,
                label="goal reachable" if reachable else "goal unreachable",
            )
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        # below both maps, where it hides no cell
        fig.legend(handles, labels, loc="outside lower center", ncols=len(labels), fontsize=8)
    return save_figure(fig, path)
