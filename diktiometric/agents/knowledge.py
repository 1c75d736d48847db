"""What the representation agents know, and the costmap PP plans on.

LASMAP's knowledge is the map's chains (:class:`diktiometric.lasmap.strategy.ChainMap`) and
the laser's free space (:class:`LaserLayer`); SONMAP's is the sonar occupancy grid. PP plans
on the representations that take part in the run (``members``): with SONMAP, on the grid's
known-free cells (the sonar sees glass); with LASMAP, its laser obstacles are added (the
laser sees absorbers the sonar does not); LASMAP alone gives PP only the laser layer —
which holds free what lies behind glass, the failure the paper warns of. Near glass the
sonar heard, PP does not count as free the cells the sonar's cones cleared only at grazing
incidence to it (:func:`diktiometric.sonmap.glass.unproven_free`): a pane's unheard stretch.
With LASMAP, PP also counts free only what the laser saw free (``laser_gap_cells``): a
sonar cone's edge sweeps cells free past the end of a wall it has not heard, and through a
box it meets at grazing incidence, where the laser's thin rays stop at the surface.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diktiometric.agents.laser_layer import LaserLayer
from diktiometric.lasmap.strategy import ChainMap, LasmapStrategyConfig
from diktiometric.planner import Costmap, PlannerConfig, build_costmap, nearest_open
from diktiometric.sonmap.glass import GlassConfig, unproven_free
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

CONTACT_M = 0.1  # the obstacle a contact reveals: a disk of this radius at the contact point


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
    # Where the robot met what its maps held free (a bumper, an echo MOVE stopped for): held
    # occupied on PP's grid for good, since the free cones of later readings would clear
    # them again (glass the sonar meets at grazing incidence).
    contacts_xy: list = field(default_factory=list)
    glass: GlassConfig = GlassConfig()
    # With LASMAP: PP counts free only cells the laser saw free, the gaps between its beams
    # (1° apart: 14 cm at 8 m) up to this many cells closed; None: the sonar's free alone.
    laser_gap_cells: int | None = 2
    _costmap: tuple[int, Costmap] | None = None

    @classmethod
    def create(
        cls,
        spec: GridSpec,
        grid: OccupancyGrid,
        planner: PlannerConfig,
        members: frozenset[str],
        lasmap: LasmapStrategyConfig = LasmapStrategyConfig(),
        laser_gap_cells: int | None = 2,
    ) -> Knowledge:
        return cls(
            spec,
            grid,
            LaserLayer(spec),
            ChainMap(lasmap),
            planner,
            members,
            laser_gap_cells=laser_gap_cells,
        )

    def contact_cells(self) -> np.ndarray:
        """The cells whose centre lies within ``CONTACT_M`` of a contact."""
        return self.spec.cells_near(np.array(self.contacts_xy), CONTACT_M)

    def pp_probability(self) -> np.ndarray:
        if "SONMAP" in self.members:
            p = self.grid.probability()
            unproven = unproven_free(self.grid, self.glass, self.laser.occupied())
            if unproven.any():
                p = np.where(unproven, np.maximum(p, 0.5), p)  # unknown, not free
            if self.contacts_xy:
                p = np.where(self.contact_cells(), 1.0, p)
            if "LASMAP" in self.members:
                p = np.where(self.laser.occupied(), 1.0, p)
                if self.laser_gap_cells is not None:
                    seen = self.laser.seen_free(self.laser_gap_cells)
                    p = np.where(seen, p, np.maximum(p, 0.5))  # the laser has not seen it
            return p
        return self.laser.probability()

    def standing(self, costmap: Costmap, within_m: float = 0.6) -> np.ndarray:
        """Where the robot stands for planning: its own position, or — when the costmap
        holds it blocked (a wall nearer than the inflation, sonar noise) — the centre of the
        nearest open cell within ``within_m``; its own position if there is none."""
        open_xy = nearest_open(costmap, self.robot_xy, within_m)
        return self.robot_xy.copy() if open_xy is None else open_xy

    def costmap(self) -> Costmap:
        """PP's costmap (known-free cells only), rebuilt once per sensing cycle."""
        if self._costmap is None or self._costmap[0] != self.version:
            self._costmap = (
                self.version,
                build_costmap(self.pp_probability(), self.spec, self.planner),
            )
        return self._costmap[1]


__all__ = ["CONTACT_M", "Knowledge", "nearest_open"]
