"""LASER: a laser range finder on a rotary table, turned a full 360° at each position.

The table turns about the robot's centre. Echoes come only from ``wall`` and ``absorber``
(the laser passes through glass). A beam that meets nothing within ``max_range_m`` reads
``inf`` (no return). Noise: Gaussian on the range (``range_sigma_m``) and on the bearing the
table reports (``angle_sigma_rad``): the beam really goes along ``angle + e``, while the scan
records the nominal angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.ranging import measured_ranges
from sensors.types import LaserScan
from sensors.world import LASER_MATERIALS, World


@dataclass(frozen=True)
class LaserConfig:
    n_beams: int = 360
    max_range_m: float = 8.0
    min_range_m: float = 0.05
    range_sigma_m: float = 0.01
    angle_sigma_rad: float = float(np.deg2rad(0.05))
    field_of_view_rad: float = 2.0 * np.pi

    def beam_angles_rad(self) -> np.ndarray:
        if self.field_of_view_rad >= 2.0 * np.pi - 1e-12:
            return -np.pi + np.arange(self.n_beams) * (2.0 * np.pi / self.n_beams)
        return np.linspace(-self.field_of_view_rad / 2, self.field_of_view_rad / 2, self.n_beams)


class Laser:
    """Simulated scans of a world; every draw comes from the generator handed in."""

    def __init__(self, world: World, config: LaserConfig = LaserConfig()) -> None:
        self.world = world
        self.config = config
        self._angles = config.beam_angles_rad()
        self._materials = tuple(LASER_MATERIALS)

    def scan(self, T_world_robot: np.ndarray, rng: np.random.Generator) -> LaserScan:
        cfg = self.config
        true_angles = self._angles + rng.normal(0.0, cfg.angle_sigma_rad, self._angles.shape)
        ranges, _ = self.world.cast_rays(
            T_world_robot[:2], T_world_robot[2] + true_angles, self._materials, cfg.max_range_m
        )
        noisy = measured_ranges(ranges, cfg.range_sigma_m, cfg.min_range_m, cfg.max_range_m, rng)
        return LaserScan(
            angles_rad=self._angles,
            ranges_m=noisy,
            max_range_m=cfg.max_range_m,
            range_sigma_m=cfg.range_sigma_m,
            angle_sigma_rad=cfg.angle_sigma_rad,
        )
