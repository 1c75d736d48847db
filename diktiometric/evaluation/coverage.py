"""How much of a world an exploration has mapped (simulation only: it reads the true world).

* :func:`coverage_reachable`: the fraction of the truly reachable free area whose occupancy
  is known. *Reachable*: the cells the robot's centre can reach from its start in the true
  world (PP's costmap of the rasterised world with the robot's radius, 4-connected from the
  start); *known*: the grid's evidence exceeds ``observed_logodds`` either way
  (``OccupancyGrid.observed``, the threshold the agreement figures use).
* :func:`wall_coverage`: the fraction of the laser-visible wall length that the diktiometric
  map represents within ``tolerance_m`` (5 cm): wall and absorber outlines (what the laser
  echoes) are sampled every ``sample_m``; a sample is *visible* when some reachable position
  (on a lattice of ``probe_m``) has it in line of sight within the laser's range; it is
  *represented* when an edge of the map (the places' views in the world frame) passes within
  ``tolerance_m`` of it.
* :func:`distance_to`: the distance travelled when a coverage curve first reached a level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diktiometric.planner import PlannerConfig, build_costmap, reachable_mask
from diktiometric.sonmap.occupancy import GridSpec, rasterise_world
from sensors.world import LASER_MATERIALS, World


@dataclass(frozen=True, eq=False)
class CoverageTruth:
    """What the figures compare against: ``reachable`` cells (grid shape) and the
    laser-visible wall samples ``wall_xy`` (N, 2), world frame, metres, with the length of wall
    each stands for."""

    spec: GridSpec
    reachable: np.ndarray
    wall_xy: np.ndarray
    wall_sample_m: np.ndarray  # (N,) the length of wall each sample stands for

    @property
    def reachable_area_m2(self) -> float:
        return float(self.reachable.sum()) * self.spec.resolution_m**2

    @property
    def wall_length_m(self) -> float:
        return float(self.wall_sample_m.sum())


def coverage_truth(
    world: World,
    spec: GridSpec,
    radius_m: float,
    laser_range_m: float,
    sample_m: float = 0.05,
    probe_m: float = 0.5,
) -> CoverageTruth:
    truth = rasterise_world(world, spec).astype(float)
    costmap = build_costmap(truth, spec, PlannerConfig(robot_radius_m=radius_m))
    reach = reachable_mask(costmap, np.asarray(world.start_pose, dtype=float)[:2])
    laser = world.segment_mask(LASER_MATERIALS)
    samples, lengths = [], []
    for a, b in zip(world.seg_a[laser], world.seg_b[laser], strict=True):
        length = float(np.hypot(*(b - a)))
        n = max(int(round(length / sample_m)), 1)
        t = (np.arange(n) + 0.5) / n
        samples.append(a + t[:, None] * (b - a))
        lengths.append(np.full(n, length / n))
    wall = np.vstack(samples) if samples else np.zeros((0, 2))
    wall_len = np.concatenate(lengths) if lengths else np.zeros(0)
    if not reach.any() or not len(wall):
        return CoverageTruth(spec, reach, np.zeros((0, 2)), np.zeros(0))
    # Probe positions: reachable cells on a coarse lattice.
    step = max(int(round(probe_m / spec.resolution_m)), 1)
    rows, cols = np.nonzero(reach)
    keep = (rows % step == 0) & (cols % step == 0)
    probes = spec.centre_of(rows[keep], cols[keep])
    if not len(probes):
        probes = spec.centre_of(rows[:1], cols[:1])
    visible = np.zeros(len(wall), dtype=bool)
    for p in probes:
        todo = ~visible
        near = todo & (np.hypot(*(wall - p).T) < laser_range_m)
        if near.any():
            idx = np.flatnonzero(near)
            visible[idx] = world.line_of_sight(p, wall[idx], LASER_MATERIALS, tolerance_m=1e-3)
    return CoverageTruth(spec, reach, wall[visible], wall_len[visible])


def coverage_reachable(
    logodds: np.ndarray, truth: CoverageTruth, observed_logodds: float = 0.5
) -> float:
    """Fraction of the reachable cells whose evidence exceeds ``observed_logodds``."""
    n = int(truth.reachable.sum())
    if n == 0:
        return 0.0
    known = np.abs(np.asarray(logodds)) > observed_logodds
    return float((known & truth.reachable).sum()) / n


def segment_distance(points_xy: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance (N,) from each point to the nearest of the segments (M, 2, 2); inf if none."""
    pts = np.asarray(points_xy, dtype=float).reshape(-1, 2)
    segs = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    out = np.full(len(pts), np.inf)
    if not len(segs):
        return out
    for chunk in range(0, len(segs), 512):
        s = segs[chunk : chunk + 512]
        a, e = s[:, 0], s[:, 1] - s[:, 0]
        ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
        w = pts[:, None, :] - a[None, :, :]
        t = np.clip(np.einsum("nmj,mj->nm", w, e) / ee, 0.0, 1.0)
        d = np.hypot(*(w - t[..., None] * e[None]).transpose(2, 0, 1))
        out = np.minimum(out, d.min(axis=1))
    return out


def wall_coverage(map_segments_xy: np.ndarray, truth: CoverageTruth, tolerance_m: float = 0.05):
    """Fraction of the laser-visible wall samples within ``tolerance_m`` of a map edge
    (``(M, 2, 2)`` segments, world frame); 0 when no wall is visible."""
    if not len(truth.wall_xy):
        return 0.0
    d = segment_distance(truth.wall_xy, map_segments_xy)
    return float(truth.wall_sample_m[d <= tolerance_m].sum() / truth.wall_sample_m.sum())


def distance_to(distance_m: np.ndarray, coverage: np.ndarray, level: float) -> float | None:
    """Distance travelled when ``coverage`` first reached ``level`` (None: never)."""
    cov = np.asarray(coverage, dtype=float)
    hit = np.flatnonzero(cov >= level)
    return None if hit.size == 0 else float(np.asarray(distance_m, dtype=float)[hit[0]])


__all__ = [
    "CoverageTruth",
    "coverage_reachable",
    "coverage_truth",
    "distance_to",
    "segment_distance",
    "wall_coverage",
]
