"""The fused grid's laser occlusion: sound does not pass through a surface the laser sees
(diktiometric.sonmap.sonar_model, ``SonarModel.laser_occlusion``)."""

from __future__ import annotations

import dataclasses

import numpy as np

from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid, SonarModel
from sensors.robot import SimRobot
from sensors.world import world_from_dict

BEHIND_XY = (2.9, 2.35)  # past a wall along the forward cone, which its edge rays graze
IN_FRONT_XY = (2.9, 1.95)  # in the cone, this side of the wall


def _one_reading(model: SonarModel) -> OccupancyGrid:
    """A 6 x 4 m room; a wall along the forward transducer's axis, 0.15 m to its left, from
    1.5 to 3.5 m: the cone's left rays meet it at grazing incidence (no echo) while its middle
    echoes from the far wall, 3.75 m ahead; the laser sees the wall's face."""
    obstacles = [
        {"name": "room", "material": "wall", "polygon": [[0, 0], [5, 0], [5, 4], [0, 4]]},
        {"name": "along", "material": "wall", "polyline": [[1.5, 2.15], [3.5, 2.15]]},
    ]
    robot_doc = {"start": [1.0, 2.0, 0.0], "radius": 0.25}
    world = world_from_dict({"name": "along", "robot": robot_doc, "obstacles": obstacles})
    obs = SimRobot(world, np.random.default_rng(3)).sense()
    grid = OccupancyGrid(GridSpec.for_world(world, 0.05), model)
    grid.update_sonar(obs.true_pose, obs.sonar, obs.scan)
    return grid


def _logodds_at(grid: OccupancyGrid, xy) -> float:
    (r,), (c,) = grid.spec.cell_of(np.array([xy]))
    return float(grid.logodds[r, c])


def test_a_free_cone_does_not_clear_what_lies_behind_a_wall_the_laser_sees():
    fused = SonarModel.fused()  # laser_occlusion off: an option (docs/explore.md)
    without = _one_reading(fused)
    with_ = _one_reading(dataclasses.replace(fused, laser_occlusion=True))
    assert _logodds_at(without, BEHIND_XY) < 0  # the cone's edge cleared the far side
    assert _logodds_at(with_, BEHIND_XY) == 0.0  # not any more: the laser sees the wall
    assert _logodds_at(with_, IN_FRONT_XY) < 0  # this side is cleared as before
    assert _logodds_at(with_, IN_FRONT_XY) == _logodds_at(without, IN_FRONT_XY)
