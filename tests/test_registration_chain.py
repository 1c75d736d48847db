"""The registration experiment on tiny seeded scenes: chains, places, the pose graph."""

import numpy as np
import pytest

from diktiometric.evaluation.registration_chain import (
    Arc,
    ChainConfig,
    optimise_places,
    run_chain,
    with_overrides,
)
from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.laser import Laser, LaserConfig
from sensors.odometry import Odometry, OdometryConfig
from sensors.types import Observation
from sensors.world import world_from_dict

# A loop round a block: a corridor ring 2 m wide with nooks, so registration is well posed.
OUTER = [[0, 0], [12, 0], [12, 9], [7, 9], [7, 10], [5, 10], [5, 9], [0, 9]]
INNER = [[2, 2], [10, 2], [10, 7], [6, 7], [6, 6.5], [4, 6.5], [4, 7], [2, 7]]
LASER = LaserConfig(
    n_beams=181, max_range_m=15.0, range_sigma_m=0.01, angle_sigma_rad=0.0, field_of_view_rad=np.pi
)


def _log(seed: int) -> list[Observation]:
    world = world_from_dict(
        {
            "name": "ring",
            "robot": {"start": [1.0, 1.0, 0.0], "radius": 0.1},
            "obstacles": [
                {"material": "wall", "polygon": OUTER},
                {"material": "wall", "polygon": INNER},
            ],
        }
    )
    laser = Laser(world, LASER)
    rng = np.random.default_rng(seed)
    corners = [[1.0, 1.0], [11.0, 1.0], [11.0, 8.0], [1.0, 8.0], [1.0, 1.0], [6.0, 1.0]]
    truth = []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        a, b = np.array(a), np.array(b)
        heading = np.arctan2(*(b - a)[::-1])
        n = int(np.hypot(*(b - a)) / 0.3)
        truth += [np.array([*(a + (b - a) * k / n), heading]) for k in range(n)]
    odometry = Odometry(OdometryConfig(scale_bias=0.03, rot_bias=0.05), truth[0])
    obs = []
    for i, T in enumerate(truth):
        odom = truth[0].copy() if i == 0 else odometry.update(between(truth[i - 1], T), rng)
        obs.append(Observation(i, 0.2 * i, odom.copy(), laser.scan(T, rng), None, T))
    return obs


def _reference(obs):
    return np.array([o.stamp_s for o in obs]), np.array([o.true_pose for o in obs])


def test_scan_to_place_with_loop_closure_follows_the_true_path():
    obs = _log(0)
    ref = _reference(obs)
    odo = run_chain(obs, ChainConfig(method="odometry"), ref)
    closed = run_chain(
        obs,
        ChainConfig(place_extent_m=4.0, seed_radius_m=4.0, loop_closure=True, loop_min_gap=2),
        ref,
    )
    assert odo.errors.ate_rmse_m > 0.3  # the biased odometry drifts
    assert closed.errors.rpe_trans_mean_m < 0.01 and closed.errors.rpe_rot_mean_deg < 0.2
    assert closed.arcs_by_kind()["loop"] >= 1
    assert closed.errors.ate_rmse_m < 0.03
    assert len(closed.T_world_place) > 4
    assert closed.summary()["places"] == len(closed.T_world_place)


def test_a_wrong_loop_arc_does_not_bend_the_places():
    """Four places round a square; odometric arcs biased, one right and one wrong loop arc."""
    truth = np.array([[0, 0, 0], [4, 0, np.pi / 2], [4, 4, np.pi], [0, 4, -np.pi / 2.0]])
    cov = np.diag([0.05**2, 0.05**2, np.deg2rad(2) ** 2])
    arcs = []
    for i in range(3):
        z = compose(between(truth[i], truth[i + 1]), [0.1, 0.0, np.deg2rad(2)])
        arcs.append(Arc(i, i + 1, z, cov, "registration"))
    tight = np.diag([0.01**2, 0.01**2, np.deg2rad(0.2) ** 2])
    arcs.append(Arc(0, 3, between(truth[0], truth[3]), tight, "loop"))
    start = np.array([truth[0]] + [np.zeros(3)] * 3)
    for i in range(3):
        start[i + 1] = compose(start[i], arcs[i].T_source_target)
    good, _ = optimise_places(start, arcs)
    wrong = Arc(0, 2, compose(between(truth[0], truth[2]), [1.5, -1.0, 0.5]), tight, "loop")
    with_wrong, weights = optimise_places(start, arcs + [wrong])
    np.testing.assert_allclose(with_wrong[:, :2], good[:, :2], atol=0.05)
    assert weights[-1] < 0.01 and weights[-2] > 0.5
    assert np.max(np.hypot(*(good[:, :2] - truth[:, :2]).T)) < 0.15  # the loop pulled it in


def test_overrides_and_bad_methods():
    c = with_overrides(ChainConfig(), **{"registration.huber_m": 0.05, "place_extent_m": 3.0})
    assert c.registration.huber_m == 0.05 and c.place_extent_m == 3.0
    with pytest.raises(ConfigError, match="method"):
        ChainConfig(method="magic")
    with pytest.raises(ConfigError, match="registration.hubr_m: no such setting"):
        with_overrides(ChainConfig(), **{"registration.hubr_m": 0.05})
    with pytest.raises(ConfigError, match="voxel_m: not a group"):
        with_overrides(ChainConfig(), **{"voxel_m.x": 1})
