"""PP, the path planner (paper, section 4.1): A* on the occupancy grid for a disk robot.

The grid's probabilities are read in three classes with map_server's thresholds: occupied
(p >= ``occupied_thresh``), free (p <= ``free_thresh``) and unknown (between). A cell is
*blocked* for the robot's centre when an occupied cell lies within the robot's radius of it
(the inflation, by a Euclidean distance transform), or when it is unknown and unknown cells
are not allowed. Moving into a cell costs the step length (one cell or √2 cells, metres) times
the cell's factor ``1 + near_cost * (1 - clearance / near_distance_m)**2`` for a clearance
(beyond the radius) under ``near_distance_m``, plus ``unknown_cost`` on unknown cells when they
are allowed. The search is 8-connected and never cuts the corner of a blocked cell; its
heuristic is the octile distance, admissible because every factor is at least 1.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from diktiometric.occupancy import FREE_THRESH, OCCUPIED_THRESH, GridSpec
from sensors.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannerConfig:
    """``robot_radius_m`` inflates occupied cells; cost rises within ``near_distance_m`` of
    the inflated obstacles, by up to ``near_cost`` times the step; unknown cells are passable
    only when ``allow_unknown`` (then at ``1 + unknown_cost`` times the step)."""

    robot_radius_m: float = 0.25
    allow_unknown: bool = False
    occupied_thresh: float = OCCUPIED_THRESH
    free_thresh: float = FREE_THRESH
    near_distance_m: float = 0.3
    near_cost: float = 2.0
    unknown_cost: float = 1.0

    def __post_init__(self) -> None:
        if not self.robot_radius_m >= 0:
            raise ConfigError(f"planner: robot_radius_m must be >= 0, got {self.robot_radius_m}")
        if not 0 <= self.free_thresh < self.occupied_thresh <= 1:
            raise ConfigError("planner: need 0 <= free_thresh < occupied_thresh <= 1")
        if self.near_distance_m < 0 or self.near_cost < 0 or self.unknown_cost < 0:
            raise ConfigError("planner: near_distance_m, near_cost and unknown_cost must be >= 0")


@dataclass(frozen=True, eq=False)
class Costmap:
    """What the search reads: ``blocked`` and ``factor`` (>= 1) per cell, ``[row, col]``."""

    spec: GridSpec
    blocked: np.ndarray
    factor: np.ndarray
    occupied: np.ndarray
    unknown: np.ndarray
    config: PlannerConfig
    # The padded flat lists the search reads, built on first use and reused by later plans.
    _search_lists: dict = field(default_factory=dict, repr=False)

    def search_lists(self) -> tuple[list[bool], bytes, list[float]]:
        """(blocked, blocked as bytes, factor) on the grid padded by one blocked cell."""
        if not self._search_lists:
            rows_n, cols_n = self.spec.shape
            blocked_pad = np.ones((rows_n + 2, cols_n + 2), dtype=bool)
            blocked_pad[1:-1, 1:-1] = self.blocked
            factor_pad = np.ones((rows_n + 2, cols_n + 2))
            factor_pad[1:-1, 1:-1] = self.factor
            self._search_lists["v"] = (
                blocked_pad.ravel().tolist(),
                blocked_pad.ravel().view(np.uint8).tobytes(),
                factor_pad.ravel().tolist(),
            )
        return self._search_lists["v"]


@dataclass(frozen=True)
class PlanResult:
    """``reachable`` with ``path_xy`` (N, 2) cell centres from start to goal, ``length_m`` and
    ``cost``; or not, with ``reason`` ("start blocked", "goal blocked", "outside the grid",
    "goal unreachable"). ``expanded`` counts the cells the search closed."""

    reachable: bool
    reason: str
    path_xy: np.ndarray
    length_m: float
    cost: float
    expanded: int


def build_costmap(
    probability: np.ndarray, spec: GridSpec, config: PlannerConfig = PlannerConfig()
) -> Costmap:
    """Classify, inflate and price the grid for :func:`plan`."""
    from scipy import ndimage

    p = np.asarray(probability, dtype=float)
    if p.shape != spec.shape:
        raise ConfigError(f"planner: probability shape {p.shape} is not the grid's {spec.shape}")
    occupied = p >= config.occupied_thresh
    unknown = ~occupied & (p > config.free_thresh)
    res = spec.resolution_m
    if occupied.any():
        # Distance from each cell centre to the nearest occupied cell's edge (half a cell
        # nearer than its centre), metres.
        dist = ndimage.distance_transform_edt(~occupied, sampling=res) - res / 2
    else:
        dist = np.full(p.shape, np.inf)
    blocked = occupied | (dist < config.robot_radius_m)
    clearance = dist - config.robot_radius_m
    factor = np.ones(p.shape)
    if config.near_distance_m > 0 and config.near_cost > 0:
        near = np.clip(1.0 - clearance / config.near_distance_m, 0.0, 1.0)
        factor += config.near_cost * near**2
    if config.allow_unknown:
        factor += np.where(unknown, config.unknown_cost, 0.0)
    else:
        blocked = blocked | unknown
    return Costmap(spec, blocked, factor, occupied, unknown, config)


def _padded_indices(rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    flat = np.arange(rows * cols)
    return flat // cols, flat % cols


def _octile(rows: np.ndarray, cols: np.ndarray, goal_r: int, goal_c: int) -> np.ndarray:
    dr = np.abs(rows - goal_r)
    dc = np.abs(cols - goal_c)
    return np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)


def plan(costmap: Costmap, start_xy: np.ndarray, goal_xy: np.ndarray) -> PlanResult:
    """A* from the cell of ``start_xy`` to the cell of ``goal_xy`` (grid frame, metres)."""
    spec = costmap.spec
    rows_n, cols_n = spec.shape
    (sr,), (sc,) = spec.cell_of(np.asarray(start_xy, dtype=float)[:2])
    (gr,), (gc,) = spec.cell_of(np.asarray(goal_xy, dtype=float)[:2])
    none = np.zeros((0, 2))
    if not (spec.inside(np.array([sr, gr]), np.array([sc, gc])).all()):
        return PlanResult(False, "outside the grid", none, math.inf, math.inf, 0)
    if costmap.blocked[sr, sc]:
        return PlanResult(False, "start blocked", none, math.inf, math.inf, 0)
    if costmap.blocked[gr, gc]:
        return PlanResult(False, "goal blocked", none, math.inf, math.inf, 0)

    # Flat indices on a grid padded by one blocked cell: no bounds checks in the loop.
    w = cols_n + 2
    blocked, blocked_bytes, factor = costmap.search_lists()
    shut = bytearray(blocked_bytes)  # blocked or already closed: one test in the inner loop
    # Octile heuristic (metres). It is inflated by 1e-4 so that, among the many equal-f cells
    # of open space, the search prefers those nearer the goal; the path it returns costs at
    # most 0.01 % more than the optimum.
    rr, cc = _padded_indices(rows_n + 2, w)
    h = (_octile(rr, cc, gr + 1, gc + 1) * (spec.resolution_m * (1.0 + 1e-4))).tolist()
    res = spec.resolution_m
    diag = res * math.sqrt(2.0)
    orth = ((1, res), (-1, res), (w, res), (-w, res))
    # Diagonal moves with the two orthogonal cells they pass between (no corner cutting).
    diagonals = ((w + 1, w, 1), (w - 1, w, -1), (-w + 1, -w, 1), (-w - 1, -w, -1))

    start = (sr + 1) * w + (sc + 1)
    goal = (gr + 1) * w + (gc + 1)
    n = len(blocked)
    g = [math.inf] * n
    parent = [-1] * n
    g[start] = 0.0
    heap = [(0.0, start)]
    push, pop = heapq.heappush, heapq.heappop
    expanded = 0
    found = False
    while heap:
        _, u = pop(heap)
        if shut[u]:
            continue
        shut[u] = 1
        expanded += 1
        if u == goal:
            found = True
            break
        gu = g[u]
        for off, step in orth:
            v = u + off
            if shut[v]:
                continue
            nv = gu + step * factor[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                push(heap, (nv + h[v], v))
        for off, a, b in diagonals:
            v = u + off
            if shut[v] or blocked[u + a] or blocked[u + b]:
                continue
            nv = gu + diag * factor[v]
            if nv < g[v]:
                g[v] = nv
                parent[v] = u
                push(heap, (nv + h[v], v))
    if not found:
        return PlanResult(False, "goal unreachable", none, math.inf, math.inf, expanded)
    cells = [goal]
    while cells[-1] != start:
        cells.append(parent[cells[-1]])
    cells.reverse()
    idx = np.asarray(cells)
    path_xy = spec.centre_of(idx // w - 1, idx % w - 1)
    length = float(np.sum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1)))
    return PlanResult(True, "ok", path_xy, length, float(g[goal]), expanded)


def reachable_mask(costmap: Costmap, start_xy: np.ndarray) -> np.ndarray:
    """Cells the robot's centre can reach from ``start_xy`` through unblocked cells. Empty if
    the start is blocked or outside. 4-connectivity is exactly what :func:`plan` can reach: it
    takes a diagonal step only when both orthogonal cells beside it are open."""
    from scipy import ndimage

    spec = costmap.spec
    (sr,), (sc,) = spec.cell_of(np.asarray(start_xy, dtype=float)[:2])
    out = np.zeros(spec.shape, dtype=bool)
    if not spec.inside(np.array([sr]), np.array([sc]))[0] or costmap.blocked[sr, sc]:
        return out
    labels, _ = ndimage.label(~costmap.blocked)
    return labels == labels[sr, sc]
