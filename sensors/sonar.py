"""SONAR: a ring of 24 ultrasonic transducers, one every 15°, after the Polaroid sensors.

Each transducer emits a cone of half-angle ``half_angle_rad`` (12.5° by default). The cone is
sampled by ``rays_per_cone`` rays; a ray that meets a ``wall`` or ``glass`` surface returns an
echo only if its incidence angle (between the ray and the surface normal) is under
``incidence_limit_rad`` — beyond it the sound reflects specularly away. The reading is the
nearest such echo, plus Gaussian range noise ``range_sigma_m``; no echo within
``max_range_m`` reads ``inf``. Sound passes through ``absorber`` surfaces without returning.
The transducers sit on the robot's rim (``ring_radius_m``) and range from there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.geometry import rot2
from sensors.ranging import measured_ranges
from sensors.types import SonarRing
from sensors.world import SONAR_MATERIALS, World


@dataclass(frozen=True)
class SonarConfig:
    n_transducers: int = 24
    half_angle_rad: float = float(np.deg2rad(12.5))
    max_range_m: float = 6.0
    min_range_m: float = 0.15
    range_sigma_m: float = 0.02
    incidence_limit_rad: float = float(np.deg2rad(30.0))
    rays_per_cone: int = 11
    ring_radius_m: float = 0.25

    def bearings_rad(self) -> np.ndarray:
        return np.arange(self.n_transducers) * (2.0 * np.pi / self.n_transducers)


class Sonar:
    def __init__(self, world: World, config: SonarConfig = SonarConfig()) -> None:
        self.world = world
        self.config = config
        cfg = config
        self._bearings = cfg.bearings_rad()
        self._offsets = cfg.ring_radius_m * np.column_stack(
            [np.cos(self._bearings), np.sin(self._bearings)]
        )
        self._spread = np.linspace(-cfg.half_angle_rad, cfg.half_angle_rad, cfg.rays_per_cone)
        self._materials = tuple(SONAR_MATERIALS)

    def ring(self, T_world_robot: np.ndarray, rng: np.random.Generator) -> SonarRing:
        cfg = self.config
        x, y, th = T_world_robot
        origins = np.array([x, y]) + self._offsets @ rot2(-th)  # rows R(th) offset
        ray_dirs = (th + self._bearings[:, None] + self._spread[None, :]).reshape(-1)
        ray_origins = np.repeat(origins, cfg.rays_per_cone, axis=0)
        ranges, seg = self.world.cast_rays(ray_origins, ray_dirs, self._materials, cfg.max_range_m)
        hit = seg >= 0
        cos_incidence = np.zeros_like(ranges)
        if np.any(hit):
            e = self.world.segment_directions(seg[hit])
            d = np.column_stack([np.cos(ray_dirs[hit]), np.sin(ray_dirs[hit])])
            cos_incidence[hit] = np.abs(d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0])
        echo = hit & (cos_incidence >= np.cos(cfg.incidence_limit_rad))
        ranges = np.where(echo, ranges, np.inf).reshape(cfg.n_transducers, cfg.rays_per_cone)
        nearest = ranges.min(axis=1)
        noisy = measured_ranges(nearest, cfg.range_sigma_m, cfg.min_range_m, cfg.max_range_m, rng)
        return SonarRing(
            angles_rad=self._bearings,
            ranges_m=noisy,
            offsets_robot_xy=self._offsets,
            max_range_m=cfg.max_range_m,
            half_angle_rad=cfg.half_angle_rad,
            range_sigma_m=cfg.range_sigma_m,
        )
