"""The world and a simulated run: obstacles by material, true and odometric paths, laser hits
and sonar echoes (``diktiometric simulate`` → ``run.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from viz.style import (
    LASER_COLOUR,
    MATERIAL_COLOURS,
    MATERIAL_STYLES,
    PATH_COLOURS,
    SONAR_COLOUR,
    legend_outside,
    new_figure,
    save_figure,
)

# Laser hits pile up on the walls: big enough to stand out either side of the wall lines drawn
# over them (at s=0.6, alpha 0.35 they were invisible), translucent so that density shows.
LASER_HIT_SIZE = 10.0
LASER_HIT_ALPHA = 0.5


def draw_world(ax: Any, segments_by_material: dict[str, np.ndarray], lw: float = 1.6) -> None:
    """Obstacle segments (M, 2, 2) per material, in the world frame, one line style each."""
    for material, segs in segments_by_material.items():
        segs = np.asarray(segs, dtype=float).reshape(-1, 2, 2)
        if not len(segs):
            continue
        # one polyline with NaN breaks per material: one artist, one legend entry
        xy = np.concatenate([segs, np.full((len(segs), 1, 2), np.nan)], axis=1).reshape(-1, 2)
        ax.plot(
            *xy.T,
            MATERIAL_STYLES.get(material, "-"),
            lw=lw,
            color=MATERIAL_COLOURS.get(material, "#777777"),
            label=material,
        )


def plot_simulated_run(
    path: str | Path,
    segments_by_material: dict[str, np.ndarray],
    true_xy: np.ndarray,
    odom_xy: np.ndarray,
    laser_world_xy: np.ndarray,
    sonar_world_xy: np.ndarray,
    title: str,
) -> Path:
    """The world, the true and odometric trajectories (N, 2), and the laser and sonar hits
    (K, 2), all in the world frame [m], as a PNG at ``path``."""
    fig, ax = new_figure()
    # thinner walls than a bare world map, so the hits show as a band either side of them
    draw_world(ax, segments_by_material, lw=1.0)
    laser_world_xy = np.asarray(laser_world_xy, dtype=float).reshape(-1, 2)
    sonar_world_xy = np.asarray(sonar_world_xy, dtype=float).reshape(-1, 2)
    true_xy = np.asarray(true_xy, dtype=float).reshape(-1, 2)
    odom_xy = np.asarray(odom_xy, dtype=float).reshape(-1, 2)
    if len(sonar_world_xy):
        ax.scatter(
            *sonar_world_xy.T,
            s=5,
            color=SONAR_COLOUR,
            alpha=0.6,
            lw=0,
            marker="s",
            label="sonar echoes",
            zorder=1.2,
        )
    if len(laser_world_xy):
        ax.scatter(
            *laser_world_xy.T,
            s=LASER_HIT_SIZE,
            color=LASER_COLOUR,
            alpha=LASER_HIT_ALPHA,
            lw=0,
            label="laser hits",
            zorder=1.5,
        )
    if len(true_xy):
        ax.plot(*true_xy.T, "-", color=PATH_COLOURS["true"], lw=1.4, label="true path", zorder=4)
        ax.plot(*true_xy[0], "o", color=PATH_COLOURS["true"], ms=6, zorder=4)
    if len(odom_xy):
        ax.plot(*odom_xy.T, "-", color=PATH_COLOURS["odometry"], lw=1.0, label="odometry", zorder=4)
    ax.set_title(title)
    legend_outside(ax)
    # the legend's marker for tiny, translucent points would not show either
    legend = ax.get_legend()
    if legend is not None:
        for handle in legend.legend_handles:
            if hasattr(handle, "set_sizes"):
                handle.set_sizes([20.0])
                handle.set_alpha(1.0)
    return save_figure(fig, path)
