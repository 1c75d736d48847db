"""SONMAP over a whole run, as ``diktiometric occupancy`` reports it: the grid of a run's sonar
rings, the figures of ``summary.json`` (docs/occupancy.md lists its keys) and the results
folder. Plotting stays with the caller (``viz.figures.plot_occupancy``)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec
from diktiometric.sonmap.mapio import write_map_server, write_png
from diktiometric.sonmap.occupancy import OccupancyGrid, build_grid
from diktiometric.sonmap.scoring import (
    agreement,
    material_cells,
    obstacle_cell_stats,
    rasterise_world,
)
from diktiometric.sonmap.sonar_model import SonarModel
from sensors.errors import ConfigError
from sensors.types import Observation
from sensors.world import World

# Goals the planner is asked to reach on the final grid, per built-in world: fig3's right-hand
# side lies behind its glass partition and must come out unreachable.
DEFAULT_GOALS: dict[str, list[tuple[float, float]]] = {"fig3": [(13.0, 5.0), (12.0, 8.0)]}
# The control of the glass: forget what the sonar learnt within this of it (metres).
GLASS_BAND_M = 0.3
DEFAULT_ROBOT_RADIUS_M = 0.25  # a log without a world says nothing of the robot's size


@dataclass(frozen=True)
class OccupancyRunConfig:
    """How a run's grid is built and judged: cell size (metres), the pose that places each
    ring (``"true"``, ``"odom"``, or None: true when every observation has it), the sonar
    model's preset (:meth:`SonarModel.preset`) and the planner's goals in the grid frame
    (None: the world's defaults, :data:`DEFAULT_GOALS`)."""

    resolution_m: float = 0.05
    pose: str | None = None
    model: str = "default"
    goals: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True, eq=False)
class OccupancyRun:
    """A run's grid, the poses (N, 3) that placed its rings (grid frame), what it was built
    with, and ``summary`` (the figures of summary.json)."""

    grid: OccupancyGrid
    poses: np.ndarray
    pose: str
    model: str
    robot_radius_m: float
    goals: list[tuple[float, float]]
    source: dict
    world: World | None
    summary: dict

    def config_doc(self) -> dict:
        """config.json: source, pose, grid, sonar model, radius, goals."""
        spec = self.grid.spec
        return {
            "source": self.source,
            "pose": self.pose,
            "grid": {
                "origin_xy": spec.origin_xy,
                "resolution_m": spec.resolution_m,
                "shape": spec.shape,
            },
            "sonar_model": vars(self.grid.model),
            "robot_radius_m": self.robot_radius_m,
            "goals": self.goals,
        }


def occupancy_run(
    observations: Sequence[Observation],
    world: World | None,
    source: dict,
    config: OccupancyRunConfig = OccupancyRunConfig(),
) -> OccupancyRun:
    """Fuse a run's sonar rings into a grid and judge it (against ``world`` when the rings
    are placed at the true pose). ``source`` (where the run came from) goes into the
    summary. A run with no sonar reading at all is a ConfigError naming the source."""
    if not any(obs.sonar is not None for obs in observations):
        what = source.get("run_log") or f"world {source.get('world')}"
        raise ConfigError(
            f"{what}: holds no sonar readings (CARMEN logs carry laser and odometry only)"
        )
    pose = config.pose or ("true" if all(o.true_pose is not None for o in observations) else "odom")
    spec = grid_spec_of_run(observations, world, pose, config.resolution_m)
    radius = world.robot_radius_m if world is not None else DEFAULT_ROBOT_RADIUS_M
    model = SonarModel.preset(config.model)
    grid, poses = build_grid(observations, spec, model, pose=pose, robot_radius_m=radius)
    if config.goals:
        goals = [tuple(g) for g in config.goals]
    else:
        goals = DEFAULT_GOALS.get(world.name if world else "", [])
    summary = summarise(grid, poses, world if pose == "true" else None, goals, radius)
    summary["source"] = source
    summary["pose"] = pose
    summary["model"] = config.model
    return OccupancyRun(grid, poses, pose, config.model, radius, goals, source, world, summary)


def grid_spec_of_run(
    observations: Sequence[Observation], world: World | None, pose: str, resolution_m: float
) -> GridSpec:
    """The grid over the world (rings at the true pose in a known world), else over the
    run's poses plus the sonar's reach."""
    if world is not None and pose == "true":
        return GridSpec.for_world(world, resolution_m)
    T = np.array([o.true_pose if pose == "true" else o.odom_pose for o in observations])
    reach = max(float(o.sonar.max_range_m) for o in observations if o.sonar is not None)
    lo, hi = T[:, :2].min(axis=0) - reach, T[:, :2].max(axis=0) + reach
    return GridSpec.around((lo[0], lo[1], hi[0], hi[1]), resolution_m, 0.0)


def write_results(run: OccupancyRun, out_dir: str | Path) -> Path:
    """map.yaml + map.pgm, map.png, config.json and summary.json into ``out_dir``."""
    from diktiometric.results import write_json

    out = Path(out_dir)
    write_map_server(run.grid, out)
    write_png(run.grid, out / "map.png")
    write_json(out / "config.json", run.config_doc())
    write_json(out / "summary.json", run.summary)
    return out


def summarise(
    grid: OccupancyGrid,
    poses: np.ndarray,
    world: World | None,
    goals: Iterable[tuple[float, float]],
    robot_radius_m: float,
) -> dict:
    """The figures of summary.json (stable keys, see docs/occupancy.md): the grid, and with a
    world (rings at the true pose) the agreement with the truth, the glass, the planner's
    checks and the reachability; the SONMAP targets from the last pose."""
    from diktiometric.planner import PlannerConfig, build_costmap, plan, reachable_mask
    from diktiometric.sonmap.strategy import entropy_targets

    start = poses[0] if len(poses) else np.zeros(3)
    end = poses[-1] if len(poses) else np.zeros(3)
    summary: dict = {
        "grid_shape": list(grid.spec.shape),
        "resolution_m": grid.spec.resolution_m,
        "ring_updates": grid.n_updates,
        "observed_cells": int(grid.observed().sum()),
    }
    if world is not None:
        truth = rasterise_world(world, grid.spec)
        summary["agreement"] = asdict(agreement(grid, truth))
        summary["agreement_by_threshold"] = {
            str(th): asdict(agreement(grid, truth, th)) for th in (0.25, 1.0, 2.0)
        }
        summary["glass"] = obstacle_cell_stats(grid, world, "glass")
    p = grid.probability()
    base = PlannerConfig(robot_radius_m=robot_radius_m)
    checks = []
    for goal in goals:
        row = {"goal_xy": list(goal)}
        for allow in (False, True):
            res = plan(build_costmap(p, grid.spec, replace(base, allow_unknown=allow)), start, goal)
            key = "unknown_allowed" if allow else "unknown_not_allowed"
            row[key] = {
                "reachable": res.reachable,
                "reason": res.reason,
                "length_m": res.length_m if res.reachable else None,
            }
        if world is not None and any(ob.material == "glass" for ob in world.obstacles):
            row["reachable_if_glass_unknown"] = _reachable_if_glass_unknown(
                grid, world, base, start, goal
            )
        checks.append(row)
    summary["planner_checks"] = checks
    if world is not None:
        # Cells the grid lets the robot reach that it truly cannot (e.g. fig3's right-hand
        # side behind the glass): the true world's raster through the same planner.
        truth_cm = build_costmap(np.where(truth, 0.95, 0.05), grid.spec, base)
        true_reach = reachable_mask(truth_cm, start)
        reach_doc = {"truly_reachable_cells": int(true_reach.sum())}
        masks = {}
        for allow in (False, True):
            key = "unknown_allowed" if allow else "unknown_not_allowed"
            cm = build_costmap(p, grid.spec, replace(base, allow_unknown=allow))
            masks[key] = reachable_mask(cm, start)
            reach_doc[key] = {
                "reachable_cells": int(masks[key].sum()),
                "reachable_but_truly_unreachable": int((masks[key] & ~true_reach).sum()),
            }
        summary["reachability"] = reach_doc
        for row in checks:
            # The goal's true region (free space connected to it in the true world): how many
            # of its cells can the robot reach on the grid? 0 = the region is closed off.
            region = reachable_mask(truth_cm, np.asarray(row["goal_xy"]))
            row["goal_region_cells"] = int(region.sum())
            for key, mask in masks.items():
                row[key]["goal_region_reachable_cells"] = int((mask & region).sum())
    targets = entropy_targets(grid, end, planner=base)
    summary["targets"] = [asdict(t) for t in targets]
    summary["robot_end_xy"] = [float(end[0]), float(end[1])]
    return summary


def _reachable_if_glass_unknown(grid, world, base, start, goal) -> bool:
    """Control: forget what the sonar learnt within GLASS_BAND_M of the glass (its cells and
    the arcs' smear beside them); does the way open? Then the glass is what blocks it."""
    from scipy import ndimage

    from diktiometric.planner import build_costmap, plan

    band = np.zeros(grid.spec.shape, dtype=bool)
    for ob in world.obstacles:
        if ob.material == "glass":
            band |= material_cells(world, grid.spec, ob.name)
    steps = int(np.ceil(GLASS_BAND_M / grid.spec.resolution_m))
    band = ndimage.binary_dilation(band, iterations=steps)
    q = np.where(band, 0.5, grid.probability())
    res = plan(build_costmap(q, grid.spec, replace(base, allow_unknown=True)), start, goal)
    return res.reachable
