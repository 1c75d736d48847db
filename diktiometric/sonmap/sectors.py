"""Row strips of circular sectors on the grid: the cells a sonar beam's cone or arc covers,
found row by row without a test per cell."""

from __future__ import annotations

import math

import numpy as np

from diktiometric.sonmap.gridspec import GridSpec


def sector_strips(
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
