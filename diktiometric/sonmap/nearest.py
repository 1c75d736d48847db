"""The distance from a few cells to the nearest cell of a mask, as the whole grid's distance
transform would give it, from the mask round them.

``scipy.ndimage.distance_transform_edt(~mask, sampling=res)`` gives a cell the distance to
the mask cell it picks as nearest: for that cell's offset (dr, dc),
``sqrt((dr res)^2 + (dc res)^2)`` in floats. The squared cell distance n = dr^2 + dc^2 of
the nearest mask cell is found exactly from the mask within ``cap`` cells of the cells asked
for (each cell's square of neighbours, or, for many cells side by side, a feature transform
of the window round them); which offset of that n the whole grid's transform
picks (25 = 5^2 + 0^2 = 3^2 + 4^2) depends on its tie-breaking, and the float values of two
such offsets may differ in the last bit. :func:`distance_bounds` gives the least and the
greatest value the transform can give the cell: a decision monotone in the distance that
comes out the same at both bounds is the decision on the transform's own value.
"""

from __future__ import annotations

import functools
import math

import numpy as np


def distance_bounds(
    mask: np.ndarray, rows: np.ndarray, cols: np.ndarray, cap: int, resolution_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lo, hi), metres, on ``distance_transform_edt(~mask, sampling=resolution_m)``
    at cells (``rows``, ``cols``; ``mask`` must hold a cell: the transform of a grid without
    one is no distance). A nearest mask cell more than ``cap`` cells away in a row or column
    is beyond what is searched: lo is then ``cap + 1`` cells (less a rounding margin), hi
    infinite."""
    from scipy import ndimage

    h, w = mask.shape
    beyond = (cap + 1) ** 2  # no cell farther in a row or column is nearer
    r0, c0 = max(int(rows.min()) - cap, 0), max(int(cols.min()) - cap, 0)
    r1, c1 = min(int(rows.max()) + cap + 1, h), min(int(cols.max()) + cap + 1, w)
    side = 2 * cap + 1
    window = mask[r0:r1, c0:c1]
    if rows.size == 1:  # one cell: its nearest directly
        wr, wc = np.nonzero(window)
        n = np.array(
            [((wr + r0 - rows[0]) ** 2 + (wc + c0 - cols[0]) ** 2).min(initial=beyond + 1)]
        )
    elif rows.size * side * side <= 8 * window.size:
        # Few cells, or far apart: each one's square of neighbours.
        d = np.arange(-cap, cap + 1)
        rr = rows[:, None, None] + d[None, :, None]
        cc = cols[:, None, None] + d[None, None, :]
        hit = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
        hit &= mask[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)]
        n = np.where(hit, d[:, None] ** 2 + d[None, :] ** 2, beyond + 1).min(axis=(1, 2))
    elif not window.any():
        n = np.full(rows.shape, beyond + 1, dtype=np.int64)
    else:  # many cells side by side: the feature transform of the window round them
        fr, fc = ndimage.distance_transform_edt(
            ~window, return_distances=False, return_indices=True
        )
        dr = (fr[rows - r0, cols - c0] + r0 - rows).astype(np.int64)
        dc = (fc[rows - r0, cols - c0] + c0 - cols).astype(np.int64)
        n = dr * dr + dc * dc
    low, high = edt_values(resolution_m, beyond)
    inside = n <= beyond
    at = np.minimum(n, beyond)
    # The transform's value is within a few ulps of sqrt(n) res: far above this bound.
    lo = np.where(inside, low[at], (cap + 1) * resolution_m * (1 - 1e-9))
    hi = np.where(inside, high[at], np.inf)
    return lo, hi


@functools.lru_cache(maxsize=8)
def edt_values(resolution_m: float, n_max: int) -> tuple[np.ndarray, np.ndarray]:
    """The least and the greatest value ``distance_transform_edt(..., sampling=resolution_m)``
    gives a cell whose nearest zero is n squared cells away, index n up to ``n_max``, over
    every split of n into two squares (its steps: each offset times the resolution, squared,
    summed, the square root; 0 where n is no sum of two squares: never asked)."""
    k = math.isqrt(n_max)
    a, b = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = a * a + b * b <= n_max
    a, b = a[keep], b[keep]
    dt = np.stack([a, b]).astype(np.float64)
    dt *= resolution_m
    np.multiply(dt, dt, dt)
    value = np.sqrt(np.add.reduce(dt, axis=0))
    n = a * a + b * b
    low = np.full(n_max + 1, np.inf)
    high = np.zeros(n_max + 1)
    np.minimum.at(low, n, value)
    np.maximum.at(high, n, value)
    low[np.isinf(low)] = 0.0
    for values in (low, high):
        values.flags.writeable = False
    return low, high


__all__ = ["distance_bounds", "edt_values"]
