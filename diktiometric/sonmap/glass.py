"""Where the grid's free evidence does not prove a cell free near glass.

A specular pane echoes a sonar ray only within the incidence limit (30°) of its normal; a ray
met more obliquely slides off it and its cone clears the pane's cells as if nothing stood
there. The fused grid knows where the sonar heard a surface the laser passes through (the
echoes whose cone holds no laser point nearer than their range, ``OccupancyGrid.glass_memory``):
glass. A pane is planar, so
near such evidence a cell counts as free only if it was cleared by a ray the pane would have
echoed — one within ``face_on_rad`` of the normal of the glass near it
(``OccupancyGrid.free_by_direction``) — or the robot's disk swept it (``driven``). The rest
is *unproven*: the unheard stretch of a pane the sonar heard elsewhere (its extension along
its own line, ``extend_m``, and anything within ``near_m``, such as a case's far face parallel
to the one heard), and the cells past it. Away from glass evidence nothing changes: the
corridor and the office keep their free cells.

The normal of a glass cell is the minor axis of the glass cells within ``fit_radius_m``
(a local line fit), or, where those do not lie along a line (a corner), the mean direction
its echoes came from. A line is extended only where it is a pane's: heard along a metre or
more, and from positions that moved along it with its cells. The arc one place's echo smears
over the cone (in front of a pane, off the foot of the perpendicular) fits a line as well,
along the arc, and its tangents would fan across the room.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sensors.errors import ConfigError

PANE_CELLS = 3  # glass cells a pane needs within the fit's square (a lone cell is noise)
REP_CELLS = 4  # glass cells within a block this many cells wide share one neighbourhood


@dataclass(frozen=True)
class GlassConfig:
    """``evidence_min``: summed occupied evidence (log-odds) of echoes the laser passes that
    makes a cell glass; ``fit_radius_m``: the neighbourhood a pane's line is fitted over;
    ``min_linearity`` (0 to 1): how elongated that neighbourhood must be to trust the fit;
    ``near_m``: the radius round glass in which free evidence must be face-on;
    ``extend_m`` / ``extend_width_m``: how far along its line (and how wide) a pane's unheard
    extension is held; ``face_on_rad``: a ray this near the normal would have echoed;
    ``free_min``: the face-on free evidence (log-odds, summed) that proves a cell free;
    ``occupied_logodds``: a glass cell is held above it now; ``laser_clear_m``: none lies this
    near an obstacle the laser sees; ``extend_min_cells``: the glass cells a pane needs within
    its fit's square for its line to be extended (a pane heard along a metre or more; one
    echo's arc, smeared in front of the pane and fitted along the arc, has fewer);
    ``extend_min_advance``: how far, per metre along the fitted line, the positions its
    cells were heard from must advance with them for the line to be extended (the slope of
    the one on the other in the fit's square; None: not asked). A pane heard face-on is heard
    at the foot of the robot's perpendicular, so where the robot heard it from moves along
    with the cells; the arc of echoes heard from one place does not move, whatever its length
    (one place gives a range, and the arc's tangent is a guess)."""

    evidence_min: float = 0.5
    fit_radius_m: float = 0.6
    min_linearity: float = 0.6
    near_m: float = 1.0
    extend_m: float = 5.0
    extend_width_m: float = 0.05
    face_on_rad: float = math.radians(22.5)
    free_min: float = 0.2
    occupied_logodds: float = 0.5
    laser_clear_m: float = 0.15
    extend_min_cells: int = 50
    extend_min_advance: float | None = 0.05

    def __post_init__(self) -> None:
        if not (self.evidence_min > 0 and self.fit_radius_m > 0 and self.free_min > 0):
            raise ConfigError("glass: evidence_min, fit_radius_m and free_min must be > 0")
        if not (self.near_m >= 0 and self.extend_m >= 0 and self.extend_width_m >= 0):
            raise ConfigError("glass: near_m, extend_m and extend_width_m must be >= 0")
        if not 0 < self.face_on_rad < math.pi / 2:
            raise ConfigError(f"glass: face_on_rad must lie in (0, pi/2), got {self.face_on_rad}")
        if self.extend_min_cells < 0:
            raise ConfigError(f"glass: extend_min_cells must be >= 0, got {self.extend_min_cells}")
        if self.extend_min_advance is not None and not math.isfinite(self.extend_min_advance):
            raise ConfigError(
                f"glass: extend_min_advance must be finite or None, got {self.extend_min_advance}"
            )
        if not 0 <= self.min_linearity <= 1:
            raise ConfigError(f"glass: min_linearity must lie in [0, 1], got {self.min_linearity}")


def glass_cells(
    grid, config: GlassConfig = GlassConfig(), laser_occupied: np.ndarray | None = None
) -> np.ndarray:
    """The cells the sonar heard as a surface the laser passes through (rows, cols bool):
    echoes the laser passes, of at least ``evidence_min``, the cell still held occupied (most of a
    wide arc is cleared again by later cones; the pane is not), and, given the laser's
    obstacles (``laser_occupied``), none within ``laser_clear_m`` of one (a wall the laser
    sees, heard where the laser's points did not explain the echo: obliquely, at a corner)."""
    if grid.glass_memory is None:
        return np.zeros(grid.spec.shape, dtype=bool)
    heard = grid.glass_memory[0].reshape(grid.spec.shape) >= config.evidence_min
    glass = heard & (grid.logodds > config.occupied_logodds)
    if laser_occupied is not None and laser_occupied.any() and glass.any():
        from scipy import ndimage

        n = int(round(config.laser_clear_m / grid.spec.resolution_m))
        # a laser obstacle in the square of half-width n cells round it
        glass &= ~ndimage.maximum_filter(laser_occupied, size=2 * n + 1, mode="nearest")
    if not glass.any():
        return glass
    # A pane is a surface: a lone cell (fewer than PANE_CELLS within fit_radius_m) is not one.
    r, c = np.nonzero(glass)
    h = int(round(config.fit_radius_m / grid.spec.resolution_m))
    lone = _box_sums(glass.astype(float), r, c, h) < PANE_CELLS
    glass[r[lone], c[lone]] = False
    return glass


def _box_sums(v: np.ndarray, r: np.ndarray, c: np.ndarray, h: int) -> np.ndarray:
    """Sum of ``v`` over the square of half-width ``h`` cells round each cell (r, c), by a
    summed-area table."""
    n_rows, n_cols = v.shape
    r0, r1 = np.maximum(r - h, 0), np.minimum(r + h + 1, n_rows)
    c0, c1 = np.maximum(c - h, 0), np.minimum(c + h + 1, n_cols)
    integral = np.zeros((n_rows + 1, n_cols + 1))
    integral[1:, 1:] = v.cumsum(0).cumsum(1)
    return integral[r1, c1] - integral[r0, c1] - integral[r1, c0] + integral[r0, c0]


def pane_normals(
    grid, glass: np.ndarray, config: GlassConfig = GlassConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """``(normal, on_line)``: the unoriented normal (radians in [0, pi)) of the pane at each
    glass cell, NaN elsewhere — the minor axis of the glass cells within ``fit_radius_m``
    where they lie along a line (``on_line``), else the mean direction of its echoes."""
    normal, on_line, _, _ = _pane_fit(grid, glass, config)
    return normal, on_line


def _pane_fit(
    grid, glass: np.ndarray, config: GlassConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`pane_normals`, each glass cell's support (the glass cells within its fit's
    square) and its advance: the least-squares slope, over that square, of where each cell
    was heard from (the mean position of the robot, along the fitted line) on where the cell
    lies along it (0 elsewhere)."""
    h = int(round(config.fit_radius_m / grid.spec.resolution_m))
    n_rows, n_cols = glass.shape
    r, c = np.nonzero(glass)
    rows, cols = np.indices(glass.shape, dtype=float)
    g = glass.astype(float)

    def box_sum(v: np.ndarray) -> np.ndarray:
        return _box_sums(v, r, c, h)

    m0 = box_sum(g)  # >= 1: the cell itself

    def cov(a: np.ndarray, ma: np.ndarray, b: np.ndarray, mb: np.ndarray) -> np.ndarray:
        """The covariance of a and b over each glass cell's square, their means ma, mb."""
        return box_sum(g * a * b) / m0 - ma * mb

    mx, my = box_sum(g * cols) / m0, box_sum(g * rows) / m0
    sxx, syy, sxy = cov(cols, mx, cols, mx), cov(rows, my, rows, my), cov(cols, mx, rows, my)
    linearity = np.hypot(sxx - syy, 2.0 * sxy) / np.maximum(sxx + syy, 1e-12)
    fitted = 0.5 * np.arctan2(2.0 * sxy, sxx - syy) + 0.5 * math.pi  # major axis + 90°
    mem = grid.glass_memory.reshape(-1, n_rows, n_cols)
    echoed = 0.5 * np.arctan2(mem[2, r, c], mem[1, r, c])
    # Where each glass cell was heard from, in cells of the grid.
    res = grid.spec.resolution_m
    heard_c, heard_r = np.zeros(glass.shape), np.zeros(glass.shape)
    heard_c[r, c] = (mem[3, r, c] / mem[0, r, c] - grid.spec.origin_xy[0]) / res - 0.5
    heard_r[r, c] = (mem[4, r, c] / mem[0, r, c] - grid.spec.origin_xy[1]) / res - 0.5
    hc, hr = box_sum(g * heard_c) / m0, box_sum(g * heard_r) / m0
    major = fitted - 0.5 * math.pi
    ac, ar = np.cos(major), np.sin(major)  # along the line, in (cols, rows)
    cov_along = ac * ac * cov(heard_c, hc, cols, mx) + ar * ar * cov(heard_r, hr, rows, my)
    cov_along += ac * ar * (cov(heard_c, hc, rows, my) + cov(heard_r, hr, cols, mx))
    var_along = ac * ac * sxx + ar * ar * syy + 2.0 * ac * ar * sxy
    advance_at = cov_along / np.maximum(var_along, 1e-12)
    line = (linearity >= config.min_linearity) & (m0 >= PANE_CELLS)
    normal = np.full(glass.shape, np.nan)
    normal[r, c] = np.mod(np.where(line, fitted, echoed), math.pi)
    on_line = np.zeros(glass.shape, dtype=bool)
    on_line[r[line], c[line]] = True
    support = np.zeros(glass.shape)
    support[r, c] = m0
    advance = np.zeros(glass.shape)
    advance[r, c] = advance_at
    return normal, on_line, support, advance


def unproven_free(
    grid, config: GlassConfig = GlassConfig(), laser_occupied: np.ndarray | None = None
) -> np.ndarray:
    """The cells near glass whose free evidence came only at grazing incidence to it (rows,
    cols bool; see the module docstring; ``laser_occupied`` as in :func:`glass_cells`). All
    False on a grid without glass memory or without glass."""
    glass = glass_cells(grid, config, laser_occupied)
    out = np.zeros(grid.spec.shape, dtype=bool)
    if not glass.any():
        return out
    normal, on_line, support, advance = _pane_fit(grid, glass, config)
    k = grid.free_by_direction.shape[0]
    width = math.pi / k
    res = grid.spec.resolution_m
    rows, cols = grid.spec.shape
    r, c = np.nonzero(glass)
    theta = normal[r, c]
    b = np.floor(theta / width).astype(np.int64) % k
    # One glass cell per block of REP_CELLS and normal bin stands for its neighbours.
    block = ((r // REP_CELLS) * (cols // REP_CELLS + 1) + c // REP_CELLS) * k + b
    _, first = np.unique(block, return_index=True)
    r, c, theta, b = r[first], c[first], theta[first], b[first]
    # Each one's neighbourhood: the disk of near_m and, where the glass round it lies along a
    # line (not at a corner, whose normal is a guess), that line, extend_m either way.
    n_disk = int(math.floor(config.near_m / res))
    dy, dx = np.mgrid[-n_disk : n_disk + 1, -n_disk : n_disk + 1]
    in_disk = dx * dx + dy * dy <= (config.near_m / res) ** 2
    disk_r, disk_c = dy[in_disk], dx[in_disk]
    t = np.arange(-round(config.extend_m / res), round(config.extend_m / res) + 1)
    w = np.arange(-round(config.extend_width_m / res), round(config.extend_width_m / res) + 1)
    t, w = (a.reshape(-1) for a in np.meshgrid(t, w))
    cos_n, sin_n = np.cos(theta)[:, None], np.sin(theta)[:, None]
    line_r = np.rint(t * cos_n + w * sin_n).astype(np.int64)  # along (-sin, cos), across n
    line_c = np.rint(-t * sin_n + w * cos_n).astype(np.int64)
    rr = np.hstack([np.broadcast_to(disk_r, (r.size, disk_r.size)), line_r]) + r[:, None]
    cc = np.hstack([np.broadcast_to(disk_c, (r.size, disk_c.size)), line_c]) + c[:, None]
    bb = np.broadcast_to(b[:, None], rr.shape)
    inside = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
    extends = on_line[r, c] & (support[r, c] >= config.extend_min_cells)
    if config.extend_min_advance is not None:
        extends &= advance[r, c] >= config.extend_min_advance
    inside[~extends, disk_r.size :] = False
    rr, cc, bb = rr[inside], cc[inside], bb[inside]
    # Free evidence from rays within face_on_rad of each bin's normal.
    span = int(math.ceil(config.face_on_rad / width - 0.5))  # bins either side
    flat = rr * cols + cc
    face_on = sum(grid.free_by_direction[(bb + d) % k, flat] for d in range(-span, span + 1))
    out.reshape(-1)[flat[face_on < config.free_min]] = True
    if grid.driven is not None:
        out &= ~grid.driven
    return out


__all__ = ["GlassConfig", "glass_cells", "pane_normals", "unproven_free"]
