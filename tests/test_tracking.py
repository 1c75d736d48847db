"""The tracking map (diktiometric/map/tracking.py) and how the map builder uses it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from diktiometric.lasmap.matching.scan_to_map import PlaceMap
from diktiometric.map.mapping import Mapper, MappingConfig
from diktiometric.map.tracking import TrackingConfig, grow, replay
from diktiometric.runners.simulate import observations_of
from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.world import resolve_world


def test_a_cloud_grown_batch_by_batch_replays_to_the_same_points_and_normals():
    rng = np.random.default_rng(3)
    cloud, sizes = PlaceMap(0.05), []
    for k in range(6):  # overlapping arcs of a circle: later batches change earlier neighbourhoods
        a = rng.uniform(0, 2 * np.pi, 200)
        grow(cloud, sizes, np.column_stack([np.cos(a), np.sin(a)]) * (2 + 0.1 * k))
    again = replay(0.05, cloud.points_xy, sizes)
    np.testing.assert_array_equal(again.points_xy, cloud.points_xy)
    np.testing.assert_array_equal(again.normals_xy, cloud.normals_xy)
    # normals recomputed at once would differ: the batches are what keeps them
    once = PlaceMap(0.05)
    once.add(cloud.points_xy)
    assert not np.array_equal(once.normals_xy, cloud.normals_xy)
    with pytest.raises(ValueError, match="do not fit"):
        replay(0.05, cloud.points_xy, [*sizes[:-1], len(cloud.points_xy) + 1])


def test_bad_tracking_settings_are_errors():
    with pytest.raises(ConfigError, match="extent_m"):
        TrackingConfig(extent_m=0.0)
    with pytest.raises(ConfigError, match="drift_xy_per_m"):
        TrackingConfig(drift_xy_per_m=-0.01)
    d = TrackingConfig().drift_cov(10.0)
    np.testing.assert_allclose(np.sqrt(np.diag(d)), [0.11, 0.11, np.deg2rad(1.2)])


def _run(observations, config=MappingConfig()) -> Mapper:
    m = Mapper(config)
    for o in observations:
        m.process(o)
    return m


@pytest.fixture(scope="module")
def corridor():
    return observations_of(resolve_world("corridor"), seed=0)


def test_tracked_arcs_and_a_tracking_map_that_moves_with_the_robot(corridor):
    m = _run(corridor)
    s = m.summary()
    assert s["arcs"]["icp"] > s["arcs"]["odometry"] + s["arcs"]["corners"]
    # a corridor fixes nothing along itself: those fits place the view (odometry holding the
    # axis) but merge no corners, they open places
    assert s["new_place_reasons"].get("degenerate fit", 0) > 10
    tr = m.tracking
    assert tr is not None and tr.anchor_id > 0  # anchored anew as the robot went on
    # the current place's frame is known in the tracking map, the robot within reach of it
    T = tr.T_anchor_key(m.robot.place_id, m.robot.T_place_key)
    assert np.hypot(*T[:2]) < TrackingConfig().extent_m + 2.0
    paper = _run(corridor[:30], MappingConfig.paper())
    assert paper.tracking is None and paper.summary()["arcs"]["icp"] == 0


def test_a_slip_opens_a_place_by_odometry_and_a_fresh_tracking_map(corridor):
    """A scan whose echoes are garbage cannot be tracked: that keyframe opens a new place, its
    arc from odometry (or its corners), and tracking restarts from it alone."""
    obs = list(corridor[:40])
    k = 25
    scan = obs[k].scan
    rng = np.random.default_rng(0)
    ranges = rng.uniform(0.3, 0.9 * scan.max_range_m, len(scan.angles_rad))
    obs[k] = dataclasses.replace(obs[k], scan=dataclasses.replace(scan, ranges_m=ranges))
    m = _run(obs[: k + 1])
    s = m.summary()
    assert s["new_place_reasons"].get("tracking", 0) >= 1
    last = m.steps[-1]
    assert last.action == "new_place" and last.reason.startswith("tracking:")
    assert last.arc_kind in ("odometry", "corners")
    assert m.tracking.anchor_id == last.place_id and len(m.tracking.sizes) == 1
    assert m.map.places[last.place_id].cloud_sizes == [len(m.map.places[last.place_id].cloud)]


def test_a_turn_whose_odometry_is_tens_of_degrees_off_is_still_tracked():
    """Odometry's heading after a turn can be far past one fit's basin (the simulated robot's
    first U-turn in the office, seed 1, was 74° off): the fit refused from the prediction is
    found again from headings within 3σ of it, instead of a doubt whose odometric arc would
    turn the whole map after it."""
    obs = list(observations_of(resolve_world("office"), seed=0)[:38])
    k = 37  # a 90° turn at the corridor's end
    off = np.deg2rad(50.0)
    delta = between(obs[k - 1].odom_pose, obs[k].odom_pose)
    delta[2] += off
    obs[k] = dataclasses.replace(obs[k], odom_pose=compose(obs[k - 1].odom_pose, delta))
    m = _run(obs)
    last = m.steps[-1]
    assert not last.reason.startswith("tracking:"), last
    # the turn itself is right (the corridor before it drifts along itself, not this step)
    T_est = between(m.poses_world()[-2], m.poses_world()[-1])
    T_true = between(obs[k - 1].true_pose, obs[k].true_pose)
    e = between(T_true, T_est)
    assert np.hypot(e[0], e[1]) < 0.02 and abs(e[2]) < np.deg2rad(1.0), e
    # without the search the same keyframe is a doubt, placed by odometry
    no_search = dataclasses.replace(MappingConfig().tracking, search_sigmas=0.0)
    other = _run(obs, MappingConfig(tracking=no_search))
    assert other.steps[-1].reason.startswith("tracking:")


def test_a_fit_counts_only_where_the_prediction_allows_its_position():
    """The tracking fit's agreement gate (mapping._agrees): a fit that slid 2 m from a
    prediction sure to centimetres (a corridor's alias) is refused; one whose heading is far
    from the prediction's but whose position agrees is kept (a turn's odometry can be tens of
    degrees off); a refused fit never counts; without the gate any accepted fit does."""
    from diktiometric.lasmap.matching.scan_to_map import ACCEPTED, REFUSED, ScanToMapResult
    from diktiometric.map.mapping import _agrees, _Registered

    T0a = np.array([1.0, 2.0, 0.3])
    P0a = np.diag([0.05**2, 0.05**2, np.deg2rad(10.0) ** 2])
    cov = np.diag([0.01**2, 0.01**2, np.deg2rad(0.5) ** 2])

    def fit(x, y, th, status=ACCEPTED):
        res = ScanToMapResult(status, np.array([x, y, th]), cov, 0.9, 0.01, 0.04, 5)
        return _Registered(res, cov)

    chi2 = TrackingConfig().agree_chi2
    assert not _agrees(fit(3.0, 2.0, 0.3), T0a, P0a, chi2)  # 2 m along x
    assert _agrees(fit(1.05, 2.03, 0.3 + np.deg2rad(30.0)), T0a, P0a, chi2)
    assert not _agrees(fit(1.0, 2.0, 0.3, REFUSED), T0a, P0a, chi2)
    assert _agrees(fit(3.0, 2.0, 0.3), T0a, P0a, None)
    # refused only as degenerate (a corridor), its free axis held by the prediction: it counts
    res = ScanToMapResult(REFUSED, np.array([1.02, 2.0, 0.3]), cov, 0.9, 0.01, 0.001, 5)
    assert _agrees(_Registered(res, cov, "degenerate: ..."), T0a, P0a, chi2)
    with pytest.raises(ConfigError):
        TrackingConfig(agree_chi2=0.0)


def test_a_corridor_fit_far_from_the_predicted_heading_is_found_by_the_search(corridor):
    """In a corridor every fit is degenerate (nothing fixes the axis): the heading search keeps
    such a fit too, the prediction's position holding the axis, so a turn whose odometry is
    50° off (the corridor explored with seed 3: a 135° turn measured as 76°) is tracked, not a
    doubt whose odometric arc would turn the rest of the map."""
    obs = list(corridor[:31])
    k = 30  # mid-corridor: the fit from the true heading is degenerate
    delta = between(obs[k - 1].odom_pose, obs[k].odom_pose)
    delta[2] += np.deg2rad(50.0)
    obs[k] = dataclasses.replace(obs[k], odom_pose=compose(obs[k - 1].odom_pose, delta))
    m = _run(obs)
    last = m.steps[-1]
    assert last.reason.startswith("degenerate fit"), last
    T_est = between(m.poses_world()[-2], m.poses_world()[-1])
    T_true = between(obs[k - 1].true_pose, obs[k].true_pose)
    e = between(T_true, T_est)
    assert np.hypot(e[0], e[1]) < 0.03 and abs(e[2]) < np.deg2rad(0.5), e


def test_a_fit_flipping_between_two_poses_has_converged(corridor, monkeypatch):
    """Gauss–Newton against the tracking map can end in a cycle, nearest neighbours flipping
    between two sets and the pose between two points a millimetre apart (the corridor explored
    with seed 2: a fit with 100 % inliers at 8 mm RMSE refused as unconverged, the odometry's
    5.8° left in the map): that fixed point has converged, at the cycle's midpoint."""
    from diktiometric.lasmap.matching import scan_to_map
    from diktiometric.map import mapping

    pairs = []

    def both(scan, cloud, T, config, prior_information=None, **kw):
        res = scan_to_map.register_scan(scan, cloud, T, config, prior_information, **kw)
        endless = dataclasses.replace(config, cycle_m=0.0, cycle_rad=0.0)
        again = scan_to_map.register_scan(scan, cloud, T, endless, prior_information, **kw)
        pairs.append((res, again))
        return res

    m = _run(corridor[:16])
    monkeypatch.setattr(mapping, "register_scan", both)
    m.process(corridor[16])  # its first fit cycles (found by running the fixture)
    res, endless = pairs[0]
    cfg = mapping.MappingConfig().registration
    budget = cfg.coarse_iterations * (len(cfg.gates_m) - 1) + cfg.max_iterations
    assert not endless.converged and endless.iterations == budget
    assert res.converged and res.iterations < budget
    e = between(endless.T_place_scan, res.T_place_scan)
    assert np.hypot(e[0], e[1]) < cfg.cycle_m and abs(e[2]) < cfg.cycle_rad
    assert res.inlier_fraction > 0.9 and res.rmse_m < 0.02


def test_no_corners_loop_between_two_places_of_one_tracking_map():
    """Two places of one tracking map are related by fits against the same points; a corners
    loop between them measures that again, less precisely, and pulls the chain towards its
    error: such loops are sought by scan registration alone. The simulated figure-3 route then
    stays within 12 mm and 0.18° of the truth; with corners loops there
    (``corner_loops_within_map``) it is off by 16 mm and 0.21°."""
    obs = list(observations_of(resolve_world("fig3"), seed=0))

    def worst(config):
        m = _run(obs, config)
        P, T = m.poses_world(), [o.true_pose for o in obs]
        pairs = zip(T, P, strict=True)
        e = np.array([between(between(T[0], t), between(P[0], p)) for t, p in pairs])
        return float(np.max(np.hypot(e[:, 0], e[:, 1]))), float(np.max(np.abs(e[:, 2])))

    xy_m, th_rad = worst(MappingConfig())
    assert xy_m < 0.012 and th_rad < np.deg2rad(0.18), (xy_m, np.rad2deg(th_rad))
    within = dataclasses.replace(MappingConfig().tracking, corner_loops_within_map=True)
    xy_within_m, th_within_rad = worst(MappingConfig(tracking=within))
    assert xy_within_m > 1.4 * xy_m and th_within_rad > th_rad


def test_a_fit_with_few_inliers_is_doubted_and_the_headings_searched(tmp_path, monkeypatch):
    """The office explored with seed 6 turns on the spot twice at its start: odometry then
    puts the robot 0.6 m and 73° from where it stands (σ 24°), and the fit from there lands in
    the 90° alias of the square junction with half its points matched. Doubted for its few
    inliers, the headings are searched and the true pose, with nearly all of them, wins;
    without the doubt the keyframe opens a place turned 90°, and so is every place after it."""
    import diktiometric.map.mapping as mapping
    from diktiometric.map.persistence import load_map
    from diktiometric.runners.explore import ExploreConfig, explore_run
    from sensors.geometry import wrap_angle

    world = resolve_world("office")

    def heading_error_deg(out) -> float:
        """The third keyframe's heading in the map (the robot stands where it started)."""
        explore_run(world, tmp_path / out, ExploreConfig(seed=6, max_cycles=3))
        m = load_map(tmp_path / out / "map.json")
        frames = m.world_frames(np.array([1.0, 1.0, 0.0]))
        place = next(p for p in m.places if 2 in p.keyframes)
        T = compose(frames[place.id], place.view_poses[place.keyframes.index(2)])
        return float(np.rad2deg(wrap_angle(T[2])))

    assert abs(heading_error_deg("doubt")) < 1.0
    monkeypatch.setattr(mapping, "_doubted", lambda fit, tc: False)
    assert abs(heading_error_deg("trusted")) > 80.0
    with pytest.raises(ConfigError, match="search_below_inliers"):
        TrackingConfig(search_below_inliers=1.5)


def test_a_place_a_degenerate_fit_opened_is_loose():
    """Along a corridor a degenerate fit's frame stands where odometry put it: a view tracked
    against the points would sit in that place off by the frame's error, so no view is merged
    into such a place (the office's corridor leg, where the next fit fixes the axis again), and
    the tracking map is not anchored anew at one (``loose_places``, exploration's)."""
    m = Mapper(MappingConfig(tracking=TrackingConfig(loose_places=True)))
    anchors = set()
    for o in observations_of(resolve_world("office"), seed=0):
        m.process(o)
        anchors.add(m.tracking.anchor_id)
    opened = {s.place_id for s in m.steps if s.reason.startswith("degenerate fit")}
    merged = {s.place_id for s in m.steps if s.action == "merged"}
    assert len(opened) >= 3 and merged and not opened & merged
    assert m.refusals.get("loose frame", 0) >= 1  # a located view kept out of one
    assert len(anchors) > 1 and not anchors & opened
    assert m.tracking.loose <= opened
