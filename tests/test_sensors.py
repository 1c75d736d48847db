import numpy as np
import pytest

from sensors.geometry import between, compose
from sensors.laser import Laser, LaserConfig
from sensors.odometry import Odometry, OdometryConfig, decompose, motion_sigmas
from sensors.robot import SimRobot, drive_route
from sensors.sonar import Sonar, SonarConfig
from sensors.world import resolve_world, world_from_dict

QUIET_LASER = LaserConfig(range_sigma_m=0.0, angle_sigma_rad=0.0)
QUIET_SONAR = SonarConfig(range_sigma_m=0.0)


def room(extra=()):
    return world_from_dict(
        {
            "name": "room",
            "robot": {"start": [0, 0, 0], "radius": 0.25},
            "obstacles": [
                {"material": "wall", "polygon": [[-4, -4], [4, -4], [4, 4], [-4, 4]]},
                *extra,
            ],
        }
    )


def test_laser_scan_is_a_full_turn_with_exact_noise_free_ranges():
    scan = Laser(room(), QUIET_LASER).scan(np.array([0.0, 0.0, 0.3]), np.random.default_rng(0))
    assert scan.n_beams == 360 and scan.valid.all()
    world_angles = scan.angles_rad + 0.3
    expected = 4.0 / np.maximum(np.abs(np.cos(world_angles)), np.abs(np.sin(world_angles)))
    expected[expected > 8.0] = np.inf
    np.testing.assert_allclose(scan.ranges_m, expected, atol=1e-9)


def test_laser_no_return_is_inf_and_beyond_max_range():
    cfg = LaserConfig(max_range_m=3.0, range_sigma_m=0.0, angle_sigma_rad=0.0)
    scan = Laser(room(), cfg).scan(np.zeros(3), np.random.default_rng(0))
    assert not scan.valid.any() and np.all(np.isinf(scan.ranges_m))


def test_glass_is_invisible_to_the_laser_and_absorber_to_the_sonar():
    pane = {"material": "glass", "polyline": [[1, -3], [1, 3]]}
    foam = {"material": "absorber", "polyline": [[-1, -3], [-1, 3]]}
    w = room([pane, foam])
    rng = np.random.default_rng(0)
    scan = Laser(w, QUIET_LASER).scan(np.zeros(3), rng)
    front = np.argmin(np.abs(scan.angles_rad))
    back = np.argmin(np.abs(np.abs(scan.angles_rad) - np.pi))
    assert scan.ranges_m[front] == pytest.approx(4.0)  # through the glass to the wall
    assert scan.ranges_m[back] == pytest.approx(1.0)  # the absorber echoes the laser
    ring = Sonar(w, QUIET_SONAR).ring(np.zeros(3), rng)
    assert ring.ranges_m[0] == pytest.approx(1.0 - 0.25)  # glass, ranged from the rim
    assert ring.ranges_m[12] == pytest.approx(4.0 - 0.25)  # through the absorber to the wall


def test_sonar_specular_limit():
    """A wall seen obliquely beyond the incidence limit gives no echo; within it, one."""
    wall = [{"material": "wall", "polyline": [[2, -10], [2, 10]]}]
    w = world_from_dict(
        {"name": "w", "robot": {"start": [0, 0, 0], "radius": 0.25}, "obstacles": wall}
    )
    cfg = SonarConfig(range_sigma_m=0.0, incidence_limit_rad=np.deg2rad(30), max_range_m=20)
    sonar = Sonar(w, cfg)
    rng = np.random.default_rng(0)
    # transducer 0 faces the wall head on (incidence 0); at a 45 degree heading the nearest
    # ray of transducer 0's cone meets the wall at 32.5 degrees incidence: specular, no echo
    assert np.isfinite(sonar.ring(np.zeros(3), rng).ranges_m[0])
    assert np.isinf(sonar.ring(np.array([0, 0, np.deg2rad(45)]), rng).ranges_m[0])
    # at 40 degrees the cone's edge ray (27.5 degrees) is within the limit: an echo
    r40 = sonar.ring(np.array([0, 0, np.deg2rad(40)]), rng).ranges_m[0]
    assert np.isfinite(r40)


def test_sonar_echo_is_the_nearest_surface_in_the_cone():
    """A post off the axis but inside the cone is what the transducer reports."""
    post = [{"material": "wall", "polygon": [[2, 0.3], [2.2, 0.3], [2.2, 0.5], [2, 0.5]]}]
    w = room(post)
    ring = Sonar(w, QUIET_SONAR).ring(np.zeros(3), np.random.default_rng(0))
    # the post's nearest corner (2, 0.3) is 10 degrees off the axis: inside the 12.5 degree cone
    assert ring.ranges_m[0] == pytest.approx(np.hypot(2.0 - 0.25, 0.3), abs=0.01)


def test_odometry_noise_statistics_match_the_model():
    cfg = OdometryConfig(alpha1=0.01, alpha2=0.002, alpha3=0.01, alpha4=0.001)
    odo = Odometry(cfg)
    rng = np.random.default_rng(42)
    delta = np.array([0.8, 0.3, 0.4])
    rot1, trans, rot2 = decompose(delta)
    samples = np.array([decompose(odo.measure(delta, rng)) for _ in range(20000)])
    sig = np.array(motion_sigmas(cfg, rot1, trans, rot2))
    mean = samples.mean(axis=0)
    std = samples.std(axis=0)
    assert np.all(np.abs(mean - [rot1, trans, rot2]) < 4 * sig / np.sqrt(20000))
    np.testing.assert_allclose(std, sig, rtol=0.03)


def test_odometry_bias_is_systematic():
    odo = Odometry(OdometryConfig(alpha1=0, alpha2=0, alpha3=0, alpha4=0, scale_bias=0.1))
    measured = odo.measure(np.array([1.0, 0.0, 0.0]), np.random.default_rng(0))
    np.testing.assert_allclose(measured, [1.1, 0.0, 0.0], atol=1e-12)


def test_robot_stops_at_contact_and_counts_collisions():
    w = room()
    robot = SimRobot(w, np.random.default_rng(0))
    move = robot.execute(0.0, 10.0)
    assert move.collided and robot.collisions == 1
    assert move.travelled_m == pytest.approx(4.0 - 0.25 - 1e-3)
    assert w.clearance(robot.true_pose[:2]) >= robot.radius_m
    move = robot.execute(np.pi, 1.0)
    assert not move.collided and robot.collisions == 1


def test_same_seed_same_run():
    w = resolve_world("fig3")

    def run(seed):
        robot = SimRobot(w, np.random.default_rng(seed))
        return [o for o, _ in drive_route(robot, w.route_xy[:3])]

    a, b, c = run(3), run(3), run(4)
    assert len(a) == len(b)
    for oa, ob in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa.scan.ranges_m, ob.scan.ranges_m)
        np.testing.assert_array_equal(oa.odom_pose, ob.odom_pose)
    assert not np.array_equal(a[-1].odom_pose, c[-1].odom_pose)


def test_route_reaches_every_waypoint_without_collision():
    for name in ("fig3", "office"):
        w = resolve_world(name)
        robot = SimRobot(w, np.random.default_rng(1))
        last = [o for o, _ in drive_route(robot, w.route_xy)][-1]
        assert robot.collisions == 0
        assert np.hypot(*(last.true_pose[:2] - w.route_xy[-1])) < 0.06


def test_geometry_between_inverts_compose():
    a, d = np.array([1.0, 2.0, 0.5]), np.array([-0.3, 0.7, 2.9])
    np.testing.assert_allclose(between(a, compose(a, d)), d, atol=1e-12)


def test_bad_data_raises_the_projects_error_the_cli_turns_into_one_line():
    from sensors.errors import DataError, DiktiometricError
    from sensors.types import LaserScan, SonarRing

    with pytest.raises(DataError, match="3 angles but 2 ranges"):
        LaserScan(np.zeros(3), np.ones(2), 8.0)
    with pytest.raises(DataError, match="sonar ring: 2 angles, 2 ranges and 3 offsets"):
        SonarRing(np.zeros(2), np.ones(2), np.zeros((3, 2)), 3.0, 0.2, 0.02)
    robot = SimRobot(resolve_world("fig3"), np.random.default_rng(0))
    with pytest.raises(DataError, match="translate_m must be >= 0"):
        robot.execute(0.0, -1.0)
    assert issubclass(DataError, DiktiometricError) and issubclass(DataError, ValueError)
