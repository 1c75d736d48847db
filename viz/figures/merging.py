"""Views integration after the paper's Fig. 2 (``diktiometric compare-merge`` → ``fig2.png``):
(a) the old extended view E and the new local view L placed through the matcher's D, then the
new extended view N of each estimator — (b) classical fusion, (c) the paper's weighted least
squares with internal relations, (d) the factor graph."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from diktiometric.lasmap.views import LocalView
from viz.figures.local_view import draw_ellipses
from viz.style import (
    ESTIMATOR_COLOURS,
    ESTIMATOR_LABELS,
    FALLBACK_COLOURS,
    PLACE_COLOUR,
    SENSOR_COLOUR,
    TRUE_WALL_COLOUR,
    VIEW_COLOUR,
    new_panels,
    save_figure,
)

# the paper's panel titles, by estimator (diktiometric.evaluation.merging.fig2_merges keys)
PANEL_TITLES = {
    "classical": "(b) classical fusion: common corners only",
    "wls": "(c) internal relations: paper's WLS",
    "factor_graph": "(d) factor graph (iSAM2, D estimated)",
}


def worst_right_angle_deg(loop_xy: np.ndarray) -> float:
    """The largest deviation from 90° of the angle at any vertex of a closed polygon (N, 2) —
    the walls of the Fig. 2 room meet at right angles, so this shows how much of that shape
    an estimator keeps."""
    loop_xy = np.asarray(loop_xy, dtype=float).reshape(-1, 2)
    if len(loop_xy) < 3:
        return 0.0
    u = np.roll(loop_xy, 1, axis=0) - loop_xy
    v = np.roll(loop_xy, -1, axis=0) - loop_xy
    cross = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    ang = np.degrees(np.arctan2(cross, np.einsum("ij,ij->i", u, v)))
    return float(np.max(np.abs(ang - 90.0)))


def _draw_room(
    ax: Any,
    view: LocalView,
    ids: list[int],
    truth: dict[int, np.ndarray],
    magnify: float,
    colour: str,
    label: str,
) -> np.ndarray:
    """The room's corners ``ids`` of ``view`` as a closed polygon, their errors from the truth
    and their 3σ ellipses ``magnify`` times larger; returns the unmagnified corners (N, 2)."""
    by_id = {c.id: c for c in view.corners}
    ids = [i for i in ids if i in by_id]
    if not ids:
        return np.zeros((0, 2))
    est = np.array([by_id[i].xy for i in ids], dtype=float)
    true = np.array([truth[i] for i in ids], dtype=float)
    shown = true + magnify * (est - true)
    loop = np.vstack([shown, shown[:1]])
    ax.plot(*loop.T, "-o", color=colour, ms=3, lw=1.4, label=label)
    covs = np.array([by_id[i].cov for i in ids], dtype=float)
    draw_ellipses(ax, shown, covs, colour, n_sigma=3.0, magnify=magnify, alpha=0.7)
    return est


def plot_fig2(
    path: str | Path,
    true_xy_by_id: dict[int, np.ndarray],
    place: LocalView,
    view_place_xy: np.ndarray,
    view_ids: list[int],
    robot_place_xy: np.ndarray,
    merges: dict[str, tuple[LocalView, float]],
    magnify: float = 15.0,
) -> Path:
    """Four panels after the paper's Fig. 2, all in the place frame [m].

    ``true_xy_by_id``: the true room corners by corner id; ``place``: the old extended view
    E; ``view_place_xy`` (K, 2): the new local view's corners placed through the matcher's D,
    matched to the place's corners ``view_ids``; ``robot_place_xy``: the true robot position
    (L's origin); ``merges``: estimator name → (new extended view N, time in ms). Errors from
    the true room are drawn ``magnify`` times larger (a few cm on a 6 m room would not show),
    3σ ellipses likewise.
    """
    ids = sorted(true_xy_by_id)
    truth = {i: np.asarray(true_xy_by_id[i], dtype=float) for i in ids}
    methods = list(merges)
    n_panels = 1 + len(methods)
    ncols = 2 if n_panels > 1 else 1
    nrows = -(-n_panels // ncols)
    fig, axes = new_panels(nrows, ncols, (5.5 * ncols, 4.5 * nrows), sharex=True, sharey=True)
    flat = axes.ravel()
    true_loop = np.array([truth[i] for i in ids] + [truth[ids[0]]]) if ids else np.zeros((0, 2))

    for ax in flat[:n_panels]:
        ax.plot(*true_loop.T, "--", color=TRUE_WALL_COLOUR, lw=1.0, label="true walls")
    ax = flat[0]
    ax.set_title("(a) extended view E and local view L (through D)", fontsize=10)
    _draw_room(ax, place, ids, truth, magnify, PLACE_COLOUR, "E (old extended view)")
    view_place_xy = np.asarray(view_place_xy, dtype=float).reshape(-1, 2)
    if len(view_place_xy):
        true_seen = np.array([truth[i] for i in view_ids], dtype=float)
        shown = true_seen + magnify * (view_place_xy - true_seen)
        ax.plot(*shown.T, "-s", color=VIEW_COLOUR, ms=4, label="L through D")
    robot = np.asarray(robot_place_xy, dtype=float)[:2]
    ax.plot(*robot, "^", color=SENSOR_COLOUR, ms=8, ls="none", label="robot (L's origin)")
    for k, (method, ax) in enumerate(zip(methods, flat[1:], strict=False)):
        view, t_ms = merges[method]
        colour = ESTIMATOR_COLOURS.get(method, FALLBACK_COLOURS[k % len(FALLBACK_COLOURS)])
        # panels past the paper's (b)-(d) carry on the lettering: (e), (f), ...
        title = PANEL_TITLES.get(
            method, f"({chr(ord('b') + k)}) {ESTIMATOR_LABELS.get(method, method)}"
        )
        est = _draw_room(ax, view, ids, truth, magnify, colour, f"N ({t_ms:.2f} ms)")
        worst = worst_right_angle_deg(est)
        ax.set_title(f"{title}\nworst wall angle off 90°: {worst:.2f}°", fontsize=10)
    for ax in flat[n_panels:]:
        ax.set_visible(False)
    for ax in flat[:n_panels]:
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"Views integration after the paper's Fig. 2 (errors and 3σ ellipses ×{magnify:g})"
    )
    fig.tight_layout()
    return save_figure(fig, path)
