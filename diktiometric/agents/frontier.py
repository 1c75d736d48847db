"""The frontier baseline (Yamauchi 1997, "A frontier-based approach for autonomous
exploration"): go to the nearest frontier of the occupancy grid.

A frontier cell is a known-free cell (log-odds below ``free_logodds``: -0.16, p 0.46, what
PP counts free) next to an unknown one (|log-odds| at most ``unknown_logodds``: no reading
either way to speak of), 8-connected;
frontier regions of fewer than ``min_cells`` cells are noise. The robot cannot stand on a
frontier cell itself when it lies within its radius of a wall, so each region is approached
from the reachable cells (PP's costmap, known-free only) within ``approach_m`` of it; the
target of a region is its approach cell with the shortest path from the robot (scipy's
Dijkstra on PP's costs). Targets come nearest first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diktiometric.planner import Costmap, reachable_mask
from sensors.errors import ConfigError


@dataclass(frozen=True)
class FrontierConfig:
    free_logodds: float = -0.16
    unknown_logodds: float = 0.1
    min_cells: int = 6
    approach_m: float = 0.6
    max_targets: int = 4

    def __post_init__(self) -> None:
        if self.min_cells < 1 or self.approach_m <= 0 or self.max_targets < 1:
            raise ConfigError("frontier: min_cells >= 1, approach_m > 0, max_targets >= 1")


@dataclass(frozen=True)
class FrontierTarget:
    xy: tuple[float, float]
    path_m: float  # PP's path cost from the robot [m, weighted]
    cells: int  # size of the frontier region


def frontier_cells(logodds: np.ndarray, config: FrontierConfig = FrontierConfig()) -> np.ndarray:
    from scipy import ndimage

    free = logodds < config.free_logodds
    unknown = np.abs(logodds) <= config.unknown_logodds
    near_unknown = ndimage.binary_dilation(unknown, np.ones((3, 3), bool))
    return free & near_unknown


def frontier_targets(
    logodds: np.ndarray,
    costmap: Costmap,
    robot_xy: np.ndarray,
    config: FrontierConfig = FrontierConfig(),
    avoid_xy: np.ndarray | None = None,
    avoid_m: float = 0.4,
) -> list[FrontierTarget]:
    """Nearest-frontier targets, nearest first (empty: no frontier left within reach).
    Approach cells within ``avoid_m`` of the points ``avoid_xy`` (K, 2) (targets tried
    before) are not used."""
    from scipy import ndimage
    from scipy.sparse.csgraph import dijkstra

    spec = costmap.spec
    front = frontier_cells(logodds, config)
    labels, n = ndimage.label(front, np.ones((3, 3), bool))
    if n == 0:
        return []
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    reach = reachable_mask(costmap, robot_xy)
    if not reach.any():
        return []
    dist, (ri, ci) = ndimage.distance_transform_edt(
        labels == 0, sampling=spec.resolution_m, return_indices=True
    )
    approach = reach & (dist <= config.approach_m)
    region = labels[ri, ci]
    approach &= sizes[region] >= config.min_cells
    if avoid_xy is not None and len(avoid_xy):
        xs, ys = spec.centres_xy()
        for ax, ay in np.asarray(avoid_xy, dtype=float).reshape(-1, 2):
            cols = np.abs(xs - ax) <= avoid_m
            rows = np.abs(ys - ay) <= avoid_m
            if cols.any() and rows.any():
                sub = (ys[rows][:, None] - ay) ** 2 + (xs[cols][None, :] - ax) ** 2
                block = approach[np.ix_(rows, cols)]
                approach[np.ix_(rows, cols)] = block & (sub > avoid_m**2)
    if not approach.any():
        return []
    (sr,), (sc,) = spec.cell_of(np.asarray(robot_xy, dtype=float)[:2])
    cols_n = spec.shape[1]
    path = dijkstra(costmap.graph(), indices=int(sr) * cols_n + int(sc)).reshape(spec.shape)
    best: dict[int, tuple[float, int, int]] = {}
    rows, cols = np.nonzero(approach & np.isfinite(path))
    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        k = int(region[r, c])
        d = float(path[r, c])
        if k not in best or d < best[k][0]:
            best[k] = (d, r, c)
    order = sorted(best.items(), key=lambda kv: (kv[1][0], kv[0]))[: config.max_targets]
    out = []
    for k, (d, r, c) in order:
        x, y = spec.centre_of(np.array([r]), np.array([c]))[0]
        out.append(FrontierTarget((float(x), float(y)), d, int(sizes[k])))
    return out


__all__ = ["FrontierConfig", "FrontierTarget", "frontier_cells", "frontier_targets"]
