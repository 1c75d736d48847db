"""The visualisation sink (GUIEX's side of the blackboard): what the rest of the code is handed.

Library code never imports ``viz`` or rerun. It is handed a ``Sink`` (a :class:`NullSink` by
default) and tells it, cycle by cycle, what the robot knows: plain numpy arrays, floats,
strings and the plain frozen dataclasses of ``sensors.types`` and ``diktiometric.lasmap.views`` —
never objects with behaviour (no ``World``, no robot, no grid class).

Frames: ``T_a_b`` = [x, y, theta] maps frame-b points into frame a (metres, radians). The
world frame is the simulator's; for a log without ground truth the odometry frame stands in
for it (the odometry starts at the world's start pose in simulation, so the two coincide at
cycle 0).

The calls of one cycle: ``set_time(cycle, stamp_s)`` first, then any of ``robot``, ``laser``,
``sonar``, ``local_view``, ``occupancy``, ``map``, ``negotiation``, ``agent_message``,
``scalar``, ``text``. ``world`` is called once, before
the first cycle (it never changes: a sink logs it static). ``close`` flushes and ends.

The entity-path tree a sink with paths (``viz.rerun.sink.RerunSink``) writes is documented in
``viz/rerun/sink.py`` and ``docs/viz.md``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from diktiometric.lasmap.views import LocalView
from sensors.geometry import compose
from sensors.types import LaserScan, Observation, SonarRing

LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
ARC_KINDS = ("corners", "icp", "odometry", "loop")


@dataclass(frozen=True, eq=False)
class PlaceDrawing:
    """One place of the diktiometric map as the sink draws it: its frame in the world frame
    (derived from the optimised network) and its local or extended view in the place frame."""

    place_id: int
    T_world_place: np.ndarray  # (3,) [x, y, theta]
    view: LocalView  # corners, chains and points in the place frame
    n_views: int  # 1: a local view; more: an extended view


@dataclass(frozen=True)
class ArcDrawing:
    """An arc of the map between two places. ``kind`` says where its displacement came from:
    ``corners`` (the corner matcher), ``icp`` (scan registration), ``odometry`` (odometry
    alone), or ``loop`` (a loop closure); ``accepted`` is False for a closure the robust
    solve rejected."""

    source_id: int
    target_id: int
    kind: str
    accepted: bool = True


@dataclass(frozen=True, eq=False)
class ProposalDrawing:
    """One proposal of a negotiation round (the Proposal Mechanism, paper section 4.2).

    ``consensus`` is the agreed consensus in [0, 1] (``nan`` while vetoed); ``vetoes`` holds
    ``(agent, reason)`` pairs; ``counter_to`` is the id of the vetoed proposal this one
    counters (None for a first proposal)."""

    proposal_id: int
    proposer: str  # "LASMAP", "SONMAP", ...
    target_world_xy: np.ndarray  # (2,)
    consensus: float
    vetoes: tuple[tuple[str, str], ...] = ()
    counter_to: int | None = None


@runtime_checkable
class Sink(Protocol):
    """Receives what the robot knows, cycle by cycle. Every argument is plain data."""

    def world(
        self,
        segments_by_material: Mapping[str, np.ndarray],
        start_pose: np.ndarray,
        radius_m: float,
    ) -> None:
        """Once, before the first cycle: obstacle segments ``(M, 2, 2)`` per material in the
        world frame (empty for a real log), the robot's start ``T_world_robot`` and radius."""

    def set_time(self, cycle: int, stamp_s: float) -> None:
        """Start of a cycle: the cycle number and the (simulated or logged) time [s]."""

    def robot(self, T_odom_robot: np.ndarray, T_world_robot_true: np.ndarray | None) -> None:
        """The robot's odometric pose and, in simulation, its true pose (None otherwise)."""

    def laser(self, T_world_sensor: np.ndarray, points_sensor_xy: np.ndarray) -> None:
        """The echo points ``(N, 2)`` of the current scan in the sensor frame, and where the
        sensor is in the world frame (at the true pose in simulation)."""

    def sonar(
        self,
        T_world_robot: np.ndarray,
        ranges_m: np.ndarray,
        angles_rad: np.ndarray,
        offsets_robot_xy: np.ndarray,
        half_angle_rad: float,
    ) -> None:
        """One reading of the ring: range per transducer (``inf`` = no echo), bearing and
        mounting point in the robot frame, the beam cone's half-angle."""

    def local_view(self, view: LocalView) -> None:
        """The local view of the current scan (corners, chains, points; view frame)."""

    def occupancy(
        self,
        prob_grid: np.ndarray,
        entropy_grid: np.ndarray,
        origin_xy: np.ndarray,
        resolution_m: float,
    ) -> None:
        """The occupancy grid: ``prob_grid[iy, ix]`` in [0, 1] (probability occupied) and its
        entropy [bits], cell (0, 0) has its lower-left corner at ``origin_xy`` (world frame)."""

    def map(
        self,
        places: Sequence[PlaceDrawing],
        arcs: Sequence[ArcDrawing],
        current_place_id: int | None,
    ) -> None:
        """The diktiometric map after this cycle: every place (frame and view) and every arc,
        and the place the robot is located in."""

    def negotiation(
        self,
        round_id: int,
        proposals: Sequence[ProposalDrawing],
        chosen_id: int | None,
        path_world_xy: np.ndarray,
    ) -> None:
        """One negotiation round: every proposal with its consensus, vetoes and counters, the
        chosen one (None: nothing acceptable) and PP's planned path ``(K, 2)`` to it."""

    def agent_message(self, sender: str, receiver: str, kind: str, text: str) -> None:
        """A message between agents (``receiver`` ``"*"`` for a call to all), for the log of
        the negotiation view."""

    def scalar(self, name: str, value: float) -> None:
        """A number of this cycle, plotted over time (``name`` like ``laser/points``)."""

    def text(self, level: str, message: str) -> None:
        """A line of the run's text log; ``level`` is one of ``LEVELS``."""

    def flush(self) -> None:
        """Hand everything received so far to the output (a sink may batch cycles)."""

    def close(self) -> None:
        """Flush and end; the sink receives nothing after this."""


class NullSink:
    """The do-nothing sink: the default, so code never has to test for ``None``."""

    def world(self, segments_by_material, start_pose, radius_m) -> None:
        pass

    def set_time(self, cycle, stamp_s) -> None:
        pass

    def robot(self, T_odom_robot, T_world_robot_true) -> None:
        pass

    def laser(self, T_world_sensor, points_sensor_xy) -> None:
        pass

    def sonar(self, T_world_robot, ranges_m, angles_rad, offsets_robot_xy, half_angle_rad) -> None:
        pass

    def local_view(self, view) -> None:
        pass

    def occupancy(self, prob_grid, entropy_grid, origin_xy, resolution_m) -> None:
        pass

    def map(self, places, arcs, current_place_id) -> None:
        pass

    def negotiation(self, round_id, proposals, chosen_id, path_world_xy) -> None:
        pass

    def agent_message(self, sender, receiver, kind, text) -> None:
        pass

    def scalar(self, name, value) -> None:
        pass

    def text(self, level, message) -> None:
        pass

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def log_observation(sink: Sink, obs: Observation, cycle: int | None = None) -> None:
    """Hand one observation to a sink, as plain arrays: time, poses, laser hits, sonar ring.

    The sensors are placed at the true pose when there is one (simulation: the world view
    shows what the robot really saw), else at the odometric pose.
    """
    sink.set_time(obs.index if cycle is None else cycle, obs.stamp_s)
    sink.robot(obs.odom_pose, obs.true_pose)
    T_world_robot = obs.true_pose if obs.true_pose is not None else obs.odom_pose
    if obs.scan is not None:
        points = obs.scan.points_sensor_xy()
        sink.laser(compose(T_world_robot, obs.scan.T_robot_sensor), points)
        sink.scalar("laser/points", float(len(points)))
    if obs.sonar is not None:
        ring = obs.sonar
        sink.sonar(
            T_world_robot,
            ring.ranges_m,
            ring.angles_rad,
            ring.offsets_robot_xy,
            ring.half_angle_rad,
        )
        sink.scalar("sonar/echoes", float(np.count_nonzero(ring.valid)))


def log_local_view(sink: Sink, view: LocalView) -> None:
    """Hand a local view to a sink, with its counts as scalars."""
    sink.local_view(view)
    n_ending = sum(1 for c in view.corners if not c.is_real)
    sink.scalar("local_view/corners", float(len(view.corners) - n_ending))
    sink.scalar("local_view/ending_corners", float(n_ending))


class GridLike(Protocol):
    """What the cycle needs of an occupancy grid (``sonmap.occupancy.OccupancyGrid``)."""

    spec: object

    def update_sonar(
        self, T_grid_robot: np.ndarray, ring: SonarRing, scan: LaserScan | None = None
    ) -> None: ...

    def clear_footprint(self, T_grid_robot: np.ndarray, radius_m: float) -> None: ...

    def probability(self) -> np.ndarray: ...

    def entropy_bits(self) -> np.ndarray: ...


def send_grid(sink: Sink, grid: GridLike) -> None:
    """Hand the grid's probability and entropy to the sink, as plain arrays."""
    spec = grid.spec
    sink.occupancy(
        grid.probability(), grid.entropy_bits(), np.asarray(spec.origin_xy), spec.resolution_m
    )


__all__ = [
    "ARC_KINDS",
    "LEVELS",
    "ArcDrawing",
    "PlaceDrawing",
    "ProposalDrawing",
    "GridLike",
    "NullSink",
    "Sink",
    "log_local_view",
    "log_observation",
    "send_grid",
]
