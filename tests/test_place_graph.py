"""The factor-graph place: keys, factors, incremental iSAM2 with cleared buffers, marginals."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from diktiometric.evaluation.merge_routes import run_route
from diktiometric.evaluation.merge_scenes import RouteConfig
from diktiometric.lasmap.merging import FactorGraphPlace
from diktiometric.lasmap.views import Chain, Corner, CornerKind, InternalRelation, LocalView
from graph.angle import angle_factor
from graph.keys import corner_key, describe, view_key
from graph.place import PlaceGraph
from sensors.errors import ConfigError
from sensors.geometry import inverse, transform_points
from sensors.world import resolve_world

SQUARE = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 3.0]])


def test_keys_are_typed_and_documented_letters():
    assert describe(corner_key(12)) == "c12"
    assert describe(view_key(3)) == "x3"
    assert corner_key(1) != view_key(1)
    with pytest.raises(ConfigError):
        corner_key(-1)


def test_angle_factor_jacobians_match_numerical_derivatives():
    ka, kb, kc = corner_key(0), corner_key(1), corner_key(2)
    f = angle_factor(ka, kb, kc, math.radians(80), 1e-4)
    v = gtsam.Values()
    for k, p in zip((ka, kb, kc), ([1.0, 0.2], [0.1, 0.0], [0.3, 1.5]), strict=True):
        v.insert(k, np.array(p))
    lin = f.linearize(v)
    A, _ = lin.jacobian()
    num = np.zeros((1, 6))
    e0 = f.unwhitenedError(v)
    for j, k in enumerate((ka, kb, kc)):
        for c in range(2):
            w = gtsam.Values(v)
            p = v.atPoint2(k).copy()
            p[c] += 1e-7
            w.update(k, p)
            num[0, 2 * j + c] = (f.unwhitenedError(w) - e0)[0] / 1e-7
    np.testing.assert_allclose(A / 100.0, num, atol=1e-5)  # whitened by 1/σ = 100


def two_view_graph(noise_free: bool = True) -> tuple[PlaceGraph, np.ndarray]:
    """A square seen from two poses; view 1 only loosely known from odometry."""
    g = PlaceGraph()
    T1 = np.array([1.0, 0.5, 0.3])
    cov_c = np.eye(2) * 1e-4
    g.add_view(0, np.zeros(3))
    g.add_view_prior(0, np.zeros(3), np.eye(3) * 1e-12)
    g.add_view(1, T1 + np.array([0.2, -0.1, 0.05]))  # a poor start: odometry is loose
    g.add_view_between(0, 1, T1, np.diag([0.3, 0.3, 0.1]) ** 2)
    for i, p in enumerate(SQUARE):
        g.add_corner(i, p + 0.1)
        g.add_corner_measurement(0, i, p, cov_c)
        g.add_corner_measurement(1, i, transform_points(inverse(T1), p)[0], cov_c)
    g.add_distance(0, 2, 5.0, 1e-6)
    return g, T1


def test_place_graph_recovers_corners_and_estimates_the_view_pose():
    g, T1 = two_view_graph()
    g.update()
    np.testing.assert_allclose(g.corners_xy(list(range(4))), SQUARE, atol=1e-6)
    np.testing.assert_allclose(g.view_pose(1), T1, atol=1e-6)
    covs = g.corner_covariances(list(range(4)))
    assert covs.shape == (4, 2, 2)
    # two views of σ 1 cm each, view 0 exact: a corner is better than one view alone
    assert np.all(np.linalg.eigvalsh(covs) < 1e-4)


def test_buffers_are_cleared_after_an_update_so_nothing_is_counted_twice():
    g, _ = two_view_graph()
    g.update()
    before = g.corner_covariances([0, 1])
    assert g._new_factors.size() == 0 and g._new_values.size() == 0
    g.update()  # nothing new: the estimate and marginals must not change
    np.testing.assert_allclose(g.corner_covariances([0, 1]), before, rtol=1e-9, atol=1e-15)


def test_incremental_marginals_equal_batch_marginals():
    g, _ = two_view_graph()
    graph = gtsam.NonlinearFactorGraph(g._new_factors)
    values = gtsam.Values(g._new_values)
    g.update()
    batch = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    marg = gtsam.Marginals(graph, batch)
    for i in range(4):
        np.testing.assert_allclose(
            g.corner_covariances([i])[0], marg.marginalCovariance(corner_key(i)), rtol=1e-4
        )


def test_bad_noise_is_an_error_naming_what():
    g = PlaceGraph()
    g.add_view(0, np.zeros(3))
    with pytest.raises(ConfigError, match="corner 3"):
        g.add_corner_measurement(0, 3, np.zeros(2), -np.eye(2))
    with pytest.raises(ConfigError, match="already"):
        g.add_view(0, np.zeros(3))


def square_view(T_place_view, rng, ids=(0, 1, 2, 3), sigma=0.01):
    xy = transform_points(inverse(T_place_view), SQUARE[list(ids)])
    cs = tuple(
        Corner(
            i,
            p + rng.normal(0, sigma, 2),
            np.eye(2) * sigma**2,
            CornerKind.CONCAVE,
            math.pi / 2,
            1e-6,
        )
        for i, p in zip(ids, xy, strict=True)
    )
    rels = tuple(InternalRelation("width", (i,), math.pi / 2, 1e-6) for i in ids)
    return LocalView(cs, (Chain(tuple(ids), closed=len(ids) == 4),), rels)


def test_factor_graph_place_grows_view_by_view_with_stable_ids():
    rng = np.random.default_rng(0)
    place = FactorGraphPlace()
    r0 = place.merge(square_view(np.zeros(3), rng, ids=(0, 1, 2)), [], np.zeros(3), view_index=0)
    assert [c.id for c in r0.view.corners] == [0, 1, 2]
    T1 = np.array([0.5, 0.4, 0.2])
    v1 = square_view(T1, rng)
    r1 = place.merge(
        v1,
        [(0, 0), (1, 1), (2, 2)],
        T1 + 0.02,
        view_index=1,
        odometry=(0, T1, np.diag([0.05, 0.05, 0.02]) ** 2),
    )
    assert [c.id for c in r1.view.corners] == [0, 1, 2, 3]
    assert r1.view.chains[0].closed  # the fourth corner closes the polygon
    err = np.linalg.norm(r1.view.corners_xy - SQUARE, axis=1)
    assert err.max() < 0.03
    np.testing.assert_allclose(r1.info["T_place_view"], T1, atol=0.02)


def test_a_merged_view_needs_a_displacement_prior_or_odometry():
    rng = np.random.default_rng(0)
    place = FactorGraphPlace()
    place.merge(square_view(np.zeros(3), rng), [], np.zeros(3), view_index=0)
    with pytest.raises(ConfigError):
        place.merge(square_view(np.zeros(3), rng), [(0, 0)], np.zeros(3), view_index=1)


def test_on_a_route_the_factor_graph_is_at_least_as_accurate_and_honest():
    world = resolve_world("symmetric")
    errs, places, merges = run_route(world, np.random.default_rng(2), RouteConfig())
    assert places >= 1 and merges >= 5
    s = {m: e.summary() for m, e in errs.items()}
    assert s["factor_graph"]["rmse_m"] <= s["wls"]["rmse_m"]
    # along a route too, internal relations keep the corners' angles closer to the truth
    assert s["wls"]["angle_error_deg"]["mean"] < 0.6 * s["classical"]["angle_error_deg"]["mean"]
    lo, hi = s["factor_graph"]["nees_interval_95"]
    # a loose check on one route (few samples): within twice the 95 % interval's upper end
    assert s["factor_graph"]["anees"] < 2 * hi


def test_a_dropped_ending_constrains_its_corner_across_the_edge_only():
    from diktiometric.lasmap.views import EndingReason

    rng = np.random.default_rng(0)
    place = FactorGraphPlace()
    v0 = square_view(np.zeros(3), rng, ids=(0, 1, 2), sigma=0.05)
    place.merge(LocalView(v0.corners, v0.chains), [], np.zeros(3), view_index=0)
    T1 = np.array([0.5, 0.4, 0.2])
    # view 1 sees corners 0, 1 and wall 1-2 up to an occluded ending halfway along it
    xy = transform_points(inverse(T1), np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 1.5]]))
    cs = (
        Corner(10, xy[0], np.eye(2) * 1e-4, CornerKind.CONCAVE, math.pi / 2, 1e-6),
        Corner(11, xy[1], np.eye(2) * 1e-4, CornerKind.CONCAVE, math.pi / 2, 1e-6),
        Corner(12, xy[2], np.eye(2) * 1e-4, CornerKind.ENDING, ending_reason=EndingReason.OCCLUDED),
    )
    v1 = LocalView(cs, (Chain((10, 11, 12)),))
    before = place.graph.corner_covariances([2])[0]
    r = place.merge(
        v1, [(0, 10), (1, 11)], T1, view_index=1, odometry=(0, T1, np.diag([0.05, 0.05, 0.02]) ** 2)
    )
    assert r.topology.dropped_view_ids == (12,) and r.info["ending_lines"] == 1
    after = r.view.corner(2).cov
    assert after[0, 0] < 0.6 * before[0, 0]  # across the wall x = 4: better known
    assert after[1, 1] == pytest.approx(before[1, 1], rel=0.05)  # along it: no information
    assert np.linalg.norm(r.view.corner(2).xy - SQUARE[2]) < 0.03


def test_locate_view_recovers_a_pose_from_a_guess_a_turn_off():
    from graph.place import locate_view

    T_true = np.array([1.0, 0.5, 1.2])
    covs = np.repeat(np.eye(2)[None] * 1e-4, 4, axis=0)
    xy_view = transform_points(inverse(T_true), SQUARE)
    T_prev = np.zeros(3)
    # odometry 0.3 rad and 15 cm off, with a covariance that admits it
    T_odo = T_true + np.array([0.15, -0.05, -0.3])
    T = locate_view(
        T_odo,
        SQUARE,
        covs,
        xy_view,
        covs,
        previous=(T_prev, np.eye(3) * 1e-10, T_odo, np.diag([0.1, 0.1, 0.25]) ** 2),
    )
    assert np.allclose(T, T_true, atol=2e-3)
    # no corners: the odometry alone
    T = locate_view(
        T_odo,
        np.zeros((0, 2)),
        np.zeros((0, 2, 2)),
        np.zeros((0, 2)),
        np.zeros((0, 2, 2)),
        previous=(T_prev, np.eye(3) * 1e-10, T_odo, np.diag([0.1, 0.1, 0.25]) ** 2),
    )
    assert np.allclose(T, T_odo, atol=1e-6)


def _office_place_after_a_turn(locate: bool, seed: int = 0) -> float:
    """The place of the office route that failed in issue 5's second round: ten views from
    (19, 3) facing +y, a 90° turn at the 9th, where odometry is 0.3 rad and 15 cm off (as it
    was in that draw, about 1.4 σ of the motion model). Returns the largest corner error (m)."""
    from diktiometric.evaluation.merge_scenes import synthetic_view, world_corners
    from sensors.geometry import between, compose
    from sensors.odometry import motion_covariance
    from sensors.robot import SimRobot, drive_route

    world = resolve_world("office")
    robot = SimRobot(world, np.random.default_rng(0))
    poses = [o.true_pose for o, _ in drive_route(robot, world.route_xy)][40:50]
    assert np.allclose(poses[0], [19.0, 3.0, math.pi / 2], atol=0.01)
    corners = world_corners(world)
    rng = np.random.default_rng(seed)
    views = [
        synthetic_view(world, corners, p, rng, RouteConfig(), index=40 + k)
        for k, p in enumerate(poses)
    ]
    place = FactorGraphPlace()
    r = place.merge(views[0], [], np.zeros(3), view_index=40)
    vertex_of = {n: v for v, n in r.topology.view_measured().items()}
    turns = 0
    for k in range(1, len(views)):
        odo = between(poses[k - 1], poses[k])
        if abs(odo[2]) > 1.0:
            odo = odo + np.array([0.145, -0.026, -0.298])
            turns += 1
        guess = compose(place.graph.view_pose(39 + k), odo)
        by_vertex = {v: n for n, v in vertex_of.items()}
        pairs = [(by_vertex[c.id], c.id) for c in views[k].corners if c.id in by_vertex]
        r = place.merge(
            views[k],
            pairs,
            guess,
            view_index=40 + k,
            odometry=(39 + k, odo, motion_covariance(odo)),
            locate=locate,
        )
        for v, n in r.topology.view_measured().items():
            vertex_of.setdefault(n, v)
    assert turns == 1
    T_place_world = inverse(poses[0])
    return max(
        float(
            np.linalg.norm(c.xy - transform_points(T_place_world, corners[0][vertex_of[c.id]])[0])
        )
        for c in place.view.corners
        if c.id in vertex_of
    )


@pytest.mark.parametrize("seed", [0, 3])
def test_after_a_turn_with_odometry_off_the_view_is_located_from_its_corners(seed):
    # the first round started the view (and compared edges for the topology) at the odometric
    # pose: endings 0.6-0.9 m off, with NEES in the thousands
    assert _office_place_after_a_turn(locate=False, seed=seed) > 0.3
    assert _office_place_after_a_turn(locate=True, seed=seed) < 0.07


def test_monte_carlo_odometry_covariance_is_honest_after_turns_where_first_order_is_not():
    import gtsam

    from sensors.odometry import Odometry, motion_covariance, motion_covariance_mc

    odo = Odometry()
    for true, fo_min in (([0.0, 0.5, math.pi / 2], 4.0), ([-0.5, 0.0, math.pi], 10.0)):
        true = np.array(true)
        rng, mc_rng = np.random.default_rng(3), np.random.default_rng(4)
        nees_fo, nees_mc = [], []
        for _ in range(400):
            d = odo.measure(true, rng)
            e = gtsam.Pose2.Logmap(gtsam.Pose2(*d).between(gtsam.Pose2(*true)))
            nees_fo.append(e @ np.linalg.solve(motion_covariance(d), e))
            nees_mc.append(e @ np.linalg.solve(motion_covariance_mc(d, mc_rng), e))
        assert np.mean(nees_fo) > fo_min  # 3 DOF: honest is 3
        assert 2.4 < np.mean(nees_mc) < 3.6
