"""Local views: scan points, chain edges, corners coloured by kind, ending corners marked by
their reason, magnified covariance ellipses (``plot_local_view``; ``diktiometric features`` →
``scan_KKKKK.png`` through ``plot_scan_features``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from diktiometric.lasmap.views import LocalView
from viz.drawables import CORNER_CLASS_IDS, covariance_ellipses, local_view_arrays
from viz.style import (
    CORNER_COLOURS,
    EDGE_COLOUR,
    ENDING_MARKERS,
    LASER_COLOUR,
    SENSOR_COLOUR,
    TRUTH_COLOUR,
    legend_outside,
    new_figure,
    save_figure,
    style_map_axes,
)

# corner kinds and the class ids the views give them (one table: viz.drawables)
CORNER_KIND_IDS = CORNER_CLASS_IDS
FIGURE_ELLIPSE_POINTS = 48


def draw_ellipses(
    ax: Any,
    centres_xy: np.ndarray,
    covs: np.ndarray,
    colour: str,
    n_sigma: float = 3.0,
    magnify: float = 1.0,
    **line_kw: Any,
) -> None:
    """``n_sigma`` ellipses of 2x2 covariances round ``centres_xy`` (same frame), their axes
    ``magnify`` times longer (a centimetre ellipse does not show at room scale), as one line
    artist."""
    centres_xy = np.asarray(centres_xy, dtype=float).reshape(-1, 2)
    if not len(centres_xy):
        return
    covs = np.asarray(covs, dtype=float).reshape(-1, 2, 2) * magnify**2
    rings = covariance_ellipses(centres_xy, covs, n_sigma, n_points=FIGURE_ELLIPSE_POINTS)
    xy = np.concatenate([rings, np.full((len(rings), 1, 2), np.nan)], axis=1).reshape(-1, 2)
    ax.plot(*xy.T, "-", color=colour, **{"lw": 0.6, **line_kw})


def draw_local_view(
    ax: Any,
    view: LocalView,
    T_world_view: np.ndarray | None = None,
    *,
    ending_reasons: bool = False,
    ellipse_magnify: float | None = None,
    n_sigma: float = 3.0,
) -> None:
    """A local view's scan points, chain edges and corners (coloured by kind) in its own frame,
    or placed by ``T_world_view`` [x, y, theta].

    Ending corners are ringed, or with ``ending_reasons`` drawn hollow with one marker per
    :class:`~diktiometric.lasmap.views.EndingReason`. With ``ellipse_magnify`` the real corners get
    their ``n_sigma`` covariance ellipses, that many times larger.
    """
    from sensors.geometry import transform_points

    def place(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return xy if T_world_view is None else transform_points(T_world_view, xy)

    parts = local_view_arrays([view])
    points = place(view.points_xy)
    if len(points):
        ax.scatter(*points.T, s=4.0, color=LASER_COLOUR, lw=0, label="scan")
    for k, edge in enumerate(parts.edges()):
        ax.plot(*place(edge).T, color=EDGE_COLOUR, lw=1.2, label="chain edges" if k == 0 else None)
    xy = place(parts.corners_xy)
    kinds = ("convex", "concave") if ending_reasons else ("convex", "concave", "ending")
    for kind in kinds:
        mask = parts.class_ids == CORNER_KIND_IDS[kind]
        if np.any(mask):
            ax.scatter(*xy[mask].T, s=24, color=CORNER_COLOURS[kind], zorder=5, label=kind)
    if ellipse_magnify is not None:
        for kind in ("convex", "concave"):  # real corners only, as the features figure always did
            mask = parts.class_ids == CORNER_KIND_IDS[kind]
            covs = parts.covs[mask]
            if T_world_view is not None:
                c, s = np.cos(T_world_view[2]), np.sin(T_world_view[2])
                R = np.array([[c, -s], [s, c]])
                covs = R @ covs @ R.T
            draw_ellipses(ax, xy[mask], covs, CORNER_COLOURS[kind], n_sigma, ellipse_magnify)
    if ending_reasons:
        ending = [c for c in view.corners if str(c.kind) == "ending"]
        for reason in dict.fromkeys(c.ending_reason for c in ending):
            at = place([c.xy for c in ending if c.ending_reason == reason])
            ax.plot(
                *at.T,
                ENDING_MARKERS.get(str(reason), "o"),
                ls="none",
                ms=7,
                mfc="none",
                mec=CORNER_COLOURS["ending"],
                mew=1.5,
                zorder=5,
                label="ending" if reason is None else f"ending: {reason}",
            )
    else:
        ending_xy = place(parts.ending_xy)
        if len(ending_xy):
            ax.scatter(
                *ending_xy.T, s=80, facecolors="none", edgecolors=CORNER_COLOURS["ending"], lw=1.1
            )


def plot_local_view(path: str | Path, view: LocalView, title: str) -> Path:
    """One local view in its own frame (the robot at the origin), as a PNG."""
    fig, ax = new_figure()
    ax.plot(0.0, 0.0, "o", color="#777777", ms=6)
    draw_local_view(ax, view)
    ax.set_title(title)
    legend_outside(ax)
    return save_figure(fig, path)


def plot_scan_features(
    path: str | Path,
    view: LocalView,
    title: str,
    true_corners_xy: np.ndarray | None = None,
    ellipse_magnify: float = 10.0,
) -> Path:
    """The local view of one scan in the robot frame: echo points, chains, corners by kind
    with their 3σ ellipses (``ellipse_magnify`` × larger), ending corners by reason, and — on
    simulated data — the true visible corners (K, 2) that the extractor should find."""
    fig, ax = new_figure(figsize=(9.0, 9.0))
    style_map_axes(ax, "robot")
    ax.plot(0.0, 0.0, "^", color=SENSOR_COLOUR, ms=9, ls="none", label="sensor")
    draw_local_view(ax, view, ending_reasons=True, ellipse_magnify=ellipse_magnify)
    if true_corners_xy is not None:
        truth = np.asarray(true_corners_xy, dtype=float).reshape(-1, 2)
        if len(truth):
            ax.plot(
                *truth.T,
                "+",
                ls="none",
                color=TRUTH_COLOUR,
                ms=14,
                mew=1.0,
                zorder=6,
                label="true visible corner",
            )
    n_real = len(view.real_corners())
    ax.set_title(
        f"{title}\n{n_real} corners, {len(view) - n_real} ending corners, "
        f"{len(view.chains)} chains (ellipses: 3σ × {ellipse_magnify:g})",
        fontsize=10,
    )
    legend_outside(ax)
    return save_figure(fig, path)
