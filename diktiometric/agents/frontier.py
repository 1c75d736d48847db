"""The frontier baseline (Yamauchi 1997, "A frontier-based approach for autonomous
exploration"): go to the nearest frontier of the occupancy grid.

A frontier cell is a known-free cell (log-odds below ``-observed_logodds``) next to an
unknown one (|log-odds| at most ``observed_logodds``: never observed either way), 8-connected;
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
    observed_logodds: float = 0.5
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

    t = config.observed_logodds
    free = logodds < -t
    unknown = np.abs(logodds) <= t
    near_unknown = ndimage.binary_dilation(unknown, np.ones((3, 3), bool))
    return free & near_unknown


def frontier_targets(
    logodds: np.ndarray,
    costmap: Costmap,
    robot_xy: np.ndarray,
    config: FrontierConfig = FrontierConfig(),
) -> list[FrontierTarget]:
    """Nearest-frontier targets, nearest first (empty: no frontier left within reach)."""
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
