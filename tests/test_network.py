"""The network of places (graph/network.py) and the map built on it (diktiometric/map/)."""

from __future__ import annotations

import json

import gtsam
import numpy as np
import pytest

from diktiometric.evaluation.trajectory import trajectory_errors
from diktiometric.map.mapping import Mapper, MappingConfig
from diktiometric.map.network import Arc
from diktiometric.map.persistence import load_map, save_map
from diktiometric.runners.simulate import observations_of
from graph.network import IndeterminateSystemError, PlaceNetwork, read_g2o
from sensors.errors import ConfigError
from sensors.geometry import between, compose, transform_points
from sensors.types import LaserScan, Observation
from sensors.world import resolve_world

COV = np.diag([0.02**2, 0.02**2, 0.01**2])


def _square(rng, n=20, loop_kernel="cauchy"):
    """A closed square of ``n`` poses 1 m apart, its noisy odometry and a network of it."""
    true = [np.zeros(3)]
    for k in range(1, n):
        true.append(compose(true[-1], np.array([1.0, 0.0, 0.0 if k % 5 else np.pi / 2])))
    net = PlaceNetwork(loop_kernel=loop_kernel)
    est = true[0]
    net.add_place(0, est)
    for k in range(1, n):
        d = between(true[k - 1], true[k]) + rng.normal(0.0, [0.02, 0.02, 0.01])
        est = compose(est, d)
        net.add_place(k, est)
        net.add_arc(k - 1, k, d, COV)
        net.update()
    return true, net


def test_gnc_rejects_a_wrong_closure_and_keeps_the_right_one():
    true, net = _square(np.random.default_rng(0))
    good = net.add_arc(19, 0, between(true[19], true[0]), COV, loop=True)
    wrong = net.add_arc(12, 3, np.array([2.0, 1.0, 0.5]), COV, loop=True)
    net.update()
    sol = net.solve_batch("gnc")
    assert sol.loop_weights[good] > 0.5 and sol.loop_weights[wrong] < 0.5
    err = max(np.hypot(*(sol.poses[k][:2] - true[k][:2])) for k in range(20))
    assert err < 0.1
    # Without a robust loss the wrong closure bends the square by metres.
    gauss = net.solve_batch("gauss")
    assert max(np.hypot(*(gauss.poses[k][:2] - true[k][:2])) for k in range(20)) > 1.0


def test_isam_marginals_match_a_batch_solve_after_many_updates():
    true, net = _square(np.random.default_rng(1), loop_kernel="gauss")
    net.add_arc(19, 0, between(true[19], true[0]), COV, loop=True)
    net.update()
    net.update()  # nothing new: the buffers were cleared, nothing is counted twice
    for _ in range(3):  # let iSAM2 relinearise to the batch solution's point
        net._isam.update()
    graph, _ = net._graph(robust_loops=True)
    values = net._values(net.estimates())
    marginals = gtsam.Marginals(graph, values)
    for p in (5, 19):
        batch = marginals.marginalCovariance(gtsam.symbol("p", p))
        np.testing.assert_allclose(net.marginal_cov(p), batch, rtol=1e-3, atol=1e-9)
    # the frames read in one call are gtsam's, place by place, bit for bit
    net.add_arc(0, 10, between(true[0], true[10]), COV, loop=True)
    net.update()
    estimate = net._isam.calculateEstimate()
    ids = sorted(net.estimates())
    for p in ids:
        pose = estimate.atPose2(gtsam.symbol("p", p))
        np.testing.assert_array_equal(net.estimate(p), [pose.x(), pose.y(), pose.theta()])
    np.testing.assert_array_equal(net.estimates_of(ids), [net.estimate(p) for p in ids])


def test_batch_relative_marginals_match_isam2s():
    true, net = _square(np.random.default_rng(2), loop_kernel="gauss")
    net.add_arc(19, 0, between(true[19], true[0]), COV, loop=True)
    net.update()
    for _ in range(3):  # relinearise iSAM2 at the batch solution's point
        net._isam.update()
    pairs = [(3, 4), (2, 12), (19, 0)]
    batch = net.relative_batch(pairs, net.estimates())
    for (s, t), (rel, cov) in zip(pairs, batch, strict=True):
        [(rel_isam, cov_isam)] = net.relative(s, [t])
        np.testing.assert_allclose(rel, rel_isam, atol=1e-12)
        np.testing.assert_allclose(cov, cov_isam, rtol=1e-3, atol=1e-10)
    # Two frames across the square share its drift: their relative σ is below the
    # independent marginals' composed.
    (_, cov_far) = batch[1]
    assert np.trace(cov_far) < np.trace(net.marginal_cov(2) + net.marginal_cov(12))


def test_an_unconnected_place_is_an_indeterminate_system_not_a_crash():
    _, net = _square(np.random.default_rng(2), n=5)
    net.add_place(99, np.zeros(3))
    with pytest.raises(IndeterminateSystemError, match="99"):
        net.update()
    with pytest.raises(IndeterminateSystemError):
        net.solve_batch("gnc")
    net.add_arc(4, 99, np.array([1.0, 0.0, 0.0]), COV)
    net.update()  # joined: solvable again
    assert np.isfinite(net.estimate(99)).all()


def test_g2o_round_trips_through_gtsam(tmp_path):
    true, net = _square(np.random.default_rng(3), n=8)
    path = net.write_g2o(tmp_path / "n.g2o")
    graph, values = gtsam.readG2o(str(path), False)
    assert values.size() == 8 and graph.size() == 7
    poses, arcs = read_g2o(path)
    for p, T in net.estimates().items():
        np.testing.assert_allclose(poses[p], T, atol=1e-4)  # gtsam writes 6 digits
    np.testing.assert_allclose(arcs[0].cov, COV, rtol=1e-4)


# --- the map on simulated runs -------------------------------------------------------------


def _run(observations, config=MappingConfig(), finish=True) -> Mapper:
    m = Mapper(config)
    for o in observations:
        m.process(o)
    if finish:
        m.finish()
    return m


@pytest.fixture(scope="module")
def office():
    # A scan a metre: the route round the block in about a hundred views.
    obs = observations_of(resolve_world("office"), seed=0, step_m=1.0)
    return obs, _run(obs, finish=False)


@pytest.fixture(scope="module")
def office_saved(office, tmp_path_factory):
    path = tmp_path_factory.mktemp("office") / "map.json"
    save_map(office[1], path)
    return path


def test_office_closes_its_loop_with_centimetre_trajectory_and_corners(office, office_saved):
    obs, _ = office
    m = load_map(office_saved)
    m.finish()
    s = m.summary()
    assert s["loop_closures"] >= 1 and s["indeterminate"] is None
    stamps = np.array(m.trajectory.stamps_s)
    e = trajectory_errors(stamps, m.poses_world(), stamps, np.array([o.true_pose for o in obs]))
    assert e.ate_rmse_m < 0.05
    # The map's real corners, in the world frame by the same alignment, against the world's.
    world = resolve_world("office")
    vertices = np.vstack([o.vertices_xy for o in world.obstacles])
    xy, _, kinds = m.map.corners_world()
    real = transform_points(np.array(e.T_ref_est), xy[[k != "ending" for k in kinds]])
    d = np.min(np.linalg.norm(real[:, None, :] - vertices[None], axis=2), axis=1)
    near = d < 0.3  # a corner of the world, not a corner where a wall is occluded
    assert near.mean() > 0.8
    assert np.max(d[near]) < 0.05


def test_wrong_loop_closures_injected_leave_the_trajectory_within_5_cm(office, office_saved):
    obs, _ = office
    clean = load_map(office_saved)
    clean.finish()
    dirty = load_map(office_saved)
    ids = sorted(dirty.map.places)
    rng = np.random.default_rng(7)
    for _ in range(3):
        a, b = rng.choice(ids, size=2, replace=False)
        dirty.map.add_arc(
            Arc(int(a), int(b), rng.uniform(-2, 2, 3), np.diag([1e-4, 1e-4, 1e-5]), "corners", True)
        )
    dirty.map.update()
    dirty.finish()
    assert dirty.summary()["rejected_loop_closures"] >= 3
    diff = np.hypot(*(dirty.poses_world()[:, :2] - clean.poses_world()[:, :2]).T)
    assert np.max(diff) < 0.05


def test_save_reload_continue_equals_one_run_straight_through(office, office_saved, tmp_path):
    obs, _ = office
    full = load_map(office_saved)  # the run straight through, before its offline solve
    full.finish()
    half = len(obs) // 2
    first = _run(obs[:half])
    save_map(first, tmp_path / "half.json")
    again = load_map(tmp_path / "half.json")
    np.testing.assert_array_equal(again.poses_world(), first.poses_world())
    for o in obs[half:]:
        again.process(o)
    again.finish()
    assert again.summary()["places"] == full.summary()["places"]
    assert np.max(np.abs(again.poses_world() - full.poses_world())[:, :2]) < 1e-3


def test_a_saved_map_gives_the_same_derived_products(office_saved, tmp_path):
    a = load_map(office_saved)
    save_map(a, tmp_path / "again.json")
    b = load_map(tmp_path / "again.json")
    np.testing.assert_array_equal(a.map.corners_world()[0], b.map.corners_world()[0])
    np.testing.assert_array_equal(a.poses_world(), b.poses_world())
    doc = json.loads((tmp_path / "again.json").read_text())
    assert doc["format"] == "diktiometric-map" and doc["version"] == 2


def test_a_saved_map_continues_with_the_options_it_was_built_with(tmp_path):
    obs = observations_of(resolve_world("corridor"), seed=0)[:12]
    paper = _run(obs, MappingConfig.paper(), finish=False)
    save_map(paper, tmp_path / "paper.json")
    assert load_map(tmp_path / "paper.json").config == MappingConfig.paper()
    assert load_map(tmp_path / "paper.json", MappingConfig.paper()).tracking is None
    with pytest.raises(ConfigError, match="other options.*policy.max_place_extent_m"):
        load_map(tmp_path / "paper.json", MappingConfig())
    doc = json.loads((tmp_path / "paper.json").read_text())
    doc["options"]["policy"]["max_place_width_m"] = 1.0
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ConfigError, match="options.policy.max_place_width_m: no such option"):
        load_map(tmp_path / "bad.json")


def test_corridor_is_a_chain_of_places_without_false_closure():
    obs = observations_of(resolve_world("corridor"), seed=0)
    m = _run(obs)
    s = m.summary()
    assert s["places"] >= 10
    assert sum(s["arcs"].values()) == s["places"] - 1  # one arc into every place but the first
    true = {o.index: o.true_pose for o in obs}
    for k, a in enumerate(m.map.arcs):
        if a.loop and k not in m.map.rejected_loops:
            src, dst = m.map.places[a.source], m.map.places[a.target]
            T = between(true[src.keyframes[0]], true[dst.keyframes[0]])
            assert np.hypot(*(a.T_source_target[:2] - T[:2])) < 0.1


def test_a_log_where_nothing_matches_still_yields_a_chain_of_places():
    angles = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    obs = []
    for k in range(8):
        odom = np.array([0.5 * k, 0.0, 0.1 * k])
        scan = LaserScan(angles, np.full(90, np.inf), 10.0)  # no echo at all
        obs.append(Observation(k, float(k), odom, scan))
    m = _run(obs)
    s = m.summary()
    assert s["places"] == 8 and s["arcs"] == {"corners": 0, "icp": 0, "odometry": 7}
    np.testing.assert_allclose(m.poses_world(), np.array([o.odom_pose for o in obs]), atol=1e-6)


def test_the_papers_policy_keeps_odometric_arcs():
    obs = observations_of(resolve_world("corridor"), seed=0)[:40]
    m = _run(obs, MappingConfig.paper())
    s = m.summary()
    assert s["arcs"]["corners"] == 0 and s["arcs"]["icp"] == 0 and s["arcs"]["odometry"] >= 1
    assert s["new_place_reasons"].get("place extent", 0) == 0


def test_corners_stay_in_their_place_frame(office_saved):
    m = load_map(office_saved)
    p = m.map.places[3]
    before = p.view.corners_xy.copy()
    m.finish()
    np.testing.assert_array_equal(p.view.corners_xy, before)
    xy, ids, _ = m.map.corners_world()
    np.testing.assert_allclose(
        xy[ids == 3], transform_points(m.map.T_world_place(3), before), atol=1e-12
    )


def test_laser_grid_is_free_along_beams_and_occupied_at_echoes(tmp_path):
    from diktiometric.map.laser_grid import laser_grid
    from diktiometric.sonmap.occupancy import read_map_server, write_map_server

    # A robot at the centre of a 4 m square room: every beam ends on a wall 2 m away or more.
    angles = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    c, s = np.abs(np.cos(angles)), np.abs(np.sin(angles))
    ranges = 2.0 / np.maximum(c, s)
    scan = LaserScan(angles, ranges, 10.0)
    grid = laser_grid([scan] * 5, np.zeros((5, 3)), resolution_m=0.05)
    p = grid.probability()
    rows, cols = grid.spec.cell_of(np.array([[1.0, 0.3], [2.0, 0.3], [-2.0, -1.0], [0.0, 1.99]]))
    assert p[rows[0], cols[0]] < 0.3  # inside the room: free
    assert p[rows[1], cols[1]] > 0.7 and p[rows[2], cols[2]] > 0.7  # on a wall: occupied
    # each scan counts a cell once however many of its beams cross it, an echo's cell not as free
    L = grid.logodds
    assert np.isclose(L[rows[0], cols[0]], 5 * -0.4) and np.isclose(L[rows[1], cols[1]], 5 * 0.9)
    loaded = read_map_server(write_map_server(grid, tmp_path))
    assert loaded.occupancy().shape == grid.spec.shape
