"""Merge step A (paper, section 2.2.A): the topological description of the new extended view.

From the matcher's correspondences, decide which corners of the old extended view ``E`` (place
frame) and of the local view ``L`` (view frame) appear in the new extended view ``N``, give each
its correct identifier, connect adjacent corners through their identifiers, join chains that the
local view connects, detect closed polygons, and replace an ending corner of ``E`` when the local
view sees the real corner it stood for (and the reverse: drop an ending corner of ``L`` where
``E`` already knows the real corner). Two ending corners on the same edge keep the farther one:
an ending corner is the last point seen of an edge, so the edge reaches at least that far.

Identifiers: a corner of ``N`` that corresponds to a corner of ``E`` keeps ``E``'s id (so a place's
corner ids are stable from merge to merge); a corner seen only by ``L`` gets a fresh id above
every id of ``E``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.views import Chain, Corner, CornerKind, EndingReason, LocalView
from sensors.errors import ConfigError
from sensors.geometry import transform_points

log = logging.getLogger(__name__)

# Two edges leaving the same corner are "the same edge" if their directions agree this well.
_SAME_EDGE_COS = 0.9
# A depth-jump ending this precise (largest σ, m) is a point of the world: the silhouette of a
# convex corner or a wall's free end, where the edge really stops (the matcher's
# ``stable_ending_sigma_m`` makes the same call).
POINT_ENDING_SIGMA_M = 0.03


def is_point(c: Corner) -> bool:
    """A real corner, or an ending corner that marks a fixed point of the world."""
    if c.is_real:
        return True
    if c.ending_reason is not EndingReason.DEPTH_JUMP:
        return False
    return float(np.sqrt(np.max(np.linalg.eigvalsh(c.cov)))) <= POINT_ENDING_SIGMA_M


@dataclass(frozen=True)
class MergedCorner:
    """A corner of the new extended view and where its measurements come from.

    ``place_id`` is its corner in the old extended view (None if unseen there or if that was
    an ending corner now replaced), ``view_id`` its corner in the local view (None if unseen).
    """

    id: int
    place_id: int | None
    view_id: int | None
    kind: CornerKind
    replaced_ending_id: int | None = None  # the E ending corner whose id it took


@dataclass(frozen=True)
class MergeTopology:
    corners: tuple[MergedCorner, ...]
    chains: tuple[Chain, ...]
    place_to_new: dict[int, int] = field(default_factory=dict)
    view_to_new: dict[int, int] = field(default_factory=dict)
    replaced_endings: tuple[int, ...] = ()  # ids of E's ending corners now real corners
    dropped_view_ids: tuple[int, ...] = ()  # L's corners that are not in N

    def view_measured(self) -> dict[int, int]:
        """Local-view id -> new id, for the corners whose measurement enters the new view (an
        absorbed ending of the local view is not the corner it merged into)."""
        dropped = set(self.dropped_view_ids)
        return {v: n for v, n in self.view_to_new.items() if v not in dropped}

    def place_measured(self) -> dict[int, int]:
        """Old-extended-view id -> new id, without the endings replaced by real corners."""
        replaced = set(self.replaced_endings)
        return {p: n for p, n in self.place_to_new.items() if p not in replaced}

    def index_of(self) -> dict[int, int]:
        """New corner id -> its row index in ``corners`` (the order of the estimate θ)."""
        return {c.id: k for k, c in enumerate(self.corners)}


def _adjacency(view: LocalView) -> dict[int, set[int]]:
    adj: dict[int, set[int]] = {c.id: set() for c in view.corners}
    for chain in view.chains:
        for a, b in chain.edge_pairs():
            if a in adj and b in adj:
                adj[a].add(b)
                adj[b].add(a)
    return adj


def _check_pairs(
    place: LocalView, view: LocalView, pairs: Iterable[tuple[int, int]]
) -> list[tuple[int, int]]:
    place_ids = {c.id for c in place.corners}
    view_ids = {c.id for c in view.corners}
    out, seen_p, seen_v = [], set(), set()
    for k, (p, v) in enumerate(pairs):
        if p not in place_ids:
            raise ConfigError(f"correspondence {k}: place corner id {p} is not in the place")
        if v not in view_ids:
            raise ConfigError(f"correspondence {k}: view corner id {v} is not in the view")
        if p in seen_p or v in seen_v:
            raise ConfigError(f"correspondence {k}: corner ({p}, {v}) is paired twice")
        seen_p.add(p)
        seen_v.add(v)
        out.append((int(p), int(v)))
    return out


def build_topology(
    place: LocalView,
    view: LocalView,
    pairs: Iterable[tuple[int, int]],
    T_place_view: np.ndarray,
) -> MergeTopology:
    """The corners and chains of the new extended view (paper, section 2.2.A).

    ``place`` is the old extended view (place frame), ``view`` the local view (view frame),
    ``pairs`` the matcher's ``(place_corner_id, view_corner_id)`` correspondences and
    ``T_place_view`` (``[x, y, theta]``, m and rad) the displacement D, used only to compare
    edge directions and ending-corner extents in one frame.
    """
    pairs = _check_pairs(place, view, pairs)
    T = np.asarray(T_place_view, dtype=float)
    adj_p, adj_v = _adjacency(place), _adjacency(view)
    xy_p = {c.id: c.xy for c in place.corners}
    view_xy_place = transform_points(T, view.corners_xy) if view.corners else np.zeros((0, 2))
    xy_v = {c.id: view_xy_place[k] for k, c in enumerate(view.corners)}
    replace_p: dict[int, int] = {}  # E ending id -> L corner id that takes its place
    drop_v: set[int] = set()  # L corners absorbed by an E corner
    absorb_v: dict[int, int] = {}  # L corner id -> E corner id it merges into (ending cases)

    # A paired ending that is only the last point seen of an edge (occluded, no echo, field of
    # view, or imprecise) is not a point of the world: it never measures the corner it is
    # paired with. A point replaces such an ending; of two of them the one further along the
    # edge stays (the edge reaches at least there). Points measure each other.
    point_pairs = []
    for p, v in pairs:
        end_p = not is_point(place.corner(p))
        end_v = not is_point(view.corner(v))
        if not end_p and not end_v:
            point_pairs.append((p, v))
        elif end_p and not end_v:
            replace_p[p] = v
        elif end_v and not end_p:
            drop_v.add(v)
            absorb_v[v] = p
        else:
            nbr = min(adj_p[p], default=None)
            base = xy_p[nbr] if nbr is not None else xy_p[p]
            if np.linalg.norm(xy_v[v] - base) > np.linalg.norm(xy_p[p] - base):
                replace_p[p] = v
            else:
                drop_v.add(v)
                absorb_v[v] = p
    pairs = point_pairs
    p_of_v = {v: p for p, v in pairs}
    v_of_p = {p: v for p, v in pairs}

    # Endings next to a paired corner: find the corner across the other view on the same edge.
    for p, v in pairs:
        for xp in adj_p[p]:
            if xp in v_of_p or xp in replace_p:
                continue
            dir_p = xy_p[xp] - xy_p[p]
            for xv in adj_v[v]:
                if xv in p_of_v or xv in absorb_v or xv in replace_p.values():
                    continue
                dir_v = xy_v[xv] - xy_v[v]
                n = np.linalg.norm(dir_p) * np.linalg.norm(dir_v)
                if n <= 0 or float(dir_p @ dir_v) / n < _SAME_EDGE_COS:
                    continue
                end_p = place.corner(xp).kind is CornerKind.ENDING
                end_v = view.corner(xv).kind is CornerKind.ENDING
                if end_p and not end_v:
                    replace_p[xp] = xv  # the real corner is seen at last
                elif end_v and not end_p:
                    drop_v.add(xv)  # E already has the real corner
                    absorb_v[xv] = xp
                elif end_p and end_v:
                    if np.linalg.norm(dir_v) > np.linalg.norm(dir_p):
                        replace_p[xp] = xv  # L saw further along the edge
                    else:
                        drop_v.add(xv)
                        absorb_v[xv] = xp
                # two real, unpaired corners on the same edge: the matcher did not pair them,
                # so they stay two corners (never guess a correspondence here)
                break

    next_id = max((c.id for c in place.corners), default=-1) + 1
    corners: list[MergedCorner] = []
    place_to_new: dict[int, int] = {}
    view_to_new: dict[int, int] = {}
    for c in place.corners:
        if c.id in replace_p:
            vid = replace_p[c.id]
            corners.append(MergedCorner(c.id, None, vid, view.corner(vid).kind, c.id))
            view_to_new[vid] = c.id
        elif c.id in v_of_p:
            vid = v_of_p[c.id]
            kind = c.kind
            if kind is CornerKind.ENDING and view.corner(vid).is_real:
                kind = view.corner(vid).kind
            corners.append(MergedCorner(c.id, c.id, vid, kind))
            view_to_new[vid] = c.id
        else:
            corners.append(MergedCorner(c.id, c.id, None, c.kind))
        place_to_new[c.id] = c.id
    for c in view.corners:
        if c.id in view_to_new:
            continue
        if c.id in drop_v:
            view_to_new[c.id] = place_to_new[absorb_v[c.id]]
            continue
        corners.append(MergedCorner(next_id, None, c.id, c.kind))
        view_to_new[c.id] = next_id
        next_id += 1

    # Adjacency through identifiers: the union of both views' edges.
    edges: set[tuple[int, int]] = set()
    for adj, to_new in ((adj_p, place_to_new), (adj_v, view_to_new)):
        for a, nbrs in adj.items():
            for b in nbrs:
                na, nb = to_new[a], to_new[b]
                if na != nb:
                    edges.add((min(na, nb), max(na, nb)))
    chains = _chains_from_edges([c.id for c in corners], edges, place)
    return MergeTopology(
        corners=tuple(corners),
        chains=chains,
        place_to_new=place_to_new,
        view_to_new=view_to_new,
        replaced_endings=tuple(sorted(replace_p)),
        dropped_view_ids=tuple(sorted(drop_v)),
    )


def _chains_from_edges(
    ids: list[int], edges: set[tuple[int, int]], place: LocalView
) -> tuple[Chain, ...]:
    """Split an undirected graph of degree ≤ 2 into open chains and closed polygons.

    A corner with more than two neighbours means the inputs disagree; it keeps its first two
    edges (in id order) and a warning is logged. Chains follow the old extended view's order
    where they contain two of its consecutive corners.
    """
    adj: dict[int, list[int]] = {i: [] for i in ids}
    for a, b in sorted(edges):
        if len(adj[a]) >= 2 or len(adj[b]) >= 2:
            log.warning("corner %d or %d has more than two neighbours; edge dropped", a, b)
            continue
        adj[a].append(b)
        adj[b].append(a)
    order_p: dict[tuple[int, int], int] = {}
    for chain in place.chains:
        cid = chain.corner_ids
        for a, b in zip(cid[:-1], cid[1:], strict=True):
            order_p[(a, b)] = 1
            order_p[(b, a)] = -1
    seen: set[int] = set()
    chains: list[Chain] = []
    # open chains start at a corner of degree 1; what is left after them are cycles
    starts = [i for i in ids if len(adj[i]) == 1] + [i for i in ids if len(adj[i]) == 2]
    for s in starts:
        if s in seen:
            continue
        path = [s]
        seen.add(s)
        prev, cur = None, s
        closed = False
        while True:
            nxt = [n for n in adj[cur] if n != prev]
            if not nxt:
                break
            n = nxt[0]
            if n == s:
                closed = True
                break
            if n in seen:
                break
            path.append(n)
            seen.add(n)
            prev, cur = cur, n
        if len(path) < 2:
            continue
        votes = sum(order_p.get((a, b), 0) for a, b in zip(path[:-1], path[1:], strict=True))
        if votes < 0:
            path = path[::-1] if not closed else [path[0], *path[:0:-1]]
        chains.append(Chain(corner_ids=tuple(path), closed=closed and len(path) > 2))
    return tuple(chains)
