"""The places of the diktiometric map and the arcs between them (paper, section 1, Fig. 1).

A **place** is a local or extended view in its own frame (the robot frame at the place's first
view), with the merger state that grows it. The robot is always related to a place, never to
an absolute frame: ``PlaceMap`` keeps the place the robot was last related to and the robot's
pose in it, ``T_place_robot`` (the D of the last located view, dead-reckoned by odometry
since).

``PlaceMap.locate_and_merge(view, odom_delta)`` is the map's whole part of one cycle: Match the
view against the current place with the odometric prior, then by the place policy Merge it or
close the place; a view that does not merge opens a new place (if it has corners enough),
joined to the place the robot was related to by an **arc**: the displacement between the two
place frames, from odometry with its covariance from the motion model, or from the matcher's D
when the view did locate in a place that the policy had closed. The map owns place creation
and arcs, so the network of places (loop closures, optimisation) grows here, not in the step.

Frames: ``T_a_b`` = [x, y, theta] maps frame-b points into frame a (metres, radians); every
covariance is over [x, y, theta] in the frame of the first index (the matcher's convention).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from diktiometric.lasmap.matching import MatchConfig, MatchResult, match_views
from diktiometric.lasmap.views import LocalView
from diktiometric.map.mergers import MergerFactory, PlaceMerger, WlsMerger
from diktiometric.map.policy import PlacePolicy, close_reason, opens_place
from sensors.geometry import compose, rot2
from sensors.odometry import OdometryConfig, motion_covariance

ARC_ODOMETRY = "odometry"
ARC_CORNERS = "corners"


@dataclass(frozen=True, eq=False)
class Arc:
    """An arc between two places: the target place's frame in the source's, with covariance.

    ``kind``: ``odometry`` (the robot's odometry since the last view located in the source) or
    ``corners`` (the matcher located the view that opened the target in the source); ``loop``:
    the arc closes a loop (a network of places adds those, ``diktiometric.map.mapping``)."""

    source_id: int
    target_id: int
    T_source_target: np.ndarray  # (3,)
    cov: np.ndarray  # (3, 3), source frame
    kind: str
    loop: bool = False


class Place:
    """One place: its id, the merger state holding its extended view, how many views it has."""

    def __init__(self, place_id: int, merger: PlaceMerger, first_index: int) -> None:
        self.id = place_id
        self.merger = merger
        self.first_index = first_index  # the index of the view that opened it
        self.n_views = 1

    @property
    def view(self) -> LocalView:
        """The place's extended view (a local view while ``n_views`` is 1), place frame."""
        return self.merger.view


@dataclass(frozen=True, eq=False)
class Located:
    """What the map did with one view.

    ``place_id``: the place the robot is related to after it (None: none yet, or the view
    could not open one); ``matched``: the matcher's verdict against the current place (None:
    there was no current place); ``reason``: the matcher's refusal or why the policy closed the
    place ("" when merged); ``T_place_view``/``cov``: D of the view in ``place_id`` (the
    identity for a new place), None when related to no place; ``closed_place_id``: the place
    closed by this view; ``arc``: the arc it added."""

    place_id: int | None
    merged: bool
    new_place: bool
    matched: bool | None
    reason: str
    n_pairs: int
    T_place_view: np.ndarray | None
    cov: np.ndarray | None
    closed_place_id: int | None
    arc: Arc | None
    match_ms: float
    merge_ms: float

    @classmethod
    def merged_into(
        cls,
        place_id: int,
        n_pairs: int,
        T_place_view: np.ndarray,
        cov: np.ndarray,
        match_ms: float,
        merge_ms: float,
    ) -> Located:
        """The view self-located in the current place and was merged into it."""
        return cls(
            place_id,
            True,
            False,
            True,
            "",
            n_pairs,
            T_place_view,
            cov,
            None,
            None,
            match_ms,
            merge_ms,
        )

    @classmethod
    def opened(
        cls,
        place_id: int,
        matched: bool | None,
        reason: str,
        n_pairs: int,
        closed_place_id: int | None,
        arc: Arc | None,
        match_ms: float,
        merge_ms: float,
    ) -> Located:
        """The view opened a new place (its frame: D is the identity, exact)."""
        return cls(
            place_id,
            False,
            True,
            matched,
            reason,
            n_pairs,
            np.zeros(3),
            np.zeros((3, 3)),
            closed_place_id,
            arc,
            match_ms,
            merge_ms,
        )


# Match: the view against a place, from the odometric prior of D (pose and covariance).
Locator = Callable[[LocalView, Place, np.ndarray, np.ndarray], MatchResult]


def corner_locator(config: MatchConfig = MatchConfig()) -> Locator:
    """LASMAP Match: the corner matcher against the place's extended view."""

    def locate(view: LocalView, place: Place, prior: np.ndarray, prior_cov: np.ndarray):
        return match_views(view, place.view, prior, prior_cov, config)

    return locate


def predict(
    T_place_robot: np.ndarray, cov: np.ndarray, odom_delta: np.ndarray, odom_cov: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The robot's pose in its place after an odometric motion ``odom_delta`` whose covariance
    ``odom_cov`` is in the frame after the motion: the prior of the next match."""
    T = compose(T_place_robot, odom_delta)
    R = np.eye(3)
    R[:2, :2] = rot2(float(T[2]))
    return T, R @ odom_cov @ R.T + cov


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


class MapOfPlaces(Protocol):
    """What the cycle asks of a map (``PlaceMap`` is one; a network of places can be another):
    one view located and merged, the places and arcs to draw, where the robot is."""

    places: Sequence[Place]  # by id: places[k].id == k
    arcs: Sequence[Arc]
    current_id: int | None  # the place the next view is matched against
    related_id: int | None  # the place the robot is related to
    T_place_robot: np.ndarray  # the robot's pose in the related place

    def locate_and_merge(self, view: LocalView, odom_delta: np.ndarray) -> Located: ...

    def world_frames(self, T_world_first: np.ndarray) -> dict[int, np.ndarray]: ...


class PlaceMap:
    """The places, the arcs, the current place and the robot's pose in it.

    ``merger`` makes a new place's merger state from its first view (``map.mergers``);
    ``locate`` matches a view against a place (``corner_locator``); ``odometry`` is the motion
    model of the odometric prior and of the arcs.
    """

    def __init__(
        self,
        policy: PlacePolicy = PlacePolicy(),
        merger: MergerFactory = WlsMerger,
        locate: Locator | None = None,
        odometry: OdometryConfig = OdometryConfig(),
    ) -> None:
        self.policy = policy
        self.new_merger = merger
        self.locate = corner_locator() if locate is None else locate
        self.odometry = odometry
        self.places: list[Place] = []
        self.arcs: list[Arc] = []
        self.current_id: int | None = None  # the place the next view is matched against
        self.related_id: int | None = None  # the place the robot is related to (last one)
        self.T_place_robot = np.zeros(3)  # in the related place
        self.cov_place_robot = np.zeros((3, 3))

    @property
    def current(self) -> Place | None:
        return None if self.current_id is None else self.places[self.current_id]

    def place(self, place_id: int) -> Place:
        return self.places[place_id]

    def locate_and_merge(self, view: LocalView, odom_delta: np.ndarray) -> Located:
        """One view: Match, then Merge or close the place, then maybe a new place and its arc.

        ``odom_delta``: the odometric motion T_prev_this since the view handed in before."""
        odom_delta = np.asarray(odom_delta, float)
        if self.related_id is not None:
            odom_cov = motion_covariance(odom_delta, self.odometry)
            self.T_place_robot, self.cov_place_robot = predict(
                self.T_place_robot, self.cov_place_robot, odom_delta, odom_cov
            )
        place = self.current
        matched, reason, n_pairs, match_ms = None, "", 0, 0.0
        arc_kind = ARC_ODOMETRY
        if place is not None:
            t0 = time.perf_counter()
            match = self.locate(view, place, self.T_place_robot, self.cov_place_robot)
            match_ms = _ms(t0)
            matched, n_pairs = match.matched, len(match.pairs)
            why = close_reason(
                self.policy,
                place.n_views,
                match.matched,
                match.reason,
                match.T_place_view,
                match.cov,
            )
            if why is None:
                t0 = time.perf_counter()
                D, cov = place.merger.merge(view, match, odom_delta)
                merge_ms = _ms(t0)
                place.n_views += 1
                self.T_place_robot, self.cov_place_robot = np.asarray(D, float), np.asarray(cov)
                return Located.merged_into(
                    place.id, n_pairs, self.T_place_robot, self.cov_place_robot, match_ms, merge_ms
                )
            reason = why
            self.current_id = None
            if match.matched and match.T_place_view is not None:
                # located, but the place takes no more: the arc is the matcher's D
                self.T_place_robot, self.cov_place_robot = match.T_place_view, match.cov
                arc_kind = ARC_CORNERS
        closed = None if place is None else place.id
        if not opens_place(self.policy, view):
            related = self.related_id is not None
            return Located(
                self.related_id,
                False,
                False,
                matched,
                reason,
                n_pairs,
                self.T_place_robot if related else None,
                self.cov_place_robot if related else None,
                closed,
                None,
                match_ms,
                0.0,
            )
        t0 = time.perf_counter()
        new = Place(len(self.places), self.new_merger(view), view.index)
        merge_ms = _ms(t0)
        self.places.append(new)
        arc = None
        if self.related_id is not None:
            arc = Arc(
                self.related_id,
                new.id,
                self.T_place_robot.copy(),
                np.asarray(self.cov_place_robot, float).copy(),
                arc_kind,
            )
            self.arcs.append(arc)
        self.current_id = self.related_id = new.id
        self.T_place_robot, self.cov_place_robot = np.zeros(3), np.zeros((3, 3))
        return Located.opened(new.id, matched, reason, n_pairs, closed, arc, match_ms, merge_ms)

    def world_frames(self, T_world_first: np.ndarray) -> dict[int, np.ndarray]:
        """T_world_place of every place, composing the arcs from the first place, whose frame
        is ``T_world_first`` (a derived product: the places know no absolute frame)."""
        if not self.places:
            return {}
        frames = {0: np.asarray(T_world_first, float)}
        for arc in self.arcs:  # arcs join consecutive places, each to one before it
            if arc.source_id in frames and arc.target_id not in frames:
                frames[arc.target_id] = compose(frames[arc.source_id], arc.T_source_target)
        return frames


__all__ = [
    "ARC_CORNERS",
    "ARC_ODOMETRY",
    "Arc",
    "Located",
    "Locator",
    "MapOfPlaces",
    "Place",
    "PlaceMap",
    "corner_locator",
    "predict",
]
