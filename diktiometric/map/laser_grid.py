"""A laser occupancy grid: the inverse model of a range finder's beams, free along, occupied at.

Real logs carry no sonar, so their grid is built from the laser at the optimised poses. The
inverse model of a beam that echoed at range r: the cells it crossed before r are more likely
free (log-odds ``l_free``), the cell of the echo more likely occupied (``l_occupied``). A beam
with no echo says nothing (glass, a dark surface or open space are indistinguishable), and a
cell is counted once per scan however many of its beams cross it (neighbouring beams are not
independent evidence). The grid is :class:`diktiometric.sonmap.occupancy.OccupancyGrid`, so its
map writers (ROS ``map.yaml`` + PGM, PNG) serve it unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
from sensors.errors import ConfigError
from sensors.geometry import compose, transform_points
from sensors.types import LaserScan


@dataclass(frozen=True)
class LaserModel:
    """Log-odds of one scan's evidence, and how far a beam is trusted (m)."""

    l_free: float = -0.4
    l_occupied: float = 0.9
    clamp_logodds: float = 6.0
    max_range_m: float = 15.0  # echoes farther than this are left out (grazing, mixed pixels)

    def __post_init__(self) -> None:
        if not (self.l_free < 0 < self.l_occupied and self.clamp_logodds > 0):
            raise ConfigError("LaserModel: need l_free < 0 < l_occupied and clamp_logodds > 0")


def update_laser(
    grid: OccupancyGrid,
    T_grid_robot: np.ndarray,
    scan: LaserScan,
    model: LaserModel,
    scratch: np.ndarray | None = None,
) -> None:
    """Fuse one scan taken at ``T_grid_robot`` (grid frame) into ``grid``; ``scratch`` (one
    int a cell, its contents overwritten) may be reused from scan to scan."""
    ok = scan.valid & (scan.ranges_m <= model.max_range_m)
    if not np.any(ok):
        return
    T_grid_sensor = compose(T_grid_robot, scan.T_robot_sensor)
    r, a = scan.ranges_m[ok], scan.angles_rad[ok]
    spec = grid.spec
    step = 0.5 * spec.resolution_m
    # Sample every beam from the sensor to just short of its echo (half a cell apart).
    n = np.maximum((r / step).astype(int), 1)
    beam = np.repeat(np.arange(len(r)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) * step
    local = np.column_stack([t * np.cos(a[beam]), t * np.sin(a[beam])])
    free_xy = transform_points(T_grid_sensor, local)
    hit_xy = transform_points(T_grid_sensor, np.column_stack([r * np.cos(a), r * np.sin(a)]))
    last = np.empty(grid.logodds.size, np.int64) if scratch is None else scratch
    free = _flat_cells(spec, free_xy, last)
    hit = _flat_cells(spec, hit_xy, last)
    last[hit] = -1  # a hit cell is not also free
    free = free[last[free] != -1]
    cells = grid.logodds.reshape(-1)
    cells[free] += model.l_free
    cells[hit] += model.l_occupied
    touched = np.concatenate([free, hit])
    cells[touched] = np.clip(cells[touched], -model.clamp_logodds, model.clamp_logodds)
    grid.n_updates += 1


def _flat_cells(spec: GridSpec, xy: np.ndarray, last: np.ndarray) -> np.ndarray:
    """The distinct flat indices of the cells holding ``xy`` (inside the grid), each once:
    ``last`` (one int a cell) records each cell's last position in this call, so no sort."""
    rows, cols = spec.cell_of(xy)
    inside = spec.inside(rows, cols)
    flat = rows[inside] * spec.shape[1] + cols[inside]
    k = np.arange(len(flat))
    last[flat] = k
    return flat[last[flat] == k]


def laser_grid(
    scans: Sequence[LaserScan],
    T_world_robot: np.ndarray,
    resolution_m: float = 0.05,
    model: LaserModel = LaserModel(),
) -> OccupancyGrid:
    """The occupancy grid of scans at their (optimised) poses (N, 3), world frame, sized to
    hold every echo used."""
    T = np.asarray(T_world_robot, float).reshape(-1, 3)
    if len(T) != len(scans):
        raise ConfigError(f"laser_grid: {len(scans)} scans but {len(T)} poses")
    if not scans:
        raise ConfigError("laser_grid: no scans")
    lo, hi = T[:, :2].min(0), T[:, :2].max(0)
    for s, pose in zip(scans, T, strict=True):
        ok = s.valid & (s.ranges_m <= model.max_range_m)
        if np.any(ok):
            pts = transform_points(
                compose(pose, s.T_robot_sensor), s.points_sensor_xy()[ok[s.valid]]
            )
            lo, hi = np.minimum(lo, pts.min(0)), np.maximum(hi, pts.max(0))
    spec = GridSpec.around((lo[0], lo[1], hi[0], hi[1]), resolution_m, margin_m=0.5)
    grid = OccupancyGrid(spec)
    scratch = np.empty(grid.logodds.size, np.int64)
    for s, pose in zip(scans, T, strict=True):
        update_laser(grid, pose, s, model, scratch)
    return grid
