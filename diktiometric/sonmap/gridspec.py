"""The grid's geometry: where SONMAP's occupancy grid lies and how its cells are indexed.

The grid frame is the frame of the poses given to the update (the simulator's world frame,
odometry, or later the explorer's estimate). Arrays are indexed ``[row, col]`` with ``row``
along +y and ``col`` along +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sensors.errors import ConfigError
from sensors.world import World

MAX_CELLS = 50_000_000  # 400 MB of float64 log-odds: more is a mistake, not a map


@dataclass(frozen=True)
class GridSpec:
    """Where the grid lies: ``origin_xy`` is the outer corner of cell (0, 0) (its minimum x and
    y), in metres in the frame of the poses fed to the grid; cells are squares of
    ``resolution_m``; ``shape`` is ``(rows, cols)`` = (cells along y, cells along x)."""

    origin_xy: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise ConfigError(f"grid: resolution_m must be positive, got {self.resolution_m}")
        rows, cols = self.shape
        if rows < 1 or cols < 1:
            raise ConfigError(f"grid: shape must be at least 1 x 1, got {self.shape}")
        if rows * cols > MAX_CELLS:
            raise ConfigError(
                f"grid: {rows} x {cols} cells is over {MAX_CELLS:,} (a coarser resolution_m?)"
            )
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))
        object.__setattr__(self, "shape", (int(rows), int(cols)))

    @classmethod
    def around(
        cls,
        bounds_xy: tuple[float, float, float, float],
        resolution_m: float,
        margin_m: float = 0.5,
    ) -> GridSpec:
        """A grid covering ``(xmin, ymin, xmax, ymax)`` plus a margin. The origin is put half a
        cell off the resolution lattice so that walls on round coordinates (whole metres) fall
        in the middle of a cell row or column rather than on the edge between two."""
        xmin, ymin, xmax, ymax = (float(v) for v in bounds_xy)
        r = float(resolution_m)
        if not (r > 0 and math.isfinite(r)):
            raise ConfigError(f"grid: resolution_m must be positive, got {resolution_m}")
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax, margin_m)):
            raise ConfigError(f"grid: bounds and margin must be finite, got {bounds_xy}")
        x0 = math.floor((xmin - margin_m) / r) * r - r / 2
        y0 = math.floor((ymin - margin_m) / r) * r - r / 2
        cols = int(math.ceil((xmax + margin_m - x0) / r))
        rows = int(math.ceil((ymax + margin_m - y0) / r))
        return cls((x0, y0), r, (rows, cols))

    @classmethod
    def for_world(cls, world: World, resolution_m: float = 0.05, margin_m: float = 0.5) -> GridSpec:
        return cls.around(world.bounds(), resolution_m, margin_m)

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    def cell_of(self, points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int arrays of the cells holding the points (N, 2); may lie outside."""
        p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        cols = np.floor((p[:, 0] - self.origin_xy[0]) / self.resolution_m).astype(np.int64)
        rows = np.floor((p[:, 1] - self.origin_xy[1]) / self.resolution_m).astype(np.int64)
        return rows, cols

    def inside(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])

    def sample(
        self, values: np.ndarray, points_xy: np.ndarray, outside: float = np.inf
    ) -> np.ndarray:
        """``values`` (a grid of this shape) at the cells holding the points (N, 2), (N,);
        ``outside`` for points off the grid."""
        rows, cols = self.cell_of(points_xy)
        inside = self.inside(rows, cols)
        out = np.full(len(rows), outside, dtype=float)
        out[inside] = values[rows[inside], cols[inside]]
        return out

    def centre_of(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Centres (N, 2) of the given cells, metres."""
        r = self.resolution_m
        return np.column_stack(
            [
                self.origin_xy[0] + (np.asarray(cols) + 0.5) * r,
                self.origin_xy[1] + (np.asarray(rows) + 0.5) * r,
            ]
        )

    def centres_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """x (cols,) and y (rows,) of the cell centres."""
        r = self.resolution_m
        xs = self.origin_xy[0] + (np.arange(self.shape[1]) + 0.5) * r
        ys = self.origin_xy[1] + (np.arange(self.shape[0]) + 0.5) * r
        return xs, ys

    def cells_near(self, points_xy: np.ndarray, radius_m: float) -> np.ndarray:
        """The cells whose centre lies within ``radius_m`` of one of ``points_xy`` (N, 2)."""
        out = np.zeros(self.shape, dtype=bool)
        xs, ys = self.centres_xy()
        for x, y in np.asarray(points_xy, dtype=float).reshape(-1, 2):
            cols = np.flatnonzero(np.abs(xs - x) <= radius_m)
            rows = np.flatnonzero(np.abs(ys - y) <= radius_m)
            if cols.size and rows.size:
                d2 = (ys[rows][:, None] - y) ** 2 + (xs[cols][None, :] - x) ** 2
                out[np.ix_(rows, cols)] |= d2 <= radius_m**2
        return out

    def extent_xy(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid, for plotting."""
        x0, y0 = self.origin_xy
        return (
            x0,
            x0 + self.shape[1] * self.resolution_m,
            y0,
            y0 + self.shape[0] * self.resolution_m,
        )
