"""What a range sensor reports of the true range along a beam: the range plus Gaussian noise,
and no return (``inf``) where nothing was hit or the reading falls outside what the sensor can
measure. The laser and the sonar share it."""

from __future__ import annotations

import numpy as np


def measured_ranges(
    true_ranges_m: np.ndarray,
    sigma_m: float,
    min_range_m: float,
    max_range_m: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Noisy readings (metres) of ``true_ranges_m`` (``inf``: nothing hit): one normal draw of
    ``sigma_m`` per beam from ``rng``; a reading beyond ``max_range_m`` or under
    ``min_range_m`` is no return."""
    noisy = true_ranges_m + rng.normal(0.0, sigma_m, true_ranges_m.shape)
    noisy[~np.isfinite(true_ranges_m) | (noisy > max_range_m) | (noisy < min_range_m)] = np.inf
    return noisy
