"""SONMAP's world model: an occupancy grid built from the sonar ring (paper, section 3, after
Elfes).

Every cell starts at probability 0.5 (log-odds 0, maximum uncertainty). A sonar reading
updates the cells inside its beam by Bayes' rule in log-odds form,
``l_cell += log(p(occ | z) / (1 - p(occ | z)))`` (the prior is 0.5, so its log-odds is 0), and
the sum is clamped to ``[-clamp_logodds, clamp_logodds]`` so that the grid can still change its
mind after many readings.

The inverse sensor model (:class:`SonarModel`) takes the extent of the beam into account, as in
Elfes (1987). For a transducer at ``s`` pointing along ``u`` with half-angle ``beta``, a cell
centre at distance ``rho`` and off-axis angle ``phi`` is inside the beam when ``|phi| <= beta``.
Off-axis angles are measured as ``t = tan(phi) / tan(beta)`` (no arctan per cell; for a 12.5°
beam it differs from ``phi / beta`` by under 2 %). Angular weight ``A = 1 - t**2``.

* **Echo at range R.** The arc half-width is ``eps = 2 sigma_r + resolution * sqrt(2) / 2``
  (``arc_width="cell"``): a cell is in the arc when any of it may lie within two sigmas of the
  range (the first round's ``max(2 sigma_r, resolution)`` is ``arc_width="first_round"``).
  Free cone, ``rho < R - eps``: ``dl = l_free * A * F(rho)``, where the radial profile ``F`` is
  ``1`` (``free_profile="flat"``, the default) or Elfes' ``1 - (rho / (R - eps))**2``
  (``"elfes"``: firm near the transducer, fading towards the arc).
  Occupied arc, ``|rho - R| <= eps``:
  ``dl = l_occupied * k * A**arc_angular_power * (1 - ((rho - R) / eps)**2)``, with the
  dilution ``k = min(1, arc_reference_m / (2 beta R))``: the echo came from one point of the
  arc, so a wide (far) arc says less about each of its cells than a narrow (near) one. The
  arc's angular weight is squared by default (``arc_angular_power=2``): an echo is heard
  through the transducer's pattern twice, on the way out and on the way back, so its
  two-way sensitivity off the axis is the square of the one-way pattern that weighs the free
  cone. With ``condition_arc`` (default on) the arc's evidence is shared in proportion to
  each cell's present p(occupied) (``arc_share="elfes"``: Elfes' normalisation) or to its
  odds (``"odds"``: Bayes' rule for "one cell of the arc echoed"), renormalised to the same
  total per beam and capped at ``l_occupied`` per cell (``arc_refill`` gives what the cap cut
  off to the arc's other cells).
* **Occlusion** (``occlusion_logodds``, default 3): sound does not pass through a wall. In
  every thin angular slice of a beam (``occlusion_bins`` per beam), the free cone stops just
  behind the first cell the grid already holds occupied above that log-odds; that cell is
  still cleared (it may be a specular surface the reading slid off, or a smear).
* **No echo** (``inf``: nothing in range, or a surface seen beyond the incidence limit that
  reflected the sound away — glass at a steep angle does this). It clears only up to
  ``no_echo_clear_m``, with the weaker ``l_free_no_echo``, because a specular surface further
  away would otherwise be erased by every reading that slid off it.
* **Specular memory** (``specular_memory``, off by default): the grid remembers the
  directions its cells echoed from and a free cone spares a cell in proportion to the chance
  that a surface there, facing the way it echoed, would have reflected the reading away
  (:func:`specular_miss_probability`). It keeps glass, but it keeps the smear of wide arcs just
  as firmly (doors close; docs/occupancy.md has the figures), so it is an option.

The defaults were chosen on ``fig3`` (docs/occupancy.md has the sweep): with the flat profile
the front of a wall is carved cleanly by the readings that pass in front of it, and occupied
evidence (+2.0) outweighs one free pass (-0.2) because a glass cell is seen at a good
incidence by few readings but swept by many oblique ones that slid off it.
:meth:`SonarModel.elfes` is the model as Elfes wrote it (his radial profile, weaker occupied
evidence) for comparison; :meth:`SonarModel.first_round` is this project's first model;
:meth:`SonarModel.bayes_arc` shares the arc by odds (fewer false walls, fewer glass cells).

The grid frame is a :class:`GridSpec` in the frame of the poses given to the update (the
simulator's world frame, odometry, or later the explorer's estimate). Arrays are indexed
``[row, col]`` with ``row`` along +y and ``col`` along +x.

The module also rasterises a true world into the same grid (for evaluation), computes cell
entropy, and exports the grid as a ROS ``map_server`` pair (``map.yaml`` + PGM) and as a PNG.
"""

from __future__ import annotations

import logging
import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sensors.errors import ConfigError, DiktiometricError
from sensors.types import SonarRing
from sensors.world import World

log = logging.getLogger(__name__)


class MapFormatError(DiktiometricError):
    """A map.yaml or map image that cannot be read; the message names the file and field."""


MAX_CELLS = 50_000_000  # 400 MB of float64 log-odds: more is a mistake, not a map

# --- the grid's geometry ----------------------------------------------------------------------


@dataclass(frozen=True)
class GridSpec:
    """Where the grid lies: ``origin_xy`` is the outer corner of cell (0, 0) (its minimum x and
    y), in metres in the frame of the poses fed to the grid; cells are squares of
    ``resolution_m``; ``shape`` is ``(rows, cols)`` = (cells along y, cells along x)."""

    origin_xy: tuple[float, float]
    resolution_m: float
    shape: tuple[int, int]

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise ConfigError(f"grid: resolution_m must be positive, got {self.resolution_m}")
        rows, cols = self.shape
        if rows < 1 or cols < 1:
            raise ConfigError(f"grid: shape must be at least 1 x 1, got {self.shape}")
        if rows * cols > MAX_CELLS:
            raise ConfigError(
                f"grid: {rows} x {cols} cells is over {MAX_CELLS:,} (a coarser resolution_m?)"
            )
        object.__setattr__(self, "origin_xy", (float(self.origin_xy[0]), float(self.origin_xy[1])))
        object.__setattr__(self, "shape", (int(rows), int(cols)))

    @classmethod
    def around(
        cls,
        bounds_xy: tuple[float, float, float, float],
        resolution_m: float,
        margin_m: float = 0.5,
    ) -> GridSpec:
        """A grid covering ``(xmin, ymin, xmax, ymax)`` plus a margin. The origin is put half a
        cell off the resolution lattice so that walls on round coordinates (whole metres) fall
        in the middle of a cell row or column rather than on the edge between two."""
        xmin, ymin, xmax, ymax = (float(v) for v in bounds_xy)
        r = float(resolution_m)
        if not (r > 0 and math.isfinite(r)):
            raise ConfigError(f"grid: resolution_m must be positive, got {resolution_m}")
        if not all(math.isfinite(v) for v in (xmin, ymin, xmax, ymax, margin_m)):
            raise ConfigError(f"grid: bounds and margin must be finite, got {bounds_xy}")
        x0 = math.floor((xmin - margin_m) / r) * r - r / 2
        y0 = math.floor((ymin - margin_m) / r) * r - r / 2
        cols = int(math.ceil((xmax + margin_m - x0) / r))
        rows = int(math.ceil((ymax + margin_m - y0) / r))
        return cls((x0, y0), r, (rows, cols))

    @classmethod
    def for_world(cls, world: World, resolution_m: float = 0.05, margin_m: float = 0.5) -> GridSpec:
        return cls.around(world.bounds(), resolution_m, margin_m)

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1]

    def cell_of(self, points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) int arrays of the cells holding the points (N, 2); may lie outside."""
        p = np.asarray(points_xy, dtype=float).reshape(-1, 2)
        cols = np.floor((p[:, 0] - self.origin_xy[0]) / self.resolution_m).astype(np.int64)
        rows = np.floor((p[:, 1] - self.origin_xy[1]) / self.resolution_m).astype(np.int64)
        return rows, cols

    def inside(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])

    def centre_of(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Centres (N, 2) of the given cells, metres."""
        r = self.resolution_m
        return np.column_stack(
            [
                self.origin_xy[0] + (np.asarray(cols) + 0.5) * r,
                self.origin_xy[1] + (np.asarray(rows) + 0.5) * r,
            ]
        )

    def centres_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """x (cols,) and y (rows,) of the cell centres."""
        r = self.resolution_m
        xs = self.origin_xy[0] + (np.arange(self.shape[1]) + 0.5) * r
        ys = self.origin_xy[1] + (np.arange(self.shape[0]) + 0.5) * r
        return xs, ys

    def extent_xy(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid, for plotting."""
        x0, y0 = self.origin_xy
        return (
            x0,
            x0 + self.shape[1] * self.resolution_m,
            y0,
            y0 + self.shape[0] * self.resolution_m,
        )


# --- the sensor model -------------------------------------------------------------------------


@dataclass(frozen=True)
class SonarModel:
    """Parameters of the inverse sonar model (see the module docstring), log-odds units.

    ``l_occupied`` 2.0 ≈ p 0.88 at the arc peak of a near echo; ``l_free`` -0.2 ≈ p 0.45 in
    the free cone; ``l_free_no_echo`` -0.1 ≈ p 0.48. ``arc_reference_m`` is the arc width
    (metres) under which an echo's evidence is not diluted. ``no_echo_clear_m`` is how far a
    reading with no echo clears, from the transducer (metres). ``min_range_m`` ignores cells
    nearer than that to the transducer. ``clamp_logodds`` bounds every cell (±4 ≈ p 0.018 to
    0.982). ``free_profile`` is ``"flat"`` or ``"elfes"``; ``condition_arc`` turns the arc's
    conditioning on, ``arc_share`` (``"elfes"`` or ``"odds"``) says how, ``arc_refill`` hands
    on what the per-cell cap cuts off; ``arc_angular_power`` raises the arc's angular weight
    (2: the two-way beam pattern); ``arc_width`` is ``"cell"`` or ``"first_round"``.
    ``occlusion_logodds`` (None: off) is the log-odds above which a known cell stops the free
    cone behind it, per slice of ``occlusion_bins`` per beam. ``specular_memory`` with
    ``incidence_limit_rad`` (radians from the normal beyond which a surface does not echo)
    spares cells whose echo directions say this reading would have slid off them.
    """

    l_occupied: float = 2.0
    l_free: float = -0.2
    l_free_no_echo: float = -0.1
    no_echo_clear_m: float = 0.8
    arc_reference_m: float = 0.5
    min_range_m: float = 0.0
    clamp_logodds: float = 4.0
    condition_arc: bool = True
    free_profile: str = "flat"
    arc_angular_power: float = 2.0
    specular_memory: bool = False
    incidence_limit_rad: float = math.radians(30.0)
    occlusion_logodds: float | None = 3.0
    occlusion_bins: int = 32
    arc_share: str = "elfes"
    arc_width: str = "cell"
    arc_refill: bool = False

    @classmethod
    def elfes(cls) -> SonarModel:
        """Elfes' model: his fading free profile, occupied evidence 1.5, free -0.4, and no
        memory of echo directions (a free cone clears whatever it covers)."""
        return cls(
            l_occupied=1.5,
            l_free=-0.4,
            l_free_no_echo=-0.2,
            free_profile="elfes",
            specular_memory=False,
            occlusion_logodds=None,
            arc_width="first_round",
            arc_angular_power=1.0,
        )

    @classmethod
    def bayes_arc(cls) -> SonarModel:
        """The default with the arc shared by Bayes' rule (odds, cut-off refilled): fewer
        false walls (strict agreement over 0.90 on fig3) but fewer glass cells at p >= 0.8."""
        return cls(arc_share="odds", arc_refill=True)

    @classmethod
    def preset(cls, name: str) -> SonarModel:
        """A model by name: ``default``, ``elfes``, ``bayes-arc``, ``first-round``."""
        presets = {
            "default": cls,
            "elfes": cls.elfes,
            "bayes-arc": cls.bayes_arc,
            "first-round": cls.first_round,
        }
        if name not in presets:
            raise ConfigError(f"sonar model: unknown preset {name!r}, choose from {list(presets)}")
        return presets[name]()

    @classmethod
    def first_round(cls) -> SonarModel:
        """This project's first-round model: no occlusion, the narrower arc, one-way angular
        weight on the arc."""
        return cls(occlusion_logodds=None, arc_width="first_round", arc_angular_power=1.0)

    def __post_init__(self) -> None:
        if not self.l_occupied > 0:
            raise ConfigError(f"sonar model: l_occupied must be > 0, got {self.l_occupied}")
        if not (self.l_free <= 0 and self.l_free_no_echo <= 0):
            raise ConfigError("sonar model: l_free and l_free_no_echo must be <= 0")
        if not (self.no_echo_clear_m >= 0 and self.arc_reference_m > 0):
            raise ConfigError("sonar model: no_echo_clear_m >= 0 and arc_reference_m > 0")
        if not self.clamp_logodds > 0:
            raise ConfigError(f"sonar model: clamp_logodds must be > 0, got {self.clamp_logodds}")
        if not 0.0 < self.incidence_limit_rad < math.pi / 2:
            raise ConfigError(
                "sonar model: incidence_limit_rad must lie in (0, pi/2), got "
                f"{self.incidence_limit_rad}"
            )
        if self.arc_share not in ("odds", "elfes"):
            raise ConfigError(
                f"sonar model: arc_share must be 'odds' or 'elfes', got {self.arc_share!r}"
            )
        if self.arc_width not in ("cell", "first_round"):
            raise ConfigError(
                f"sonar model: arc_width must be 'cell' or 'first_round', got {self.arc_width!r}"
            )
        if self.occlusion_bins < 1:
            raise ConfigError(
                f"sonar model: occlusion_bins must be >= 1, got {self.occlusion_bins}"
            )
        if self.free_profile not in ("flat", "elfes"):
            raise ConfigError(
                f"sonar model: free_profile must be 'flat' or 'elfes', got {self.free_profile!r}"
            )


def logodds_to_probability(logodds: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(logodds, dtype=float)))


def probability_to_logodds(p: np.ndarray) -> np.ndarray:
    p = np.clip(np.asarray(p, dtype=float), 1e-9, 1 - 1e-9)
    return np.log(p / (1.0 - p))


def entropy_bits(p: np.ndarray) -> np.ndarray:
    """Cell entropy H(p) = -p log2 p - (1-p) log2 (1-p), bits (1 at p = 0.5, 0 at 0 or 1)."""
    p = np.clip(np.asarray(p, dtype=float), 1e-12, 1 - 1e-12)
    return -(p * np.log2(p) + (1.0 - p) * np.log2(1.0 - p))


def _sector_strips(
    spec: GridSpec,
    apex_xy: np.ndarray,
    axis_rad: np.ndarray,
    half_angle: float,
    reach: np.ndarray,
    inner: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row strips of circular sectors: for every sector and every grid row whose centre line
    crosses it, the first column and the count of the cells whose centres lie in the sector.

    A sector (half-angle under 90°) is the disk of radius ``reach`` around the apex cut by the
    wedge between its two edge rays; on the line of a row's centres each is an x interval, so
    the strip is their intersection. With ``inner``, the cells whose centres lie in the disk
    of that radius are taken out (an annular sector: up to two strips a row). Returns
    ``(sector, row, first_col, n_cols)``.
    """
    res = spec.resolution_m
    ox, oy = spec.origin_xy
    rows_n, cols_n = spec.shape
    lo_ang, hi_ang = axis_rad - half_angle, axis_rad + half_angle
    # The sector's y extent: apex, both arc ends, and the arc's top or bottom if it holds +-90°.
    ay = apex_xy[:, 1]
    ys = [ay, ay + reach * np.sin(lo_ang), ay + reach * np.sin(hi_ang)]
    for card in (np.pi / 2, -np.pi / 2):
        holds = np.abs((card - axis_rad + np.pi) % (2 * np.pi) - np.pi) <= half_angle
        ys.append(np.where(holds, ay + math.copysign(1.0, card) * reach, ay))
    y_min, y_max = np.min(ys, axis=0), np.max(ys, axis=0)
    r_lo = np.clip(np.ceil((y_min - oy) / res - 0.5), 0, rows_n).astype(np.int64)
    r_hi = np.clip(np.floor((y_max - oy) / res - 0.5), -1, rows_n - 1).astype(np.int64)
    n_rows = np.maximum(r_hi - r_lo + 1, 0)
    sector = np.repeat(np.arange(apex_xy.shape[0]), n_rows)
    row = r_lo[sector] + (np.arange(sector.size) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows))
    dy = oy + (row + 0.5) * res - ay[sector]
    # Disk: |dx| <= sqrt(reach^2 - dy^2).
    half = np.sqrt(np.maximum(reach[sector] ** 2 - dy * dy, 0.0))
    inside_disk = np.abs(dy) <= reach[sector]
    dx_lo, dx_hi = -half, half.copy()
    # Wedge: left of the lower edge ray e1 and right of the upper edge ray e2, i.e.
    # e1x dy - e1y dx >= 0 and e2y dx - e2x dy >= 0; each bounds dx on one side.
    for ang, sign in ((lo_ang, 1.0), (hi_ang, -1.0)):
        ex, ey = np.cos(ang), np.sin(ang)
        ey = np.where(np.abs(ey) < 1e-12, 1e-12 * sign, ey)  # a horizontal ray: a half-plane
        bound = (ex / ey)[sector] * dy
        upper = (ey > 0)[sector] if sign > 0 else (ey < 0)[sector]
        dx_hi = np.where(upper, np.minimum(dx_hi, bound), dx_hi)
        dx_lo = np.where(upper, dx_lo, np.maximum(dx_lo, bound))
    x_lo = apex_xy[sector, 0] + dx_lo
    x_hi = apex_xy[sector, 0] + dx_hi
    c_lo = np.clip(np.ceil((x_lo - ox) / res - 0.5), 0, cols_n).astype(np.int64)
    c_hi = np.clip(np.floor((x_hi - ox) / res - 0.5), -1, cols_n - 1).astype(np.int64)
    c_hi = np.where(inside_disk, c_hi, c_lo - 1)
    if inner is not None:
        # Split each row's strip around the inner disk's columns [i_lo, i_hi].
        r_in = inner[sector]
        half_in = np.sqrt(np.maximum(r_in * r_in - dy * dy, 0.0))
        ax_s = apex_xy[sector, 0]
        i_lo = np.ceil((ax_s - half_in - ox) / res - 0.5).astype(np.int64)
        i_hi = np.floor((ax_s + half_in - ox) / res - 0.5).astype(np.int64)
        hole = (np.abs(dy) <= r_in) & (i_lo <= i_hi)
        left_hi = np.where(hole, np.minimum(c_hi, i_lo - 1), c_hi)
        right_lo = np.where(hole, np.maximum(c_lo, i_hi + 1), c_hi + 1)
        sector = np.concatenate([sector, sector])
        row = np.concatenate([row, row])
        c_lo, c_hi = np.concatenate([c_lo, right_lo]), np.concatenate([left_hi, c_hi])
    n_cols = np.maximum(c_hi - c_lo + 1, 0)
    keep = n_cols > 0
    return sector[keep], row[keep], c_lo[keep], n_cols[keep]


def sonar_logodds_update(
    spec: GridSpec,
    T_grid_robot: np.ndarray,
    ring: SonarRing,
    model: SonarModel = SonarModel(),
    prior_logodds: np.ndarray | None = None,
    echo_memory: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The inverse-model evidence of one ring reading: ``(flat_cell_index, delta_logodds)``.

    With ``prior_logodds`` (the grid before this reading) and ``model.condition_arc``, the
    occupied arc is conditioned on the cells' present state (Elfes); without, every arc cell
    gets the unconditioned share. With ``echo_memory`` (the grid's record of the directions
    its cells echoed from, see :class:`OccupancyGrid`) and ``model.specular_memory``, the free
    cone spares a cell in proportion to the chance that a surface there, facing the way it
    echoed, would have reflected this reading away.

    Only the cells of row strips covering each beam's sector are touched: one set of strips
    for the free cones, one for the occupied arcs (annular sectors), each evaluated for all
    beams in one vectorised pass (no loop over cells or beams). A cell may appear several
    times (overlapping beams); the caller sums; zero deltas may be among them.
    ``T_grid_robot`` is the robot pose [x, y, theta] in the grid's frame. Flat index =
    ``row * cols + col``.
    """
    flat, delta, _ = _ring_evidence(spec, T_grid_robot, ring, model, prior_logodds, echo_memory)
    return flat, delta


def _arc_halfwidth(model: SonarModel, range_sigma_m: float, resolution_m: float) -> float:
    """Half-width (metres) of the occupied arc around a reading's range.

    ``"cell"`` (default): two range sigmas plus half a cell's diagonal, so that a cell holding
    any point within two sigmas of the range is in the arc (its centre may lie up to half a
    diagonal from the echoing point). ``"first_round"``: ``max(2 sigma, resolution)``, which
    at 5 cm cells and a 2 cm sigma leaves out a cell whose centre is 5 cm off a reading 2.5
    sigma short of the surface.
    """
    if model.arc_width == "first_round":
        return max(2.0 * range_sigma_m, resolution_m)
    return 2.0 * range_sigma_m + 0.5 * math.sqrt(2.0) * resolution_m


def _doubled_direction(
    axis: np.ndarray, along: np.ndarray, across: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of twice the direction (grid frame) of the ray from a transducer to each
    cell, from the beam's axis angle and the cell's along/across offsets (beam frame)."""
    rho2 = np.maximum(along * along + across * across, 1e-12)
    c2p = (along * along - across * across) / rho2
    s2p = 2.0 * along * across / rho2
    c2a, s2a = np.cos(2.0 * axis), np.sin(2.0 * axis)
    return c2a * c2p - s2a * s2p, s2a * c2p + c2a * s2p


def specular_miss_probability(
    memory: np.ndarray, cos2_ray: np.ndarray, sin2_ray: np.ndarray, limit_rad: float
) -> np.ndarray:
    """The chance that a surface in a cell would reflect a ray away (no echo), from the cell's
    echo memory ``(3, n)``: the summed weight of its echoes and the weighted sums of the cos
    and sin of twice their directions.

    A surface echoes a ray only within ``limit_rad`` of its normal, so a cell that echoed along
    direction ``e`` has its normal within ``e +- limit``; taking it uniform there, a ray at
    ``delta`` (0 to 90°, lines being unoriented) from ``e`` misses it with probability
    ``clip(delta / (2 limit), 0, 1)``. Echoes from many directions (a corner, a pillar, noise)
    leave a short mean doubled-angle vector ``R`` in [0, 1] (no idea of the normal): the
    chance is scaled by ``R``. Zero for cells that never echoed.
    """
    w = memory[0]
    out = np.zeros(w.shape, dtype=np.float32)
    seen = w > 0
    if not np.any(seen):
        return out
    c = memory[1][seen] / w[seen]
    s = memory[2][seen] / w[seen]
    r = np.minimum(np.sqrt(c * c + s * s), 1.0)
    cos2d = (c * cos2_ray[seen] + s * sin2_ray[seen]) / np.maximum(r, 1e-9)
    delta = 0.5 * np.arccos(np.clip(cos2d, -1.0, 1.0))
    out[seen] = np.clip(delta / (2.0 * limit_rad), 0.0, 1.0) * r
    return out


def _ring_evidence(
    spec: GridSpec,
    T_grid_robot: np.ndarray,
    ring: SonarRing,
    model: SonarModel,
    prior_logodds: np.ndarray | None,
    echo_memory: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    """:func:`sonar_logodds_update` plus the arcs' echoes for the echo memory:
    ``(flat, delta, (arc_flat, arc_delta, cos2_dir, sin2_dir) or None)``."""
    pose = np.asarray(T_grid_robot, dtype=float).reshape(-1)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ConfigError(f"occupancy: the pose must be 3 finite numbers, got {pose.tolist()}")
    if np.any(np.isnan(ring.ranges_m)):
        raise ConfigError("occupancy: a sonar range is NaN (no echo is inf, not NaN)")
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    off = np.asarray(ring.offsets_robot_xy, dtype=float)
    apex = np.column_stack([x + c * off[:, 0] - s * off[:, 1], y + s * off[:, 0] + c * off[:, 1]])
    axis = th + np.asarray(ring.angles_rad, dtype=float)
    ranges = np.asarray(ring.ranges_m, dtype=float)
    beta = float(ring.half_angle_rad)
    eps = _arc_halfwidth(model, float(ring.range_sigma_m), spec.resolution_m)
    echo = np.isfinite(ranges)
    reach = np.where(echo, ranges + eps, min(model.no_echo_clear_m, float(ring.max_range_m)))
    use = reach > model.min_range_m
    empty = np.zeros(0, dtype=np.int64), np.zeros(0), None
    if not np.any(use):
        return empty
    apex, axis, ranges, echo, reach = apex[use], axis[use], ranges[use], echo[use], reach[use]
    f32 = np.float32
    res = spec.resolution_m
    ux, uy = np.cos(axis), np.sin(axis)
    inv_tan2 = f32(1.0 / math.tan(beta) ** 2)

    def cells(sector, row, c_lo, n_cols):
        """Flat index, along and across (beam frame, metres) of the cells of some strips, and
        a function repeating per-strip values over their cells."""
        total = int(n_cols.sum())
        start = np.cumsum(n_cols) - n_cols

        def per_cell(v: np.ndarray) -> np.ndarray:
            return np.repeat(np.asarray(v).astype(f32), n_cols)

        # Along/across of each strip's first cell; they change linearly along the strip.
        dx0 = spec.origin_xy[0] + (c_lo + 0.5) * res - apex[sector, 0]
        dy = spec.origin_xy[1] + (row + 0.5) * res - apex[sector, 1]
        usx, usy = ux[sector], uy[sector]
        k = np.arange(total, dtype=f32) - per_cell(start)
        along = per_cell(dx0 * usx + dy * usy) + k * per_cell(res * usx)
        across = per_cell(dy * usx - dx0 * usy) - k * per_cell(res * usy)
        flat = np.arange(total) + np.repeat(row * spec.shape[1] + c_lo - start, n_cols)
        return flat, along, across, per_cell

    def angular(along: np.ndarray, across: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Angular weight 1 - t^2 (t = tan(phi) / tan(beta)), zero outside the cone, and
        rho^2. Every strip cell lies in its sector, so along >= 0 without a test."""
        a2 = along * along
        c2 = across * across
        return np.maximum(1.0 - (c2 / np.maximum(a2, f32(1e-12))) * inv_tan2, 0.0), a2 + c2

    out_flat, out_delta = [], []
    arcs = None
    # Free cones: up to the arc for an echo (R - eps), up to the clearing limit for none.
    free_end = np.where(echo, ranges - eps, reach)
    has_free = free_end > 0
    if np.any(has_free):
        strips = _sector_strips(spec, apex, axis, beta, np.where(has_free, free_end, 0.0))
        if strips[3].size:
            sector = strips[0]
            flat, along, across, per_cell = cells(*strips)
            ang, rho2 = angular(along, across)
            l_free = np.where(echo, model.l_free, model.l_free_no_echo)
            delta = ang * per_cell(l_free[sector])
            if model.free_profile == "elfes":
                delta *= np.maximum(1.0 - rho2 / per_cell(free_end[sector] ** 2), 0.0)
            if model.min_range_m > 0:
                delta[rho2 < f32(model.min_range_m**2)] = 0.0
            if prior_logodds is not None and model.occlusion_logodds is not None:
                # Sound does not pass through a wall: a cell behind one the grid already holds
                # occupied, in the same thin angular slice of the beam, is not cleared.
                nb = model.occlusion_bins
                t = across / np.maximum(along, f32(1e-6)) * f32(1.0 / math.tan(beta))
                key = np.repeat(sector, strips[3]) * nb + np.clip(
                    ((t + 1.0) * (0.5 * nb)).astype(np.int64), 0, nb - 1
                )
                wall = prior_logodds.reshape(-1)[flat] > model.occlusion_logodds
                if np.any(wall):
                    rho = np.sqrt(rho2)
                    first = np.full(apex.shape[0] * nb, np.inf, dtype=np.float32)
                    np.minimum.at(first, key[wall], rho[wall])
                    delta[rho > first[key] + f32(0.5 * res)] = 0.0
            if echo_memory is not None and model.specular_memory:
                # A cell that echoed from another direction may hold a surface this reading
                # slid off (specular reflection): clear it only by the chance it would echo.
                mem_w = echo_memory[0, flat]
                hit = np.flatnonzero(mem_w > 0)
                if hit.size:
                    c2, s2 = _doubled_direction(
                        per_cell(axis[sector])[hit], along[hit], across[hit]
                    )
                    miss = specular_miss_probability(
                        echo_memory[:, flat[hit]], c2, s2, model.incidence_limit_rad
                    )
                    delta[hit] *= 1.0 - miss
            out_flat.append(flat)
            out_delta.append(delta)
    # Occupied arcs: |rho - R| <= eps, spread over the beam's width and the range
    # uncertainty, diluted with the arc's width.
    if np.any(echo):
        e = np.flatnonzero(echo)
        inner = np.zeros(apex.shape[0])
        inner[e] = ranges[e] - eps
        outer = np.where(echo, ranges + eps, 0.0)
        strips = _sector_strips(spec, apex, axis, beta, outer, inner)
        if strips[3].size:
            sector, n_cols = strips[0], strips[3]
            flat, along, across, per_cell = cells(*strips)
            ang, rho2 = angular(along, across)
            rho = np.sqrt(rho2)
            z = (rho - per_cell(np.where(echo, ranges, 0.0)[sector])) * f32(1.0 / eps)
            radial = np.maximum(1.0 - z * z, 0.0)
            if model.arc_angular_power != 1.0:
                ang = ang ** f32(model.arc_angular_power)
            occ_w = ang * radial
            if model.min_range_m > 0:
                occ_w[rho < f32(model.min_range_m)] = 0.0
            safe_r = np.where(echo, ranges, 1.0)
            dilution = np.minimum(1.0, model.arc_reference_m / (2.0 * beta * safe_r))
            l_occ = np.where(echo, model.l_occupied * dilution, 0.0)
            on = np.flatnonzero(occ_w)
            flat, occ_w = flat[on], occ_w[on]
            beam_of = np.repeat(sector, n_cols)[on]
            if prior_logodds is not None and model.condition_arc:
                # Elfes' conditioning: the echo came from a cell of the arc that is not empty,
                # so the arc's evidence goes to its cells in proportion to their present
                # p(occupied) (twice it, so an unknown cell keeps its share), renormalised
                # per beam to the same total and capped at l_occupied for any one cell.
                prior = prior_logodds.reshape(-1)[flat]
                if model.arc_share == "odds":
                    # Exactly one arc cell echoed: the chance it was cell i is proportional to
                    # its odds p / (1 - p) (Bayes over the arc's cells).
                    w = occ_w * np.exp(np.clip(prior, -8.0, 8.0))
                else:
                    w = occ_w * (2.0 / (1.0 + np.exp(-prior)))
                total0 = np.bincount(beam_of, weights=occ_w, minlength=apex.shape[0])
                total1 = np.bincount(beam_of, weights=w, minlength=apex.shape[0])
                scale = total0 / np.maximum(total1, 1e-12)
                delta = np.minimum(w * scale[beam_of] * l_occ[beam_of], model.l_occupied)
                if model.arc_refill:
                    # What the cap cut off goes to the arc's other cells, in the same
                    # proportions (twice: the cap is rarely hit after that).
                    n_beams = apex.shape[0]
                    for _ in range(2):
                        want = np.bincount(beam_of, weights=occ_w, minlength=n_beams) * l_occ
                        left = want - np.bincount(beam_of, weights=delta, minlength=n_beams)
                        room = delta < model.l_occupied - 1e-9
                        w_room = np.where(room, w, 0.0)
                        tot = np.bincount(beam_of, weights=w_room, minlength=n_beams)
                        add = w_room * (np.maximum(left, 0.0) / np.maximum(tot, 1e-12))[beam_of]
                        delta = np.minimum(delta + add, model.l_occupied)
            else:
                delta = occ_w * l_occ[beam_of]
            out_flat.append(flat)
            out_delta.append(delta)
            if model.specular_memory:
                c2, s2 = _doubled_direction(axis[beam_of], along[on], across[on])
                arcs = (flat, delta, c2, s2)
    if not out_flat:
        return empty
    return np.concatenate(out_flat), np.concatenate(out_delta).astype(float), arcs


# --- the grid ---------------------------------------------------------------------------------


class OccupancyGrid:
    """Log-odds occupancy grid. ``logodds[row, col]`` starts at 0 (p = 0.5).

    With ``model.specular_memory`` the grid also keeps ``echo_memory`` (3, rows * cols): per
    cell, the summed occupied evidence of the echoes it got and the evidence-weighted sums of
    the cos and sin of twice the direction (transducer to cell) they came from; the free cones
    of later readings read it (:func:`specular_miss_probability`).
    """

    def __init__(self, spec: GridSpec, model: SonarModel = SonarModel()) -> None:
        self.spec = spec
        self.model = model
        self.logodds = np.zeros(spec.shape, dtype=float)
        self.echo_memory = np.zeros((3, spec.size)) if model.specular_memory else None
        self.n_updates = 0

    def update_sonar(self, T_grid_robot: np.ndarray, ring: SonarRing) -> None:
        """Fuse one reading of the whole ring taken at ``T_grid_robot`` (grid frame).

        The evidence of the ring's readings is summed, then the grid is clamped once.
        """
        flat, delta, arcs = _ring_evidence(
            self.spec, T_grid_robot, ring, self.model, self.logodds, self.echo_memory
        )
        self.n_updates += 1
        if flat.size == 0:
            return
        if arcs is not None and self.echo_memory is not None:
            arc_flat, arc_delta, c2, s2 = arcs
            w = arc_delta.astype(float)
            for k, v in enumerate((w, w * c2, w * s2)):
                np.add.at(self.echo_memory[k], arc_flat, v)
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

    def probability(self) -> np.ndarray:
        return logodds_to_probability(self.logodds)

    def entropy_bits(self) -> np.ndarray:
        return entropy_bits(self.probability())

    def observed(self, threshold_logodds: float = 0.5) -> np.ndarray:
        """Cells whose evidence exceeds the threshold either way."""
        return np.abs(self.logodds) > threshold_logodds


# --- the true world in the grid (for evaluation) ---------------------------------------------


def _points_in_polygon(px: np.ndarray, py: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points."""
    inside = np.zeros(px.shape, dtype=bool)
    xj, yj = poly[-1]
    for xi, yi in poly:
        crosses = (yi > py) != (yj > py)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = (xj - xi) * (py - yi) / (yj - yi) + xi
        inside ^= crosses & (px < x_at)
        xj, yj = xi, yi
    return inside


def rasterise_world(world: World, spec: GridSpec) -> np.ndarray:
    """True occupancy (bool, grid shape): every cell an obstacle boundary of any material passes
    through, plus the interior of every closed obstacle that does not enclose the robot's start
    (a pillar is solid) and the exterior of every one that does (the outer wall encloses the
    free space; beyond it is not space the robot can be in)."""
    truth = rasterise_segments(spec, world.seg_a, world.seg_b)
    xs, ys = spec.centres_xy()
    gx, gy = np.meshgrid(xs, ys)
    start = np.asarray(world.start_pose[:2], dtype=float)
    for ob in world.obstacles:
        if not ob.closed:
            continue
        inside = _points_in_polygon(gx, gy, ob.vertices_xy)
        if _points_in_polygon(np.array([start[0]]), np.array([start[1]]), ob.vertices_xy)[0]:
            truth |= ~inside  # beyond the enclosing wall is no space the robot can be in
        else:
            truth |= inside
    return truth


def rasterise_segments(spec: GridSpec, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
    """Bool mask of the cells the given segments pass through."""
    mask = np.zeros(spec.shape, dtype=bool)
    res = spec.resolution_m
    for a, b in zip(np.asarray(seg_a), np.asarray(seg_b), strict=True):
        n = max(int(math.ceil(np.linalg.norm(b - a) / (res / 4))), 1)
        pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        rows, cols = spec.cell_of(pts)
        ok = spec.inside(rows, cols)
        mask[rows[ok], cols[ok]] = True
    return mask


@dataclass(frozen=True)
class Agreement:
    """How the grid's observed cells agree with the truth.

    ``observed`` cells have |log-odds| > ``threshold_logodds``. A cell's verdict is occupied
    when p > 0.5. ``strict`` counts exact agreement cell by cell. ``tolerant`` forgives one
    cell at boundaries: an occupied verdict agrees when a true obstacle lies in its 3 x 3
    neighbourhood, a free verdict agrees when a truly free cell lies in it.
    """

    n_observed: int
    strict: float
    tolerant: float
    threshold_logodds: float
    n_observed_occupied: int
    n_observed_free: int


def agreement(grid: OccupancyGrid, truth: np.ndarray, threshold_logodds: float = 0.5) -> Agreement:
    from scipy import ndimage

    obs = grid.observed(threshold_logodds)
    occ = grid.logodds > 0
    n = int(obs.sum())
    if n == 0:
        return Agreement(0, float("nan"), float("nan"), threshold_logodds, 0, 0)
    strict = float(((occ == truth) & obs).sum() / n)
    near_obstacle = ndimage.binary_dilation(truth, np.ones((3, 3), bool))
    near_free = ndimage.binary_dilation(~truth, np.ones((3, 3), bool))
    ok = np.where(occ, near_obstacle, near_free)
    tolerant = float((ok & obs).sum() / n)
    return Agreement(
        n, strict, tolerant, threshold_logodds, int((obs & occ).sum()), int((obs & ~occ).sum())
    )


# --- exports ----------------------------------------------------------------------------------

OCCUPIED_THRESH = 0.65  # map_server defaults
FREE_THRESH = 0.196
PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205


def trinary_image(
    probability: np.ndarray,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
) -> np.ndarray:
    """uint8 image in map_server's trinary convention, top row = highest y (image order)."""
    img = np.full(probability.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[probability > occupied_thresh] = PGM_OCCUPIED
    img[probability < free_thresh] = PGM_FREE
    return np.ascontiguousarray(img[::-1])


def pgm_bytes(image: np.ndarray) -> bytes:
    """Binary PGM (P5) of a uint8 image."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape
    return f"P5\n{w} {h}\n255\n".encode() + img.tobytes()


def png_bytes(image: np.ndarray) -> bytes:
    """8-bit greyscale PNG of a uint8 image (zlib, no dependency)."""
    img = np.ascontiguousarray(image, dtype=np.uint8)
    h, w = img.shape
    raw = b"".join(b"\x00" + img[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + (chunk(b"IEND", b""))
    )


def probability_image(probability: np.ndarray) -> np.ndarray:
    """uint8 image, black = occupied, white = free, grey = 0.5; top row = highest y."""
    return np.ascontiguousarray(np.round(255.0 * (1.0 - probability[::-1])).astype(np.uint8))


def map_yaml_text(
    spec: GridSpec,
    image_name: str,
    occupied_thresh: float = OCCUPIED_THRESH,
    free_thresh: float = FREE_THRESH,
) -> str:
    ox, oy = spec.origin_xy
    return (
        f"image: {image_name}\n"
        f"resolution: {spec.resolution_m:.6g}\n"
        f"origin: [{ox:.6g}, {oy:.6g}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {occupied_thresh:.6g}\n"
        f"free_thresh: {free_thresh:.6g}\n"
        "mode: trinary\n"
    )


def write_map_server(grid: OccupancyGrid, folder: str | Path, stem: str = "map") -> Path:
    """Write ``stem.yaml`` + ``stem.pgm`` (ROS map_server); returns the yaml path."""
    from diktiometric.results import write_bytes, write_text

    folder = Path(folder)
    write_bytes(folder / f"{stem}.pgm", pgm_bytes(trinary_image(grid.probability())))
    return write_text(folder / f"{stem}.yaml", map_yaml_text(grid.spec, f"{stem}.pgm"))


def write_png(grid: OccupancyGrid, path: str | Path) -> Path:
    """The grid's probabilities as a greyscale PNG (black occupied, white free)."""
    from diktiometric.results import write_bytes

    return write_bytes(path, png_bytes(probability_image(grid.probability())))


@dataclass(frozen=True)
class LoadedMap:
    spec: GridSpec
    image: np.ndarray  # uint8, image order (top row = highest y)
    occupied_thresh: float
    free_thresh: float
    negate: bool

    def occupancy(self) -> np.ndarray:
        """int8 grid [row, col] (row along +y): 1 occupied, 0 free, -1 unknown, after
        map_server's trinary rule p = (255 - v) / 255 (or v / 255 when negated)."""
        v = self.image[::-1].astype(float)
        p = v / 255.0 if self.negate else (255.0 - v) / 255.0
        out = np.full(p.shape, -1, dtype=np.int8)
        out[p > self.occupied_thresh] = 1
        out[p < self.free_thresh] = 0
        return out


def _read_pgm(path: Path) -> np.ndarray:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MapFormatError(f"{path}: cannot read the image: {exc.strerror}") from None
    tokens: list[bytes] = []
    i = 0
    while len(tokens) < 4:
        while i < len(data) and data[i : i + 1].isspace():
            i += 1
        if i < len(data) and data[i : i + 1] == b"#":
            while i < len(data) and data[i : i + 1] not in (b"\n", b"\r"):
                i += 1
            continue
        j = i
        while j < len(data) and not data[j : j + 1].isspace():
            j += 1
        if j == i:
            raise MapFormatError(f"{path}: header: truncated PGM header")
        tokens.append(data[i:j])
        i = j
    if tokens[0] != b"P5":
        raise MapFormatError(f"{path}: header: expected a binary PGM (P5), got {tokens[0]!r}")
    try:
        w, h, maxval = (int(t) for t in tokens[1:])
    except ValueError:
        raise MapFormatError(f"{path}: header: width, height and maxval must be integers") from None
    if maxval != 255 or w < 1 or h < 1:
        raise MapFormatError(f"{path}: header: need 8-bit (maxval 255) and a positive size")
    pixels = data[i + 1 : i + 1 + w * h]
    if len(pixels) != w * h:
        raise MapFormatError(f"{path}: data: {len(pixels)} pixel bytes, expected {w * h}")
    return np.frombuffer(pixels, dtype=np.uint8).reshape(h, w)


def read_map_server(yaml_path: str | Path) -> LoadedMap:
    """Read a map_server pair written by :func:`write_map_server` (flat ``key: value`` YAML,
    PGM image). Errors name the file and the field."""
    yaml_path = Path(yaml_path)
    try:
        lines = yaml_path.read_text().splitlines()
    except OSError as exc:
        raise MapFormatError(f"{yaml_path}: cannot read: {exc.strerror}") from None
    doc: dict[str, str] = {}
    for n, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        if ":" not in text:
            raise MapFormatError(f"{yaml_path}:{n}: expected 'key: value', got {line!r}")
        key, value = (part.strip() for part in text.split(":", 1))
        doc[key] = value
    for key in ("image", "resolution", "origin"):
        if key not in doc:
            raise MapFormatError(f"{yaml_path}: field '{key}': missing")

    def number(key: str, default: float | None = None) -> float:
        if key not in doc:
            if default is None:
                raise MapFormatError(f"{yaml_path}: field '{key}': missing")
            return default
        try:
            return float(doc[key])
        except ValueError:
            raise MapFormatError(
                f"{yaml_path}: field '{key}': not a number: {doc[key]!r}"
            ) from None

    origin_text = doc["origin"]
    if not (origin_text.startswith("[") and origin_text.endswith("]")):
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw]")
    try:
        origin = [float(v) for v in origin_text[1:-1].split(",")]
    except ValueError:
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw] numbers") from None
    if len(origin) != 3:
        raise MapFormatError(f"{yaml_path}: field 'origin': must be [x, y, yaw]")
    if origin[2] != 0.0:
        raise MapFormatError(
            f"{yaml_path}: field 'origin': a rotated map (yaw != 0) is not supported"
        )
    resolution = number("resolution")
    if not resolution > 0:
        raise MapFormatError(f"{yaml_path}: field 'resolution': must be positive")
    image = _read_pgm(yaml_path.parent / doc["image"])
    spec = GridSpec((origin[0], origin[1]), resolution, image.shape)
    return LoadedMap(
        spec,
        image,
        number("occupied_thresh", OCCUPIED_THRESH),
        number("free_thresh", FREE_THRESH),
        doc.get("negate", "0").strip() not in ("0", "false", "False"),
    )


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
    each pose to the next is cleared (:meth:`OccupancyGrid.clear_swept`).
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
        grid.update_sonar(T, obs.sonar)
        if robot_radius_m:
            # The robot drove straight from its last pose to this one (rotate, then translate).
            grid.clear_swept(poses[-1] if poses else T, T, robot_radius_m)
        poses.append(np.asarray(T, dtype=float))
    return grid, (np.array(poses) if poses else np.zeros((0, 3)))


def material_cells(world: World, spec: GridSpec, obstacle_name: str) -> np.ndarray:
    """Bool mask of the cells the named obstacle's outline passes through."""
    names = [ob.name for ob in world.obstacles]
    if obstacle_name not in names:
        raise ConfigError(f"occupancy: world {world.name!r} has no obstacle {obstacle_name!r}")
    m = world.seg_obstacle == names.index(obstacle_name)
    return rasterise_segments(spec, world.seg_a[m], world.seg_b[m])


def obstacle_cell_stats(
    grid: OccupancyGrid,
    world: World,
    material: str = "glass",
    occupied_p: float = 0.8,
    threshold_logodds: float = 0.5,
) -> dict[str, dict]:
    """Per obstacle of a material: how many of its outline's cells are occupied (p >=
    ``occupied_p``) among all of them and among the observed ones, and their probabilities."""
    p = grid.probability()
    observed = grid.observed(threshold_logodds)
    out = {}
    for ob in world.obstacles:
        if ob.material != material:
            continue
        cells = material_cells(world, grid.spec, ob.name)
        pc = p[cells]
        seen = observed[cells]
        out[ob.name] = {
            "cells": int(cells.sum()),
            "observed": int(seen.sum()),
            "occupied_fraction": float(np.mean(pc >= occupied_p)) if pc.size else float("nan"),
            "occupied_fraction_of_observed": (
                float(np.mean(pc[seen] >= occupied_p)) if seen.any() else float("nan")
            ),
            "p_min": float(pc.min()) if pc.size else float("nan"),
            "p_median": float(np.median(pc)) if pc.size else float("nan"),
            "p_median_observed": float(np.median(pc[seen])) if seen.any() else float("nan"),
        }
    return out
