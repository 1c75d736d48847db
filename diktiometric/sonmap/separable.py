"""A separable whole-grid filter recomputed only on the lines its input changed on.

SONMAP's smoothing (a Gaussian) and its maxima's window (a maximum filter) are separable:
scipy filters the grid along axis 0, then the result along axis 1, each line on its own (a
line's values depend on that line alone, the grid's edges padded as the mode says). Between
two negotiation rounds the sonar changes a few metres of the grid, so most columns of the
input, and most rows of the first pass, are what they were: :class:`Separable` keeps the last
input and both passes, and recomputes the first pass on the columns where the input changed
and the second on the rows where the first pass changed, every line whole — the same values,
bit for bit, as the whole grid's filter.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import numpy as np

LineFilter = Callable[[np.ndarray, int], np.ndarray]  # (array, axis) -> filtered along axis


class Separable:
    """``line(line(x, 0), 1)`` for a filter ``line`` of each line along an axis, remembered
    by content: a call with an input of the last one's shape and ``key`` (the filter and its
    parameters) recomputes only the lines that changed. The result is read-only."""

    def __init__(self) -> None:
        self._last: tuple[np.ndarray, Hashable, np.ndarray, np.ndarray] | None = None

    def __call__(self, x: np.ndarray, key: Hashable, line: LineFilter) -> np.ndarray:
        last = self._last
        if last is None or last[0].shape != x.shape or last[1] != key:
            first = line(x, 0)
            out = line(first, 1)
            out.flags.writeable = False
        else:
            prev, _, first, out = last
            cols = np.flatnonzero((x != prev).any(axis=0))
            if cols.size:
                redone = line(x[:, cols], 0)
                rows = np.flatnonzero((redone != first[:, cols]).any(axis=1))
                first = first.copy()
                first[:, cols] = redone
                if rows.size:
                    out = out.copy()
                    out[rows] = line(first[rows], 1)
                    out.flags.writeable = False
        self._last = (x.copy(), key, first, out)
        return out


__all__ = ["LineFilter", "Separable"]
