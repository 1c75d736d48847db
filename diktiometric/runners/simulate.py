"""The simulation runner: drive the simulated robot along a route, record a run log, report.

Library first: ``simulate_run`` returns a ``SimulationResult``; the CLI only parses and prints.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diktiometric.cycle import Cycle, CycleConfig, StepRecord, summary_of
from diktiometric.results import write_json
from diktiometric.runners.progress import progress_bar
from diktiometric.sink import GridLike, Sink
from sensors.errors import ConfigError
from sensors.geometry import transform_points
from sensors.robot import RobotConfig, SimRobot, drive_route
from sensors.types import Observation, SonarRing
from sensors.world import MATERIALS, World

log = logging.getLogger(__name__)

RUN_LOG_NAME = "run.jsonl"
FIGURE_NAME = "run.png"


@dataclass(frozen=True)
class SimulationResult:
    out_dir: Path
    log_path: Path
    figure_path: Path | None
    steps: int
    scans: int
    sonar_rings: int
    distance_m: float
    collisions: int
    final_odometry_error_m: float
    duration_s: float
    records: tuple[StepRecord, ...] = field(default=(), repr=False)  # one per cycle
    # world-frame data for the figure (GUIEX draws it; the runner never imports viz)
    true_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    odom_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    laser_world_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    sonar_world_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)), repr=False)

    def summary(self) -> dict:
        return {
            "steps": self.steps,
            "scans": self.scans,
            "sonar_rings": self.sonar_rings,
            "distance_m": round(self.distance_m, 4),
            "collisions": self.collisions,
            "final_odometry_error_m": round(self.final_odometry_error_m, 4),
            "simulated_duration_s": round(self.duration_s, 3),
            "cycle": summary_of(list(self.records)),
            "run_log": self.log_path.name,
            "figure": self.figure_path.name if self.figure_path else None,
        }


def segments_by_material(world: World) -> dict[str, np.ndarray]:
    """(M, 2, 2) obstacle segments per material present in the world."""
    out = {}
    for code, material in enumerate(MATERIALS):
        mask = world.seg_material == code
        if np.any(mask):
            out[material] = np.stack([world.seg_a[mask], world.seg_b[mask]], axis=1)
    return out


def sonar_echoes_world_xy(T_world_robot: np.ndarray, ring: SonarRing) -> np.ndarray:
    """Echo points of one ring (K, 2) along each transducer's axis, in the world frame."""
    ok = ring.valid
    r, a = ring.ranges_m[ok], ring.angles_rad[ok]
    pts_robot = ring.offsets_robot_xy[ok] + np.column_stack([r * np.cos(a), r * np.sin(a)])
    return transform_points(T_world_robot, pts_robot)


def robot_config_dict(config: RobotConfig) -> dict:
    return dataclasses.asdict(config)


def simulate_run(
    world: World,
    out_dir: str | Path,
    seed: int,
    route_xy: np.ndarray | None = None,
    config: RobotConfig = RobotConfig(),
    step_m: float = 0.5,
    figure: bool = True,
    progress: bool = False,
    sink: Sink | None = None,
    grid: GridLike | None = None,
    cycle_config: CycleConfig = CycleConfig(),
) -> SimulationResult:
    """Drive ``world``'s route (or ``route_xy``), every observation through the cycle
    (``diktiometric.cycle``: local views, places, the grid), and write the run log and summary.

    ``figure`` only names ``run.png`` in the summary: the caller draws it from the result
    (``viz.figures.plot_simulated_run``), keeping the runner free of plotting.

    ``sink`` receives what the robot senses and maps, step by step (see ``diktiometric.sink``);
    ``grid`` (an ``OccupancyGrid`` in the world frame) fuses each sonar ring at the true pose,
    handed to the sink every ``cycle_config.grid_every`` steps and at the end.
    """
    from sensors.logs.runlog import RunLogHeader, RunLogWriter

    route = world.route_xy if route_xy is None else np.asarray(route_xy, dtype=float)
    if route.size == 0:
        raise ConfigError(f"world '{world.name}' has no built-in route: give --route")
    if step_m <= 0:
        raise ConfigError("step_m must be positive")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / RUN_LOG_NAME
    if log_path.exists():
        log_path.unlink()  # a results folder holds one run: the command's own output
    rng = np.random.default_rng(seed)
    robot = SimRobot(world, rng, config)
    header = RunLogHeader(
        world=world.name if world.source.endswith(f"{world.name}.json") else world.source,
        seed=seed,
        sensors=robot_config_dict(config),
        extra={"route_xy": route.tolist(), "step_m": step_m},
    )
    write_json(
        out_dir / "config.json",
        {
            "world": world.source,
            "seed": seed,
            "step_m": step_m,
            "route_xy": route,
            "robot": robot_config_dict(config),
        },
    )
    if sink is not None:
        sink.world(segments_by_material(world), world.start_pose, robot.radius_m)
    true_xy, odom_xy, laser_pts, sonar_pts = [], [], [], []
    steps = scans = rings = 0
    bar = progress_bar(progress, total=None, desc=f"simulate {world.name}", unit="step")
    records = []
    with RunLogWriter(log_path, header) as writer:
        cycle = Cycle(cycle_config, sink=sink, grid=grid, run_log=writer, radius_m=robot.radius_m)
        for obs, _move in drive_route(robot, route, step_m=step_m):
            records.append(cycle.step(obs))
            steps += 1
            true_xy.append(obs.true_pose[:2])
            odom_xy.append(obs.odom_pose[:2])
            if obs.scan is not None:
                scans += 1
                laser_pts.append(transform_points(obs.true_pose, obs.scan.points_sensor_xy()))
            if obs.sonar is not None:
                rings += 1
                sonar_pts.append(sonar_echoes_world_xy(obs.true_pose, obs.sonar))
            bar.update(1)
    bar.close()
    cycle.finish()
    final_err = float(np.hypot(*(robot.odometry.pose[:2] - robot.true_pose[:2])))
    laser_all = np.vstack(laser_pts) if laser_pts else np.zeros((0, 2))
    result = SimulationResult(
        out_dir,
        log_path,
        out_dir / FIGURE_NAME if figure else None,
        steps,
        scans,
        rings,
        robot.distance_m,
        robot.collisions,
        final_err,
        robot.stamp_s,
        records=tuple(records),
        true_xy=np.asarray(true_xy),
        odom_xy=np.asarray(odom_xy),
        laser_world_xy=laser_all[:: max(1, len(laser_all) // 40000)],
        sonar_world_xy=np.vstack(sonar_pts) if sonar_pts else np.zeros((0, 2)),
    )
    write_json(out_dir / "summary.json", result.summary())
    return result


def drive(
    world: World,
    rng: np.random.Generator,
    step_m: float = 0.5,
    config: RobotConfig = RobotConfig(),
) -> Iterator[Observation]:
    """The observations of a run along the world's route, one at a time as the robot drives.

    Every draw is from ``rng`` as the run goes, so code that draws from the same generator
    between observations (a synthetic sensor) stays reproducible."""
    robot = SimRobot(world, rng, config)
    for obs, _ in drive_route(robot, world.route_xy, step_m=step_m):
        yield obs


def observations_of(
    world: World, seed: int, step_m: float = 0.5, config: RobotConfig = RobotConfig()
) -> list[Observation]:
    """The observations of a run along the world's route, in memory (for tools and tests)."""
    return list(drive(world, np.random.default_rng(seed), step_m, config))
