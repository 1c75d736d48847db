"""Static figures (PNG) of worlds and runs. Plain data in, a file out."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viz.style import (
    CORNER_COLOURS,
    EDGE_COLOUR,
    LASER_COLOUR,
    MATERIAL_COLOURS,
    MATERIAL_STYLES,
    PATH_COLOURS,
    SONAR_COLOUR,
    new_figure,
    save_figure,
)

# corner kinds and the class ids the views give them (viz.drawables.CORNER_CLASS_IDS)
CORNER_KIND_IDS = {"convex": 1, "concave": 2, "ending": 3}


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


def draw_local_view(ax, view, T_world_view: np.ndarray | None = None) -> None:
    """A local view's scan points, chain edges and corners (coloured by kind, ending corners
    ringed) in its own frame, or placed by ``T_world_view`` [x, y, theta]."""
    from sensors.geometry import transform_points
    from viz.drawables import local_view_arrays

    def place(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return xy if T_world_view is None else transform_points(T_world_view, xy)

    parts = local_view_arrays(view)
    points = place(view.points_xy)
    if len(points):
        ax.scatter(*points.T, s=1.5, color=LASER_COLOUR, lw=0, label="scan")
    for k, edge in enumerate(parts["edges"]):
        ax.plot(*place(edge).T, color=EDGE_COLOUR, lw=1.2, label="chain edges" if k == 0 else None)
    xy = place(parts["corners_xy"])
    for kind, cid in CORNER_KIND_IDS.items():
        mask = parts["class_ids"] == cid
        if np.any(mask):
            ax.scatter(*xy[mask].T, s=18, color=CORNER_COLOURS[kind], zorder=5, label=kind)
    ending = place(parts["ending_xy"])
    if len(ending):
        ax.scatter(*ending.T, s=80, facecolors="none", edgecolors=CORNER_COLOURS["ending"], lw=1.1)


def plot_local_view(path: str | Path, view, title: str) -> Path:
    """One local view in its own frame (the robot at the origin), as a PNG."""
    fig, ax = new_figure()
    ax.plot(0.0, 0.0, "o", color="#777777", ms=6)
    draw_local_view(ax, view)
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    return Path(path)
