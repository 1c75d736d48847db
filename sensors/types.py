"""Plain data that flows from the sensors to the rest of the system.

Frozen dataclasses of numpy arrays. A beam with no echo holds ``inf`` in ``ranges_m`` (as in
ROS REP 117), so it can never be mistaken for a real range; ``valid`` says which beams echoed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sensors.errors import DataError


def _frozen_array(values, dtype=float) -> np.ndarray:
    a = np.array(values, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One turn of the laser on its rotary table (or one sweep of a real scanner).

    ``angles_rad`` are beam bearings in the sensor frame; the sensor frame sits at
    ``T_robot_sensor`` in the robot frame.
    """

    angles_rad: np.ndarray
    ranges_m: np.ndarray
    max_range_m: float
    range_sigma_m: float = 0.01
    angle_sigma_rad: float = 0.0
    T_robot_sensor: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        angles = _frozen_array(self.angles_rad)
        ranges = _frozen_array(self.ranges_m)
        if angles.shape != ranges.shape or angles.ndim != 1:
            raise DataError(
                f"laser scan: {angles.shape[0] if angles.ndim else 0} angles but "
                f"{ranges.shape[0] if ranges.ndim else 0} ranges"
            )
        object.__setattr__(self, "angles_rad", angles)
        object.__setattr__(self, "ranges_m", ranges)
        object.__setattr__(self, "T_robot_sensor", _frozen_array(self.T_robot_sensor))

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[0])

    @property
    def valid(self) -> np.ndarray:
        """True where the beam echoed."""
        return np.isfinite(self.ranges_m)

    def points_sensor_xy(self) -> np.ndarray:
        """Echo points (M, 2) in the sensor frame, no-return beams dropped."""
        ok = self.valid
        r, a = self.ranges_m[ok], self.angles_rad[ok]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])


@dataclass(frozen=True, eq=False)
class SonarRing:
    """One reading of every transducer of the sonar ring.

    Transducer ``i`` sits at ``offsets_robot_xy[i]`` in the robot frame and points along
    ``angles_rad[i]``; its beam is a cone of half-angle ``half_angle_rad``.
    """

    angles_rad: np.ndarray
    ranges_m: np.ndarray
    offsets_robot_xy: np.ndarray
    max_range_m: float
    half_angle_rad: float
    range_sigma_m: float

    def __post_init__(self) -> None:
        angles = _frozen_array(self.angles_rad)
        ranges = _frozen_array(self.ranges_m)
        offsets = _frozen_array(self.offsets_robot_xy).reshape(-1, 2)
        if not (angles.shape == ranges.shape == (offsets.shape[0],)):
            raise DataError(
                f"sonar ring: {angles.size} angles, {ranges.size} ranges and "
                f"{offsets.shape[0]} offsets differ in length"
            )
        object.__setattr__(self, "angles_rad", angles)
        object.__setattr__(self, "ranges_m", ranges)
        object.__setattr__(self, "offsets_robot_xy", offsets)

    @property
    def n_transducers(self) -> int:
        return int(self.ranges_m.shape[0])

    @property
    def valid(self) -> np.ndarray:
        return np.isfinite(self.ranges_m)


@dataclass(frozen=True, eq=False)
class Observation:
    """What the robot knows after one Move→Sense step.

    ``odom_pose`` is ``T_odom_robot`` as the wheel odometry reports it; ``true_pose`` is
    ``T_world_robot`` and exists only in simulation (or as a reference from a SLAM solution).
    """

    index: int
    stamp_s: float
    odom_pose: np.ndarray
    scan: LaserScan | None = None
    sonar: SonarRing | None = None
    true_pose: np.ndarray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "odom_pose", _frozen_array(self.odom_pose))
        if self.true_pose is not None:
            object.__setattr__(self, "true_pose", _frozen_array(self.true_pose))
