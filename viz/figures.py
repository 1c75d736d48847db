"""Static figures (PNG) of worlds and runs. Plain data in, a file out."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viz.style import (
    LASER_COLOUR,
    MATERIAL_COLOURS,
    MATERIAL_STYLES,
    PATH_COLOURS,
    SONAR_COLOUR,
    new_figure,
    save_figure,
)


def draw_world(ax, segments_by_material: dict[str, np.ndarray]) -> None:
    """Obstacle segments (M, 2, 2) per material, in the world frame."""
    for material, segs in segments_by_material.items():
        first = True
        for (x0, y0), (x1, y1) in segs:
            ax.plot(
                [x0, x1],
                [y0, y1],
                MATERIAL_STYLES[material],
                lw=1.6,
                color=MATERIAL_COLOURS[material],
                label=material if first else None,
            )
            first = False


def plot_simulated_run(
    path: str | Path,
    segments_by_material: dict[str, np.ndarray],
    true_xy: np.ndarray,
    odom_xy: np.ndarray,
    laser_world_xy: np.ndarray,
    sonar_world_xy: np.ndarray,
    title: str,
) -> Path:
    """The world, the true and odometric trajectories, and the laser and sonar hits."""
    fig, ax = new_figure()
    draw_world(ax, segments_by_material)
    if len(laser_world_xy):
        ax.scatter(
            *laser_world_xy.T, s=0.6, color=LASER_COLOUR, alpha=0.35, lw=0, label="laser hits"
        )
    if len(sonar_world_xy):
        ax.scatter(
            *sonar_world_xy.T,
            s=5,
            color=SONAR_COLOUR,
            alpha=0.6,
            lw=0,
            marker="s",
            label="sonar echoes",
        )
    ax.plot(*true_xy.T, "-", color=PATH_COLOURS["true"], lw=1.4, label="true path")
    ax.plot(*odom_xy.T, "-", color=PATH_COLOURS["odometry"], lw=1.0, label="odometry")
    ax.plot(*true_xy[0], "o", color=PATH_COLOURS["true"], ms=6)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    return Path(path)
