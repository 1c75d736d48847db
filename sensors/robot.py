"""The simulated robot (MOVE and the sensors on it): a disk that executes rotate–translate
commands in a world, stops at contact with any obstacle, and senses with its laser and sonar.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from sensors.errors import DataError
from sensors.geometry import between, wrap_angle
from sensors.laser import Laser, LaserConfig
from sensors.odometry import Odometry, OdometryConfig
from sensors.sonar import Sonar, SonarConfig
from sensors.types import Observation
from sensors.world import World

log = logging.getLogger(__name__)

CONTACT_MARGIN_M = 1e-3  # the robot stops this short of touching, so it never overlaps


@dataclass(frozen=True)
class RobotConfig:
    radius_m: float | None = None  # None: the world's robot radius
    speed_mps: float = 0.4
    turn_rate_rps: float = 1.0
    scan_time_s: float = 1.0  # one turn of the rotary table
    laser: LaserConfig = field(default_factory=LaserConfig)
    sonar: SonarConfig = field(default_factory=SonarConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)


@dataclass(frozen=True)
class MoveResult:
    commanded_m: float
    travelled_m: float
    collided: bool


class SimRobot:
    """A robot in a simulated world. Every random draw comes from ``rng``."""

    def __init__(
        self, world: World, rng: np.random.Generator, config: RobotConfig = RobotConfig()
    ) -> None:
        self.world = world
        self.rng = rng
        self.config = config
        self.radius_m = world.robot_radius_m if config.radius_m is None else config.radius_m
        self.laser = Laser(world, config.laser)
        self.sonar = Sonar(world, config.sonar)
        self.true_pose = np.asarray(world.start_pose, dtype=float).copy()
        self.odometry = Odometry(config.odometry, start_pose=self.true_pose)
        self.stamp_s = 0.0
        self.collisions = 0
        self.distance_m = 0.0
        self._index = 0

    def execute(self, rotate_rad: float, translate_m: float) -> MoveResult:
        """Turn in place, then drive straight ahead; a collision stops the drive at contact."""
        if translate_m < 0:
            raise DataError(
                f"robot: translate_m must be >= 0 (turn round to go back), got {translate_m}"
            )
        before = self.true_pose.copy()
        heading = float(wrap_angle(before[2] + rotate_rad))
        free = self.world.first_contact(before[:2], heading, self.radius_m) - CONTACT_MARGIN_M
        travelled = float(min(translate_m, max(free, 0.0)))
        collided = travelled < translate_m - 1e-12
        if collided:
            self.collisions += 1
            log.info(
                "collision at (%.2f, %.2f) after %.3f of %.3f m",
                *before[:2],
                travelled,
                translate_m,
            )
        self.true_pose = np.array(
            [
                before[0] + travelled * math.cos(heading),
                before[1] + travelled * math.sin(heading),
                heading,
            ]
        )
        self.odometry.update(between(before, self.true_pose), self.rng)
        self.distance_m += travelled
        self.stamp_s += abs(rotate_rad) / self.config.turn_rate_rps
        self.stamp_s += travelled / self.config.speed_mps
        return MoveResult(translate_m, travelled, collided)

    def sense(self) -> Observation:
        """One full turn of the laser table and one reading of the sonar ring."""
        self.stamp_s += self.config.scan_time_s
        obs = Observation(
            index=self._index,
            stamp_s=self.stamp_s,
            odom_pose=self.odometry.pose.copy(),
            scan=self.laser.scan(self.true_pose, self.rng),
            sonar=self.sonar.ring(self.true_pose, self.rng),
            true_pose=self.true_pose.copy(),
        )
        self._index += 1
        return obs


def drive_route(
    robot: SimRobot, waypoints_xy: np.ndarray, step_m: float = 0.5, arrive_m: float = 0.05
) -> Iterator[tuple[Observation, MoveResult | None]]:
    """Drive through the waypoints in steps of at most ``step_m``, sensing after each step.

    The route driver steers by the true pose (it stands for a perfect path follower); the
    recorded odometry is what a mapper must work from. Yields ``(observation, move)``, the
    first at the start with ``move`` None. A waypoint the robot cannot reach because it
    collided twice in a row is given up and reported in the log.
    """
    yield robot.sense(), None
    for k, target in enumerate(np.asarray(waypoints_xy, dtype=float)):
        blocked = 0
        while True:
            d = target - robot.true_pose[:2]
            dist = float(np.hypot(*d))
            if dist <= arrive_m:
                break
            turn = float(wrap_angle(math.atan2(d[1], d[0]) - robot.true_pose[2]))
            move = robot.execute(turn, min(step_m, dist))
            yield robot.sense(), move
            blocked = blocked + 1 if move.collided else 0
            if blocked >= 2:
                log.warning("waypoint %d (%.2f, %.2f) given up: blocked", k, *target)
                break


def relative_motion(obs_a: Observation, obs_b: Observation) -> np.ndarray:
    """Odometric T_a_b between two observations."""
    return between(obs_a.odom_pose, obs_b.odom_pose)


__all__ = ["RobotConfig", "SimRobot", "MoveResult", "drive_route", "relative_motion"]
