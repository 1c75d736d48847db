"""Noise models built from the sensor model's covariances (never identity information)."""

from __future__ import annotations

import gtsam
import numpy as np

from sensors.errors import ConfigError


def gaussian(cov: np.ndarray, what: str = "covariance") -> gtsam.noiseModel.Base:
    """A Gaussian noise model of a full covariance (square, symmetric, positive definite)."""
    C = np.atleast_2d(np.asarray(cov, dtype=float))
    if C.shape[0] != C.shape[1] or not np.all(np.isfinite(C)):
        raise ConfigError(f"{what} must be a finite square matrix, got shape {C.shape}")
    C = 0.5 * (C + C.T)
    if np.min(np.linalg.eigvalsh(C)) <= 0:
        raise ConfigError(
            f"{what} must be positive definite, got eigenvalues {np.linalg.eigvalsh(C)}"
        )
    return gtsam.noiseModel.Gaussian.Covariance(C)


def sigma(std: float, what: str = "sigma") -> gtsam.noiseModel.Base:
    """A 1-D noise model of standard deviation ``std``."""
    if not (std > 0 and np.isfinite(std)):
        raise ConfigError(f"{what} must be a positive finite number, got {std}")
    return gtsam.noiseModel.Isotropic.Sigma(1, float(std))


def robust_huber(base: gtsam.noiseModel.Base, k: float = 1.345) -> gtsam.noiseModel.Base:
    """Huber-robust version of a noise model (k in sigmas)."""
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base)


# Robust kernels for loop-closure arcs, by name (thresholds in σ of the whitened error).
# ``dcs`` is Dynamic Covariance Scaling, the closed form of switchable constraints
# (Agarwal et al., ICRA 2013): the switch variable is eliminated analytically.
ROBUST_KERNELS = ("huber", "cauchy", "dcs", "geman_mcclure")


def robust(base: gtsam.noiseModel.Base, kernel: str, k: float) -> gtsam.noiseModel.Base:
    """``base`` under the robust kernel ``kernel`` (one of ``ROBUST_KERNELS``) of parameter k."""
    est = gtsam.noiseModel.mEstimator
    makers = {
        "huber": est.Huber.Create,
        "cauchy": est.Cauchy.Create,
        "dcs": est.DCS.Create,
        "geman_mcclure": est.GemanMcClure.Create,
    }
    if kernel not in makers:
        raise ConfigError(f"robust kernel must be one of {ROBUST_KERNELS}, got {kernel!r}")
    if not (k > 0 and np.isfinite(k)):
        raise ConfigError(f"robust kernel parameter must be positive, got {k}")
    return gtsam.noiseModel.Robust.Create(makers[kernel](float(k)), base)
