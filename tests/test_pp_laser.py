"""PP, with LASMAP, counts free only what the laser saw free: a sonar cone sweeps cells free
past walls it has not heard; the laser's rays stop at them (Knowledge.laser_gap_cells)."""

from __future__ import annotations

import numpy as np
import pytest

from diktiometric.agents.knowledge import Knowledge
from diktiometric.planner import PlannerConfig, reachable_mask
from diktiometric.runners.explore import ExploreConfig
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid, SonarModel
from sensors.errors import ConfigError
from sensors.robot import SimRobot
from sensors.world import world_from_dict

SHADOW_XY = (10.0, 4.0)  # behind the wall from the robot: the laser never saw it
OPEN_XY = (3.0, 2.0)  # beside the robot, in the laser's sight


def _knowledge(gap_cells: int | None) -> Knowledge:
    """A 12 x 6 m room split by a wall at x = 8 m from y = 1 m up; the robot at (1, 3) takes
    one laser scan, and the sonar grid is held free everywhere (the sweep of cones that
    never heard the wall)."""
    obstacles = [
        {"name": "outer", "material": "wall", "polygon": [[0, 0], [12, 0], [12, 6], [0, 6]]},
        {"name": "split", "material": "wall", "polyline": [[8, 1], [8, 6]]},
    ]
    robot_doc = {"start": [1.0, 3.0, 0.0], "radius": 0.25}
    world = world_from_dict({"name": "split", "robot": robot_doc, "obstacles": obstacles})
    robot = SimRobot(world, np.random.default_rng(3))
    spec = GridSpec.for_world(world, 0.05)
    grid = OccupancyGrid(spec, SonarModel.fused())
    grid.logodds[:] = -2.0
    k = Knowledge.create(
        spec,
        grid,
        PlannerConfig(0.3, free_thresh=0.46),
        frozenset({"SONMAP", "LASMAP"}),
        laser_gap_cells=gap_cells,
    )
    obs = robot.sense()
    k.laser.update(obs.true_pose, obs.scan)
    k.robot_xy = np.asarray(obs.true_pose[:2], dtype=float)
    return k


def _reaches(k: Knowledge, xy) -> bool:
    costmap = k.costmap()
    (r,), (c,) = costmap.spec.cell_of(np.array([xy]))
    return bool(reachable_mask(costmap, k.robot_xy)[r, c])


def test_pp_does_not_plan_into_the_laser_shadow_the_sonar_held_free():
    k = _knowledge(2)
    assert _reaches(k, OPEN_XY)
    assert not _reaches(k, SHADOW_XY)
    # The gaps between beams far from the table are closed: a cell 7 m off, where beams are
    # 12 cm apart, stays reachable.
    assert _reaches(k, (7.5, 0.5))


def test_the_sonar_free_alone_plans_through_the_gap_into_the_shadow():
    k = _knowledge(None)
    assert _reaches(k, SHADOW_XY)


def test_beam_gaps_are_closed_but_walls_are_not():
    k = _knowledge(2)
    free = k.laser.known_free()
    seen = k.laser.seen_free(2)
    assert (seen & ~free).any()  # cells between beams
    xs, ys = k.spec.centres_xy()
    behind = (xs[None, :] > 8.2) & (ys[:, None] > 2.5)
    assert not seen[behind & (np.abs(ys[:, None] - 4.0) < 1.0)].any()


def test_the_option_is_checked():
    with pytest.raises(ConfigError):
        ExploreConfig(pp_laser_gap_cells=-1)
