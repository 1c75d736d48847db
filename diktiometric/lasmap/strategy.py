"""LASMAP's exploration strategy (paper, section 2.C): close every chain into polygons.

"The exploration strategy has simply to complete every chain in order to build polygons.
This means to search a set of obstacle-free positions useful to see the remaining edges; the
search starts in the neighborhood of every ending-corner."

:class:`ChainMap` gathers the views of the map in one frame (the grid frame: the world frame
in simulation) and keeps, incrementally, the *open* ending corners: an ending corner (the
end of a chain, its second edge unseen) is closed when another view sees its boundary go on
past it (an edge along the same line reaching ``continue_m`` beyond it) or sees a real
corner there; the same physical ending seen from many views is kept once. An ending the
robot went to look at ``max_attempts`` times and that is still open (a thin wall's end, a
boundary out of every reachable view) is given up.

:func:`viewpoints` searches, on rings round an ending corner, positions that are free for the
robot in LASMAP's own knowledge (:class:`FreeSpace`: what the laser rays crossed) and from
which the ending is in sight, best first: beyond the end on the side the boundary was seen
from, near the robot. :func:`closed_polygons` counts the closed polygons of the map: the
connected groups of corners (clustered across views) whose edges close a cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from diktiometric.lasmap.views import LocalView
from diktiometric.sonmap.gridspec import GridSpec
from diktiometric.sonmap.nearest import distance_bounds
from sensors.errors import ConfigError
from sensors.geometry import transform_points


@dataclass(frozen=True)
class LasmapStrategyConfig:
    """Lengths in metres. ``view_distances_m`` are the rings searched round an ending;
    ``n_bearings`` positions per ring; ``clearance_m`` the free distance a position needs
    (the robot's radius and a margin); ``continue_m``/``on_line_m``/``near_corner_m`` decide
    when another view closes an ending; ``same_ending_m`` merges the same ending seen from
    several views; ``max_attempts`` visits before an ending is given up."""

    view_distances_m: tuple[float, ...] = (1.0, 1.6, 2.4)
    n_bearings: int = 16
    clearance_m: float = 0.4
    continue_m: float = 0.3
    on_line_m: float = 0.1
    parallel_cos: float = 0.95
    near_corner_m: float = 0.15
    same_ending_m: float = 0.3
    max_attempts: int = 2
    min_edge_m: float = 0.3
    polygon_join_m: float = 0.2

    def __post_init__(self) -> None:
        if not self.view_distances_m or min(self.view_distances_m) <= 0 or self.n_bearings < 4:
            raise ConfigError("lasmap strategy: positive view_distances_m, n_bearings >= 4")
        if self.max_attempts < 1:
            raise ConfigError("lasmap strategy: max_attempts must be >= 1")


@dataclass(frozen=True)
class EndingCorner:
    """An ending corner in the map frame: ``xy``; ``direction`` (unit) the way its boundary
    goes on unseen; ``normal`` (unit) towards the side it was seen from; ``reason`` (an
    ``EndingReason`` value); ``view`` the index of the view that saw it."""

    xy: np.ndarray
    direction: np.ndarray
    normal: np.ndarray
    reason: str
    view: int
    corner_id: int

    @property
    def key(self) -> str:
        return f"ending {self.view}:{self.corner_id}"


class FreeSpace(Protocol):
    """LASMAP's knowledge of where the robot may stand (the laser's free space) on the cells
    of ``spec``."""

    spec: GridSpec

    def occupied(self) -> np.ndarray:
        """The known obstacles (a boolean mask of the cells)."""

    def known_free(self) -> np.ndarray:
        """The cells known free (a boolean mask)."""

    def clearance_m(self, points_xy: np.ndarray) -> np.ndarray:
        """Distance (N,) from each point to the nearest known obstacle (from its cell's
        centre to the obstacle cell's edge: ``distance_transform_edt`` less half a cell); 0
        where not known free (or outside)."""

    def obstacle_clearance_m(self, points_xy: np.ndarray) -> np.ndarray:
        """Distance (N,) from each point to the nearest known obstacle, known free or not
        (infinite outside)."""

    def in_sight(self, from_xy: np.ndarray, to_xy: np.ndarray, stop_short_m: float) -> np.ndarray:
        """(N,) True where nothing known blocks the straight line from each ``from_xy`` (N, 2)
        to ``to_xy`` (2,), ignoring its last ``stop_short_m``."""


@dataclass
class ChainMap:
    """The views of the map in one frame, their edges and corners, and the open endings."""

    config: LasmapStrategyConfig = field(default_factory=LasmapStrategyConfig)
    edges: list[np.ndarray] = field(default_factory=list)  # per view (M, 2, 2)
    corners: list[np.ndarray] = field(default_factory=list)  # per view real corners (K, 2)
    open: list[EndingCorner] = field(default_factory=list)
    attempts: list[tuple[np.ndarray, np.ndarray, int]] = field(default_factory=list)
    n_corners_seen: int = 0
    _stack_cache: dict = field(default_factory=dict, repr=False)
    _pending: tuple | None = field(default=None, repr=False)  # (views, attempts, pending)

    @property
    def n_views(self) -> int:
        return len(self.edges)

    def add_view(self, view: LocalView, T_map_view: np.ndarray) -> None:
        """Add a view placed at ``T_map_view`` (the map frame from the view frame)."""
        cfg = self.config
        k = self.n_views
        T = np.asarray(T_map_view, dtype=float)
        xy = {c.id: transform_points(T, c.xy[None, :])[0] for c in view.corners}
        segs, endings = [], []
        for chain in view.chains:
            ids = chain.corner_ids
            n = len(ids)
            pairs = [(ids[i], ids[i + 1]) for i in range(n - 1)]
            if chain.closed and n > 2:
                pairs.append((ids[-1], ids[0]))
            for a, b in pairs:
                segs.append(np.stack([xy[a], xy[b]]))
            if chain.closed or n < 2:
                continue
            for end, nb in ((ids[0], ids[1]), (ids[-1], ids[-2])):
                c = view.corner(end)
                if c.is_real:
                    continue
                d = xy[end] - xy[nb]
                length = float(np.hypot(*d))
                if length < cfg.min_edge_m:
                    continue  # too short an edge to say which way the boundary goes
                d = d / length
                normal = np.array([-d[1], d[0]])
                if float((T[:2] - xy[end]) @ normal) < 0:
                    normal = -normal
                reason = c.ending_reason.value if c.ending_reason is not None else "unknown"
                endings.append(EndingCorner(xy[end], d, normal, reason, k, end))
        real = [xy[c.id] for c in view.corners if c.is_real]
        self.n_corners_seen += len(real)
        view_edges = np.array(segs).reshape(-1, 2, 2)
        view_corners = np.array(real).reshape(-1, 2)
        # The new view may close endings already open; its own endings may be closed already.
        if self.open:
            closed = self._closes_all(self.open, view_edges, view_corners)
            self.open = [e for e, c in zip(self.open, closed, strict=True) if not c]
        self.edges.append(view_edges)
        self.corners.append(view_corners)
        for e in endings:
            if self._closed_by_others(e) or self._duplicate(e):
                continue
            self.open.append(e)

    def _closes(
        self,
        e: EndingCorner,
        edges: np.ndarray,
        corners: np.ndarray,
        edge_owner: np.ndarray | None = None,
        corner_owner: np.ndarray | None = None,
    ) -> bool:
        """Whether the edges (M, 2, 2) or real corners (K, 2) close ``e``; with owners, those
        of ``e``'s own view are left out (a view cannot close its own ending)."""
        cfg = self.config
        if len(corners):
            near = np.hypot(*(corners - e.xy).T) <= cfg.near_corner_m
            if corner_owner is not None:
                near &= corner_owner != e.view
            if near.any():
                return True
        if not len(edges):
            return False
        a, b = edges[:, 0], edges[:, 1]
        u = b - a
        length = np.hypot(u[:, 0], u[:, 1])
        ok = length > 1e-9
        u = u / np.where(ok, length, 1.0)[:, None]
        hit = ok & (np.abs(u @ e.direction) >= cfg.parallel_cos)
        if edge_owner is not None:
            hit &= edge_owner != e.view
        beyond = e.xy + cfg.continue_m * e.direction
        for p in (e.xy, beyond):
            w = p - a
            s = np.einsum("ij,ij->i", w, u)
            off = np.abs(w[:, 0] * u[:, 1] - w[:, 1] * u[:, 0])
            hit &= (s >= 0) & (s <= length) & (off <= cfg.on_line_m)
        return bool(np.any(hit))

    def _closes_all(
        self, endings: list[EndingCorner], edges: np.ndarray, corners: np.ndarray
    ) -> np.ndarray:
        """:meth:`_closes` for many endings at once (the edges and corners of one view)."""
        cfg = self.config
        xy = np.array([e.xy for e in endings])
        d = np.array([e.direction for e in endings])
        out = np.zeros(len(endings), dtype=bool)
        if len(corners):
            dist = np.hypot(*(xy[:, None, :] - corners[None, :, :]).transpose(2, 0, 1))
            out |= (dist <= cfg.near_corner_m).any(axis=1)
        if len(edges):
            a, b = edges[:, 0], edges[:, 1]
            u = b - a
            length = np.hypot(u[:, 0], u[:, 1])
            ok = length > 1e-9
            u = u / np.where(ok, length, 1.0)[:, None]
            hit = ok[None, :] & (np.abs(d @ u.T) >= cfg.parallel_cos)
            for p in (xy, xy + cfg.continue_m * d):
                w = p[:, None, :] - a[None, :, :]
                sp = np.einsum("nmj,mj->nm", w, u)
                off = np.abs(w[..., 0] * u[None, :, 1] - w[..., 1] * u[None, :, 0])
                hit &= (sp >= 0) & (sp <= length[None, :]) & (off <= cfg.on_line_m)
            out |= hit.any(axis=1)
        return out

    def _closed_by_others(self, e: EndingCorner) -> bool:
        edges, edge_owner = self._stacked(self.edges)
        corners, corner_owner = self._stacked(self.corners)
        return self._closes(e, edges, corners, edge_owner, corner_owner)

    def _stacked(self, per_view: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """All views' rows in one array and the view of each row (cached per view count)."""
        key = (id(per_view), len(per_view))
        got = self._stack_cache.get(key)
        if got is None:
            shape = (0, 2, 2) if per_view is self.edges else (0, 2)
            rows = np.concatenate(per_view) if per_view else np.zeros(shape)
            owner = np.repeat(np.arange(len(per_view)), [len(v) for v in per_view])
            got = (rows, owner)
            self._stack_cache = {k: v for k, v in self._stack_cache.items() if k[0] != key[0]}
            self._stack_cache[key] = got
        return got

    def _duplicate(self, e: EndingCorner) -> bool:
        cfg = self.config
        return any(
            float(np.hypot(*(o.xy - e.xy))) <= cfg.same_ending_m
            and float(o.direction @ e.direction) > 0.7
            for o in self.open
        )

    # --- bookkeeping of visits -----------------------------------------------------------------
    def record_attempt(self, e: EndingCorner) -> None:
        """The robot went to look at ``e`` (and it may still be open)."""
        for k, (xy, d, n) in enumerate(self.attempts):
            if (
                float(np.hypot(*(xy - e.xy))) <= self.config.same_ending_m
                and float(d @ e.direction) > 0.7
            ):
                self.attempts[k] = (xy, d, n + 1)
                return
        self.attempts.append((e.xy.copy(), e.direction.copy(), 1))

    def attempts_of(self, e: EndingCorner) -> int:
        for xy, d, n in self.attempts:
            if (
                float(np.hypot(*(xy - e.xy))) <= self.config.same_ending_m
                and float(d @ e.direction) > 0.7
            ):
                return n
        return 0

    def pending(self) -> list[EndingCorner]:
        """Open endings not yet given up (kept until a view or a visit changes them: every
        review of a round reads them)."""
        key = (self.n_views, sum(n for _, _, n in self.attempts))
        if self._pending is None or self._pending[0] != key:
            got = [e for e in self.open if self.attempts_of(e) < self.config.max_attempts]
            self._pending = (key, got)
        return list(self._pending[1])

    def find(self, key: str) -> EndingCorner | None:
        for e in self.open:
            if e.key == key:
                return e
        return None

    def all_edges(self) -> np.ndarray:
        return np.concatenate(self.edges) if self.edges else np.zeros((0, 2, 2))


NEAR_SCALE_M = 8.0  # a target this far from the robot is worth half one beside it


def nearness(distance_m):
    """LASMAP's preference for targets near the robot, in (0, 1]: ``1 / (1 + d / 8 m)``."""
    return 1.0 / (1.0 + distance_m / NEAR_SCALE_M)


def clearance_at_least(
    free: FreeSpace, points_xy: np.ndarray, min_m: float, known_free: bool = True
) -> np.ndarray:
    """``free.clearance_m(points_xy) >= min_m`` (``known_free`` False: the distance to the
    nearest known obstacle whether the cell is known free or not, infinite outside), bool
    (N,), without the whole grid's distance transform: from the obstacles within a few cells
    of the points (:func:`~diktiometric.sonmap.nearest.distance_bounds`); from the clearance
    itself where the bounds do not decide."""
    spec = free.spec
    res = spec.resolution_m
    rows, cols = spec.cell_of(points_xy)
    inside = spec.inside(rows, cols)
    lo = np.full(len(rows), 0.0 if known_free else np.inf)
    hi = lo.copy()
    occupied = free.occupied()
    if inside.any():
        r, c = rows[inside], cols[inside]
        if occupied.any():
            cap = max(int(math.ceil(min_m / res)) + 2, 0)
            d_lo, d_hi = distance_bounds(occupied, r, c, cap, res)
            d_lo, d_hi = d_lo - res / 2, d_hi - res / 2
        else:
            d_lo = d_hi = np.full(len(r), np.inf)
        if known_free:
            kf = free.known_free()[r, c]
            d_lo, d_hi = np.where(kf, d_lo, 0.0), np.where(kf, d_hi, 0.0)
        lo[inside], hi[inside] = d_lo, d_hi
    at_least = lo >= min_m
    if np.array_equal(at_least, hi >= min_m):
        return at_least
    if known_free:
        return free.clearance_m(points_xy) >= min_m
    return free.obstacle_clearance_m(points_xy) >= min_m


def viewpoints(
    ending: EndingCorner,
    free: FreeSpace,
    robot_xy: np.ndarray,
    config: LasmapStrategyConfig = LasmapStrategyConfig(),
    travel_m: Callable[[np.ndarray], np.ndarray] | None = None,
) -> list[tuple[np.ndarray, float]]:
    """Obstacle-free positions from which ``ending`` is in sight, with a score in [0, 1],
    best first: the rings of ``view_distances_m`` round it, ``n_bearings`` positions each.

    The score prefers positions beyond the end (along ``direction``: where the rest of the
    boundary can be seen) on the side the boundary was seen from (``normal``), and near the
    robot: by the straight line, or by ``travel_m`` (positions (N, 2) -> the robot's travel
    to them [m], (N,); inf: no way known) when given."""
    phi = 2.0 * math.pi * np.arange(config.n_bearings) / config.n_bearings
    ring = np.column_stack([np.cos(phi), np.sin(phi)])
    cands = np.concatenate([ending.xy + r * ring for r in config.view_distances_m])
    dirs = np.tile(ring, (len(config.view_distances_m), 1))
    ok = clearance_at_least(free, cands, config.clearance_m)
    if not ok.any():
        return []
    cands, dirs = cands[ok], dirs[ok]
    seen = free.in_sight(cands, ending.xy, stop_short_m=0.15)
    if not seen.any():
        return []
    cands, dirs = cands[seen], dirs[seen]
    look = dirs @ ending.direction + 0.5 * (dirs @ ending.normal)  # in [-1.5, 1.5]
    if travel_m is None:
        near = nearness(np.hypot(*(cands - np.asarray(robot_xy)[:2]).T))
    else:
        near = nearness(travel_m(cands))
    score = np.clip(0.5 + look / 3.0, 0.0, 1.0) * near
    order = np.lexsort((np.arange(len(score)), -score))
    return [(cands[i], float(score[i])) for i in order]


def closed_polygons(chains: ChainMap) -> int:
    """Closed polygons of the map: corners of all views clustered within ``polygon_join_m``
    (union–find on a grid of that size), joined by the views' edges; every connected group
    whose edges close a cycle (edges >= corners, counting each joined pair once) is one."""
    join = chains.config.polygon_join_m
    ends = chains.all_edges()
    if not len(ends):
        return 0
    pts = ends.reshape(-1, 2)
    parent = list(range(len(pts)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def union(i: int, j: int) -> None:
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)

    from scipy.spatial import cKDTree

    for i, j in cKDTree(pts).query_pairs(join):
        union(i, j)
    roots = [find(i) for i in range(len(pts))]
    links = set()
    for m in range(len(ends)):
        a, b = roots[2 * m], roots[2 * m + 1]
        if a != b:
            links.add((min(a, b), max(a, b)))
    # Components over the distinct links, and their cycle rank E - V + 1.
    nodes = sorted({n for link in links for n in link})
    comp = {n: n for n in nodes}

    def cfind(n: int) -> int:
        while comp[n] != n:
            comp[n] = comp[comp[n]]
            n = comp[n]
        return n

    for a, b in sorted(links):
        ra, rb = cfind(a), cfind(b)
        if ra != rb:
            comp[max(ra, rb)] = min(ra, rb)
    n_nodes: dict[int, int] = {}
    n_links: dict[int, int] = {}
    for n in nodes:
        n_nodes[cfind(n)] = n_nodes.get(cfind(n), 0) + 1
    for a, _ in links:
        n_links[cfind(a)] = n_links.get(cfind(a), 0) + 1
    return sum(1 for r in n_nodes if n_links.get(r, 0) >= n_nodes[r])


__all__ = [
    "ChainMap",
    "EndingCorner",
    "FreeSpace",
    "LasmapStrategyConfig",
    "clearance_at_least",
    "closed_polygons",
    "viewpoints",
]
