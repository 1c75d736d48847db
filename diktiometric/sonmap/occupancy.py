"""SONMAP's world model: an occupancy grid built from the sonar ring (paper, section 3, after
Elfes).

Every cell starts at probability 0.5 (log-odds 0, maximum uncertainty). A sonar reading
updates the cells inside its beam by Bayes' rule in log-odds form,
``l_cell += log(p(occ | z) / (1 - p(occ | z)))`` (the prior is 0.5, so its log-odds is 0), and
the sum is clamped to ``[-clamp_logodds, clamp_logodds]`` so that the grid can still change its
mind after many readings.

The evidence of a reading is the inverse sensor model of
:mod:`~diktiometric.sonmap.sonar_model` (:class:`SonarModel`), which takes the extent of the
beam into account, as in Elfes (1987); that module states it.

The grid frame is a :class:`GridSpec` in the frame of the poses given to the update (the
simulator's world frame, odometry, or later the explorer's estimate). Arrays are indexed
``[row, col]`` with ``row`` along +y and ``col`` along +x.

This module holds the grid itself (:class:`OccupancyGrid`, cell probability and entropy) and
:func:`build_grid` over a run. Its parts live beside it, one job each: the grid's geometry
(:mod:`~diktiometric.sonmap.gridspec`), the inverse sonar model
(:mod:`~diktiometric.sonmap.sonar_model`, over the row strips of
:mod:`~diktiometric.sonmap.sectors`), the true world's raster and the agreement figures
(:mod:`~diktiometric.sonmap.scoring`), the map_server / PGM / PNG files
(:mod:`~diktiometric.sonmap.mapio`) and the figures of a run's summary
(:mod:`~diktiometric.sonmap.report`). Their public names are re-exported here.
"""

from __future__ import annotations

import logging

import numpy as np

from diktiometric.sonmap.gridspec import MAX_CELLS, GridSpec
from diktiometric.sonmap.mapio import (
    FREE_THRESH,
    OCCUPIED_THRESH,
    PGM_FREE,
    PGM_OCCUPIED,
    PGM_UNKNOWN,
    LoadedMap,
    map_yaml_text,
    pgm_bytes,
    png_bytes,
    probability_image,
    read_map_server,
    trinary_image,
    write_map_server,
    write_png,
)
from diktiometric.sonmap.scoring import (
    Agreement,
    agreement,
    material_cells,
    obstacle_cell_stats,
    rasterise_segments,
    rasterise_world,
)
from diktiometric.sonmap.sonar_model import (
    SonarModel,
    ring_evidence,
    scan_points,
    sonar_logodds_update,
    specular_miss_probability,
)
from sensors.errors import ConfigError, MapFormatError
from sensors.types import LaserScan, SonarRing

log = logging.getLogger(__name__)


def logodds_to_probability(logodds: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(logodds, dtype=float)))


def probability_to_logodds(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=float), 1e-9, 1 - 1e-9)
    return np.log(p / (1.0 - p))


def entropy_bits(p: np.ndarray) -> np.ndarray:
    """Cell entropy H(p) = -p log2 p - (1-p) log2 (1-p), bits (1 at p = 0.5, 0 at 0 or 1)."""
    p = np.clip(np.asarray(p, dtype=float), 1e-12, 1 - 1e-12)
    return -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p))


# --- the grid ---------------------------------------------------------------------------------


class OccupancyGrid:
    """Log-odds occupancy grid. ``logodds[row, col]`` starts at 0 (p = 0.5).

    With ``model.specular_memory`` the grid also keeps ``echo_memory`` (3, rows * cols): per
    cell, the summed occupied evidence of the echoes it got and the evidence-weighted sums of
    the cos and sin of twice the direction (transducer to cell) they came from; the free cones
    of later readings read it (:func:`specular_miss_probability`).

    With ``model.glass_memory`` it keeps what :mod:`~diktiometric.sonmap.glass` reads:
    ``glass_memory`` (5, rows * cols), the same sums for the echoes whose cone the laser
    passes beyond their range (the sonar heard a surface the laser passes through), and the
    evidence-weighted sums of the grid x and y (metres) of the robot that heard them;
    ``free_by_direction`` (bins, rows * cols), the free evidence each cell got from rays in
    each direction bin; and
    ``driven`` (rows, cols), the cells the robot's disk swept (free whatever the sonar says).
    """

    def __init__(self, spec: GridSpec, model: SonarModel = SonarModel()) -> None:
        self.spec = spec
        self.model = model
        self.logodds = np.zeros(spec.shape, dtype=float)
        self.echo_memory = np.zeros((3, spec.size)) if model.specular_memory else None
        self.glass_memory = self.free_by_direction = self.driven = None
        if model.glass_memory:
            self.glass_memory = np.zeros((5, spec.size))
            self.free_by_direction = np.zeros((model.free_direction_bins, spec.size), np.float32)
            self.driven = np.zeros(spec.shape, dtype=bool)
        self.n_updates = 0
        # The probability and entropy of the log-odds they were computed from, found again by
        # content (the agents of one negotiation round read them several times between updates).
        self._derived: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None

    def update_sonar(
        self, T_grid_robot: np.ndarray, ring: SonarRing, scan: LaserScan | None = None
    ) -> None:
        """Fuse one reading of the whole ring taken at ``T_grid_robot`` (grid frame).

        The evidence of the ring's readings is summed, then the grid is clamped once. With
        ``model.explain_echoes``, ``scan`` (the laser's turn at the same pose) narrows the
        arcs of the echoes it explains; without a scan the model is the sonar's alone.
        """
        laser = None
        if scan is not None and self.model.explain_echoes:
            laser = scan_points(T_grid_robot, scan)
        flat, delta, arcs, rays = ring_evidence(
            self.spec, T_grid_robot, ring, self.model, self.logodds, self.echo_memory, laser
        )
        self.n_updates += 1
        if flat.size == 0:
            return
        if arcs is not None:
            arc_flat, arc_delta, c2, s2, through = arcs
            w = arc_delta.astype(float)
            sums = (w, w * c2, w * s2)  # the evidence and its doubled direction
            if self.echo_memory is not None:
                for k, v in enumerate(sums):
                    np.add.at(self.echo_memory[k], arc_flat, v)
            if self.glass_memory is not None and through is not None and through.any():
                g = np.flatnonzero(through)
                # ... and where the robot heard it from (the evidence-weighted x and y)
                heard_from = (w * float(T_grid_robot[0]), w * float(T_grid_robot[1]))
                for k, v in enumerate((*sums, *heard_from)):
                    np.add.at(self.glass_memory[k], arc_flat[g], v[g])
        if rays is not None and self.free_by_direction is not None:
            ray_flat, ray_w, ray_bin = rays
            key = ray_bin * self.spec.size + ray_flat
            np.add.at(self.free_by_direction.reshape(-1), key, ray_w)
        cells = self.logodds.reshape(-1)
        np.add.at(cells, flat, delta)  # unbuffered: a cell in two beams gets both
        clamp = self.model.clamp_logodds
        cells[flat] = np.clip(cells[flat], -clamp, clamp)

    def clear_footprint(
        self, T_grid_robot: np.ndarray, radius_m: float, l_free: float = -2.0
    ) -> None:
        """Mark the robot's own disk free: the robot stands there, so nothing else does. The
        sonar never sees this disk (the transducers sit on its rim and look outwards)."""
        self.clear_swept(T_grid_robot, T_grid_robot, radius_m, l_free)

    def clear_swept(
        self, T_from: np.ndarray, T_to: np.ndarray, radius_m: float, l_free: float = -2.0
    ) -> None:
        """Mark free the cells the robot's disk swept driving straight from ``T_from`` to
        ``T_to`` (grid frame): it drove through them, so they hold no obstacle. Cells whose
        centre lies within ``radius_m`` of the segment get ``l_free`` (clamped)."""
        a = np.asarray(T_from, dtype=float)[:2]
        b = np.asarray(T_to, dtype=float)[:2]
        lo = np.minimum(a, b) - radius_m
        hi = np.maximum(a, b) + radius_m
        (r0, r1), (c0, c1) = self.spec.cell_of(np.array([lo, hi]))
        r0, r1 = max(int(r0), 0), min(int(r1), self.spec.shape[0] - 1)
        c0, c1 = max(int(c0), 0), min(int(c1), self.spec.shape[1] - 1)
        if r0 > r1 or c0 > c1:
            return
        res = self.spec.resolution_m
        cx = self.spec.origin_xy[0] + (np.arange(c0, c1 + 1) + 0.5) * res
        cy = self.spec.origin_xy[1] + (np.arange(r0, r1 + 1) + 0.5) * res
        px, py = cx[None, :] - a[0], cy[:, None] - a[1]
        e = b - a
        ee = float(e @ e)
        s = np.clip((px * e[0] + py * e[1]) / ee, 0.0, 1.0) if ee > 0 else np.zeros_like(px)
        inside = (px - s * e[0]) ** 2 + (py - s * e[1]) ** 2 <= radius_m**2
        win = self.logodds[r0 : r1 + 1, c0 : c1 + 1]
        win[inside] = np.maximum(win[inside] + l_free, -self.model.clamp_logodds)
        if self.driven is not None:
            self.driven[r0 : r1 + 1, c0 : c1 + 1] |= inside

    def probability(self) -> np.ndarray:
        """p(occupied) of every cell, read-only (computed once per content of ``logodds``)."""
        derived = self._derived
        if derived is None or not np.array_equal(derived[0], self.logodds):
            p = logodds_to_probability(self.logodds)
            p.flags.writeable = False
            derived = self._derived = (self.logodds.copy(), p, None)
        return derived[1]

    def entropy_bits(self) -> np.ndarray:
        """Cell entropy (bits) of every cell, read-only (as :meth:`probability`)."""
        p = self.probability()
        h = self._derived[2]
        if h is None:
            h = entropy_bits(p)
            h.flags.writeable = False
            self._derived = (self._derived[0], p, h)
        return h

    def observed(self, threshold_logodds: float = 0.5) -> np.ndarray:
        """Cells whose evidence exceeds the threshold either way."""
        return np.abs(self.logodds) > threshold_logodds


# --- a whole run --------------------------------------------------------------------------------


def build_grid(
    observations,
    spec: GridSpec,
    model: SonarModel = SonarModel(),
    pose: str = "true",
    robot_radius_m: float | None = 0.25,
) -> tuple[OccupancyGrid, np.ndarray]:
    """Fuse the sonar rings of a run into a new grid; returns ``(grid, poses (N, 3))``.

    ``pose`` says which pose places each ring: ``"true"`` (the simulator's ``T_world_robot``)
    or ``"odom"`` (``T_odom_robot``); the grid's frame is that pose's frame. Observations
    without a sonar ring are skipped; with ``robot_radius_m`` the disk the robot swept from
    each pose to the next is cleared (:meth:`OccupancyGrid.clear_swept`). The observation's
    laser scan goes with its ring (used by a model with ``explain_echoes``).
    """
    if pose not in ("true", "odom"):
        raise ConfigError(f"occupancy: pose must be 'true' or 'odom', got {pose!r}")
    grid = OccupancyGrid(spec, model)
    poses: list[np.ndarray] = []
    for obs in observations:
        if obs.sonar is None:
            continue
        T = obs.true_pose if pose == "true" else obs.odom_pose
        if T is None:
            raise ConfigError(
                f"occupancy: observation {obs.index} has no true pose (use pose='odom')"
            )
        grid.update_sonar(T, obs.sonar, obs.scan)
        if robot_radius_m:
            # The robot drove straight from its last pose to this one (rotate, then translate).
            grid.clear_swept(poses[-1] if poses else T, T, robot_radius_m)
        poses.append(np.asarray(T, dtype=float))
    return grid, (np.array(poses) if poses else np.zeros((0, 3)))


__all__ = [
    "FREE_THRESH",
    "MAX_CELLS",
    "OCCUPIED_THRESH",
    "PGM_FREE",
    "PGM_OCCUPIED",
    "PGM_UNKNOWN",
    "Agreement",
    "GridSpec",
    "LoadedMap",
    "MapFormatError",
    "OccupancyGrid",
    "SonarModel",
    "agreement",
    "build_grid",
    "entropy_bits",
    "logodds_to_probability",
    "map_yaml_text",
    "material_cells",
    "obstacle_cell_stats",
    "pgm_bytes",
    "png_bytes",
    "probability_image",
    "probability_to_logodds",
    "rasterise_segments",
    "rasterise_world",
    "read_map_server",
    "scan_points",
    "sonar_logodds_update",
    "specular_miss_probability",
    "trinary_image",
    "write_map_server",
    "write_png",
]
