"""The factor-graph place: corners and view poses of one place, optimised by iSAM2.

Variables (keys in ``graph/keys.py``): corners ``c_i`` (Point2, place frame) and view poses
``x_k`` (Pose2, ``T_place_view``). Factors, all built-in C++:

* external — ``gtsam_unstable.DeltaFactor(x_k, c_i, measured_view_xy, noise)``: a corner
  measured in a view's frame (error ``x_k.transformTo(c_i) − measured``);
* internal — ``gtsam.RangeFactor2(c_i, c_j, distance, noise)``: a distance between corners
  (angular widths either as distances between non-consecutive corners, the paper's own way,
  in C++; or as the angle itself, ``graph/angle.py``, a Python factor);
* frame — a ``PriorFactorPose2`` on a view pose (the place's first view fixes the frame) and/or
  ``PriorFactorPoint2`` on corners (an extended view brought in as prior knowledge);
* displacement — a ``PriorFactorPose2`` (a matcher's D with its covariance) or a
  ``BetweenFactorPose2`` between two view poses (odometry). Unlike the paper, D is a variable.

iSAM2 receives only the factors and values added since the last update; the buffers are cleared
after every update (re-sending them would double-count and make the marginals over-confident).
The interface is numpy only: gtsam types do not leave this module.
"""

from __future__ import annotations

import logging

import gtsam
import gtsam_unstable
import numpy as np

from graph.angle import angle_factor
from graph.keys import corner_key, view_key
from graph.noise import gaussian, robust_huber, sigma
from sensors.errors import ConfigError

log = logging.getLogger(__name__)


class PlaceGraph:
    """One place's subgraph, optimised incrementally.

    Call the ``add_*`` methods for one view (any order within it), then ``update()``.
    """

    def __init__(
        self,
        relinearize_threshold: float = 1e-3,
        extra_iterations: int = 2,
        robust_k: float | None = None,
    ) -> None:
        """``robust_k``: Huber threshold (in σ) on the external factors; None is Gaussian."""
        self._robust_k = robust_k
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._extra = int(extra_iterations)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._corners: set[int] = set()
        self._views: set[int] = set()
        self._estimate: gtsam.Values | None = None
        self.n_factors = 0

    # -- variables -----------------------------------------------------------------------
    @property
    def corner_ids(self) -> list[int]:
        return sorted(self._corners)

    @property
    def view_ids(self) -> list[int]:
        return sorted(self._views)

    def has_corner(self, corner_id: int) -> bool:
        return corner_id in self._corners

    def add_corner(self, corner_id: int, xy_place_guess: np.ndarray) -> None:
        """A new corner variable with its starting position (m, place frame)."""
        if corner_id in self._corners:
            raise ConfigError(f"corner {corner_id} is already in the place")
        self._new_values.insert(corner_key(corner_id), np.asarray(xy_place_guess, float))
        self._corners.add(corner_id)

    def add_view(self, view_index: int, T_place_view_guess: np.ndarray) -> None:
        """A new view pose variable with its starting value ``[x, y, theta]``."""
        if view_index in self._views:
            raise ConfigError(f"view {view_index} is already in the place")
        x, y, t = np.asarray(T_place_view_guess, float)
        self._new_values.insert(view_key(view_index), gtsam.Pose2(x, y, t))
        self._views.add(view_index)

    # -- factors -------------------------------------------------------------------------
    def _add(self, factor) -> None:
        self._new_factors.add(factor)
        self.n_factors += 1

    def add_view_prior(self, view_index: int, T_place_view: np.ndarray, cov: np.ndarray) -> None:
        """A prior on a view pose; ``cov`` is in gtsam's Pose2 tangent frame (translation in the
        view's own axes, then rotation)."""
        x, y, t = np.asarray(T_place_view, float)
        noise = gaussian(cov, f"prior covariance of view {view_index}")
        self._add(gtsam.PriorFactorPose2(view_key(view_index), gtsam.Pose2(x, y, t), noise))

    def add_view_between(
        self, view_a: int, view_b: int, T_a_b: np.ndarray, cov: np.ndarray
    ) -> None:
        """A relative motion ``T_a_b`` (e.g. odometry) between two views of the place."""
        x, y, t = np.asarray(T_a_b, float)
        noise = gaussian(cov, f"covariance of motion {view_a}->{view_b}")
        self._add(
            gtsam.BetweenFactorPose2(
                view_key(view_a), view_key(view_b), gtsam.Pose2(x, y, t), noise
            )
        )

    def add_corner_prior(self, corner_id: int, xy_place: np.ndarray, cov: np.ndarray) -> None:
        noise = gaussian(cov, f"prior covariance of corner {corner_id}")
        self._add(
            gtsam.PriorFactorPoint2(corner_key(corner_id), np.asarray(xy_place, float), noise)
        )

    def add_corner_measurement(
        self, view_index: int, corner_id: int, xy_view: np.ndarray, cov_view: np.ndarray
    ) -> None:
        """External relation: corner ``corner_id`` measured at ``xy_view`` in view's frame."""
        noise = gaussian(cov_view, f"covariance of corner {corner_id} in view {view_index}")
        if self._robust_k is not None:
            noise = robust_huber(noise, self._robust_k)
        self._add(
            gtsam_unstable.DeltaFactor(
                view_key(view_index), corner_key(corner_id), np.asarray(xy_view, float), noise
            )
        )

    def add_distance(self, corner_a: int, corner_b: int, distance_m: float, var_m2: float) -> None:
        """Internal relation: the distance between two corners of the place."""
        noise = sigma(float(np.sqrt(var_m2)), f"sigma of distance {corner_a}-{corner_b}")
        self._add(
            gtsam.RangeFactor2(corner_key(corner_a), corner_key(corner_b), float(distance_m), noise)
        )

    def add_angle(
        self, corner_a: int, corner_b: int, corner_c: int, inner_rad: float, var_rad2: float
    ) -> None:
        """Internal relation: the angle at ``corner_b`` between its walls (Python factor)."""
        self._add(
            angle_factor(
                corner_key(corner_a),
                corner_key(corner_b),
                corner_key(corner_c),
                inner_rad,
                var_rad2,
            )
        )

    # -- optimisation --------------------------------------------------------------------
    def update(self) -> None:
        """Send the new factors and values to iSAM2, then clear the buffers."""
        self._isam.update(self._new_factors, self._new_values)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        for _ in range(self._extra):
            self._isam.update()  # further relinearisation steps, no new factors
        self._estimate = self._isam.calculateEstimate()

    def _values(self) -> gtsam.Values:
        if self._estimate is None:
            raise ConfigError("the place graph has not been updated yet")
        return self._estimate

    def corners_xy(self, corner_ids: list[int]) -> np.ndarray:
        """(n, 2) corner estimates in the place frame."""
        v = self._values()
        return np.array([v.atPoint2(corner_key(i)) for i in corner_ids]).reshape(-1, 2)

    def view_pose(self, view_index: int) -> np.ndarray:
        p = self._values().atPose2(view_key(view_index))
        return np.array([p.x(), p.y(), p.theta()])

    def corner_covariances(self, corner_ids: list[int]) -> np.ndarray:
        """(n, 2, 2) marginal covariances of corners (m², place frame)."""
        self._values()
        return np.array([self._isam.marginalCovariance(corner_key(i)) for i in corner_ids]).reshape(
            -1, 2, 2
        )

    def view_covariance(self, view_index: int) -> np.ndarray:
        """3×3 marginal covariance of a view pose (x, y, theta in the view's own frame, gtsam's
        Pose2 tangent convention)."""
        self._values()
        return np.asarray(self._isam.marginalCovariance(view_key(view_index)))


def locate_view(
    T_place_view_guess: np.ndarray,
    corners_place_xy: np.ndarray,
    corner_covs_place: np.ndarray,
    corners_view_xy: np.ndarray,
    corner_covs_view: np.ndarray,
    previous: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    max_iterations: int = 20,
) -> np.ndarray:
    """The pose ``T_place_view`` (``[x, y, theta]``, m and rad) of a new view from its paired
    corners, by a small batch Levenberg–Marquardt problem of its own (not the place's graph).

    ``corners_place_xy`` (n, 2) are the place's current estimates with their marginal
    covariances ``corner_covs_place`` (n, 2, 2), as priors; ``corners_view_xy`` (n, 2) and
    ``corner_covs_view`` (n, 2, 2) the same corners measured in the view's frame.
    ``previous = (T_place_prev, cov_prev, T_prev_this, cov_odometry)`` adds the previous view
    (a prior at its estimate, covariance in its Pose2 tangent frame) and the odometry between
    the two. The correlations between the place's corners are ignored: this is a starting value
    (and the pose the merge topology compares edges in), not an estimate that is kept.
    """
    P = np.asarray(corners_place_xy, float).reshape(-1, 2)
    Q = np.asarray(corners_view_xy, float).reshape(-1, 2)
    if len(P) != len(Q):
        raise ConfigError(f"locate_view: {len(P)} place corners against {len(Q)} view corners")
    x, y, t = np.asarray(T_place_view_guess, float)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    me = view_key(1)
    values.insert(me, gtsam.Pose2(x, y, t))
    for i in range(len(P)):
        k = corner_key(i)
        values.insert(k, P[i])
        graph.add(gtsam.PriorFactorPoint2(k, P[i], gaussian(corner_covs_place[i], "corner")))
        graph.add(gtsam_unstable.DeltaFactor(me, k, Q[i], gaussian(corner_covs_view[i], "corner")))
    if previous is not None:
        T_prev, cov_prev, T_prev_this, cov_odo = previous
        prev = view_key(0)
        px, py, pt = np.asarray(T_prev, float)
        values.insert(prev, gtsam.Pose2(px, py, pt))
        graph.add(gtsam.PriorFactorPose2(prev, gtsam.Pose2(px, py, pt), gaussian(cov_prev)))
        ox, oy, ot = np.asarray(T_prev_this, float)
        graph.add(gtsam.BetweenFactorPose2(prev, me, gtsam.Pose2(ox, oy, ot), gaussian(cov_odo)))
    if graph.size() == 0:
        return np.array([x, y, t])
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    p = result.atPose2(me)
    return np.array([p.x(), p.y(), p.theta()])
