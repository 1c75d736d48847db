"""Scan-to-place registration: known displacements, a corridor's axis, honest covariances."""

from __future__ import annotations

import numpy as np
import pytest

from diktiometric.lasmap.matching.scan_to_map import (
    SLIDE_STEPS_M,
    PlaceMap,
    ScanToMapConfig,
    normals_of,
    register_scan,
)
from sensors.errors import ConfigError
from sensors.geometry import between, compose, transform_points, wrap_angle
from sensors.laser import Laser, LaserConfig
from sensors.world import world_from_dict

# A room with a nook and a pillar: every direction is fixed.
ROOM = [[0, 0], [8, 0], [8, 3], [9, 3], [9, 6], [4, 6], [4, 5], [0, 5]]
PILLAR = [[5.0, 2.0], [5.5, 2.0], [5.5, 2.4], [5.0, 2.4]]
# A long featureless corridor along x: nothing fixes x.
CORRIDOR = [[-30, 0], [30, 0], [30, 2], [-30, 2]]
# A 180° laser as on the real logs, 1° apart.
LASER = LaserConfig(
    n_beams=181, max_range_m=20.0, range_sigma_m=0.01, angle_sigma_rad=0.0, field_of_view_rad=np.pi
)


def _world(outline, *extra):
    obstacles = [{"material": "wall", "polyline": outline + outline[:1]}]
    obstacles += [{"material": "wall", "polygon": p} for p in extra]
    start = np.mean(outline, axis=0).tolist() + [0.0]
    start[1] = 1.0
    return world_from_dict(
        {"name": "t", "robot": {"start": start, "radius": 0.1}, "obstacles": obstacles}
    )


def _points(laser: Laser, T_world_robot, rng) -> np.ndarray:
    return laser.scan(np.asarray(T_world_robot, float), rng).points_sensor_xy()


def _place(laser, poses, rng, voxel_m=0.05) -> PlaceMap:
    """A place whose frame is the world's, from scans at ``poses``."""
    place = PlaceMap(voxel_m)
    for T in poses:
        place.add(transform_points(T, _points(laser, T, rng)))
    return place


ROOM_VIEWS = [[2.0, 2.0, 0.0], [3.0, 2.5, 1.6], [6.0, 2.0, 2.5], [2.5, 3.0, -1.6]]


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_recovers_a_known_pose_from_a_prior_0p3_m_and_10_deg_off(seed):
    rng = np.random.default_rng(seed)
    laser = Laser(_world(ROOM, PILLAR), LASER)
    place = _place(laser, ROOM_VIEWS, rng)
    T_true = np.array(
        [3.5 + rng.uniform(-0.3, 0.3), 2.5 + rng.uniform(-0.3, 0.3), rng.uniform(-np.pi, np.pi)]
    )
    scan = _points(laser, T_true, rng)
    direction = rng.uniform(0, 2 * np.pi)
    prior = T_true + [
        0.3 * np.cos(direction),
        0.3 * np.sin(direction),
        np.deg2rad(10.0) * rng.choice([-1, 1]),
    ]
    res = register_scan(scan, place, prior)  # the default gates, 0.5 → 0.2 → 0.1 m
    assert res.accepted, res.reason
    err = between(T_true, res.T_place_scan)
    assert np.hypot(err[0], err[1]) < 0.01
    assert abs(np.rad2deg(err[2])) < 0.1
    assert res.inlier_fraction > 0.9 and res.rmse_m < 0.02


def test_far_prior_fails_without_the_search_and_succeeds_with_it():
    rng = np.random.default_rng(7)
    laser = Laser(_world(ROOM, PILLAR), LASER)
    place = _place(laser, ROOM_VIEWS, rng)
    T_true = np.array([4.0, 2.2, 0.4])
    scan = _points(laser, T_true, rng)
    prior = T_true + [0.5, -0.4, np.deg2rad(-12.0)]
    plain = register_scan(scan, place, prior, ScanToMapConfig(gates_m=(0.2, 0.1)))
    searched = register_scan(
        scan,
        place,
        prior,
        ScanToMapConfig(
            gates_m=(0.2, 0.1), search="always", search_xy_m=0.6, search_theta_rad=np.deg2rad(15)
        ),
    )
    assert searched.searched and searched.accepted, searched.reason
    err = between(T_true, searched.T_place_scan)
    assert np.hypot(err[0], err[1]) < 0.01 and abs(np.rad2deg(err[2])) < 0.1
    plain_err = between(T_true, plain.T_place_scan)
    assert not plain.accepted or np.hypot(plain_err[0], plain_err[1]) > 0.05


def test_corridor_along_its_axis_is_refused_as_degenerate():
    rng = np.random.default_rng(1)
    laser = Laser(_world(CORRIDOR), LASER)
    place = _place(laser, [[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]], rng)
    T_true = np.array([0.25, 1.0, 0.02])
    res = register_scan(_points(laser, T_true, rng), place, T_true + [0.2, 0.05, 0.02])
    assert not res.accepted
    assert "degenerate" in res.reason and "(+1.00, +0.00)" in res.reason
    assert res.information_ratio < 0.02
    # across the corridor and in angle the fit is still fixed
    assert abs(res.T_place_scan[1] - T_true[1]) < 0.01
    assert abs(wrap_angle(res.T_place_scan[2] - T_true[2])) < np.deg2rad(0.2)


def test_the_odometric_prior_holds_the_corridor_axis():
    rng = np.random.default_rng(2)
    laser = Laser(_world(CORRIDOR), LASER)
    place = _place(laser, [[0.0, 1.0, 0.0], [0.5, 1.0, 0.0]], rng)
    T_true = np.array([0.25, 1.0, 0.0])
    prior = T_true + [0.03, 0.1, 0.03]
    info = np.diag([1 / 0.05**2, 1 / 0.2**2, 1 / 0.1**2])
    res = register_scan(_points(laser, T_true, rng), place, prior, prior_information=info)
    # along the axis the estimate stays near the prior; across it the walls win
    assert abs(res.T_place_scan[0] - prior[0]) < 0.01
    assert abs(res.T_place_scan[1] - T_true[1]) < 0.01


def test_covariance_is_consistent_over_seeded_trials():
    """NEES of the scan-frame error against the reported covariance: mean ≈ 3 (3 dof)."""
    laser = Laser(_world(ROOM, PILLAR), LASER)
    rng = np.random.default_rng(11)
    # a place sampled much more densely than the scan, so the place's own noise is small
    place = _place(laser, ROOM_VIEWS + [[4.0, 1.5, 0.8], [7.0, 4.0, 3.0]], rng, voxel_m=0.01)
    nees = []
    for _ in range(60):
        T_true = np.array([rng.uniform(2.5, 4.5), rng.uniform(1.5, 3.5), rng.uniform(-3, 3)])
        res = register_scan(_points(laser, T_true, rng), place, T_true + rng.normal(0, 0.05, 3))
        assert res.accepted, res.reason
        e = between(res.T_place_scan, T_true)  # ξ in T_est · Exp(ξ) = T_true, scan frame
        nees.append(e @ np.linalg.solve(res.cov, e))
    mean = float(np.mean(nees))
    assert 1.5 < mean < 6.0, mean  # χ²(3) mean 3; a 10× over-confident estimate gives ~30


def test_place_map_keeps_one_point_a_voxel_and_normals_face_the_wall():
    place = PlaceMap(voxel_m=0.1)
    x = np.linspace(0.0, 2.0, 201)
    wall = np.column_stack([x, np.full_like(x, 1.0)])
    assert place.add(wall) == 21 or place.add(wall) >= 20
    n_before = len(place)
    assert place.add(wall + [0.01, 0.0]) == 0  # the same cells
    assert len(place) == n_before
    n = place.normals_xy
    assert np.allclose(np.abs(n[:, 1]), 1.0, atol=1e-6)
    assert len(place.within([1.0, 1.0], 0.25)) in (5, 6)
    assert normals_of(np.zeros((0, 2)), place.tree, 8).shape == (0, 2)


def test_too_few_points_and_bad_settings_are_refused():
    place = PlaceMap()
    res = register_scan(np.zeros((5, 2)), place, np.zeros(3))
    assert not res.accepted and "too few points" in res.reason
    with pytest.raises(ConfigError, match="gates_m"):
        ScanToMapConfig(gates_m=())
    with pytest.raises(ConfigError, match="voxel_m"):
        PlaceMap(voxel_m=0.0)


def test_a_chain_of_scans_in_a_place_stays_on_the_true_path():
    """Scan after scan, each registered to the place and added to it, from a drifting prior."""
    rng = np.random.default_rng(4)
    laser = Laser(_world(ROOM, PILLAR), LASER)
    truth = [np.array([1.5 + 0.25 * k, 1.5 + 0.1 * k, 0.1 * k]) for k in range(20)]
    place = PlaceMap()
    place.add(transform_points(truth[0], _points(laser, truth[0], rng)))
    est = truth[0]
    for a, b in zip(truth[:-1], truth[1:], strict=True):
        odom = between(a, b) + [0.05, -0.03, np.deg2rad(3.0)]  # a biased wheel odometry
        scan = _points(laser, b, rng)
        res = register_scan(scan, place, compose(est, odom))
        assert res.accepted, res.reason
        est = res.T_place_scan
        place.add(transform_points(est, scan))
    err = between(truth[-1], est)
    assert np.hypot(err[0], err[1]) < 0.02 and abs(np.rad2deg(err[2])) < 0.2


def test_sealed_batches_read_late_give_the_cloud_of_a_flush_after_each():
    rng = np.random.default_rng(4)
    batches = [rng.uniform(-3, 3, (60 + 10 * k, 2)) for k in range(5)]
    eager, lazy = PlaceMap(0.05), PlaceMap(0.05)
    for b in batches:
        eager.add(b)
        assert len(eager.points_xy) == len(eager)  # a flush after each batch
        lazy.add_batch(b)
    lazy.add_batch(batches[0])  # no new cell: an empty batch
    assert len(lazy) == len(eager)
    assert np.array_equal(lazy.points_xy, eager.points_xy)
    assert np.array_equal(lazy.normals_xy, eager.normals_xy)
    # Not the same as one flush of everything: a batch's normals are the map's after it.
    once = PlaceMap(0.05)
    for b in batches:
        once.add(b)
    assert not np.array_equal(once.normals_xy, eager.normals_xy)


def _stepped_corridor(rng, spacing_m: float) -> np.ndarray:
    """Points of a corridor along x (walls y = −1 and y = 1, x in [−6, 6], 1 cm rough), its
    upper wall stepping back to y = 1.5 beyond x = 1: only the step's face fixes x."""
    x = np.arange(-6.0, 6.0, spacing_m) + rng.uniform(0.0, spacing_m)
    lower = np.column_stack([x, -1.0 + rng.normal(0.0, 0.01, len(x))])
    upper = np.column_stack([x, np.where(x < 1.0, 1.0, 1.5) + rng.normal(0.0, 0.01, len(x))])
    y = np.arange(1.0, 1.5, spacing_m)
    face = np.column_stack([1.0 + rng.normal(0.0, 0.01, len(y)), y])
    return np.vstack([lower, upper, face])


def _stepped_corridor_fits(config: ScanToMapConfig) -> tuple[np.ndarray, np.ndarray]:
    """Seeded fits in the stepped corridor (a dense place, a sparser scan 4 m round the robot):
    each one's |error along x| over its reported σ along x, and its information ratio."""
    T_true = np.array([0.3, 0.1, 0.02])
    z, ratio = [], []
    for seed in range(20):
        rng = np.random.default_rng(seed)
        place = PlaceMap(0.05)
        place.add(_stepped_corridor(rng, 0.01))
        pts = _stepped_corridor(rng, 0.03)
        pts = pts[np.hypot(*(pts - T_true[:2]).T) < 4.0]
        scan = transform_points(between(T_true, np.zeros(3)), pts)
        res = register_scan(scan, place, T_true + [0.04, -0.02, 0.01], config)
        # the tangent's frame is the scan's, 0.02 rad from the corridor's: x is x
        z.append((res.T_place_scan[0] - T_true[0]) / np.sqrt(res.cov[0, 0]))
        ratio.append(res.information_ratio)
    return np.abs(np.array(z)), np.array(ratio)


def test_the_slide_covers_a_near_degenerate_corridor_fit_along_its_axis():
    """Gauss–Newton's σ along the corridor counts the rough walls' normals as information and
    is over-confident; the slide's (the cost re-matched ±L along the axis) covers the error."""
    z_gn, ratio_gn = _stepped_corridor_fits(ScanToMapConfig())
    z, ratio = _stepped_corridor_fits(ScanToMapConfig(slide_steps_m=SLIDE_STEPS_M))
    # calibrated: median |z| 0.67, 95 % within 2σ
    assert np.median(z_gn) > 1.2 and np.mean(z_gn < 2) < 0.8, z_gn
    assert np.median(z) < 0.9 and np.mean(z < 2) >= 0.85, z
    # the honest ratio is lower: fits Gauss–Newton would accept (over 0.02) are degenerate
    assert np.all(ratio <= ratio_gn + 1e-12) and np.min(ratio_gn) > 0.02 > np.max(ratio)


def test_a_held_free_axis_is_the_prior_s_whatever_the_ratio():
    """Registered again with the prediction holding the axis the slide found free, the fit
    stands where the prior put it along the corridor, though Gauss–Newton's ratio is over
    0.02 (its walls' normals would pull it); across the corridor the walls still decide."""
    rng = np.random.default_rng(3)
    place = PlaceMap(0.05)
    place.add(_stepped_corridor(rng, 0.01))
    T_true = np.array([0.3, 0.1, 0.02])
    pts = _stepped_corridor(rng, 0.03)
    scan = transform_points(between(T_true, np.zeros(3)), pts[np.hypot(*(pts - T_true[:2]).T) < 4])
    prior = T_true + [0.03, 0.04, 0.01]
    info = np.diag([1 / 0.05**2, 1 / 0.05**2, 1 / 0.05**2])
    held = register_scan(scan, place, prior, prior_information=info, hold_free_axis=True)
    assert abs(held.T_place_scan[0] - prior[0]) < 0.003
    assert abs(held.T_place_scan[1] - T_true[1]) < 0.005
    with pytest.raises(ConfigError, match="hold_free_axis"):
        register_scan(scan, place, prior, hold_free_axis=True)
