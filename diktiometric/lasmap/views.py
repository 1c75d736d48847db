"""The local view (paper, section 2): the visual scene of one robot position, made of corners.

A corner joins two edges of an object's boundary. A *chain* is an ordered run of corners along
one boundary; its two ends are *ending corners* when the boundary goes on unseen (the second
edge is not observed), each with the reason the chain ends. Edge ``k`` of a chain joins its
corners ``k`` and ``k + 1`` (and, in a closed chain, the last corner to the first).

Everything here is in the frame of the view (the robot frame at the time of the scan), in
metres and radians. These types are the contract between Model (features), Match and Merge.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, TypeVar

import numpy as np

from sensors.errors import ConfigError, DataError


class CornerKind(StrEnum):
    CONVEX = "convex"  # the object's interior angle is under 180°: it points at the sensor
    CONCAVE = "concave"  # the interior angle is over 180°: a room's corner seen from inside
    ENDING = "ending"  # the end of a chain: the second edge is unseen


class EndingReason(StrEnum):
    OCCLUDED = "occluded"  # a nearer surface hides the rest of the boundary
    NO_ECHO = "no_echo"  # the next beams had no return (out of range, absorbing, grazing)
    FIELD_OF_VIEW = "field_of_view"  # the scan ends there (a 180° scanner)
    DEPTH_JUMP = "depth_jump"  # the boundary continues further away (it is the nearer surface)


@dataclass(frozen=True, eq=False)
class Line:
    """An edge's supporting line in Hessian form: points p with ``p · n(alpha) = rho``.

    ``cov`` is the 2×2 covariance of ``(alpha_rad, rho_m)``.
    """

    alpha_rad: float
    rho_m: float
    cov: np.ndarray
    n_points: int = 0


@dataclass(frozen=True, eq=False)
class Corner:
    """A corner of a view: position and covariance in the view's frame.

    ``width_rad`` is the angular width (the angle between its two edges measured on the side
    of free space, i.e. the side the sensor sees); ``nan`` for an ending corner. For an ending
    corner ``xy`` is the last point seen of its edge and ``ending_reason`` says why it ends.
    """

    id: int
    xy: np.ndarray
    cov: np.ndarray
    kind: CornerKind
    width_rad: float = float("nan")
    width_var: float = float("nan")
    ending_reason: EndingReason | None = None

    @property
    def is_real(self) -> bool:
        """A corner where two observed edges meet (not an ending corner)."""
        return self.kind is not CornerKind.ENDING


@dataclass(frozen=True, eq=False)
class Chain:
    """Corner ids in order along a boundary, and the fitted edge between each consecutive pair."""

    corner_ids: tuple[int, ...]
    edges: tuple[Line, ...] = ()
    closed: bool = False

    def edge_pairs(self) -> list[tuple[int, int]]:
        """The corner ids at the ends of each edge, in order (a closed chain's last edge joins
        its last corner to its first)."""
        ids = self.corner_ids
        pairs = list(zip(ids[:-1], ids[1:], strict=True))
        if self.closed and len(ids) > 2:
            pairs.append((ids[-1], ids[0]))
        return pairs


@dataclass(frozen=True, eq=False)
class InternalRelation:
    """A relation between corners of one view, affected only by the sensor's uncertainty.

    ``kind`` is ``"distance"`` (between corners ``ids[0]`` and ``ids[1]``, metres) or
    ``"width"`` (the angular width of corner ``ids[0]``, radians); ``var`` is its variance.
    """

    kind: str
    ids: tuple[int, ...]
    value: float
    var: float


_T = TypeVar("_T")


class DerivedCache:
    """Values derived from a frozen view's contents, kept by the name and the parameters of
    the computation that made them (the matcher's corner table per set of gates, its k-d tree,
    the echo normals), so a place matched again and again computes each once.

    A key says everything the value depends on besides the view: never an object's ``id()``.
    The cache is no part of the view: it is not compared, not shown, and not saved — a pickled
    view comes back with an empty one and recomputes what it needs.
    """

    __slots__ = ("_values",)

    def __init__(self) -> None:
        self._values: dict[Hashable, Any] = {}

    def get(self, key: Hashable, compute: Callable[[], _T]) -> _T:
        """The value under ``key``, computed by ``compute()`` the first time."""
        try:
            return self._values[key]
        except KeyError:
            value = self._values[key] = compute()
            return value

    def __getitem__(self, key: Hashable) -> Any:
        return self._values[key]

    def put(self, key: Hashable, value: _T) -> _T:
        """Keep ``value`` under ``key``; returns it."""
        self._values[key] = value
        return value

    def __contains__(self, key: Hashable) -> bool:
        return key in self._values

    def __len__(self) -> int:
        return len(self._values)

    def __reduce__(self) -> tuple:
        return (DerivedCache, ())  # pickled and copied empty: derived data is recomputed


@dataclass(frozen=True, eq=False)
class LocalView:
    """The corners, chains and internal relations seen from one robot position.

    ``derived`` is the explicit cache of what matching computes from the view
    (:class:`DerivedCache`); the corners by id are indexed once, when the view is made.
    """

    corners: tuple[Corner, ...]
    chains: tuple[Chain, ...] = ()
    relations: tuple[InternalRelation, ...] = ()
    index: int = -1
    stamp_s: float = float("nan")
    points_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    derived: DerivedCache = field(
        default_factory=DerivedCache, init=False, repr=False, compare=False
    )
    _by_id: dict[int, Corner] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_id", {c.id: c for c in self.corners})

    def __len__(self) -> int:
        return len(self.corners)

    def corner(self, corner_id: int) -> Corner:
        return self._by_id[corner_id]

    @property
    def corners_xy(self) -> np.ndarray:
        """(N, 2) corner positions in the view's frame."""
        if not self.corners:
            return np.zeros((0, 2))
        return np.vstack([c.xy for c in self.corners])

    @property
    def corner_covs(self) -> np.ndarray:
        """(N, 2, 2) corner position covariances."""
        if not self.corners:
            return np.zeros((0, 2, 2))
        return np.stack([c.cov for c in self.corners])

    def real_corners(self) -> tuple[Corner, ...]:
        return tuple(c for c in self.corners if c.is_real)

    def neighbours(self, corner_id: int) -> tuple[int | None, int | None]:
        """The ids before and after a corner along its chain (None past a chain's end)."""
        return self.derived.get("neighbours", self._neighbour_map).get(corner_id, (None, None))

    def _neighbour_map(self) -> dict[int, tuple[int | None, int | None]]:
        """Every chained corner's ``(before, after)``, from the first chain that holds it."""
        out: dict[int, tuple[int | None, int | None]] = {}
        for chain in self.chains:
            ids = chain.corner_ids
            n = len(ids)
            for k, cid in enumerate(ids):
                if cid in out:
                    continue
                before = ids[k - 1] if (k > 0 or chain.closed) else None
                after = ids[(k + 1) % n] if (k < n - 1 or chain.closed) else None
                out[cid] = (before, after)
        return out


# --- building views and their internal relations -----------------------------------------


def _line_jacobians(view_chains: tuple[Chain, ...]) -> dict[int, dict[tuple[int, int], np.ndarray]]:
    """For every real corner, the Jacobian (2×2) of its position wrt (alpha, rho) of each of
    its two edges' lines, keyed by (chain index, edge index). (Ending corners take no part in
    distances, so they need none.)"""

    def meet(la: Line, lb: Line) -> tuple[np.ndarray, np.ndarray]:
        c1, s1 = math.cos(la.alpha_rad), math.sin(la.alpha_rad)
        c2, s2 = math.cos(lb.alpha_rad), math.sin(lb.alpha_rad)
        det = c1 * s2 - s1 * c2
        u0, u1, v0, v1 = s2 / det, -c2 / det, -s1 / det, c1 / det  # columns of N^-1
        px, py = u0 * la.rho_m + v0 * lb.rho_m, u1 * la.rho_m + v1 * lb.rho_m
        k1, k2 = s1 * px - c1 * py, s2 * px - c2 * py
        return (
            np.array([[u0 * k1, u0], [u1 * k1, u1]]),
            np.array([[v0 * k2, v0], [v1 * k2, v1]]),
        )

    out: dict[int, dict[tuple[int, int], np.ndarray]] = {}
    for ci, chain in enumerate(view_chains):
        ids, edges = chain.corner_ids, chain.edges
        m = len(edges)
        if m == 0:
            continue
        for k, cid in enumerate(ids):
            before = k - 1 if (k > 0 or chain.closed) else None
            after = k if k < m else None
            if before is not None:
                before %= m
            if before is not None and after is not None:
                Ja, Jb = meet(edges[before], edges[after])
                out[cid] = {(ci, before): Ja, (ci, after): Jb}
    return out


_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (a < b) of k items; cached, as numpy's triu_indices is slow per call."""
    got = _PAIRS.get(k)
    if got is None:
        got = np.triu_indices(k, 1)
        if k <= 256:
            _PAIRS[k] = got
    return got


def internal_relations(
    corners: tuple[Corner, ...] | list[Corner], chains: tuple[Chain, ...], pairs: str = "all"
) -> tuple[InternalRelation, ...]:
    """The internal relations of a view (paper, section 2.2): the angular width of every real
    corner and the distance between pairs of real corners, each with its variance.

    The variances come from the corners' covariances and, for two corners that share an edge,
    the cross-covariance through that edge's line (consecutive corners are correlated), so they
    are affected only by the sensor's noise. ``pairs`` is ``"all"`` (every pair of real corners
    of the view), ``"chain"`` (pairs within one chain) or ``"none"`` (widths only).
    """
    if pairs not in ("all", "chain", "none"):
        raise ConfigError(f"internal relations: pairs must be all, chain or none, not {pairs!r}")
    rel: list[InternalRelation] = []
    real = [c for c in corners if c.is_real]
    for c in real:
        rel.append(InternalRelation("width", (c.id,), float(c.width_rad), float(c.width_var)))
    K = len(real)
    if pairs == "none" or K < 2:
        return tuple(rel)
    jac = _line_jacobians(chains)
    line_cov = {(ci, ei): e.cov for ci, ch in enumerate(chains) for ei, e in enumerate(ch.edges)}
    chain_of = {cid: ci for ci, ch in enumerate(chains) for cid in ch.corner_ids}
    ia, ib = _pairs(K)
    if pairs == "chain":
        chain_idx = np.array([chain_of.get(c.id, -1 - k) for k, c in enumerate(real)])
        keep = chain_idx[ia] == chain_idx[ib]
        ia, ib = ia[keep], ib[keep]
    X = np.array([c.xy for c in real])
    C = np.array([c.cov for c in real])
    d_vec = X[ib] - X[ia]
    dist = np.hypot(d_vec[:, 0], d_vec[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        g = d_vec / dist[:, None]
    var = np.einsum("ki,kij,kj->k", g, C[ia] + C[ib], g)
    # Two corners on one edge are correlated through that edge's line.
    pos = {c.id: k for k, c in enumerate(real)}
    pair_index = {(int(a), int(b)): m for m, (a, b) in enumerate(zip(ia, ib, strict=True))}
    for ci, ch in enumerate(chains):
        m_ids = len(ch.corner_ids)
        for ei in range(len(ch.edges)):
            a, b = ch.corner_ids[ei], ch.corner_ids[(ei + 1) % m_ids]  # edge ei's two corners
            if a not in pos or b not in pos or a == b:
                continue
            if pos[a] > pos[b]:
                a, b = b, a
            m = pair_index.get((pos[a], pos[b]))
            if m is None:
                continue
            cross = jac[a][(ci, ei)] @ line_cov[(ci, ei)] @ jac[b][(ci, ei)].T
            var[m] -= 2.0 * float(g[m] @ cross @ g[m])
    ids = [c.id for c in real]
    for m in np.flatnonzero(dist > 1e-9):
        a, b = int(ia[m]), int(ib[m])
        rel.append(
            InternalRelation("distance", (ids[a], ids[b]), float(dist[m]), max(float(var[m]), 0.0))
        )
    return tuple(rel)


def build_local_view(
    corners: list[Corner] | tuple[Corner, ...],
    chains: list[Chain] | tuple[Chain, ...],
    index: int = -1,
    stamp_s: float = float("nan"),
    points_xy: np.ndarray | None = None,
    relations: str = "all",
) -> LocalView:
    """A LocalView from corners and chains, with its internal relations computed."""
    corners, chains = tuple(corners), tuple(chains)
    for k, c in enumerate(corners):
        if c.id != k:
            raise DataError(
                f"local view: corner ids must be 0..N-1 in order; corner {k} has id {c.id}"
            )
    rel = internal_relations(corners, chains, relations)
    return LocalView(
        corners=corners,
        chains=chains,
        relations=rel,
        index=index,
        stamp_s=stamp_s,
        points_xy=np.zeros((0, 2)) if points_xy is None else points_xy,
    )
