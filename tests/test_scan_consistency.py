import numpy as np
import pytest

from diktiometric.evaluation.scan_consistency import scan_consistency, self_registration
from sensors.errors import ConfigError
from sensors.geometry import between, inverse, transform_points


def _room_points(rng, n=400):
    """Points on the walls of a 6 m × 4 m room (world frame), 1 mm noise."""
    t = rng.uniform(0, 1, n)
    side = rng.integers(0, 4, n)
    x = np.where(side < 2, t * 6, np.where(side == 2, 0.0, 6.0))
    y = np.where(side == 0, 0.0, np.where(side == 1, 4.0, t * 4))
    return np.column_stack([x, y]) + rng.normal(0, 0.001, (n, 2))


def test_a_misplaced_scan_stands_out_and_the_others_stay_at_the_noise():
    rng = np.random.default_rng(3)
    T_true = np.array([[1.0, 1.0, 0.1], [2.0, 1.5, 0.5], [3.5, 2.0, -0.3], [4.5, 2.5, 1.0]])
    scans = [transform_points(inverse(T), _room_points(rng)) for T in T_true]
    assert np.all(scan_consistency(T_true, scans) < 0.01)
    T_bad = T_true.copy()
    T_bad[2] += [0.05, -0.04, np.deg2rad(1.0)]
    c = scan_consistency(T_bad, scans)
    assert c[2] > 0.03 and np.all(np.delete(c, 2) < c[2])
    # Against scans more than one apart only: scan 2 is still off scan 0's walls.
    c = scan_consistency(T_bad, scans, min_gap=1)
    assert c[2] > 0.04 and max(c[1], c[3]) < 0.02  # one other scan: its points ~2.5 cm apart
    assert np.all(np.isnan(scan_consistency(T_bad, scans, min_gap=3)))


def test_one_pose_a_scan():
    with pytest.raises(ConfigError):
        scan_consistency(np.zeros((2, 3)), [np.zeros((5, 2))])


def test_self_registration_puts_a_misplaced_scan_back_where_the_others_lay_it():
    rng = np.random.default_rng(4)
    T_true = np.array([[1.0, 1.0, 0.1], [2.0, 1.5, 0.5], [3.5, 2.0, -0.3], [4.5, 2.5, 1.0]])
    scans = [transform_points(inverse(T), _room_points(rng)) for T in T_true]
    T_bad = T_true.copy()
    T_bad[2] += [0.05, -0.04, np.deg2rad(1.0)]
    fitted = self_registration(T_bad, scans)
    e = between(T_true[2], fitted[2])
    assert np.hypot(e[0], e[1]) < 0.005 and abs(e[2]) < np.deg2rad(0.1)
    for i in (0, 1, 3):  # the others, laid right, barely move (the misplaced scan is one of three)
        e = between(T_true[i], fitted[i])
        assert np.hypot(e[0], e[1]) < 0.02
