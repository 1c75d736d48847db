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

import functools
import heapq
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec
from diktiometric.sonmap.mapio import FREE_THRESH, OCCUPIED_THRESH
from diktiometric.sonmap.nearest import edt_values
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
    """What the search reads: ``blocked`` and ``factor`` (>= 1) per cell, ``[row, col]``.
    ``factor`` is built from ``distance`` (metres from each cell centre to the nearest
    occupied cell's edge, a whole-grid transform) when the costmap is priced (:meth:`price`,
    ``build_costmap``'s default) or first read: reachability and the nearest open cell read
    ``blocked`` alone."""

    spec: GridSpec
    blocked: np.ndarray
    occupied: np.ndarray
    unknown: np.ndarray
    config: PlannerConfig
    distance: Callable[[], np.ndarray] = field(repr=False)
    # The padded flat lists the search reads, built on first use and reused by later plans.
    _search_lists: dict = field(default_factory=dict, repr=False)

    @property
    def factor(self) -> np.ndarray:
        self.price()
        return self._search_lists["factor_grid"]

    def price(self) -> None:
        """Build ``factor`` (once)."""
        if "factor_grid" not in self._search_lists:
            config = self.config
            clearance = self.distance() - config.robot_radius_m
            factor = np.ones(self.blocked.shape)
            if config.near_distance_m > 0 and config.near_cost > 0:
                near = np.clip(1.0 - clearance / config.near_distance_m, 0.0, 1.0)
                factor += config.near_cost * near**2
            if config.allow_unknown:
                factor += np.where(self.unknown, config.unknown_cost, 0.0)
            factor.flags.writeable = False
            self._search_lists["factor_grid"] = factor

    def search_lists(self) -> dict:
        """What :func:`plan` reads, on the grid padded by one blocked cell (flat indices, no
        bounds checks): ``moves`` per cell, a bit mask of the allowed steps (bit d for
        ``STEPS[d]``: the target cell open and, for a diagonal, both cells beside it open);
        ``factor`` per cell; ``rows``/``cols`` of every padded cell. Built on first use."""
        if "moves" not in self._search_lists:
            rows_n, cols_n = self.spec.shape
            open_pad = np.zeros((rows_n + 2, cols_n + 2), dtype=bool)
            open_pad[1:-1, 1:-1] = ~self.blocked
            factor_pad = np.ones((rows_n + 2, cols_n + 2))
            factor_pad[1:-1, 1:-1] = self.factor
            moves = np.zeros(open_pad.shape, dtype=np.int64)
            inner = (slice(1, -1), slice(1, -1))

            def shifted(dr: int, dc: int) -> np.ndarray:
                return open_pad[
                    1 + dr : open_pad.shape[0] - 1 + dr, 1 + dc : open_pad.shape[1] - 1 + dc
                ]

            for bit, (dr, dc) in enumerate(STEPS):
                ok = open_pad[inner] & shifted(dr, dc)
                if dr and dc:
                    ok &= shifted(dr, 0) & shifted(0, dc)
                moves[inner] |= ok.astype(np.int64) << bit
            flat = np.arange(open_pad.size)
            self._search_lists.update(
                moves=moves.ravel().tolist(),
                factor=factor_pad.ravel().tolist(),
                rows=flat // open_pad.shape[1],
                cols=flat % open_pad.shape[1],
            )
        return self._search_lists

    def labels(self) -> np.ndarray:
        """Connected components (4-connectivity) of the unblocked cells, 0 on blocked ones;
        built on first use."""
        if "labels" not in self._search_lists:
            from scipy import ndimage

            self._search_lists["labels"] = ndimage.label(~self.blocked)[0]
        return self._search_lists["labels"]

    def graph(self):
        """The same moves as a scipy CSR matrix over unpadded flat cells (row * cols + col),
        weighted by step length times the target cell's factor (:func:`_moves_csr`); built on
        first use."""
        if "graph" not in self._search_lists:
            self._search_lists["graph"] = _moves_csr(
                self.blocked, self.factor, self.spec.resolution_m
            )[0]
        return self._search_lists["graph"]


# The 8 steps (d_row, d_col), in the order of the bits of a cell's move mask.
STEPS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
# The same steps in increasing flat offset (d_row * cols + d_col): a CSR row's column order.
SORTED_STEPS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def _moves_csr(blocked: np.ndarray, factor: np.ndarray, resolution_m: float):
    """The moves between the unblocked cells of ``blocked`` (cells beyond it count as
    blocked) as a scipy CSR matrix over its flat cells, weighted by step length times the
    target cell's ``factor``, and the row of every edge.

    Built as CSR directly: each row's steps in increasing column (``SORTED_STEPS``), the
    canonical order a conversion from coordinates would sort them into."""
    from scipy.sparse import csr_matrix

    rows_n, cols_n = blocked.shape
    n = rows_n * cols_n
    open_pad = np.zeros((rows_n + 2, cols_n + 2), dtype=bool)  # padded by blocked cells
    open_pad[1:-1, 1:-1] = ~blocked

    def shifted(dr: int, dc: int) -> np.ndarray:
        return open_pad[1 + dr : rows_n + 1 + dr, 1 + dc : cols_n + 1 + dc]

    # ok[k]: the step SORTED_STEPS[k] is allowed from each cell (one contiguous plane a
    # step); transposed to cell by cell, its flat nonzeros run in CSR's order.
    ok = np.empty((len(SORTED_STEPS), rows_n, cols_n), dtype=bool)
    for k, (dr, dc) in enumerate(SORTED_STEPS):
        np.logical_and(shifted(0, 0), shifted(dr, dc), out=ok[k])
        if dr and dc:
            ok[k] &= shifted(dr, 0)
            ok[k] &= shifted(0, dc)
    edge = np.flatnonzero(ok.reshape(len(SORTED_STEPS), n).T)
    src, k = np.divmod(edge, len(SORTED_STEPS))
    offset = np.array([dr * cols_n + dc for dr, dc in SORTED_STEPS])
    step_m = resolution_m * np.hypot(*np.array(SORTED_STEPS, dtype=float).T)
    dst = src + offset[k]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n), out=indptr[1:])
    graph = csr_matrix((step_m[k] * np.ravel(factor)[dst], dst, indptr), shape=(n, n))
    graph.has_sorted_indices = True
    return graph, src


@dataclass(frozen=True)
class PlanResult:
    """``reachable`` with ``path_xy`` (N, 2) cell centres from start to goal, ``length_m`` and
    ``cost``; or not, with ``reason`` ("start blocked", "goal blocked", "outside the grid",
    "goal unreachable"). ``expanded`` counts the cells the search closed (for Dijkstra: every
    cell it reached)."""

    reachable: bool
    reason: str
    path_xy: np.ndarray
    length_m: float
    cost: float
    expanded: int


def build_costmap(
    probability: np.ndarray,
    spec: GridSpec,
    config: PlannerConfig = PlannerConfig(),
    reuse: bool = True,
    priced: bool = True,
) -> Costmap:
    """Classify, inflate and price the grid for :func:`plan`.

    ``reuse``: a costmap built before from a grid of the same content (same spec and config)
    is returned again, and the distance transform of an occupied mask seen before is reused
    (one negotiation round builds several costmaps of one grid: SONMAP's stand, its reviews,
    PP's knowledge); False builds anew, as after a grid update. ``priced`` False (with
    ``reuse``), for a reader of ``blocked`` alone (reachability, the nearest open cell): the
    inflation is a dilation of the occupied cells by the offsets the transform puts within
    the radius (:func:`_inflated`: the same cells), and the transform behind ``factor`` is
    built only if a search reads it. A costmap's arrays are read-only: it may be shared."""
    p = np.asarray(probability, dtype=float)
    if p.shape != spec.shape:
        raise ConfigError(f"planner: probability shape {p.shape} is not the grid's {spec.shape}")
    if not reuse:
        return _build_costmap(p, spec, config, reuse)
    costmap = _recall(
        _RECENT_COSTMAPS, p, (spec, config), lambda: _build_costmap(p, spec, config, True, priced)
    )
    if priced:
        costmap.price()
    return costmap


def _build_costmap(
    p: np.ndarray, spec: GridSpec, config: PlannerConfig, reuse: bool, priced: bool = True
) -> Costmap:
    occupied = p >= config.occupied_thresh
    unknown = ~occupied & (p > config.free_thresh)
    for a in (occupied, unknown):
        a.flags.writeable = False
    res = spec.resolution_m
    inflated = None
    if not occupied.any():
        distance = functools.partial(np.full, p.shape, np.inf)
        inflated = occupied
    elif reuse:

        def distance() -> np.ndarray:
            return _recall(
                _RECENT_DISTANCES, occupied, res, lambda: obstacle_distance_m(occupied, res)
            )

        if not priced:
            radius_m = config.robot_radius_m
            inflated = _recall(
                _RECENT_INFLATIONS,
                occupied,
                (res, radius_m),
                lambda: _inflated(occupied, res, radius_m),
                lambda before, inflated: _inflated_since(before, inflated, occupied, res, radius_m),
            )
    else:
        dist = obstacle_distance_m(occupied, res)

        def distance() -> np.ndarray:
            return dist

    if inflated is None:
        inflated = occupied | (distance() < config.robot_radius_m)
    blocked = inflated if config.allow_unknown else inflated | unknown
    blocked.flags.writeable = False
    costmap = Costmap(spec, blocked, occupied, unknown, config, distance)
    if priced:
        costmap.price()
    return costmap


def _inflated(occupied: np.ndarray, res: float, radius_m: float) -> np.ndarray | None:
    """``occupied | (obstacle_distance_m(occupied, res) < radius_m)`` without the transform:
    the occupied cells dilated by the offsets whose distance is under ``radius_m`` (the
    transform's value of every squared cell distance n, :func:`_inflation_bound`); None when
    an n's value is on the bound within the transform's rounding (the transform decides)."""
    n_star = _inflation_bound(res, radius_m)
    if n_star is None:
        return None
    from scipy import ndimage

    # The disk's rows: offsets (dr, dc) with dr^2 + dc^2 < n_star, a run of columns a row.
    reach = math.isqrt(n_star - 1)
    rows_n = occupied.shape[0]
    out = np.zeros_like(occupied)
    runs: dict[int, np.ndarray] = {}
    for dr in range(-reach, reach + 1):
        half = math.isqrt(n_star - 1 - dr * dr)
        if half not in runs:
            runs[half] = ndimage.maximum_filter1d(
                occupied.view(np.uint8), 2 * half + 1, axis=1, mode="constant", cval=0
            ).view(bool)
        run = runs[half]
        if dr >= 0:
            out[: rows_n - dr] |= run[dr:]
        else:
            out[-dr:] |= run[: rows_n + dr]
    return out


def _inflated_since(
    before: np.ndarray,
    inflated: np.ndarray | None,
    occupied: np.ndarray,
    res: float,
    radius_m: float,
) -> np.ndarray | None:
    """:func:`_inflated` of ``occupied`` from ``inflated``, that of the mask ``before``: redone
    on the box round the cells that changed, grown by the disk's reach (a cell's inflation
    reads the occupied cells within it alone), from the mask round that box grown once more
    (cells beyond count as free, as beyond the grid). None when the box is most of the grid,
    or when ``inflated`` is None (the transform decides)."""
    n_star = _inflation_bound(res, radius_m)
    if inflated is None or n_star is None:
        return None
    changed = occupied != before
    rows = np.flatnonzero(changed.any(axis=1))
    if not rows.size:
        return inflated
    cols = np.flatnonzero(changed.any(axis=0))
    reach = math.isqrt(n_star - 1)
    (h, w), grow = occupied.shape, lambda lo, hi, n, k: (max(lo - k, 0), min(hi + k + 1, n))
    r0, r1 = grow(rows[0], rows[-1], h, reach)
    c0, c1 = grow(cols[0], cols[-1], w, reach)
    if 2 * (r1 - r0) * (c1 - c0) > h * w:
        return None
    a0, a1 = grow(r0, r1 - 1, h, reach)
    b0, b1 = grow(c0, c1 - 1, w, reach)
    box = _inflated(occupied[a0:a1, b0:b1], res, radius_m)
    out = inflated.copy()
    out[r0:r1, c0:c1] = box[r0 - a0 : r1 - a0, c0 - b0 : c1 - b0]
    return out


@functools.lru_cache(maxsize=8)
def _inflation_bound(res: float, radius_m: float) -> int | None:
    """The least squared cell distance n whose distance (the transform's value less half a
    cell) is not under ``radius_m`` — every smaller one's is — or None when some n's value
    may fall either side (its splits into two squares round differently across the bound)."""
    cap = int(math.ceil((radius_m + res) / res)) + 2
    low, high = edt_values(res, cap * cap)
    n_star = None
    for n in range(cap * cap + 1):
        if n and high[n] == 0.0:
            continue  # no sum of two squares: no cell is n away
        under_lo, under_hi = low[n] - res / 2 < radius_m, high[n] - res / 2 < radius_m
        if under_lo != under_hi or (n_star is not None and under_lo):
            return None
        if not under_lo and n_star is None:
            n_star = n
    return n_star


def obstacle_distance_m(occupied: np.ndarray, res: float) -> np.ndarray:
    """Distance from each cell centre to the nearest occupied cell's edge (half a cell nearer
    than its centre), metres, read-only."""
    from scipy import ndimage

    dist = ndimage.distance_transform_edt(~occupied, sampling=res) - res / 2
    dist.flags.writeable = False
    return dist


# The last few costmaps, distance transforms and inflations built, found again by their
# input's content.
RECENT = 4
_RECENT_COSTMAPS: list = []
_RECENT_DISTANCES: list = []
_RECENT_INFLATIONS: list = []


def _recall(recent: list, array: np.ndarray, key, build, update=None):
    """``build()``'s result for an input equal to ``array`` (and ``key``) among the ``recent``
    entries, else built and remembered (the newest first, ``RECENT`` kept). ``update(before,
    value)``, if given, makes the result from the newest entry of the same key and shape (its
    input and result) instead, or returns None to have it built."""
    for entry in recent:
        if entry[1] == key and entry[0].shape == array.shape and np.array_equal(entry[0], array):
            return entry[2]
    value = None
    if update is not None:
        for before, k, done in recent:
            if k == key and before.shape == array.shape:
                value = update(before, done)
                break
    if value is None:
        value = build()
    recent.insert(0, (array.copy(), key, value))
    del recent[RECENT:]
    return value


def _octile(rows: np.ndarray, cols: np.ndarray, goal_r: int, goal_c: int) -> np.ndarray:
    dr = np.abs(rows - goal_r)
    dc = np.abs(cols - goal_c)
    return np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc)


def plan(
    costmap: Costmap, start_xy: np.ndarray, goal_xy: np.ndarray, method: str = "astar"
) -> PlanResult:
    """The cheapest 8-connected path from the cell of ``start_xy`` to the cell of ``goal_xy``
    (grid frame, metres).

    ``method="astar"`` (default) is A* with a compiled inner loop: Dijkstra on the costs
    reduced by the octile heuristic (``w(u, v) - h(u) + h(v)``, never negative because the
    heuristic is consistent), which closes cells in exactly A*'s order of ``g + h``; scipy's
    Dijkstra has no stop at a goal, only a bound on the distance, so the bound starts small and
    doubles until the goal is reached (:func:`_plan_astar_compiled`). ``"astar-python"`` is
    the first round's A* in pure Python (stops at the goal; a 1e-4 heuristic inflation breaks
    ties). ``"dijkstra"`` runs scipy's compiled Dijkstra from the start to every cell (no
    bound). All give the optimal cost (A* in Python within 0.01 %); ties may pick different
    paths.
    """
    if method not in ("astar", "astar-python", "dijkstra"):
        raise ConfigError(
            f"planner: method must be 'astar', 'astar-python' or 'dijkstra', got {method!r}"
        )
    spec = costmap.spec
    rows_n, cols_n = spec.shape
    for name, xy in (("start", start_xy), ("goal", goal_xy)):
        if not np.all(np.isfinite(np.asarray(xy, dtype=float)[:2])):
            raise ConfigError(f"planner: the {name} must be finite, got {list(xy)}")
    (sr,), (sc,) = spec.cell_of(np.asarray(start_xy, dtype=float)[:2])
    (gr,), (gc,) = spec.cell_of(np.asarray(goal_xy, dtype=float)[:2])
    none = np.zeros((0, 2))
    if not (spec.inside(np.array([sr, gr]), np.array([sc, gc])).all()):
        return PlanResult(False, "outside the grid", none, math.inf, math.inf, 0)
    if costmap.blocked[sr, sc]:
        return PlanResult(False, "start blocked", none, math.inf, math.inf, 0)
    if costmap.blocked[gr, gc]:
        return PlanResult(False, "goal blocked", none, math.inf, math.inf, 0)

    if method == "dijkstra":
        return _plan_dijkstra(costmap, (sr, sc), (gr, gc))
    if method == "astar":
        return _plan_astar_compiled(costmap, (sr, sc), (gr, gc))
    # Flat indices on a grid padded by one blocked cell: no bounds checks in the loop.
    w = cols_n + 2
    lists = costmap.search_lists()
    moves, factor = lists["moves"], lists["factor"]
    res = spec.resolution_m
    # Octile heuristic (metres). It is inflated by 1e-4 so that, among the many equal-f cells
    # of open space, the search prefers those nearer the goal; the path it returns costs at
    # most 0.01 % more than the optimum.
    h = (_octile(lists["rows"], lists["cols"], gr + 1, gc + 1) * (res * (1.0 + 1e-4))).tolist()
    # For every move mask, its steps as (flat offset, length in metres).
    step_of = [(dr * w + dc, res * math.hypot(dr, dc)) for dr, dc in STEPS]
    table = [tuple(step_of[d] for d in range(8) if mask >> d & 1) for mask in range(256)]

    start = (sr + 1) * w + (sc + 1)
    goal = (gr + 1) * w + (gc + 1)
    n = len(moves)
    g = [math.inf] * n
    parent = [-1] * n
    closed = bytearray(n)
    g[start] = 0.0
    heap = [(0.0, start)]
    push, pop = heapq.heappush, heapq.heappop
    expanded = 0
    found = False
    while heap:
        _, u = pop(heap)
        if closed[u]:
            continue
        closed[u] = 1
        expanded += 1
        if u == goal:
            found = True
            break
        gu = g[u]
        for off, step in table[moves[u]]:
            v = u + off
            if closed[v]:
                continue
            nv = gu + step * factor[v]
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


def _path_result(costmap: Costmap, cells: np.ndarray, expanded: int) -> PlanResult:
    """A found path (flat unpadded cell indices, start to goal): its centres, its length and
    its cost summed again along its steps (step length times the entered cell's factor)."""
    spec = costmap.spec
    cols_n = spec.shape[1]
    rows, cols = cells // cols_n, cells % cols_n
    path_xy = spec.centre_of(rows, cols)
    steps = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cost = float(np.sum(steps * costmap.factor[rows[1:], cols[1:]]))
    return PlanResult(True, "ok", path_xy, float(np.sum(steps)), cost, expanded)


# The compiled A*'s heuristic is the octile distance mixed with a little of the Euclidean one
# (both consistent, so the mix is too): octile paths across open space are not unique, every
# cell of the parallelogram between start and goal lies on one, and Dijkstra on the reduced
# costs would close them all (it cannot break ties towards the goal); the Euclidean part gives
# cells off the straight line a small positive reduced cost.
TIE_MIX = 0.01
LIMIT_START_CELLS = 0.5
LIMIT_GROWTH = 2.0
# The search runs on a window of the grid round start and goal, this many cells beyond them
# at first, doubled whenever the search reaches the window's edge.
WINDOW_MARGIN_CELLS = 16


def _plan_astar_compiled(costmap: Costmap, start: tuple, goal: tuple) -> PlanResult:
    """A* as Dijkstra on reduced costs, in scipy's compiled Dijkstra.

    With the octile heuristic ``h`` (metres to the goal; consistent, since a step of ``k``
    cells costs at least ``k`` times the resolution and the octile distance obeys the
    triangle inequality), the reduced weight ``w(u, v) - h(u) + h(v)`` is never negative and
    a path's reduced cost is its cost minus ``h(start)``: Dijkstra on it closes cells in
    increasing ``g + h``, which is A*'s order. scipy's Dijkstra cannot stop at a goal, only at
    a distance ``limit``: the search runs with a limit that starts at half a cell and doubles
    until the goal is within it, so it closes at most the cells of A* with ``f`` up to twice
    the goal's reduced cost (geometric rounds: at most about twice A*'s work). ``expanded``
    counts the cells reached over all rounds.

    Each round searches a window of the grid (:class:`_Window`) and is run again on a window
    twice as wide whenever it reaches the window's edge: a search that stays inside makes the
    same moves in the same order as on the whole grid (the window's cells are numbered in the
    grid's order, and every cell it reached has all its neighbours inside), so the path and
    ``expanded`` are the whole grid's, for a fraction of the cells.
    """
    from scipy.sparse.csgraph import dijkstra

    spec = costmap.spec
    labels = costmap.labels()
    if labels[start] != labels[goal]:
        # Not connected (4-connectivity is exactly what the moves reach): a search would close
        # the start's whole component and stop.
        size = int(np.count_nonzero(labels == labels[start]))
        return PlanResult(False, "goal unreachable", np.zeros((0, 2)), math.inf, math.inf, size)
    margin = WINDOW_MARGIN_CELLS
    window = _Window(costmap, start, goal, margin)
    limit = LIMIT_START_CELLS * spec.resolution_m
    expanded = 0
    while True:
        dist, pred = dijkstra(
            window.graph, indices=window.start, return_predecessors=True, limit=limit
        )
        reached = np.isfinite(dist)
        if window.at_edge(reached):
            margin *= 2
            window = _Window(costmap, start, goal, margin)
            continue
        expanded += int(reached.sum())
        if reached[window.goal]:
            break
        limit *= LIMIT_GROWTH
    cells = [window.goal]
    while cells[-1] != window.start:
        cells.append(int(pred[cells[-1]]))
    return _path_result(costmap, window.to_grid(np.asarray(cells[::-1])), expanded)


class _Window:
    """The moves of the cells of ``costmap`` within ``margin`` cells of the box round start
    and goal (cells beyond count as blocked), weighted by the compiled A*'s reduced costs.

    Its cells are numbered row by row as the grid's are, so scipy's Dijkstra meets them in the
    same order (ties included); :meth:`at_edge` tells whether a search reached its edge, where
    moves out of the window are missing."""

    def __init__(self, costmap: Costmap, start: tuple, goal: tuple, margin: int) -> None:
        from scipy.sparse import csr_matrix

        rows_n, cols_n = costmap.spec.shape
        self.r0 = max(min(start[0], goal[0]) - margin, 0)
        self.c0 = max(min(start[1], goal[1]) - margin, 0)
        self.r1 = min(max(start[0], goal[0]) + margin + 1, rows_n)
        self.c1 = min(max(start[1], goal[1]) + margin + 1, cols_n)
        self.inner = (self.r0 > 0, self.r1 < rows_n, self.c0 > 0, self.c1 < cols_n)
        self.grid_cols = cols_n
        self.shape = (self.r1 - self.r0, self.c1 - self.c0)
        box = (slice(self.r0, self.r1), slice(self.c0, self.c1))
        graph, src = _moves_csr(
            costmap.blocked[box], costmap.factor[box], costmap.spec.resolution_m
        )
        # The heuristic (metres) on the window's cells, from their rows and columns in the grid.
        dr = np.abs(np.arange(self.r0, self.r1) - goal[0])[:, None]
        dc = np.abs(np.arange(self.c0, self.c1) - goal[1])[None, :]
        h = (
            (1.0 - TIE_MIX) * (np.maximum(dr, dc) + (math.sqrt(2.0) - 1.0) * np.minimum(dr, dc))
            + TIE_MIX * np.sqrt(dr * dr + dc * dc)
        ).ravel() * costmap.spec.resolution_m
        # Reduced weights; rounding may leave -1e-16 where the heuristic is exact, and scipy
        # reads an explicit zero as no edge, so the floor is a tiny positive weight (1e-12 m).
        reduced = graph.data - h[src] + h[graph.indices]
        np.maximum(reduced, 1e-12, out=reduced)
        self.graph = csr_matrix((reduced, graph.indices, graph.indptr), shape=graph.shape)
        self.start = self._local(start)
        self.goal = self._local(goal)

    def _local(self, cell: tuple) -> int:
        return (int(cell[0]) - self.r0) * self.shape[1] + (int(cell[1]) - self.c0)

    def to_grid(self, local: np.ndarray) -> np.ndarray:
        """Window cells as the grid's flat cells (row * cols + col)."""
        rows, cols = np.divmod(local, self.shape[1])
        return (rows + self.r0) * self.grid_cols + cols + self.c0

    def at_edge(self, reached: np.ndarray) -> bool:
        """Whether ``reached`` (per window cell) holds a cell on an edge of the window that
        lies inside the grid."""
        r = reached.reshape(self.shape)
        top, bottom, left, right = self.inner
        return bool(
            (top and r[0].any())
            or (bottom and r[-1].any())
            or (left and r[:, 0].any())
            or (right and r[:, -1].any())
        )


def _plan_dijkstra(costmap: Costmap, start: tuple, goal: tuple) -> PlanResult:
    from scipy.sparse.csgraph import dijkstra

    spec = costmap.spec
    cols_n = spec.shape[1]
    s = int(start[0]) * cols_n + int(start[1])
    t = int(goal[0]) * cols_n + int(goal[1])
    dist, pred = dijkstra(costmap.graph(), indices=s, return_predecessors=True)
    expanded = int(np.isfinite(dist).sum())
    if not np.isfinite(dist[t]):
        return PlanResult(False, "goal unreachable", np.zeros((0, 2)), math.inf, math.inf, expanded)
    cells = [t]
    while cells[-1] != s:
        cells.append(int(pred[cells[-1]]))
    idx = np.asarray(cells[::-1])
    path_xy = spec.centre_of(idx // cols_n, idx % cols_n)
    length = float(np.sum(np.linalg.norm(np.diff(path_xy, axis=0), axis=1)))
    return PlanResult(True, "ok", path_xy, length, float(dist[t]), expanded)


def nearest_open(
    costmap: Costmap, xy: np.ndarray, within_m: float, among: np.ndarray | None = None
) -> np.ndarray | None:
    """The centre of the open (unblocked) cell nearest to ``xy`` within ``within_m`` (``xy``
    itself when its cell is open; None when there is none or ``xy`` is outside). ``among``: a
    boolean mask the cell must also lie in (e.g. the cells reachable from the robot)."""
    spec = costmap.spec
    (r,), (c,) = spec.cell_of(np.asarray(xy, dtype=float)[:2])
    if not spec.inside(np.array([r]), np.array([c]))[0]:
        return None
    open_ = ~costmap.blocked if among is None else ~costmap.blocked & among
    if open_[r, c]:
        return np.asarray(xy, dtype=float)[:2].copy()
    k = int(np.ceil(within_m / spec.resolution_m))
    r0, r1 = max(r - k, 0), min(r + k + 1, spec.shape[0])
    c0, c1 = max(c - k, 0), min(c + k + 1, spec.shape[1])
    rr, cc = np.nonzero(open_[r0:r1, c0:c1])
    if rr.size == 0:
        return None
    d2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
    best = np.lexsort((cc, rr, d2))[0]
    if d2[best] * spec.resolution_m**2 > within_m**2:
        return None
    return spec.centre_of(np.array([rr[best] + r0]), np.array([cc[best] + c0]))[0]


def reachable_mask(costmap: Costmap, start_xy: np.ndarray) -> np.ndarray:
    """Cells the robot's centre can reach from ``start_xy`` through unblocked cells. Empty if
    the start is blocked or outside. 4-connectivity is exactly what :func:`plan` can reach: it
    takes a diagonal step only when both orthogonal cells beside it are open."""

    spec = costmap.spec
    (sr,), (sc,) = spec.cell_of(np.asarray(start_xy, dtype=float)[:2])
    out = np.zeros(spec.shape, dtype=bool)
    if not spec.inside(np.array([sr]), np.array([sc]))[0] or costmap.blocked[sr, sc]:
        return out
    labels = costmap.labels()
    return labels == labels[sr, sc]


PATH_START_M = 0.6  # path_length_map starts from the open cell nearest the start within this
PATH_WITHIN_M = 0.3  # ... and reads a cell's length at the open cell within this nearest by path


def path_length_map(
    costmap: Costmap, start_xy: np.ndarray, within_m: float = PATH_WITHIN_M
) -> np.ndarray:
    """The length [m] (PP's costs: the step times the cell's factor) of the cheapest path
    from ``start_xy`` to every cell, read at the open cell within ``within_m`` of it nearest
    by path (a target inside the inflation is reached there; a square window): one scipy
    Dijkstra from the open cell nearest the start (within ``PATH_START_M``), inf where there is
    none. The length read can fall short of the straight line from the start by the slack of
    both (:data:`PATH_WITHIN_M` × √2 + ``PATH_START_M``, and a cell)."""
    from scipy import ndimage
    from scipy.sparse.csgraph import dijkstra

    spec = costmap.spec
    start = nearest_open(costmap, np.asarray(start_xy, dtype=float)[:2], PATH_START_M)
    if start is None:
        return np.full(spec.shape, math.inf)
    (sr,), (sc,) = spec.cell_of(start)
    cost = dijkstra(costmap.graph(), indices=int(sr) * spec.shape[1] + int(sc))
    k = int(math.ceil(within_m / spec.resolution_m))
    return ndimage.minimum_filter(cost.reshape(spec.shape), size=2 * k + 1, mode="nearest")
