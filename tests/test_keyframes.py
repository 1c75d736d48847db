"""Keyframes: thresholds of distance, turn and time; skipped odometry composed; every scan posed."""

import numpy as np
import pytest

from diktiometric.map.keyframes import (
    KeyframeConfig,
    KeyframeSelector,
    poses_of_all_scans,
    select_keyframes,
)
from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.types import LaserScan, Observation


def _scan() -> LaserScan:
    return LaserScan(np.linspace(-1, 1, 5), np.full(5, 2.0), 30.0)


def _log(steps, dt=0.2, no_scan=()):
    pose = np.zeros(3)
    out = [Observation(0, 0.0, pose, _scan())]
    for i, step in enumerate(steps, start=1):
        pose = compose(pose, np.asarray(step, float))
        out.append(Observation(i, i * dt, pose, None if i in no_scan else _scan()))
    return out


def test_distance_threshold_keeps_every_fourth_of_small_steps():
    obs = _log([[0.03, 0, 0]] * 12)
    keys = select_keyframes(obs, KeyframeConfig(0.1, 1.0, 100.0))
    assert [k.index for k in keys] == [0, 4, 8, 12]
    assert keys[1].skipped == (1, 2, 3)
    np.testing.assert_allclose(keys[1].T_prev_key, [0.12, 0, 0], atol=1e-12)


def test_turn_on_the_spot_and_time_make_keyframes():
    obs = _log([[0, 0, np.deg2rad(4)]] * 4 + [[0, 0, 0]] * 10, dt=1.0)
    keys = select_keyframes(obs, KeyframeConfig(0.1, np.deg2rad(7), 3.0))
    # 8° after two turns, 16° after four; then still: one every 3 s
    assert [k.index for k in keys] == [0, 2, 4, 7, 10, 13]


def test_observations_without_a_scan_are_skipped_and_composed():
    obs = _log([[0.2, 0.0, 0.1]] * 3, no_scan={2, 3})
    keys = select_keyframes(obs, KeyframeConfig(0.1, 1.0, 100.0))
    assert [k.index for k in keys] == [0, 1]
    assert KeyframeSelector().offer(Observation(0, 0.0, np.zeros(3))) is None


def test_increment_is_the_composition_of_the_skipped_odometry():
    rng = np.random.default_rng(3)
    steps = np.column_stack(
        [rng.uniform(0, 0.05, 30), rng.normal(0, 0.01, 30), rng.normal(0, 0.02, 30)]
    )
    obs = _log(steps)
    keys = select_keyframes(obs, KeyframeConfig(0.15, np.deg2rad(5), 100.0))
    assert 3 < len(keys) < 30
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        composed = np.zeros(3)
        for i in range(a.index + 1, b.index + 1):
            composed = compose(composed, steps[i - 1])
        np.testing.assert_allclose(b.T_prev_key, composed, atol=1e-12)


def test_poses_of_all_scans_follow_the_keyframes():
    obs = _log([[0.04, 0, 0.01]] * 10)
    keys = select_keyframes(obs, KeyframeConfig(0.1, 1.0, 100.0))
    T_world_key = np.array([compose([5.0, 1.0, 0.5], k.T_odom_robot) for k in keys])
    T_world_key[1] = compose(T_world_key[1], [0.0, 0.2, 0.0])  # a corrected keyframe
    poses = poses_of_all_scans(obs, keys, T_world_key)
    assert poses.shape == (11, 3)
    k1 = keys[1].index
    np.testing.assert_allclose(poses[k1], T_world_key[1])
    np.testing.assert_allclose(
        between(poses[k1], poses[k1 + 1]),
        between(obs[k1].odom_pose, obs[k1 + 1].odom_pose),
        atol=1e-12,
    )
    with pytest.raises(ConfigError, match="one pose per keyframe"):
        poses_of_all_scans(obs, keys, T_world_key[:-1])


def test_bad_thresholds_are_refused():
    with pytest.raises(ConfigError, match="min_distance_m"):
        KeyframeConfig(min_distance_m=-1.0)
