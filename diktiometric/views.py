"""The local view (paper, section 2): the visual scene of one robot position, made of corners.

A corner joins two edges of an object's boundary. A *chain* is an ordered run of corners along
one boundary; its two ends are *ending corners* when the boundary goes on unseen (the second
edge is not observed), each with the reason the chain ends. Edge ``k`` of a chain joins its
corners ``k`` and ``k + 1`` (and, in a closed chain, the last corner to the first).

Everything here is in the frame of the view (the robot frame at the time of the scan), in
metres and radians. These types are the contract between Model (features), Match and Merge.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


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


@dataclass(frozen=True, eq=False)
class LocalView:
    """The corners, chains and internal relations seen from one robot position."""

    corners: tuple[Corner, ...]
    chains: tuple[Chain, ...] = ()
    relations: tuple[InternalRelation, ...] = ()
    index: int = -1
    stamp_s: float = float("nan")
    points_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def __len__(self) -> int:
        return len(self.corners)

    def corner(self, corner_id: int) -> Corner:
        return self._by_id[corner_id]

    @property
    def _by_id(self) -> dict[int, Corner]:
        cache = self.__dict__.get("_by_id_cache")
        if cache is None:
            cache = {c.id: c for c in self.corners}
            object.__setattr__(self, "_by_id_cache", cache)
        return cache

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
        for chain in self.chains:
            ids = chain.corner_ids
            if corner_id in ids:
                k = ids.index(corner_id)
                n = len(ids)
                before = ids[k - 1] if (k > 0 or chain.closed) else None
                after = ids[(k + 1) % n] if (k < n - 1 or chain.closed) else None
                return before, after
        return None, None
