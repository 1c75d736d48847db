"""SONMAP's inverse sonar model (after Elfes): the log-odds evidence one ring reading gives
the cells inside its beams (the grid that sums it is :mod:`diktiometric.sonmap.occupancy`).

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
* **Explained echoes** (``explain_echoes``, off by default; the sonar and laser fused): with
  the laser scan taken at the same pose, an echo at range ``R`` whose cone holds laser points
  within ``explain_tolerance_m`` of ``R`` (from the transducer), on a surface facing the
  transducer closely enough to echo, is explained by a surface the laser sees — the wall
  beside a door, a wall at the cone's edge: its occupied evidence goes only to the
  arc cells within one cell of those points, not across the whole arc (the opening beside the
  jamb, where the wide beam would put a phantom wall, keeps the free cones' evidence). An echo
  no laser point explains — the laser passes through there: glass — keeps the whole arc, the
  sonar being the only witness. The free cone is the same either way.
* **Specular memory** (``specular_memory``, off by default): the grid remembers the
  directions its cells echoed from and a free cone spares a cell in proportion to the chance
  that a surface there, facing the way it echoed, would have reflected the reading away
  (:func:`specular_miss_probability`). It keeps glass, but alone it keeps the smear of wide
  arcs just as firmly (doors close; docs/occupancy.md has the figures); with the explained
  echoes (the fused preset) the arcs across doors are narrowed first and doors stay open.
* **Glass memory** (``glass_memory``, off by default, on in the fused preset): the grid also
  keeps the occupied evidence of the echoes whose cone holds no laser point nearer than their
  range (the laser passes where the sonar heard a surface: glass) and each cell's free
  evidence by the direction of the ray that gave it; :mod:`~diktiometric.sonmap.glass`
  reads them to tell the cells near glass that only grazing cones cleared.

The defaults were chosen on ``fig3`` (docs/occupancy.md has the sweep): with the flat profile
the front of a wall is carved cleanly by the readings that pass in front of it, and occupied
evidence (+2.0) outweighs one free pass (-0.2) because a glass cell is seen at a good
incidence by few readings but swept by many oblique ones that slid off it.
:meth:`SonarModel.elfes` is the model as Elfes wrote it (his radial profile, weaker occupied
evidence) for comparison; :meth:`SonarModel.first_round` is this project's first model;
:meth:`SonarModel.bayes_arc` shares the arc by odds (fewer false walls, fewer glass cells);
:meth:`SonarModel.fused` explains echoes by the laser (what exploration uses).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec
from diktiometric.sonmap.sectors import sector_strips
from sensors.errors import ConfigError
from sensors.geometry import compose
from sensors.types import LaserScan, SonarRing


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
    ``explain_echoes`` narrows an arc to the cells near laser points at its range (within
    ``explain_tolerance_m``: two combined range sigmas and the spacing of the sonar's rays)
    on surfaces facing the transducer within ``explain_incidence_rad`` (the sonar's 30°
    incidence limit plus 10° for the error of a normal fitted to five laser points).
    ``glass_memory`` (needs ``explain_echoes``) has the grid keep the occupied evidence of
    the echoes whose cone holds no laser point nearer than their range and, per cell, the
    free evidence by the direction of the rays that gave it (``free_direction_bins`` bins
    over 180°). ``laser_occlusion`` (needs ``explain_echoes``): sound does not pass through a
    surface the laser sees — a free cone clears no cell farther from the robot than the
    laser's echo on the cell's bearing (the edge of a cone meeting a wall obliquely would
    clear the room behind it; glass, which the laser passes, stops nothing).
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
    explain_echoes: bool = False
    explain_tolerance_m: float = 0.08
    explain_incidence_rad: float = math.radians(40.0)
    glass_memory: bool = False
    free_direction_bins: int = 12
    laser_occlusion: bool = False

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
    def fused(cls) -> SonarModel:
        """The sonar and the laser fused, as exploration uses it: echoes the laser explains
        narrowed to its points, no occlusion (a cell once held occupied would stop the
        free cones that open a door behind it), and the specular memory: the cones of later
        readings that cross a pane at grazing incidence do not erase what echoed face-on
        (the arcs that would smear doors shut are the ones the laser narrows); and the glass
        memory (the echoes whose cone the laser passes beyond their range, and the
        directions the free cones came from, which :mod:`~diktiometric.sonmap.glass` reads)."""
        return cls(
            occlusion_logodds=None,
            explain_echoes=True,
            specular_memory=True,
            glass_memory=True,
        )

    @classmethod
    def preset(cls, name: str) -> SonarModel:
        """A model by name: ``default``, ``elfes``, ``bayes-arc``, ``first-round``,
        ``fused``."""
        presets = {
            "default": cls,
            "elfes": cls.elfes,
            "bayes-arc": cls.bayes_arc,
            "first-round": cls.first_round,
            "fused": cls.fused,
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
        if not 0.0 < self.explain_incidence_rad <= math.pi / 2:
            raise ConfigError(
                "sonar model: explain_incidence_rad must lie in (0, pi/2], got "
                f"{self.explain_incidence_rad}"
            )
        if not self.explain_tolerance_m > 0:
            raise ConfigError(
                f"sonar model: explain_tolerance_m must be > 0, got {self.explain_tolerance_m}"
            )
        if self.laser_occlusion and not self.explain_echoes:
            raise ConfigError("sonar model: laser_occlusion needs explain_echoes")
        if self.glass_memory and not self.explain_echoes:
            raise ConfigError("sonar model: glass_memory needs explain_echoes")
        if self.free_direction_bins < 2:
            raise ConfigError(
                f"sonar model: free_direction_bins must be >= 2, got {self.free_direction_bins}"
            )
        if self.free_profile not in ("flat", "elfes"):
            raise ConfigError(
                f"sonar model: free_profile must be 'flat' or 'elfes', got {self.free_profile!r}"
            )


def sonar_logodds_update(
    spec: GridSpec,
    T_grid_robot: np.ndarray,
    ring: SonarRing,
    model: SonarModel = SonarModel(),
    prior_logodds: np.ndarray | None = None,
    echo_memory: np.ndarray | None = None,
    laser: LaserPoints | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The inverse-model evidence of one ring reading: ``(flat_cell_index, delta_logodds)``.

    With ``prior_logodds`` (the grid before this reading) and ``model.condition_arc``, the
    occupied arc is conditioned on the cells' present state (Elfes); without, every arc cell
    gets the unconditioned share. With ``echo_memory`` (the grid's record of the directions
    its cells echoed from, see :class:`OccupancyGrid`) and ``model.specular_memory``, the free
    cone spares a cell in proportion to the chance that a surface there, facing the way it
    echoed, would have reflected this reading away. With ``laser`` (a laser scan taken at
    the same pose, :func:`scan_points`) and ``model.explain_echoes``, an echo the laser
    explains gives its arc's evidence only to the cells near the laser's points.

    Only the cells of row strips covering each beam's sector are touched: one set of strips
    for the free cones, one for the occupied arcs (annular sectors), each evaluated for all
    beams in one vectorised pass (no loop over cells or beams). A cell may appear several
    times (overlapping beams); the caller sums; zero deltas may be among them.
    ``T_grid_robot`` is the robot pose [x, y, theta] in the grid's frame. Flat index =
    ``row * cols + col``.
    """
    flat, delta, _, _ = ring_evidence(
        spec, T_grid_robot, ring, model, prior_logodds, echo_memory, laser
    )
    return flat, delta


@dataclass(frozen=True, eq=False)
class LaserPoints:
    """The echoes of one laser scan in the grid frame: ``xy`` (N, 2) and the unit normal of
    the surface at each ``normal_xy`` (N, 2; NaN where no neighbour lies close enough to
    tell)."""

    xy: np.ndarray
    normal_xy: np.ndarray


NORMAL_NEIGHBOURS = 2  # beams either side that fit a laser point's surface
NORMAL_GAP = 3.0  # a neighbour farther than this many beam spacings is another surface


def scan_points(T_grid_robot: np.ndarray, scan: LaserScan) -> LaserPoints:
    """The echoes of a laser scan taken at ``T_grid_robot`` (grid frame), beams with no
    return left out, with each surface's normal: the principal axis of the point and its
    neighbours (``NORMAL_NEIGHBOURS`` beams either side, nearer than ``NORMAL_GAP`` times
    the beam spacing at that range), turned by 90°."""
    T = compose(np.asarray(T_grid_robot, dtype=float), scan.T_robot_sensor)
    ranges = np.asarray(scan.ranges_m, dtype=float)
    bearing = T[2] + np.asarray(scan.angles_rad, dtype=float)
    echo = np.isfinite(ranges)
    r = np.where(echo, ranges, np.nan)
    xy = np.column_stack([T[0] + r * np.cos(bearing), T[1] + r * np.sin(bearing)])
    spacing = float(np.median(np.abs(np.diff(scan.angles_rad)))) if ranges.size > 1 else 0.0
    gap = NORMAL_GAP * np.maximum(r * spacing, 1e-3)
    shifts = [k for k in range(-NORMAL_NEIGHBOURS, NORMAL_NEIGHBOURS + 1) if k]
    nbr = np.stack([np.roll(xy, -k, axis=0) for k in shifts])  # (K, N, 2)
    d = nbr - xy[None]
    near = np.hypot(d[..., 0], d[..., 1]) <= gap[None]  # NaN compares False
    w = near.astype(float)
    n_pts = 1.0 + w.sum(axis=0)
    xy0, nbr0 = np.nan_to_num(xy), np.nan_to_num(nbr)
    mean = (xy0 + (nbr0 * w[..., None]).sum(axis=0)) / n_pts[:, None]
    e0 = xy0 - mean
    e = nbr0 - mean[None]
    sxx = e0[:, 0] ** 2 + (w * e[..., 0] ** 2).sum(axis=0)
    syy = e0[:, 1] ** 2 + (w * e[..., 1] ** 2).sum(axis=0)
    sxy = e0[:, 0] * e0[:, 1] + (w * e[..., 0] * e[..., 1]).sum(axis=0)
    along = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # the surface's direction
    normal = np.column_stack([-np.sin(along), np.cos(along)])
    normal[n_pts < 2] = np.nan
    return LaserPoints(xy[echo], normal[echo])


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


def ring_evidence(
    spec: GridSpec,
    T_grid_robot: np.ndarray,
    ring: SonarRing,
    model: SonarModel,
    prior_logodds: np.ndarray | None,
    echo_memory: np.ndarray | None,
    laser: LaserPoints | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple | None, tuple | None]:
    """:func:`sonar_logodds_update` plus the arcs' echoes for the echo memory and the free
    cones' rays for the glass memory: ``(flat, delta, (arc_flat, arc_delta, cos2_dir,
    sin2_dir, through) or None, (free_flat, free_weight, direction_bin) or None)``;
    ``through`` (per arc cell, None without a laser scan) marks the echoes whose cone the
    laser passes beyond their range (:func:`_explained_cells`).

    Three steps: the ring's beams in the grid frame, the free cones in front of each echo (or
    up to the clearing limit of a reading with none), the occupied arcs at each echo's range.
    """
    empty = np.zeros(0, dtype=np.int64), np.zeros(0), None, None
    beams = _beams_of(spec, T_grid_robot, ring, model)
    if beams is None:
        return empty
    out_flat, out_delta = [], []
    occluder = None
    if laser is not None and model.laser_occlusion:
        occluder = (np.asarray(T_grid_robot, dtype=float)[:2], laser)
    free = _free_cones(spec, beams, model, prior_logodds, echo_memory, occluder)
    rays = None
    if free is not None:
        out_flat.append(free[0])
        out_delta.append(free[1])
        rays = free[2]
    explained = None
    if laser is not None and model.explain_echoes:
        explained = _explained_cells(spec, beams, laser, model)
    arc = _occupied_arcs(spec, beams, model, prior_logodds, explained)
    arcs = None
    if arc is not None:
        out_flat.append(arc[0])
        out_delta.append(arc[1])
        arcs = arc[2]
    if not out_flat:
        return empty
    return np.concatenate(out_flat), np.concatenate(out_delta).astype(float), arcs, rays


_F32 = np.float32


@dataclass(frozen=True, eq=False)
class _Beams:
    """The readings of one ring whose evidence reaches past ``min_range_m``, in the grid frame:
    each transducer's position ``apex_xy`` (B, 2), its beam's axis ``axis_rad`` and the axis'
    unit vector (``ux``, ``uy``), its range ``ranges_m`` (``inf``: no echo), ``echo``, how far
    its evidence reaches ``reach_m``; the cone's half-angle ``beta_rad`` and the occupied arc's
    half-width ``eps_m`` round the range (metres)."""

    apex_xy: np.ndarray
    axis_rad: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    ranges_m: np.ndarray
    echo: np.ndarray
    reach_m: np.ndarray
    beta_rad: float
    eps_m: float

    @property
    def n(self) -> int:
        return int(self.apex_xy.shape[0])


def _beams_of(
    spec: GridSpec, T_grid_robot: np.ndarray, ring: SonarRing, model: SonarModel
) -> _Beams | None:
    """The ring's beams in the grid frame (None if none reaches past ``min_range_m``)."""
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
    eps = _arc_halfwidth(model, float(ring.range_sigma_m), spec.resolution_m)
    echo = np.isfinite(ranges)
    reach = np.where(echo, ranges + eps, min(model.no_echo_clear_m, float(ring.max_range_m)))
    use = reach > model.min_range_m
    if not np.any(use):
        return None
    axis = axis[use]
    return _Beams(
        apex[use],
        axis,
        np.cos(axis),
        np.sin(axis),
        ranges[use],
        echo[use],
        reach[use],
        float(ring.half_angle_rad),
        eps,
    )


@dataclass(frozen=True, eq=False)
class _StripCells:
    """The cells of some row strips (:func:`~diktiometric.sonmap.sectors.sector_strips`): per
    strip its beam ``sector`` and length ``n_cols``; per cell its ``flat`` index and its
    ``along`` / ``across`` offsets from the transducer in the beam's frame (metres, float32)."""

    sector: np.ndarray
    n_cols: np.ndarray
    flat: np.ndarray
    along: np.ndarray
    across: np.ndarray

    def per_cell(self, per_strip: np.ndarray) -> np.ndarray:
        """Per-strip values repeated over their cells (float32)."""
        return np.repeat(np.asarray(per_strip).astype(_F32), self.n_cols)


def _strip_cells(spec: GridSpec, beams: _Beams, strips: tuple) -> _StripCells:
    """Flat index and beam-frame offsets of every cell of the strips; the offsets change
    linearly along a strip, so they come from each strip's first cell."""
    sector, row, c_lo, n_cols = strips
    res = spec.resolution_m
    total = int(n_cols.sum())
    start = np.cumsum(n_cols) - n_cols

    def per_cell(v: np.ndarray) -> np.ndarray:
        return np.repeat(np.asarray(v).astype(_F32), n_cols)

    dx0 = spec.origin_xy[0] + (c_lo + 0.5) * res - beams.apex_xy[sector, 0]
    dy = spec.origin_xy[1] + (row + 0.5) * res - beams.apex_xy[sector, 1]
    usx, usy = beams.ux[sector], beams.uy[sector]
    k = np.arange(total, dtype=_F32) - per_cell(start)
    along = per_cell(dx0 * usx + dy * usy) + k * per_cell(res * usx)
    across = per_cell(dy * usx - dx0 * usy) - k * per_cell(res * usy)
    flat = np.arange(total) + np.repeat(row * spec.shape[1] + c_lo - start, n_cols)
    return _StripCells(sector, n_cols, flat, along, across)


def _angular(cells: _StripCells, beta_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Angular weight 1 - t^2 (t = tan(phi) / tan(beta)), zero outside the cone, and rho^2.
    Every strip cell lies in its sector, so along >= 0 without a test."""
    inv_tan2 = _F32(1.0 / math.tan(beta_rad) ** 2)
    a2 = cells.along * cells.along
    c2 = cells.across * cells.across
    return np.maximum(1.0 - (c2 / np.maximum(a2, _F32(1e-12))) * inv_tan2, 0.0), a2 + c2


def _free_cones(
    spec: GridSpec,
    beams: _Beams,
    model: SonarModel,
    prior_logodds: np.ndarray | None,
    echo_memory: np.ndarray | None,
    occluder: tuple[np.ndarray, LaserPoints] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple | None] | None:
    """``(flat, delta, rays)`` of the free cones: up to the arc for an echo (R - eps), up to
    the clearing limit for none; stopped behind known walls, behind the surfaces the laser
    sees (``occluder``: the robot's position and the scan's points) and sparing specular
    cells when the model says so. With ``model.glass_memory``, ``rays`` is ``(flat, weight,
    bin)`` of the cells cleared: the evidence and the direction bin of the ray from the
    transducer (unoriented, ``free_direction_bins`` over 180°)."""
    free_end = np.where(beams.echo, beams.ranges_m - beams.eps_m, beams.reach_m)
    has_free = free_end > 0
    if not np.any(has_free):
        return None
    reach = np.where(has_free, free_end, 0.0)
    strips = sector_strips(spec, beams.apex_xy, beams.axis_rad, beams.beta_rad, reach)
    if not strips[3].size:
        return None
    cells = _strip_cells(spec, beams, strips)
    ang, rho2 = _angular(cells, beams.beta_rad)
    l_free = np.where(beams.echo, model.l_free, model.l_free_no_echo)
    delta = ang * cells.per_cell(l_free[cells.sector])
    if model.free_profile == "elfes":
        delta *= np.maximum(1.0 - rho2 / cells.per_cell(free_end[cells.sector] ** 2), 0.0)
    if model.min_range_m > 0:
        delta[rho2 < _F32(model.min_range_m**2)] = 0.0
    if prior_logodds is not None and model.occlusion_logodds is not None:
        _stop_behind_walls(delta, cells, rho2, beams, model, prior_logodds, spec.resolution_m)
    if occluder is not None:
        _stop_behind_laser(delta, cells.flat, spec, *occluder, model.explain_tolerance_m)
    if echo_memory is not None and model.specular_memory:
        _spare_specular(delta, cells, beams, model, echo_memory)
    rays = None
    if model.glass_memory:
        on = np.flatnonzero(delta < 0)
        axis = cells.per_cell(beams.axis_rad[cells.sector])[on]
        ray = axis + np.arctan2(cells.across[on], cells.along[on])
        k = model.free_direction_bins
        bin_ = (np.mod(ray, math.pi) * (k / math.pi)).astype(np.int64) % k
        rays = (cells.flat[on], -delta[on], bin_)
    return cells.flat, delta, rays


LASER_BINS = 360  # bearings of the laser's occlusion: its beam spacing, a degree


def _stop_behind_laser(
    delta: np.ndarray,
    flat: np.ndarray,
    spec: GridSpec,
    origin_xy: np.ndarray,
    laser: LaserPoints,
    tolerance_m: float,
) -> None:
    """Sound does not pass through what the laser sees: a cell farther from ``origin_xy``
    (the laser's centre) than the laser's nearest echo on its bearing, by more than
    ``tolerance_m`` and a cell, is not cleared (``delta`` set to 0 in place). A bearing with
    no echo (beyond range, or glass) stops nothing; one between two beams takes the farther
    of its neighbours."""
    if laser.xy.size == 0 or flat.size == 0:
        return
    nb = LASER_BINS

    def bearing_bin(d: np.ndarray) -> np.ndarray:
        b = np.floor(np.mod(np.arctan2(d[:, 1], d[:, 0]), 2 * math.pi) * (nb / (2 * math.pi)))
        return b.astype(np.int64) % nb

    d = laser.xy - origin_xy
    first = np.full(nb, np.inf)
    np.minimum.at(first, bearing_bin(d), np.hypot(d[:, 0], d[:, 1]))
    gap = np.isinf(first)
    first[gap] = np.maximum(np.roll(first, 1), np.roll(first, -1))[gap]
    rows, cols = np.divmod(flat, spec.shape[1])
    c = spec.centre_of(rows, cols) - origin_xy
    limit = first[bearing_bin(c)] + tolerance_m + spec.resolution_m
    delta[np.hypot(c[:, 0], c[:, 1]) > limit] = 0.0


def _stop_behind_walls(
    delta: np.ndarray,
    cells: _StripCells,
    rho2: np.ndarray,
    beams: _Beams,
    model: SonarModel,
    prior_logodds: np.ndarray,
    resolution_m: float,
) -> None:
    """Sound does not pass through a wall: a cell behind one the grid already holds occupied,
    in the same thin angular slice of the beam, is not cleared (``delta`` set to 0 in place)."""
    nb = model.occlusion_bins
    t = cells.across / np.maximum(cells.along, _F32(1e-6)) * _F32(1.0 / math.tan(beams.beta_rad))
    key = np.repeat(cells.sector, cells.n_cols) * nb + np.clip(
        ((t + 1.0) * (0.5 * nb)).astype(np.int64), 0, nb - 1
    )
    wall = prior_logodds.reshape(-1)[cells.flat] > model.occlusion_logodds
    if np.any(wall):
        rho = np.sqrt(rho2)
        first = np.full(beams.n * nb, np.inf, dtype=np.float32)
        np.minimum.at(first, key[wall], rho[wall])
        delta[rho > first[key] + _F32(0.5 * resolution_m)] = 0.0


def _spare_specular(
    delta: np.ndarray,
    cells: _StripCells,
    beams: _Beams,
    model: SonarModel,
    echo_memory: np.ndarray,
) -> None:
    """A cell that echoed from another direction may hold a surface this reading slid off
    (specular reflection): clear it only by the chance it would echo (``delta`` in place)."""
    flat = cells.flat
    hit = np.flatnonzero(echo_memory[0, flat] > 0)
    if hit.size:
        c2, s2 = _doubled_direction(
            cells.per_cell(beams.axis_rad[cells.sector])[hit], cells.along[hit], cells.across[hit]
        )
        miss = specular_miss_probability(
            echo_memory[:, flat[hit]], c2, s2, model.incidence_limit_rad
        )
        delta[hit] *= 1.0 - miss


def _explained_cells(
    spec: GridSpec, beams: _Beams, laser: LaserPoints, model: SonarModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which echoes the laser explains and where, and which it passes: ``(explained (B,)
    bool, sorted keys beam * cells + flat, through (B,) bool)``; ``through`` marks the echoes
    whose cone, widened by ``explain_tolerance_m`` either side, holds no laser point at all
    nearer than their range plus ``explain_tolerance_m`` (the laser passes where the sonar
    heard a surface: glass). The keys
    are those of the cells within one cell (8-neighbourhood) of a laser point
    that could have echoed the reading: inside the beam's cone, its distance from the
    transducer within ``explain_tolerance_m`` of the echo's range, and its surface facing
    the transducer within ``explain_incidence_rad`` (a sonar hears no surface it meets
    obliquely; a point whose normal is unknown may have)."""
    laser_xy = laser.xy
    if laser_xy.size == 0 or not np.any(beams.echo):
        return np.zeros(beams.n, dtype=bool), np.zeros(0, dtype=np.int64), beams.echo.copy()
    # The beams with an echo only: a reading with none explains nothing and is no glass.
    e = np.flatnonzero(beams.echo)
    dx = laser_xy[None, :, 0] - beams.apex_xy[e, 0, None]
    dy = laser_xy[None, :, 1] - beams.apex_xy[e, 1, None]
    ux, uy = beams.ux[e, None], beams.uy[e, None]
    along = dx * ux + dy * uy
    across = dy * ux - dx * uy
    rng = beams.ranges_m[e]
    rho = np.hypot(along, across)
    facing = np.abs(dx * laser.normal_xy[None, :, 0] + dy * laser.normal_xy[None, :, 1])
    in_cone = (along > 0) & (np.abs(across) <= along * math.tan(beams.beta_rad))
    # Glass: no laser point nearer than the echo in the cone widened by the tolerance (a cone
    # whose edge meets a wall's corner hears it, while the corner's laser points lie just
    # outside the cone).
    widened = (along > 0) & (
        np.abs(across) <= along * math.tan(beams.beta_rad) + model.explain_tolerance_m
    )
    through = np.zeros(beams.n, dtype=bool)
    through[e] = ~(widened & (rho <= rng[:, None] + model.explain_tolerance_m)).any(1)
    near = (
        in_cone
        & (np.abs(rho - rng[:, None]) <= model.explain_tolerance_m)
        & ~(facing < rho * math.cos(model.explain_incidence_rad))  # NaN: unknown, kept
    )
    beam, point = np.nonzero(near)
    if beam.size == 0:
        return np.zeros(beams.n, dtype=bool), np.zeros(0, dtype=np.int64), through
    beam = e[beam]
    rows, cols = spec.cell_of(laser_xy[point])
    step = np.arange(-1, 2)
    rr = (rows[:, None] + np.repeat(step, 3)[None, :]).reshape(-1)
    cc = (cols[:, None] + np.tile(step, 3)[None, :]).reshape(-1)
    bb = np.repeat(beam, 9)
    ok = spec.inside(rr, cc)
    keys = bb[ok] * spec.size + rr[ok] * spec.shape[1] + cc[ok]
    explained = np.zeros(beams.n, dtype=bool)
    explained[e] = near.any(axis=1)
    return explained, np.unique(keys), through


def _occupied_arcs(
    spec: GridSpec,
    beams: _Beams,
    model: SonarModel,
    prior_logodds: np.ndarray | None,
    explained: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, tuple | None] | None:
    """``(flat, delta, arcs for the echo memory or None)`` of the occupied arcs,
    ``|rho - R| <= eps``: spread over the beam's width and the range uncertainty, diluted with
    the arc's width, shared by the cells' present state when the model conditions the arc;
    an echo the laser explains (``explained``: :func:`_explained_cells`) keeps only the arc's
    cells near the laser's points."""
    echo, ranges, eps, beta = beams.echo, beams.ranges_m, beams.eps_m, beams.beta_rad
    if not np.any(echo):
        return None
    e = np.flatnonzero(echo)
    inner = np.zeros(beams.n)
    inner[e] = ranges[e] - eps
    outer = np.where(echo, ranges + eps, 0.0)
    strips = sector_strips(spec, beams.apex_xy, beams.axis_rad, beta, outer, inner)
    if not strips[3].size:
        return None
    cells = _strip_cells(spec, beams, strips)
    ang, rho2 = _angular(cells, beta)
    rho = np.sqrt(rho2)
    z = (rho - cells.per_cell(np.where(echo, ranges, 0.0)[cells.sector])) * _F32(1.0 / eps)
    radial = np.maximum(1.0 - z * z, 0.0)
    if model.arc_angular_power != 1.0:
        ang = ang ** _F32(model.arc_angular_power)
    occ_w = ang * radial
    if model.min_range_m > 0:
        occ_w[rho < _F32(model.min_range_m)] = 0.0
    safe_r = np.where(echo, ranges, 1.0)
    dilution = np.minimum(1.0, model.arc_reference_m / (2.0 * beta * safe_r))
    l_occ = np.where(echo, model.l_occupied * dilution, 0.0)
    if explained is not None and explained[0].any():
        beam_all = np.repeat(cells.sector, cells.n_cols)
        by_laser = explained[0][beam_all]
        keys = beam_all[by_laser] * spec.size + cells.flat[by_laser]
        occ_w[np.flatnonzero(by_laser)[~_sorted_contains(explained[1], keys)]] = 0.0
    on = np.flatnonzero(occ_w)
    flat, occ_w = cells.flat[on], occ_w[on]
    beam_of = np.repeat(cells.sector, cells.n_cols)[on]
    if prior_logodds is not None and model.condition_arc:
        prior = prior_logodds.reshape(-1)[flat]
        delta = _shared_arc(occ_w, beam_of, l_occ, prior, model, beams.n)
    else:
        delta = occ_w * l_occ[beam_of]
    arcs = None
    if model.specular_memory or model.glass_memory:
        c2, s2 = _doubled_direction(beams.axis_rad[beam_of], cells.along[on], cells.across[on])
        through = None if explained is None else explained[2][beam_of]
        arcs = (flat, delta, c2, s2, through)
    return flat, delta, arcs


def _sorted_contains(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Whether each of ``keys`` is in ``sorted_keys`` (sorted, unique)."""
    if sorted_keys.size == 0:
        return np.zeros(keys.shape, dtype=bool)
    at = np.minimum(np.searchsorted(sorted_keys, keys), sorted_keys.size - 1)
    return sorted_keys[at] == keys


def _shared_arc(
    occ_w: np.ndarray,
    beam_of: np.ndarray,
    l_occ: np.ndarray,
    prior: np.ndarray,
    model: SonarModel,
    n_beams: int,
) -> np.ndarray:
    """Elfes' conditioning: the echo came from a cell of the arc that is not empty, so the
    arc's evidence goes to its cells in proportion to their present p(occupied) (twice it, so
    an unknown cell keeps its share), renormalised per beam to the same total and capped at
    l_occupied for any one cell."""
    if model.arc_share == "odds":
        # Exactly one arc cell echoed: the chance it was cell i is proportional to its odds
        # p / (1 - p) (Bayes over the arc's cells).
        w = occ_w * np.exp(np.clip(prior, -8.0, 8.0))
    else:
        w = occ_w * (2.0 / (1.0 + np.exp(-prior)))
    total0 = np.bincount(beam_of, weights=occ_w, minlength=n_beams)
    total1 = np.bincount(beam_of, weights=w, minlength=n_beams)
    scale = total0 / np.maximum(total1, 1e-12)
    delta = np.minimum(w * scale[beam_of] * l_occ[beam_of], model.l_occupied)
    if model.arc_refill:
        # What the cap cut off goes to the arc's other cells, in the same proportions (twice:
        # the cap is rarely hit after that).
        for _ in range(2):
            want = np.bincount(beam_of, weights=occ_w, minlength=n_beams) * l_occ
            left = want - np.bincount(beam_of, weights=delta, minlength=n_beams)
            room = delta < model.l_occupied - 1e-9
            w_room = np.where(room, w, 0.0)
            tot = np.bincount(beam_of, weights=w_room, minlength=n_beams)
            add = w_room * (np.maximum(left, 0.0) / np.maximum(tot, 1e-12))[beam_of]
            delta = np.minimum(delta + add, model.l_occupied)
    return delta
