"""A separable whole-grid filter recomputed only on the lines its input changed on.

SONMAP's smoothing (a Gaussian) and its maxima's window (a maximum filter) are separable:
scipy filters the grid along axis 0, then the result along axis 1, each line on its own (a
line's values depend on that line alone, the grid's edges padded as the mode says). Late in
a run, between two negotiation rounds, the sonar changes a few metres of the grid (early on,
most columns change, and the whole grid is filtered): :class:`Separable` keeps the last
input and both passes, and recomputes the first pass on the columns where the input changed
(each whole) and the second on the rows where the first pass changed, over the stretch of
columns within the filter's reach of those — the same values, bit for bit, as the whole
grid's filter (a value depends on its line's cells within reach alone, computed in the same
order wherever the line starts).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import numpy as np

LineFilter = Callable[[np.ndarray, int], np.ndarray]  # (array, axis) -> filtered along axis


class Separable:
    """``line(line(x, 0), 1)`` for a filter ``line`` of each line along an axis whose value
    at a cell depends on the ``reach`` cells either side of it, remembered by content: a call
    with an input of the last one's shape and ``key`` (the filter and its parameters)
    recomputes only what changed. The result is read-only."""

    def __init__(self) -> None:
        self._last: tuple[np.ndarray, Hashable, np.ndarray, np.ndarray] | None = None

    def __call__(self, x: np.ndarray, key: Hashable, line: LineFilter, reach: int) -> np.ndarray:
        last = self._last
        cols = None
        if last is not None and last[0].shape == x.shape and last[1] == key:
            cols = np.flatnonzero((x != last[0]).any(axis=0))
        if cols is None or 2 * cols.size > x.shape[1]:  # new, or most of it changed
            first = line(x, 0)
            out = line(first, 1)
            out.flags.writeable = False
        else:
            _, _, first, out = last
            if cols.size:
                redone = line(x[:, cols], 0)  # the changed columns, whole
                rows = np.flatnonzero((redone != first[:, cols]).any(axis=1))
                first = first.copy()
                first[:, cols] = redone
                if rows.size:
                    # The second pass changes within reach of the changed columns: it is redone
                    # on a stretch of those rows that holds every cell within reach of them
                    # (its ends padded as the mode says only matter within reach of its ends,
                    # or are the grid's own ends).
                    width = x.shape[1]
                    lo, hi = max(cols[0] - reach, 0), min(cols[-1] + reach + 1, width)
                    a, b = max(lo - reach, 0), min(hi + reach, width)
                    out = out.copy()
                    out[rows, lo:hi] = line(first[rows, a:b], 1)[:, lo - a : hi - a]
                    out.flags.writeable = False
        self._last = (x.copy(), key, first, out)
        return out


__all__ = ["LineFilter", "Separable"]
