"""The diktiometric map as a figure, after the paper's Fig. 1 and Fig. 3.b: each place's frame,
its extended view as polylines through its corners (corners by kind), the dashed outline of its
extent (every place's up to ``MAX_EXTENTS`` places, then the current place's only), the arcs
between place origins by where their displacement came from, loop closures (rejected ones grey
and dotted); and the paper's Fig. 3: the world, the diktiometric map and the occupancy grid
side by side (``map`` and ``explore`` commands).

Plain data in (``diktiometric.sink.PlaceDrawing``, ``ArcDrawing``, numpy arrays), a PNG out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from diktiometric.sink import ArcDrawing, PlaceDrawing
from sensors.geometry import transform_points
from viz.drawables import (
    CORNER_CLASS_IDS,
    bowed_arc_xy,
    frame_axes_xy,
    local_view_arrays,
    place_extent_place_xy,
)
from viz.figures.occupancy import draw_grid
from viz.figures.run import draw_world
from viz.style import (
    ARC_COLOURS,
    ARC_STYLES,
    CORNER_COLOURS,
    CURRENT_PLACE_COLOUR,
    EDGE_COLOUR,
    MATERIAL_COLOURS,
    PATH_COLOURS,
    PLACE_AXIS_COLOURS,
    PLACE_EXTENT_COLOUR,
    REJECTED_COLOUR,
    REJECTED_STYLE,
    legend_outside,
    new_figure,
    new_panels,
    save_figure,
)

MAP_FIGSIZE_IN = (9.0, 7.0)
FIG3_FIGSIZE_IN = (18.0, 6.0)
ARC_WIDTH_PT = 1.6
# A 360° view's corners span the whole room it was taken in, so past a dozen places their
# outlines hide the map: then only the current place's is drawn.
MAX_EXTENTS = 12
FRAME_AXIS_FRACTION = 0.04  # a place frame's axes: this fraction of the map's larger side


def _map_span_m(places: Sequence[PlaceDrawing], extra_xy: list[np.ndarray]) -> float:
    """The larger side of the box round every place's extent and the extra points [m]."""
    parts = [a.reshape(-1, 2) for a in extra_xy if a is not None and len(a)]
    for p in places:
        outline = place_extent_place_xy(p.view)
        parts.append(
            transform_points(p.T_world_place, outline)
            if len(outline)
            else np.asarray(p.T_world_place, dtype=float)[None, :2]
        )
    if not parts:
        return 1.0
    xy = np.vstack(parts)
    return float(max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1.0))


def _polylines(parts: list[np.ndarray]) -> np.ndarray:
    """Polylines (each (K, 2)) as one array, a NaN row between two (matplotlib breaks a line
    there)."""
    gap = np.full((1, 2), np.nan)
    out = [parts[0]]
    for part in parts[1:]:
        out += [gap, part]
    return np.vstack(out)


def _once(seen: set[str], label: str) -> str | None:
    """``label`` the first time it is asked for, None after: one legend entry per kind."""
    if label in seen:
        return None
    seen.add(label)
    return label


def draw_diktiometric_map(
    ax: Any,
    places: Sequence[PlaceDrawing],
    arcs: Sequence[ArcDrawing],
    trajectory_world_xy: np.ndarray | None = None,
    current_place_id: int | None = None,
    axis_length_m: float | None = None,
) -> None:
    """The places and arcs on ``ax`` in the world frame [m] (see the module docstring).

    Every place's view is in its own frame and is placed by ``T_world_place``; arcs join the
    place origins; ``current_place_id`` is outlined in the highlight colour."""
    traj = None
    if trajectory_world_xy is not None:
        traj = np.asarray(trajectory_world_xy, dtype=float).reshape(-1, 2)
    if axis_length_m is None:
        axis_length_m = FRAME_AXIS_FRACTION * _map_span_m(places, [traj])
    seen: set[str] = set()
    origin_of = {p.place_id: np.asarray(p.T_world_place, dtype=float)[:2] for p in places}
    if traj is not None and len(traj):
        ax.plot(
            *traj.T,
            "-",
            color=PATH_COLOURS["estimate"],
            lw=0.8,
            alpha=0.7,
            label="trajectory",
            zorder=1,
        )
    every_extent = len(places) <= MAX_EXTENTS
    # Edges, corners, frame axes and arcs of one look are drawn as one artist each (polylines
    # split by NaN rows): thousands of artists cost matplotlib seconds to lay out and draw.
    edges: list[np.ndarray] = []
    corners: dict[str, list[np.ndarray]] = {"convex": [], "concave": [], "ending": []}
    frames: list[np.ndarray] = []  # each place's axes, (2, 2, 2)
    for p in places:
        T = np.asarray(p.T_world_place, dtype=float)
        current = p.place_id == current_place_id
        outline = place_extent_place_xy(p.view) if (every_extent or current) else ()
        if len(outline):
            ax.plot(
                *transform_points(T, outline).T,
                "--",
                color=CURRENT_PLACE_COLOUR if current else PLACE_EXTENT_COLOUR,
                lw=1.6 if current else 0.7,
                label=_once(seen, "current place" if current else "place extent"),
                zorder=1.5,
            )
        parts = local_view_arrays([p.view])
        edges.extend(transform_points(T, edge) for edge in parts.edges())
        if len(parts.corners_xy):
            xy = transform_points(T, parts.corners_xy)
            for kind in corners:
                corners[kind].append(xy[parts.class_ids == CORNER_CLASS_IDS[kind]])
        frames.append(frame_axes_xy(T, axis_length_m))
        ax.annotate(
            f"P{p.place_id}",
            T[:2],
            fontsize=7,
            xytext=(-10, -10),
            textcoords="offset points",
            zorder=5,
        )
    if edges:
        ax.plot(
            *_polylines(edges).T,
            "-",
            color=EDGE_COLOUR,
            lw=1.3,
            label=_once(seen, "extended views"),
            zorder=2,
        )
    # endings first: the real corners, fewer, stay visible on top
    xy = np.vstack(corners["ending"]) if corners["ending"] else np.zeros((0, 2))
    if len(xy):
        ax.scatter(
            *xy.T,
            s=40,
            facecolors="none",
            edgecolors=CORNER_COLOURS["ending"],
            lw=1.0,
            zorder=4,
            label=_once(seen, "ending"),
        )
    for kind in ("convex", "concave"):
        xy = np.vstack(corners[kind]) if corners[kind] else np.zeros((0, 2))
        if len(xy):
            ax.scatter(*xy.T, s=18, color=CORNER_COLOURS[kind], zorder=4, label=_once(seen, kind))
    if frames:
        axes_xy = np.stack(frames)  # (N, axis, from/to, xy)
        for k, colour in enumerate(PLACE_AXIS_COLOURS):
            a, d = axes_xy[:, k, 0], axes_xy[:, k, 1] - axes_xy[:, k, 0]
            ax.quiver(
                *a.T,
                *d.T,
                angles="xy",
                scale_units="xy",
                scale=1.0,
                color=colour,
                width=0.0025,
                headwidth=4.0,
                headlength=5.0,
                headaxislength=4.5,
                zorder=5,
            )
    looks: dict[tuple[str, str, str], list[np.ndarray]] = {}  # (colour, style, label): arcs
    for arc in arcs:
        if arc.source_id not in origin_of or arc.target_id not in origin_of:
            continue  # an arc to a place not drawn (yet)
        a, b = origin_of[arc.source_id], origin_of[arc.target_id]
        if arc.accepted:
            colour, style = ARC_COLOURS.get(arc.kind, "#777777"), ARC_STYLES.get(arc.kind, "-")
            label = "loop closure" if arc.kind == "loop" else f"arc: {arc.kind}"
        else:
            colour, style, label = REJECTED_COLOUR, REJECTED_STYLE, "rejected loop closure"
        # sequential arcs straight; loop closures bowed, so that a closure along the chain of
        # places does not hide the arcs under it
        xy = bowed_arc_xy(a, b) if arc.kind == "loop" else np.array([a, b])
        looks.setdefault((colour, style, label), []).append(xy)
    for (colour, style, label), parts in looks.items():
        ax.plot(
            *_polylines(parts).T,
            style,
            color=colour,
            lw=ARC_WIDTH_PT,
            label=_once(seen, label),
            zorder=3,
        )
    if origin_of:
        xy = np.array(list(origin_of.values()))
        ax.plot(*xy.T, "o", ls="none", color="#000000", ms=3, zorder=5)


def plot_diktiometric_map(
    path: str | Path,
    places: Sequence[PlaceDrawing],
    arcs: Sequence[ArcDrawing],
    segments_by_material: Mapping[str, np.ndarray] | None = None,
    trajectory_world_xy: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """The whole diktiometric map (world frame [m]) as a PNG of ``MAP_FIGSIZE_IN`` x ``DPI``
    pixels, after the paper's Fig. 1 / Fig. 3.b; the world's obstacles (``(M, 2, 2)`` per
    material), if known, light underneath; the trajectory ``(N, 2)``, if given."""
    fig, ax = new_figure(figsize=MAP_FIGSIZE_IN)
    if segments_by_material:
        draw_world(ax, dict(segments_by_material), lw=0.6)
        for ln in ax.lines:
            ln.set_alpha(0.35)
    draw_diktiometric_map(ax, places, arcs, trajectory_world_xy)
    n_loops = sum(1 for a in arcs if a.kind == "loop" and a.accepted)
    n_rejected = sum(1 for a in arcs if a.kind == "loop" and not a.accepted)
    ax.set_title(
        f"{title}\n{len(places)} places, {len(arcs)} arcs, {n_loops} loop closures"
        f" ({n_rejected} rejected)".strip(),
        fontsize=10,
    )
    legend_outside(ax)
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


def plot_fig3(
    path: str | Path,
    segments_by_material: Mapping[str, np.ndarray],
    places: Sequence[PlaceDrawing],
    arcs: Sequence[ArcDrawing],
    prob_grid: np.ndarray,
    origin_xy: np.ndarray,
    resolution_m: float,
    robot_path_world_xy: np.ndarray | None = None,
    title: str = "",
) -> Path:
    """The paper's Fig. 3, three panels in the world frame [m], as a PNG of
    ``FIG3_FIGSIZE_IN`` x ``DPI`` pixels: (a) the world (glass dashed: "obstacles not visible
    by the laser") with the robot's path; (b) the diktiometric map; (c) the occupancy grid
    ``prob_grid[iy, ix]`` (p(occupied), cell (0, 0)'s lower-left corner at ``origin_xy``,
    cells of ``resolution_m``)."""
    fig, axes = new_panels(1, 3, FIG3_FIGSIZE_IN, sharex=True, sharey=True)
    world_ax, map_ax, grid_ax = axes.ravel()
    robot = None
    if robot_path_world_xy is not None:
        robot = np.asarray(robot_path_world_xy, dtype=float).reshape(-1, 2)
    draw_world(world_ax, dict(segments_by_material), lw=1.4)
    if robot is not None and len(robot):
        world_ax.plot(*robot.T, "-", color=PATH_COLOURS["true"], lw=1.0, label="robot path")
        world_ax.plot(*robot[0], "o", color=PATH_COLOURS["true"], ms=5)
    world_ax.set_title("(a) world (dashed: not visible by the laser)", fontsize=10)
    draw_diktiometric_map(map_ax, places, arcs, robot)
    map_ax.set_title(f"(b) diktiometric map: {len(places)} places, {len(arcs)} arcs", fontsize=10)
    prob = np.asarray(prob_grid, dtype=float)
    x0, y0 = (float(v) for v in np.asarray(origin_xy, dtype=float)[:2])
    extent = (x0, x0 + prob.shape[1] * resolution_m, y0, y0 + prob.shape[0] * resolution_m)
    draw_grid(grid_ax, prob, extent)
    # the glass outlined on the grid too: the sonar sees it, the laser does not
    glass = segments_by_material.get("glass") if segments_by_material else None
    if glass is not None and len(glass):
        draw_world(grid_ax, {"glass": glass}, lw=0.8)
        for ln in grid_ax.lines:
            ln.set_color(MATERIAL_COLOURS["glass"])
    grid_ax.set_title("(c) occupancy grid (sonar)", fontsize=10)
    for ax in axes.ravel():
        legend = ax.get_legend_handles_labels()
        if legend[0]:
            ax.legend(fontsize=7, loc="best")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


__all__ = ["draw_diktiometric_map", "plot_diktiometric_map", "plot_fig3"]
