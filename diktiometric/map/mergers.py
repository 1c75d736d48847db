"""The merger state of a place: one of LASMAP's three merges, kept across the place's views.

A ``PlaceMerger`` is made from a place's first view and then takes one located view at a
time. Its ``view`` is the place's extended view (place frame): what the matcher locates the
next view against. ``merge`` returns the D = T_place_view it used (or estimated) and its 3×3
covariance ([x, y, theta] in the place frame), which relates the robot to the place.

* ``WlsMerger`` — the paper's Markov weighted least squares (``lasmap.merging.merge_wls``);
* ``ClassicalMerger`` — per-corner EKF fusion through D (``merge_classical``);
* ``FactorGraphMerger`` — the place as a factor graph (``FactorGraphPlace``, iSAM2): D from the
  matcher as a prior, the odometry from the previous view as a factor.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from diktiometric.lasmap.matching import MatchResult
from diktiometric.lasmap.merging import FactorGraphPlace, merge_classical, merge_wls
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.geometry import rot2
from sensors.odometry import OdometryConfig, motion_covariance

MERGE_METHODS = ("factor_graph", "wls", "classical")


class PlaceMerger(Protocol):
    """The state of one place's merge (see the module doc)."""

    @property
    def view(self) -> LocalView:
        """The extended view, place frame."""
        ...

    def merge(
        self, view: LocalView, match: MatchResult, odom_delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Merge a located view (``match``: its pairs, D and covariance; ``odom_delta``: the
        odometric T_previous-view_this-view); returns D and its covariance."""
        ...


# A factory: the merger state of a new place from its first view.
MergerFactory = Callable[[LocalView], PlaceMerger]


class WlsMerger:
    """The paper's WLS merge, internal relations included (``relations``)."""

    def __init__(self, first: LocalView, relations: bool = True) -> None:
        self.relations = relations
        self.view = merge_wls(
            LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)), relations=relations
        ).view

    def merge(
        self, view: LocalView, match: MatchResult, odom_delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        D, cov = match.T_place_view, match.cov
        self.view = merge_wls(self.view, view, match.pairs, D, cov, relations=self.relations).view
        return D, cov


class ClassicalMerger:
    """The classical EKF fusion the paper argues against (kept runnable beside it)."""

    def __init__(self, first: LocalView) -> None:
        self.view = merge_classical(LocalView(()), first, [], np.zeros(3), np.zeros((3, 3))).view

    def merge(
        self, view: LocalView, match: MatchResult, odom_delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        D, cov = match.T_place_view, match.cov
        self.view = merge_classical(self.view, view, match.pairs, D, cov).view
        return D, cov


class FactorGraphMerger:
    """The place as a factor graph: the matcher's D a prior on the view's pose, the odometry
    from the previous view (covariance from the motion model of ``odometry``) a factor; the
    returned D is the graph's estimate of the view's pose with its marginal covariance."""

    def __init__(
        self, first: LocalView, odometry: OdometryConfig = OdometryConfig(), relations: bool = True
    ) -> None:
        self.odometry = odometry
        self.relations = relations
        self.place = FactorGraphPlace()
        self.n_views = 0  # graph view ids: 0, 1, ... in merge order (views may lack an index)
        self.place.merge(first, [], np.zeros(3), view_index=0, relations=relations)
        self.view = self.place.view

    def merge(
        self, view: LocalView, match: MatchResult, odom_delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        prev, this = self.n_views, self.n_views + 1
        odo = (prev, np.asarray(odom_delta, float), motion_covariance(odom_delta, self.odometry))
        r = self.place.merge(
            view,
            match.pairs,
            match.T_place_view,
            view_index=this,
            cov_T=match.cov,
            odometry=odo,
            relations=self.relations,
        )
        self.n_views = this
        self.view = r.view
        g = self.place.graph
        return g.view_pose(this), _place_frame_cov(g.view_pose(this), g.view_covariance(this))


def _place_frame_cov(T: np.ndarray, cov_body: np.ndarray) -> np.ndarray:
    """A Pose2 marginal (body tangent frame) as a covariance of [x, y, theta] in the place
    frame (the matcher's convention): rotate the translation block by R(theta)."""
    A = np.eye(3)
    A[:2, :2] = rot2(float(T[2]))
    return A @ np.asarray(cov_body, float) @ A.T


def merger_factory(
    method: str, odometry: OdometryConfig = OdometryConfig(), relations: bool = True
) -> MergerFactory:
    """The factory of one merge method (``MERGE_METHODS``)."""
    if method == "wls":
        return lambda first: WlsMerger(first, relations)
    if method == "classical":
        return ClassicalMerger
    if method == "factor_graph":
        return lambda first: FactorGraphMerger(first, odometry, relations)
    raise ConfigError(f"merge method must be one of {', '.join(MERGE_METHODS)}, got {method!r}")


__all__ = [
    "MERGE_METHODS",
    "ClassicalMerger",
    "FactorGraphMerger",
    "MergerFactory",
    "PlaceMerger",
    "WlsMerger",
    "merger_factory",
]
