"""The tracking map: echo points that outlive a place, which every keyframe is registered against.

A place is small (its corners' errors grow with their lever arm from its frame, and the dense
weighted least squares costs O(k³) in its corners), but a keyframe registered against a small
cloud slips: a few metres of wall fix little. So the robot is tracked against a longer-lived
point map, anchored in the frame of a place (its *anchor*): the echoes of every keyframe since
the map was anchored, one point per voxel with normals (``lasmap.matching.scan_to_map``). The
places opened while it lives keep their frames in it (``T_anchor_place``), so a keyframe
registered there gives its pose in the current place exactly: ``T_place_key = T_anchor_place⁻¹
T_anchor_key``.

When a new place opens farther than ``extent_m`` from the anchor, the tracking map is anchored
anew at that place, keeping the old map's points within ``seed_radius_m`` of it (moved into the
new frame), so tracking never starts from one scan. A fit that is refused or does not converge
(a slip) would corrupt the rigid map for every later scan: with ``new_place_on_doubt`` that
keyframe is placed by odometry (or its corners), opens a new place and a fresh, unseeded
tracking map, so the slip becomes an arc the loop closures can correct. With ``loose_places`` a
place a degenerate fit opened (a corridor: the prediction held the free axis) is *loose*: its
frame stands against the points only as well as odometry did, so the map builder merges no view
into it and the map is never anchored anew at it.

An arc between two places of one tracking map holds their displacement in it; its covariance is
the registration's plus a **drift** term over the path driven in the place it leaves
(σ = ``drift_xy_m`` + ``drift_xy_per_m`` · path, ``drift_theta_rad`` + ``drift_theta_per_m`` ·
path): the registration's own covariance assumes independent residuals, and the map it was
registered against has drifted by about that much since the place's frame was fixed.

Measured on ``intel-raw.clf`` by ``scripts/registration_experiment.py`` (docs/registration.md),
which chose these defaults: 8 m extent, 8 m seeds, drift 1 cm + 1 %, 0.2° + 0.1°/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.matching.scan_to_map import PlaceMap as PointMap
from sensors.errors import ConfigError
from sensors.geometry import between, compose, inverse, transform_points


@dataclass(frozen=True)
class TrackingConfig:
    """The tracking map's bounds and the arcs' drift term (metres, radians)."""

    enabled: bool = True
    extent_m: float = 8.0
    seed_radius_m: float = 8.0
    new_place_on_doubt: bool = True
    degenerate_prior: bool = True  # a corridor's fit kept, its free axis held by odometry
    odometry_prior: bool = False  # the prediction as a Gaussian term of every fit
    # A fit refused from the prediction is tried again from headings every ``search_step_rad``
    # within ``search_sigmas`` of the prediction's heading σ (a turn's odometry can be tens of
    # degrees off, past the registration's basin); the best accepted fit is kept only if every
    # other accepted pose has an inlier fraction ``search_margin`` lower (else: ambiguous).
    search_sigmas: float = 3.0
    search_step_rad: float = float(np.deg2rad(10.0))
    search_agree_m: float = 0.05
    search_agree_rad: float = float(np.deg2rad(2.0))
    search_margin: float = 0.2
    # A fit from the prediction with fewer inliers than this is doubted as well: the headings
    # are searched, the fit among the candidates (odometry after turns on the spot can leave
    # the heading 70° off, σ 24°, and the fit then lands in a 90° alias of a square junction
    # with half its points matched: the office explored with seed 6). Real scans' good fits
    # have more: on intel-raw 1 of 2613 fits falls under 0.7. None: no such doubt.
    search_below_inliers: float | None = 0.7
    # A fit is kept only if its position agrees with the prediction's: d² (2 dof) under the
    # two covariances at most this (χ²(2) at 99.99 %; None: no check). See mapping._agrees.
    agree_chi2: float | None = 18.42
    # Two places of one tracking map are related by fits against the same points: a corners
    # loop between them would measure that again, from the same scans and less precisely, and
    # pull the chain towards its error (the corridor explored with seed 1: a corners loop 0.19°
    # off turned the whole map 0.13°, 5 cm at 25 m). False: such a loop is sought by scan
    # registration alone; True: by corners first, as anywhere else.
    corner_loops_within_map: bool = False
    # A place a degenerate fit opened is loose (its frame only as good as odometry along the
    # free axis): no view merged into it, the map never anchored anew at it. On while exploring
    # (runners.explore); off by default: on the office test route (a scan a metre) it kept one
    # view out and the refinement ended 6.6 mm worse (docs/mapping.md).
    loose_places: bool = False
    drift_xy_m: float = 0.01
    drift_xy_per_m: float = 0.01
    drift_theta_rad: float = float(np.deg2rad(0.2))
    drift_theta_per_m: float = float(np.deg2rad(0.1))

    def __post_init__(self) -> None:
        for name in ("extent_m", "seed_radius_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"TrackingConfig.{name} must be positive and finite, got {v}")
        if self.search_below_inliers is not None and not 0 < self.search_below_inliers <= 1:
            raise ConfigError("TrackingConfig.search_below_inliers must be in (0, 1] or None")
        if self.agree_chi2 is not None and not self.agree_chi2 > 0:
            raise ConfigError("TrackingConfig.agree_chi2 must be positive or None")
        if not (self.search_sigmas >= 0 and self.search_step_rad > 0):
            raise ConfigError("TrackingConfig: search_sigmas must be >= 0 and search_step_rad > 0")
        for name in ("drift_xy_m", "drift_xy_per_m", "drift_theta_rad", "drift_theta_per_m"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"TrackingConfig.{name} must be >= 0")

    def drift_cov(self, path_m: float) -> np.ndarray:
        """The drift's covariance (diagonal, isotropic in x-y) over ``path_m`` driven."""
        sxy = self.drift_xy_m + self.drift_xy_per_m * path_m
        sth = self.drift_theta_rad + self.drift_theta_per_m * path_m
        return np.diag([sxy**2, sxy**2, sth**2])


def grow(cloud: PointMap, sizes: list[int], points_xy: np.ndarray) -> None:
    """Add one batch of points to ``cloud``, sealed (``PointMap.add_batch``: its normals are
    those of the map as it is after it, computed when the cloud is next read), recording the
    cloud's size after it in ``sizes``: a point's normal depends on the map as it was when the
    point arrived, so :func:`replay` of the batches rebuilds the cloud exactly."""
    cloud.add_batch(points_xy)
    sizes.append(len(cloud))


def replay(cell_m: float, points_xy: np.ndarray, sizes: list[int]) -> PointMap:
    """The cloud :func:`grow` built, from its points (in order) and its batch sizes."""
    cloud = PointMap(cell_m)
    start = 0
    for end in sizes:
        if end < start or end > len(points_xy):
            raise ValueError(f"batch sizes {sizes} do not fit {len(points_xy)} points")
        cloud.add(points_xy[start:end])
        if len(cloud.points_xy) != end:
            raise ValueError(f"batch ending at point {end} did not replay to {end} points")
        start = end
    if start != len(points_xy):
        raise ValueError(f"{len(points_xy)} points but batches end at {start}")
    return cloud


@dataclass
class TrackingMap:
    """Points in the anchor place's frame and the frames of the places opened in it;
    ``loose``: the places a degenerate fit opened (the prediction held the free axis, so
    their frames stand against the points only as well as odometry did there)."""

    anchor_id: int
    cloud: PointMap
    sizes: list[int] = field(default_factory=list)
    T_anchor_place: dict[int, np.ndarray] = field(default_factory=dict)
    loose: set[int] = field(default_factory=set)

    @classmethod
    def anchored(cls, place_id: int, cell_m: float) -> TrackingMap:
        return cls(place_id, PointMap(cell_m), [], {place_id: np.zeros(3)})

    def add(self, T_anchor_key: np.ndarray, points_key_xy: np.ndarray) -> None:
        grow(self.cloud, self.sizes, transform_points(T_anchor_key, points_key_xy))

    def T_place_key(self, place_id: int, T_anchor_key: np.ndarray) -> np.ndarray:
        return between(self.T_anchor_place[place_id], T_anchor_key)

    def T_anchor_key(self, place_id: int, T_place_key: np.ndarray) -> np.ndarray:
        return compose(self.T_anchor_place[place_id], T_place_key)

    def reanchored(self, place_id: int, seed_radius_m: float) -> TrackingMap:
        """A new tracking map anchored at ``place_id`` (a place of this one), seeded with this
        map's points within ``seed_radius_m`` of that place's origin."""
        T = self.T_anchor_place[place_id]
        new = TrackingMap.anchored(place_id, self.cloud.voxel_m)
        seed = self.cloud.within(T[:2], seed_radius_m)
        grow(new.cloud, new.sizes, transform_points(inverse(T), seed))
        return new

    def extent_m(self, place_id: int) -> float:
        """How far ``place_id``'s origin is from the anchor's."""
        return float(np.hypot(*self.T_anchor_place[place_id][:2]))


__all__ = ["TrackingConfig", "TrackingMap", "grow", "replay"]
