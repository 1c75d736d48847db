"""SONMAP's exploration strategy (paper, section 3): go where the grid is most uncertain.

"This uncertainty is computed using the cell entropy function. Future positions to be
explored are the maxima of this entropy function over the map." Here the entropy is the part
of it a visit can reduce:

1. cell entropy ``H(p)`` in bits (:func:`diktiometric.sonmap.occupancy.entropy_bits`), kept
   only where a visit can reduce it (:func:`reducible_entropy`): on cells not yet observed
   (evidence within ±0.5 log-odds), within ``sight_m`` of where the robot can stand through
   cells not held occupied (not behind a wall, not inside its thickness, not outside the
   grid), and not among the cells the sonar has had ``settle_readings`` sensings of without
   observing them (``unsettled``: grazing incidence, conflicting echoes — another visit will
   not settle them either);
2. smoothed by a Gaussian of ``smooth_sigma_m`` (a single unknown cell is no place to go; a
   region of them is);
3. restricted to the cells the robot's centre can reach through cells the sonar has
   *observed* free (:func:`stand_mask`: the planner's costmap with unknown cells not allowed
   and a cell free only below ``-stand_logodds``, 4-connected from the robot). A target is a
   known-free place to stand: a cell the planner passes as free (p under its
   ``free_thresh``) but whose evidence is within the observed bound is a cell the
   entropy above still counts as unobserved — the fading far end of a sonar cone, a pane not
   yet heard, a gap not yet sensed — and a target there is given up once the sonar hears what
   stands in it. Only when the observed free cells offer no target (the run's start: the
   sonar has settled nothing beyond the robot's own disk) are the planner's free cells used.
   By default ``stand_logodds`` is 0: the planner's free cells throughout. The observed bound
   (0.5) takes the targets off such cells (symmetric: no target left unreached) but holds
   SONMAP back from the edge of what it has settled: on the office one seed of three ran to
   its distance budget at coverage 0.93, and the corridor's single pass left a map at wall
   coverage 0.55 (docs/explore.md, "SONMAP's targets on observed free cells");
4. candidate targets are the local maxima of the smoothed entropy over windows of
   ``separation_m`` (one target per neighbourhood) whose value is at least
   ``min_entropy_bits``;
5. each candidate is scored by its information gain: the reducible entropy (bits) of the
   cells within ``gain_radius_m`` of it, the most that sensing there could remove; a candidate
   whose gain is under ``min_gain_m2`` of unknown floor (``min_gain_m2 / resolution²`` bits)
   is not worth the trip. Targets are returned best first;
6. the robot stands where it has room (:func:`stand_points`, :func:`clear_stands`): on the
   maximum if the robot's disk grown by ``clear_margin_m`` is clear there of cells nothing
   has sensed (neither the grid, free or occupied, nor the laser's ``Seen``: such a cell may
   still turn occupied), or if the maximum is in the open (the distances to the nearest
   unsensed cell and to the nearest obstacle add up to that disk's diameter); else on the
   nearest clear cell within ``standoff_m`` of it in sight of it. A maximum in the gap under
   a box whose lower face nobody has sensed — a fading cone's floor, a heard wall beside it
   — is sensed from before the gap, not driven into until the face closes it.

SONMAP also reviews the other agents' proposals (:func:`review_proposal`, section 4.2): it
vetoes a target the grid says is occupied, too near an obstacle for the robot, or cut off (the
paper's example: a LASMAP target on a cell the grid holds occupied), with the nearest
reachable cell as its counter-proposal.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from diktiometric.planner import (
    PlannerConfig,
    build_costmap,
    nearest_open,
    obstacle_distance_m,
    reachable_mask,
)
from diktiometric.sonmap.nearest import distance_bounds
from diktiometric.sonmap.occupancy import OccupancyGrid, entropy_bits
from diktiometric.sonmap.separable import Separable
from sensors.errors import ConfigError

log = logging.getLogger(__name__)

# The smoothing and the maxima's window of the last call, redone on the lines that changed.
_SMOOTHING = Separable()
_WINDOW_MAX = Separable()


@dataclass(frozen=True)
class SonmapConfig:
    """The entropy targets (see the module docstring); ``travel_scale_m``: SONMAP weighs a
    target's information gain by ``1 / (1 + d / travel_scale_m)``, d the robot's straight-line
    distance to it, in its proposals and reviews (None: by gain alone, as the paper's maxima);
    ``review_clear_of_known``: the review's clearance counts only the cells the grid has
    observed (:meth:`SonmapReviewer.review`; False: every cell under the robot's disk, the
    unknown at p 0.5). ``travel``: that d is the straight line (``"straight"``) or the
    cheapest path through the cells the grid holds free, clear by PP's inflation
    (``"path"``).

    ``sight_m`` (from where the robot can stand, through cells not held occupied) bounds the
    cells a visit can sense (the sonar's 6 m reach, less its beams' fading past a few metres);
    ``settle_readings``: sensings that would settle a cell given consistent evidence (the
    grid's clamp over one free reading, 4 / 0.2); a cell still unobserved after them is one the
    sonar cannot settle. ``min_gain_m2``: the least unobserved area in sight a target must
    offer (a smaller pocket is not worth the trip). ``stand_logodds``: a target stands on, and
    is reached through, cells of evidence below ``-stand_logodds`` (the grid's observed bound,
    what coverage counts as known: the same cells the entropy counts as observed; 0, the
    default: the planner's free cells). ``clear_margin_m``: the robot stands on a maximum
    clear of what nobody has sensed by its radius grown by this margin, or in the open (room
    for that disk between the unsensed and the nearest obstacle), else on the nearest clear
    cell within ``standoff_m`` of the maximum and in sight of it (:func:`clear_stands`,
    :func:`stand_points`; None: on the maximum itself, the paper's)."""

    smooth_sigma_m: float = 0.3
    separation_m: float = 1.0
    min_entropy_bits: float = 0.3
    gain_radius_m: float = 1.5
    max_targets: int = 10
    travel_scale_m: float | None = None
    travel: str = "straight"
    review_clear_of_known: bool = False
    sight_m: float = 3.0
    settle_readings: int = 20
    min_gain_m2: float = 0.25
    stand_logodds: float = 0.0
    clear_margin_m: float | None = 0.1
    standoff_m: float = 1.5

    def __post_init__(self) -> None:
        if not (self.smooth_sigma_m >= 0 and self.separation_m > 0 and self.gain_radius_m > 0):
            raise ConfigError("sonmap: smooth_sigma_m >= 0, separation_m > 0, gain_radius_m > 0")
        if self.travel_scale_m is not None and not self.travel_scale_m > 0:
            raise ConfigError("sonmap: travel_scale_m must be > 0 (or None)")
        if self.travel not in ("straight", "path"):
            raise ConfigError(f"sonmap: travel is 'straight' or 'path', got {self.travel!r}")
        if self.travel == "path" and self.travel_scale_m is None:
            raise ConfigError("sonmap: travel 'path' weighs by travel_scale_m, which is None")
        if self.max_targets < 0:
            raise ConfigError("sonmap: max_targets must be >= 0")
        if not (self.sight_m > 0 and self.settle_readings >= 1 and self.min_gain_m2 >= 0):
            raise ConfigError("sonmap: sight_m > 0, settle_readings >= 1, min_gain_m2 >= 0")
        if not self.stand_logodds >= 0:
            raise ConfigError("sonmap: stand_logodds must be >= 0")
        if self.clear_margin_m is not None and not self.clear_margin_m >= 0:
            raise ConfigError("sonmap: clear_margin_m must be >= 0 (or None)")
        if not self.standoff_m >= 0:
            raise ConfigError("sonmap: standoff_m must be >= 0")


@dataclass(frozen=True)
class EntropyTarget:
    """A place to go: ``xy`` (grid frame, metres, a cell centre: where the robot stands),
    the smoothed entropy (bits per cell) and the information gain score (bits within
    ``gain_radius_m``) of the maximum it serves, at ``peak_xy`` (``xy`` itself when the robot
    stands on the maximum)."""

    xy: tuple[float, float]
    entropy_bits: float
    gain_bits: float
    peak_xy: tuple[float, float] | None = None


def smoothed_entropy(grid: OccupancyGrid, sigma_m: float) -> np.ndarray:
    """The cell entropy smoothed (the whole grid's; outside it counts as unknown, 1 bit)."""
    from scipy import ndimage

    h = grid.entropy_bits()
    if sigma_m <= 0:
        return h
    return ndimage.gaussian_filter(h, sigma_m / grid.spec.resolution_m, mode="constant", cval=1.0)


def in_sight(
    grid: OccupancyGrid,
    stand: np.ndarray,
    sight_m: float,
    planner: PlannerConfig = PlannerConfig(),
    unsettled: np.ndarray | None = None,
) -> np.ndarray:
    """The cells a sensing from one of the ``stand`` cells (a boolean mask: where the robot
    can stand) can reach: within ``sight_m`` of them along 4-connected paths (a path crosses
    cell faces: a wall drawn diagonally, cell corner to corner, stops it) through cells
    neither held occupied (p >= ``planner.occupied_thresh``) nor ``unsettled``, plus the first
    such cell where a path stops (a wall's face is seen; what lies behind it is not)."""
    from scipy import ndimage

    through = grid.probability() < planner.occupied_thresh
    if unsettled is not None:
        through &= ~unsettled
    steps = max(int(math.ceil(sight_m / grid.spec.resolution_m)), 1)
    four = ndimage.generate_binary_structure(2, 1)
    seen = ndimage.binary_dilation(stand & through, four, iterations=steps, mask=through)
    return ndimage.binary_dilation(seen, four) | stand


def reducible_entropy(
    grid: OccupancyGrid,
    stand: np.ndarray,
    config: SonmapConfig = SonmapConfig(),
    planner: PlannerConfig = PlannerConfig(),
    unsettled: np.ndarray | None = None,
) -> np.ndarray:
    """Cell entropy (bits) where a visit can reduce it: on the cells not yet observed
    (``grid.observed()``: evidence beyond ±0.5 log-odds either way, what coverage counts as
    known), in sight of where the robot can stand (:func:`in_sight`) and not ``unsettled``;
    0 elsewhere."""
    h = grid.entropy_bits()
    keep = ~grid.observed() & in_sight(grid, stand, config.sight_m, planner, unsettled)
    if unsettled is not None:
        keep &= ~unsettled
    return np.where(keep, h, 0.0)


def information_gain(entropy: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """Sum of cell entropy (bits) within ``radius_m`` of every cell (a disk convolution).

    The convolution is ``scipy.signal.fftconvolve(entropy, disk, mode="same")`` step by step
    (the same transforms, the same result), with the disk's transform kept between calls."""
    from scipy import fft

    k = int(math.ceil(radius_m / resolution_m))
    full = [n + 2 * k for n in entropy.shape]  # the full convolution's shape
    fshape = tuple(fft.next_fast_len(n, True) for n in full)
    spectrum = fft.rfftn(entropy, fshape, axes=[0, 1]) * _disk_spectrum(
        k, resolution_m, radius_m, fshape
    )
    ret = fft.irfftn(spectrum, fshape, axes=[0, 1])
    return ret[k : k + entropy.shape[0], k : k + entropy.shape[1]].copy()


@functools.lru_cache(maxsize=8)
def _disk_spectrum(
    k: int, resolution_m: float, radius_m: float, fshape: tuple[int, int]
) -> np.ndarray:
    """The transform (``fshape``) of the disk of ``radius_m`` on cells of ``resolution_m``
    (``2k + 1`` cells a side)."""
    from scipy import fft

    yy, xx = np.mgrid[-k : k + 1, -k : k + 1]
    disk = ((xx * xx + yy * yy) * resolution_m**2 <= radius_m**2).astype(float)
    spectrum = fft.rfftn(disk, fshape, axes=[0, 1])
    spectrum.flags.writeable = False
    return spectrum


def stand_mask(
    grid: OccupancyGrid,
    T_grid_robot: np.ndarray,
    config: SonmapConfig = SonmapConfig(),
    planner: PlannerConfig = PlannerConfig(),
    escape_m: float = 0.6,
) -> np.ndarray:
    """The cells SONMAP's targets may stand on: those the robot's centre reaches from
    ``T_grid_robot`` through cells the grid has observed free (p under the planner's
    ``free_thresh`` and evidence below ``-config.stand_logodds``), clear of the planner's
    inflation round occupied cells. The robot's own cell may be only weakly free (a wall seen
    nearer than the inflation, a fading cone): the search starts from the nearest such cell
    within ``escape_m``. Empty when there is none."""
    free_p = min(planner.free_thresh, 1.0 / (1.0 + math.exp(config.stand_logodds)))
    strict = replace(planner, allow_unknown=False, free_thresh=free_p)
    costmap = build_costmap(grid.probability(), grid.spec, strict, priced=False)
    start = nearest_open(costmap, np.asarray(T_grid_robot, dtype=float)[:2], escape_m)
    if start is None:
        return np.zeros(grid.spec.shape, dtype=bool)
    return reachable_mask(costmap, start)


def entropy_targets(
    grid: OccupancyGrid,
    T_grid_robot: np.ndarray,
    config: SonmapConfig = SonmapConfig(),
    planner: PlannerConfig = PlannerConfig(),
    avoid_xy: np.ndarray | None = None,
    avoid_m: float = 0.0,
    unsettled: np.ndarray | None = None,
    seen: Seen | None = None,
) -> list[EntropyTarget]:
    """SONMAP's proposals: maxima of the smoothed reducible entropy among the cells it may
    stand on (:func:`stand_mask`; when those offer none, the planner's free cells), best gain
    first. ``unsettled``: the cells the sonar has had
    ``settle_readings`` sensings of (None: none). The cells within ``avoid_m`` of a point of
    ``avoid_xy`` (N, 2: targets tried before) are left out before the maxima are sought, so
    that a tried maximum gives way to the next one beside it. ``seen``: another sensor's view
    of the cells, which :func:`clear_stands` holds free beside the grid's. Empty when the
    robot has no cell to stand on or no entropy a visit can reduce is reachable."""
    return choose_stand(
        grid, T_grid_robot, config, planner, avoid_xy, avoid_m, unsettled, seen
    ).targets


class Stand(NamedTuple):
    """Where SONMAP may stand and what it would go for there: ``reach`` (a boolean mask of the
    cells), ``targets`` (best gain first) and ``gain`` (every cell's information gain in bits:
    the reducible entropy within ``gain_radius_m``, what targets and reviews are scored by)."""

    reach: np.ndarray
    targets: list[EntropyTarget]
    gain: np.ndarray


def choose_stand(
    grid: OccupancyGrid,
    T_grid_robot: np.ndarray,
    config: SonmapConfig = SonmapConfig(),
    planner: PlannerConfig = PlannerConfig(),
    avoid_xy: np.ndarray | None = None,
    avoid_m: float = 0.0,
    unsettled: np.ndarray | None = None,
    seen: Seen | None = None,
) -> Stand:
    """The cells SONMAP stands on and its targets there (see :func:`entropy_targets`): the
    observed free cells (:func:`stand_mask`) first; only when they offer no target (the run's
    start, the sonar having settled nothing beyond the robot's own disk) the planner's free
    cells."""
    rest = (grid, config, planner, avoid_xy, avoid_m, unsettled, seen)
    stand = _stand_on(stand_mask(grid, T_grid_robot, config, planner), *rest)
    if stand.targets or config.stand_logodds == 0.0:
        return stand
    loose = replace(config, stand_logodds=0.0)
    return _stand_on(stand_mask(grid, T_grid_robot, loose, planner), *rest)


def _stand_on(
    reach: np.ndarray,
    grid: OccupancyGrid,
    config: SonmapConfig,
    planner: PlannerConfig,
    avoid_xy: np.ndarray | None,
    avoid_m: float,
    unsettled: np.ndarray | None,
    seen: Seen | None,
) -> Stand:
    """The maxima of :func:`entropy_targets` among the ``reach`` cells, and the gain map."""
    from scipy import ndimage

    spec = grid.spec
    if not reach.any():
        return Stand(reach, [], np.zeros(spec.shape))
    h = reducible_entropy(grid, reach, config, planner, unsettled)
    gain = information_gain(h, spec.resolution_m, config.gain_radius_m)
    smooth = h
    if config.smooth_sigma_m > 0:
        # Outside the grid nothing is sensed (the grid covers the world): 0 bits there.
        # ndimage.gaussian_filter's two passes, redone where h changed since the last call.
        sigma = config.smooth_sigma_m / spec.resolution_m
        radius = int(4.0 * sigma + 0.5)  # gaussian_filter's own (truncate 4)
        smooth = _SMOOTHING(
            h,
            ("gaussian", sigma),
            lambda a, axis: ndimage.gaussian_filter1d(
                a, sigma, axis, mode="constant", cval=0.0, radius=radius
            ),
            radius,
        )
    allowed = reach
    if avoid_xy is not None and len(avoid_xy):
        allowed = reach & ~spec.cells_near(avoid_xy, avoid_m)
    masked = np.where(allowed, smooth, -np.inf)
    size = max(int(round(config.separation_m / spec.resolution_m)) | 1, 3)
    # ndimage.maximum_filter(masked, size, mode="constant", cval=-inf), as the smoothing.
    window_max = _WINDOW_MAX(
        masked,
        ("maximum", size),
        lambda a, axis: ndimage.maximum_filter1d(a, size, axis, mode="constant", cval=-np.inf),
        size // 2,
    )
    peaks = masked == window_max
    peaks &= allowed & (smooth >= config.min_entropy_bits)
    rows, cols = np.nonzero(peaks)
    g = gain[rows, cols]
    worth = g >= config.min_gain_m2 / spec.resolution_m**2
    rows, cols, g = rows[worth], cols[worth], g[worth]
    order = np.lexsort((cols, rows, -g))  # deterministic ties
    rows, cols, g = rows[order], cols[order], g[order]
    peak_xy = spec.centre_of(rows, cols)
    maxima = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)]

    def targets_at(stand_rc) -> list[EntropyTarget]:
        # Best first, a stand once, up to max_targets: the stands of the maxima after those
        # are never looked for.
        out: list[EntropyTarget] = []
        taken: set[tuple[int, int]] = set()
        for rc, (px, py), r, c, gg in zip(stand_rc, peak_xy, rows, cols, g, strict=True):
            if rc is None or rc in taken:
                continue
            taken.add(rc)
            x, y = spec.centre_of(np.array([rc[0]]), np.array([rc[1]]))[0]
            out.append(
                EntropyTarget(
                    (float(x), float(y)), float(smooth[r, c]), float(gg), (float(px), float(py))
                )
            )
            if len(out) == config.max_targets:
                break
        return out

    targets = []
    if config.clear_margin_m is not None and len(rows):
        targets = targets_at(_stand_points(grid, reach, rows, cols, config, planner, seen))
    # Maxima with no clear cell within reach of them wait: the robot stands on a maximum
    # itself only when no maximum has one (the run's start), or with the paper's maxima.
    return Stand(reach, targets or targets_at(maxima), gain)


class Seen(NamedTuple):
    """What another sensor holds of the cells (boolean masks): ``free`` (seen through) and
    ``occupied`` (an obstacle seen) — the laser's, beside the sonar's grid."""

    free: np.ndarray
    occupied: np.ndarray


def clear_stands(
    grid: OccupancyGrid,
    margin_m: float,
    planner: PlannerConfig = PlannerConfig(),
    seen: Seen | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Where the robot may stand with room, against the cells nothing has sensed — neither
    the grid (p under ``free_thresh`` or at ``occupied_thresh``) nor another sensor
    (``seen``): such a cell may still turn occupied. ``clear``: no such cell within the
    robot's radius grown by ``margin_m``, and no obstacle ``seen`` within its radius (the
    grid's own are the planner's inflation). ``open_``: clear, or where the distance to the
    nearest unsensed cell and that to the nearest obstacle (the grid's or ``seen``'s) add up
    to that disk's diameter at least — a frontier in the open, where what is not yet sensed
    lies ahead, not across a gap narrower than the disk from a face already heard — and no
    obstacle within the robot's radius. A gap
    under a box whose lower face nobody has sensed is neither; a corridor's floor the laser
    has seen down is clear."""
    res = grid.spec.resolution_m
    unsensed, seen_occupied, occupied = _room_cells(grid.probability(), planner, seen)
    # Distances from each cell centre to the nearest such cell's edge (as build_costmap).
    unsensed_m = obstacle_distance_m(unsensed, res)
    obstacle_m = near_m = None
    if seen_occupied is not None:
        obstacle_m = obstacle_distance_m(seen_occupied, res)
    if occupied is not None:
        near_m = obstacle_distance_m(occupied, res)
    return _room(unsensed_m, obstacle_m, near_m, planner.robot_radius_m + margin_m, planner)


def _room_cells(
    p: np.ndarray, planner: PlannerConfig, seen: Seen | None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """:func:`clear_stands`' cells (boolean masks) on a grid of probabilities ``p``: the
    unsensed, the obstacles ``seen`` and all obstacles (None: there are none)."""
    occupied = p >= planner.occupied_thresh
    sensed = (p < planner.free_thresh) | occupied
    seen_occupied = None
    if seen is not None:
        sensed |= seen.free | seen.occupied
        occupied = occupied | seen.occupied
        seen_occupied = seen.occupied if seen.occupied.any() else None
    return ~sensed, seen_occupied, occupied if occupied.any() else None


def _room(
    unsensed_m: np.ndarray,
    obstacle_m: np.ndarray | None,
    near_m: np.ndarray | None,
    radius_m: float,
    planner: PlannerConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`clear_stands`' ``clear`` and ``open_`` from the distances (m) to the nearest
    unsensed cell, obstacle ``seen`` and obstacle (None: no such obstacle), ``radius_m`` the
    robot's grown radius. Non-decreasing in every distance."""
    clear = unsensed_m >= radius_m
    if obstacle_m is not None:
        clear &= obstacle_m >= planner.robot_radius_m
    if near_m is None:
        return clear, np.ones_like(clear)
    # In the open, but not within the robot's radius of an obstacle: its centre cannot stand
    # there (a maximum beside the face of a box the laser has seen, far from the robot).
    roomy = near_m >= planner.robot_radius_m
    return clear, clear | ((unsensed_m + near_m >= 2 * radius_m) & roomy)


class _Room:
    """:func:`clear_stands`' masks at the cells asked for, the same values without its
    whole-grid distance transforms: each distance is bounded from the cells within ``cap``
    cells of those asked for (:func:`~diktiometric.sonmap.nearest.distance_bounds`).
    ``_room`` is monotone in every distance, so where it gives the same answer at both bounds
    that is :func:`clear_stands`' answer; where it does not (a sum of distances on its
    threshold within rounding), or when no cell is unsensed (the transform of a grid without
    a zero is no distance), the masks are those of :func:`clear_stands` itself from then
    on."""

    def __init__(
        self, grid: OccupancyGrid, margin_m: float, planner: PlannerConfig, seen: Seen | None
    ) -> None:
        self.grid, self.margin_m, self.planner, self.seen = grid, margin_m, planner, seen
        self.res = grid.spec.resolution_m
        self.radius_m = planner.robot_radius_m + margin_m
        self.probability = grid.probability()
        self.cells = _room_cells(self.probability, planner, seen)
        self.full = None if self.cells[0].any() else self._whole()

    def _whole(self) -> tuple[np.ndarray, np.ndarray]:
        return clear_stands(self.grid, self.margin_m, self.planner, self.seen)

    def _bounds(
        self, cells: np.ndarray | None, rows: np.ndarray, cols: np.ndarray, cap: int
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Bounds (m, as clear_stands': less half a cell) on the distance from cells (rows,
        cols) to the nearest of ``cells`` (None: none anywhere)."""
        if cells is None:
            return None, None
        lo, hi = distance_bounds(cells, rows, cols, cap, self.res)
        return lo - self.res / 2, hi - self.res / 2

    def _ask(self, rows: np.ndarray, cols: np.ndarray, cap: int, with_open: bool):
        unsensed, seen_occupied, occupied = self.cells
        u, o = self._bounds(unsensed, rows, cols, cap), self._bounds(seen_occupied, rows, cols, cap)
        near = self._bounds(occupied, rows, cols, cap) if with_open else (None, None)
        lo = _room(u[0], o[0], near[0], self.radius_m, self.planner)
        hi = _room(u[1], o[1], near[1], self.radius_m, self.planner)
        at = 1 if with_open else 0
        if np.array_equal(lo[at], hi[at]):
            return lo[at]
        self.full = self._whole()
        return self.full[at][rows, cols]

    def open_at(self, r: int, c: int) -> bool:
        """``open_`` at cell (r, c)."""
        if self.full is not None:
            return bool(self.full[1][r, c])
        # Room for the disk: distances up to its diameter (and a cell) count.
        cap = int(math.ceil(2 * self.radius_m / self.res)) + 2
        return bool(self._ask(np.array([r]), np.array([c]), cap, True)[0])

    def clear_at(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """``clear`` at cells (rows, cols)."""
        if self.full is not None:
            return self.full[0][rows, cols]
        cap = int(math.ceil(self.radius_m / self.res)) + 2
        return self._ask(rows, cols, cap, False)


def stand_points(
    grid: OccupancyGrid,
    reach: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    config: SonmapConfig,
    planner: PlannerConfig = PlannerConfig(),
    seen: Seen | None = None,
) -> list[tuple[int, int] | None]:
    """Where the robot stands to sense each maximum (cells ``rows``, ``cols``, among the
    ``reach`` cells): the maximum itself if it is clear or in the open
    (:func:`clear_stands`), else the clear ``reach`` cell nearest to it within
    ``config.standoff_m`` whose straight line to it crosses no cell held occupied (the sonar
    senses it from there); None when there is none."""
    return list(_stand_points(grid, reach, rows, cols, config, planner, seen))


def _stand_points(
    grid: OccupancyGrid,
    reach: np.ndarray,
    rows: np.ndarray,
    cols: np.ndarray,
    config: SonmapConfig,
    planner: PlannerConfig,
    seen: Seen | None,
) -> Iterator[tuple[int, int] | None]:
    """:func:`stand_points` one maximum at a time, as they are asked for. The cells round a
    maximum are tried nearest first (by squared distance, row, column: the order of the
    choice), a ring at a time: ``clear_stands``' masks are asked for a ring's cells only."""
    spec = grid.spec
    room = _Room(grid, config.clear_margin_m or 0.0, planner, seen)
    through = room.probability < planner.occupied_thresh
    k = int(math.ceil(config.standoff_m / spec.resolution_m))
    t = np.linspace(0.0, 1.0, 2 * k + 2)
    rings = [k]  # squared-distance rings, halving inwards: 7, 15, 30 cells
    while rings[0] > 8:
        rings.insert(0, rings[0] // 2)
    for r, c in zip(rows, cols, strict=True):
        r, c = int(r), int(c)
        if room.open_at(r, c):
            yield r, c
            continue
        r0, c0 = max(r - k, 0), max(c - k, 0)
        rr, cc = np.nonzero(reach[r0 : r + k + 1, c0 : c + k + 1])
        rr, cc = rr + r0, cc + c0
        d2 = (rr - r) ** 2 + (cc - c) ** 2
        near = d2 <= k * k
        rr, cc, d2 = rr[near], cc[near], d2[near]
        order = np.lexsort((cc, rr, d2))
        rr, cc, d2 = rr[order], cc[order], d2[order]
        found, start = None, 0
        for ring in rings:
            stop = int(np.searchsorted(d2, ring * ring, side="right"))
            if stop == start:
                continue
            sr, sc = rr[start:stop], cc[start:stop]
            start = stop
            ok = room.clear_at(sr, sc)
            sr, sc = sr[ok], sc[ok]
            # Cells along each line, from the candidate to the maximum, all seen through:
            # the clear candidates 32 at a time, in order, until one is in sight.
            for i in range(0, len(sr), 32):
                br, bc = sr[i : i + 32], sc[i : i + 32]
                lr = np.rint(br[:, None] + (r - br)[:, None] * t[None, :]).astype(np.int64)
                lc = np.rint(bc[:, None] + (c - bc)[:, None] * t[None, :]).astype(np.int64)
                sight = np.flatnonzero(through[lr, lc].all(axis=1))
                if len(sight):
                    found = int(br[sight[0]]), int(bc[sight[0]])
                    break
            if found is not None:
                break
        yield found


@dataclass(frozen=True)
class SonmapReview:
    """SONMAP's review of another agent's proposed target (paper, section 4.2).

    ``accept`` False is a veto with its ``reason``; ``consensus`` in [0, 1] is how sure the
    grid is that the robot fits at the target (1 - the highest p(occupied) within the robot's
    radius), 0 on a veto. ``counter_xy`` is SONMAP's counter-proposal for a vetoed target: the
    reachable cell nearest to it (None if there is none or the target was accepted).
    """

    accept: bool
    consensus: float
    reason: str
    counter_xy: tuple[float, float] | None = None


class SonmapReviewer:
    """SONMAP's review of proposed targets against one state of the grid: the costmap (unknown
    cells allowed), what the robot can reach and each cell's nearest reachable cell are built
    once and serve every target of a negotiation round."""

    def __init__(
        self,
        grid: OccupancyGrid,
        T_grid_robot: np.ndarray,
        planner: PlannerConfig = PlannerConfig(),
        clear_of_known: bool = False,
    ) -> None:
        self.grid = grid
        self.planner = planner
        self.clear_of_known = clear_of_known
        self.spec = grid.spec
        self.prob = grid.probability()
        self._observed = grid.observed() if clear_of_known else None  # of this state
        self.costmap = build_costmap(
            self.prob, self.spec, replace(planner, allow_unknown=True), priced=False
        )
        self.reach = reachable_mask(self.costmap, np.asarray(T_grid_robot, dtype=float)[:2])
        self._nearest: tuple[np.ndarray, np.ndarray] | None = None

    def _counter(self, r: int, c: int) -> tuple[float, float] | None:
        """The reachable cell nearest to cell (r, c) (Euclidean, through the distance
        transform's indices of the nearest zero), as a counter-proposal."""
        if not self.reach.any():
            return None
        if self._nearest is None:
            from scipy import ndimage

            _, (ri, ci) = ndimage.distance_transform_edt(~self.reach, return_indices=True)
            self._nearest = (ri, ci)
        ri, ci = self._nearest
        r = int(np.clip(r, 0, self.spec.shape[0] - 1))
        c = int(np.clip(c, 0, self.spec.shape[1] - 1))
        x, y = self.spec.centre_of(np.array([ri[r, c]]), np.array([ci[r, c]]))[0]
        return (float(x), float(y))

    def review(self, target_xy: np.ndarray) -> SonmapReview:
        """Veto a target outside the grid, on or within the robot's radius of an occupied cell,
        or where the robot cannot get to (unknown cells allowed: SONMAP objects only to what it
        knows is in the way), with the nearest reachable cell as a counter-proposal; else
        accept it with consensus 1 - the highest p(occupied) under the robot's disk there
        (``clear_of_known``: of the cells the grid has observed, ``observed()``, the unknown
        no more in the way than for the veto; else of every cell: a target beside what is not
        yet sensed — where an entropy target lies — scores 0.5 at most)."""
        spec = self.spec
        target = np.asarray(target_xy, dtype=float)[:2]
        if not np.all(np.isfinite(target)):
            raise ConfigError(f"sonmap: the target must be finite, got {list(target)}")
        (r,), (c,) = spec.cell_of(target)
        if not spec.inside(np.array([r]), np.array([c]))[0]:
            return SonmapReview(False, 0.0, "outside the occupancy grid", self._counter(r, c))
        if self.costmap.occupied[r, c]:
            return SonmapReview(False, 0.0, "occupied in the occupancy grid", self._counter(r, c))
        if self.costmap.blocked[r, c]:
            return SonmapReview(
                False, 0.0, "within the robot's radius of an occupied cell", self._counter(r, c)
            )
        if not self.reach[r, c]:
            return SonmapReview(
                False, 0.0, "unreachable in the occupancy grid", self._counter(r, c)
            )
        k = int(math.ceil(self.planner.robot_radius_m / spec.resolution_m))
        r0, r1 = max(r - k, 0), min(r + k + 1, spec.shape[0])
        c0, c1 = max(c - k, 0), min(c + k + 1, spec.shape[1])
        rr, cc = np.mgrid[r0:r1, c0:c1]
        disk = (rr - r) ** 2 + (cc - c) ** 2 <= k * k
        p = self.prob[r0:r1, c0:c1][disk]
        if self.clear_of_known:
            p = p[self._observed[r0:r1, c0:c1][disk]]
        p_max = float(p.max(initial=0.0))
        return SonmapReview(True, 1.0 - p_max, "reachable and clear in the occupancy grid")


def review_proposal(
    grid: OccupancyGrid,
    T_grid_robot: np.ndarray,
    target_xy: np.ndarray,
    planner: PlannerConfig = PlannerConfig(),
) -> SonmapReview:
    """Review one target proposed by another agent (e.g. LASMAP near an ending corner); see
    :meth:`SonmapReviewer.review`. Reviewing several against one grid: a ``SonmapReviewer``."""
    return SonmapReviewer(grid, T_grid_robot, planner).review(target_xy)


__all__ = [
    "EntropyTarget",
    "SonmapConfig",
    "SonmapReview",
    "SonmapReviewer",
    "Seen",
    "Stand",
    "choose_stand",
    "clear_stands",
    "entropy_bits",
    "entropy_targets",
    "in_sight",
    "information_gain",
    "reducible_entropy",
    "review_proposal",
    "stand_mask",
    "stand_points",
]
