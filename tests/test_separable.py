"""The separable filters redone on the lines that changed give the whole grid's values."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from diktiometric.sonmap.separable import Separable


def _gaussian(sigma):
    radius = int(4.0 * sigma + 0.5)
    return lambda a, axis: ndimage.gaussian_filter1d(
        a, sigma, axis, mode="constant", cval=0.0, radius=radius
    )


def _maximum(size):
    return lambda a, axis: ndimage.maximum_filter1d(a, size, axis, mode="constant", cval=-np.inf)


def _changed(rng, x):
    """``x`` changed in a patch, at a few scattered cells, down a column or two (at the
    grid's edges too), or not at all."""
    y = x.copy()
    kind = rng.integers(4)
    if kind == 0:
        r, c = rng.integers(0, x.shape[0] - 8), rng.integers(0, x.shape[1] - 8)
        y[r : r + rng.integers(1, 8), c : c + rng.integers(1, 8)] = rng.random()
    elif kind == 1:
        n = rng.integers(1, 6)
        y[rng.integers(0, x.shape[0], n), rng.integers(0, x.shape[1], n)] = rng.random(n)
    elif kind == 2:
        c = rng.choice([0, x.shape[1] - 2, rng.integers(0, x.shape[1] - 1)])
        y[rng.integers(0, x.shape[0] // 2) :, c : c + 2] = rng.random()
    return y


def test_gaussian_redone_on_changed_lines_is_the_whole_grids_bit_for_bit():
    rng = np.random.default_rng(3)
    memo = Separable()
    x = ndimage.gaussian_filter(rng.random((70, 240)), 2.0) * (rng.random((70, 240)) < 0.6)
    for step in range(60):
        sigma = 6.0 if step < 45 else 2.5  # a new key: the whole grid again
        got = memo(x, ("gaussian", sigma), _gaussian(sigma), int(4.0 * sigma + 0.5))
        want = ndimage.gaussian_filter(x, sigma, mode="constant", cval=0.0)
        assert np.array_equal(got, want) and not got.flags.writeable
        x = _changed(rng, x)


def test_maximum_redone_on_changed_lines_is_the_whole_grids():
    rng = np.random.default_rng(4)
    memo = Separable()
    x = np.where(rng.random((50, 70)) < 0.7, rng.random((50, 70)), -np.inf)
    for _ in range(50):
        got = memo(x, ("maximum", 21), _maximum(21), 10)
        want = ndimage.maximum_filter(x, size=21, mode="constant", cval=-np.inf)
        assert np.array_equal(got, want)
        x = _changed(rng, x)
    # Another shape: computed anew.
    y = rng.random((20, 30))
    assert np.array_equal(
        memo(y, ("maximum", 21), _maximum(21), 10),
        ndimage.maximum_filter(y, size=21, mode="constant", cval=-np.inf),
    )
