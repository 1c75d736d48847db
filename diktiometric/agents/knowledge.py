"""What the representation agents know, and the costmap PP plans on.

LASMAP's knowledge is the map's chains (:class:`diktiometric.lasmap.strategy.ChainMap`) and
the laser's free space (:class:`LaserLayer`); SONMAP's is the sonar occupancy grid. PP plans
on the representations that take part in the run (``members``): with SONMAP, on the grid's
known-free cells (the sonar sees glass); with LASMAP, its laser obstacles are added (the
laser sees absorbers the sonar does not); LASMAP alone gives PP only the laser layer —
which holds free what lies behind glass, the failure the paper warns of.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diktiometric.agents.laser_layer import LaserLayer
from diktiometric.lasmap.strategy import ChainMap, LasmapStrategyConfig
from diktiometric.planner import Costmap, PlannerConfig, build_costmap
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid


@dataclass
class Knowledge:
    spec: GridSpec
    grid: OccupancyGrid
    laser: LaserLayer
    chains: ChainMap
    planner: PlannerConfig
    members: frozenset[str]  # representations PP plans with: {"LASMAP", "SONMAP"}
    robot_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    T_world_robot: np.ndarray = field(default_factory=lambda: np.zeros(3))
    version: int = 0  # bumped by every sensing cycle
    _costmap: tuple[int, Costmap] | None = None

    @classmethod
    def create(
        cls,
        spec: GridSpec,
        grid: OccupancyGrid,
        planner: PlannerConfig,
        members: frozenset[str],
        lasmap: LasmapStrategyConfig = LasmapStrategyConfig(),
    ) -> Knowledge:
        return cls(spec, grid, LaserLayer(spec), ChainMap(lasmap), planner, members)

    def pp_probability(self) -> np.ndarray:
        if "SONMAP" in self.members:
            p = self.grid.probability()
            if "LASMAP" in self.members:
                p = np.where(self.laser.occupied(), 1.0, p)
            return p
        return self.laser.probability()

    def costmap(self) -> Costmap:
        """PP's costmap (known-free cells only), rebuilt once per sensing cycle."""
        if self._costmap is None or self._costmap[0] != self.version:
            self._costmap = (
                self.version,
                build_costmap(self.pp_probability(), self.spec, self.planner),
            )
        return self._costmap[1]


__all__ = ["Knowledge"]
