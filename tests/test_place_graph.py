"""The factor-graph place: keys, factors, incremental iSAM2 with cleared buffers, marginals."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from diktiometric.evaluation.merging import RouteConfig, run_route
from diktiometric.merging import FactorGraphPlace
from diktiometric.views import Chain, Corner, CornerKind, InternalRelation, LocalView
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
    from diktiometric.views import EndingReason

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
