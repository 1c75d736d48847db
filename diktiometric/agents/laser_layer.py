"""LASMAP's knowledge of free space: where the laser's rays went (a laser occupancy layer).

The laser sees walls and absorbers, never glass, so this layer holds free what lies behind
a glass pane — exactly the knowledge that leads LASMAP to propose the unreachable right-hand
side of the paper's Fig. 3. Per scan, every cell a ray crosses before its echo (or up to the
range limit for a beam with no return) gains ``l_free``, the cell of the echo gains
``l_occupied``; clamped to ``±clamp``. It lies on the occupancy grid's ``GridSpec``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diktiometric.planner import obstacle_distance_m
from diktiometric.sonmap.occupancy import GridSpec, logodds_to_probability
from sensors.geometry import compose
from sensors.types import LaserScan


@dataclass(frozen=True)
class LaserLayerConfig:
    l_free: float = -0.7
    l_occupied: float = 2.0
    clamp: float = 4.0
    occupied_logodds: float = 1.0  # above: a known obstacle
    free_logodds: float = -0.5  # below: known free


class LaserLayer:
    """The laser's free and occupied cells (log-odds), and what LASMAP asks of them."""

    def __init__(self, spec: GridSpec, config: LaserLayerConfig = LaserLayerConfig()) -> None:
        self.spec = spec
        self.config = config
        self.logodds = np.zeros(spec.shape)
        self._clearance: np.ndarray | None = None
        self._distance: np.ndarray | None = None
        self._occupied: np.ndarray | None = None

    def update(self, T_grid_robot: np.ndarray, scan: LaserScan) -> None:
        """Fuse one scan taken at ``T_grid_robot`` (grid frame)."""
        cfg, spec = self.config, self.spec
        T = compose(np.asarray(T_grid_robot, dtype=float), scan.T_robot_sensor)
        ranges = np.asarray(scan.ranges_m, dtype=float)
        echo = np.isfinite(ranges)
        reach = np.where(echo, ranges, scan.max_range_m)
        ang = T[2] + np.asarray(scan.angles_rad, dtype=float)
        step = spec.resolution_m
        n = int(np.ceil(float(reach.max(initial=0.0)) / step))
        if n == 0:
            return
        t = (np.arange(n) + 0.5) * step
        along = t[None, :] < (reach[:, None] - step)
        xs = T[0] + np.cos(ang)[:, None] * t[None, :]
        ys = T[1] + np.sin(ang)[:, None] * t[None, :]
        rows, cols = spec.cell_of(np.column_stack([xs[along], ys[along]]))
        inside = spec.inside(rows, cols)
        flat = self.logodds.reshape(-1)
        free = np.zeros(spec.size, dtype=bool)
        free[rows[inside] * spec.shape[1] + cols[inside]] = True
        hit_xy = np.column_stack(
            [T[0] + ranges[echo] * np.cos(ang[echo]), T[1] + ranges[echo] * np.sin(ang[echo])]
        )
        hr, hc = spec.cell_of(hit_xy)
        ok = spec.inside(hr, hc)
        hit = np.zeros(spec.size, dtype=bool)
        hit[hr[ok] * spec.shape[1] + hc[ok]] = True
        free &= ~hit
        flat[free] = np.maximum(flat[free] + cfg.l_free, -cfg.clamp)
        flat[hit] = np.minimum(flat[hit] + cfg.l_occupied, cfg.clamp)
        self.invalidate()

    def invalidate(self) -> None:
        """After an edit of ``logodds`` from outside (a contact): drop the cached maps."""
        self._clearance = None
        self._distance = None
        self._occupied = None

    def occupied(self) -> np.ndarray:
        """The known obstacles (cached until the next update: every sight line reads it)."""
        if self._occupied is None:
            self._occupied = self.logodds > self.config.occupied_logodds
        return self._occupied

    def known_free(self) -> np.ndarray:
        return self.logodds < self.config.free_logodds

    def seen_free(self, gap_cells: int) -> np.ndarray:
        """Known free, with the gaps between beams up to ``gap_cells`` wide closed (a
        morphological closing): far from the table, rays 1° apart leave cells between them."""
        free = self.known_free()
        if gap_cells <= 0:
            return free
        from scipy import ndimage

        return free | ndimage.binary_closing(free, iterations=gap_cells)  # not eroded at the border

    def probability(self) -> np.ndarray:
        return logodds_to_probability(self.logodds)

    def clearance_map(self) -> np.ndarray:
        """Distance [m] from each cell centre to the nearest laser obstacle cell, 0 on cells
        not known free (cached until the next update)."""
        if self._clearance is None:
            self._clearance = np.where(self.known_free(), self._obstacle_distance(), 0.0)
        return self._clearance

    def clearance_m(self, points_xy: np.ndarray) -> np.ndarray:
        rows, cols = self.spec.cell_of(points_xy)
        ok = self.spec.inside(rows, cols)
        out = np.zeros(len(rows))
        out[ok] = self.clearance_map()[rows[ok], cols[ok]]
        return out

    def obstacle_clearance_m(self, points_xy: np.ndarray) -> np.ndarray:
        """Distance (N,) to the nearest laser obstacle, known free or not."""
        rows, cols = self.spec.cell_of(points_xy)
        ok = self.spec.inside(rows, cols)
        out = np.full(len(rows), np.inf)
        out[ok] = self._obstacle_distance()[rows[ok], cols[ok]]
        return out

    def _obstacle_distance(self) -> np.ndarray:
        if self._distance is None:
            occ = self.occupied()
            if occ.any():
                self._distance = obstacle_distance_m(occ, self.spec.resolution_m)
            else:
                self._distance = np.full(self.spec.shape, np.inf)
        return self._distance

    def in_sight(self, from_xy: np.ndarray, to_xy: np.ndarray, stop_short_m: float) -> np.ndarray:
        src = np.asarray(from_xy, dtype=float).reshape(-1, 2)
        dst = np.asarray(to_xy, dtype=float)[:2]
        d = dst - src
        dist = np.hypot(d[:, 0], d[:, 1])
        step = self.spec.resolution_m / 2
        n = int(np.ceil(float(dist.max(initial=0.0)) / step)) + 1
        s = np.linspace(0.0, 1.0, n)
        pts = src[:, None, :] + s[None, :, None] * d[:, None, :]
        keep = (s[None, :] * dist[:, None]) <= (dist[:, None] - stop_short_m)
        rows, cols = self.spec.cell_of(pts.reshape(-1, 2))
        inside = self.spec.inside(rows, cols)
        blocked = np.zeros(len(rows), dtype=bool)
        blocked[inside] = self.occupied()[rows[inside], cols[inside]]
        blocked = blocked.reshape(len(src), n) & keep
        return ~blocked.any(axis=1)


__all__ = ["LaserLayer", "LaserLayerConfig"]
