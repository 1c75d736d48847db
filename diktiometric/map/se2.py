"""Covariances of planar rigid motions, to first order.

A covariance here is of the pose's parameters ``[x, y, theta]`` as written (the "additive"
form the matcher, ICP and the odometry model report): for ``T_a_b`` the (x, y) part is in frame
``a``. gtsam's ``Pose2`` takes covariances in its tangent space (perturbation on the right, so
the (x, y) part is in frame ``b``); :func:`to_tangent` and :func:`from_tangent` convert at the
boundary of ``graph/``.
"""

from __future__ import annotations

import numpy as np

from sensors.geometry import compose, inverse


def _R3(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def compose_cov(
    T_a_b: np.ndarray, cov_a_b: np.ndarray, T_b_c: np.ndarray, cov_b_c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``T_a_c = T_a_b T_b_c`` and its covariance (the two inputs independent)."""
    c, s = np.cos(T_a_b[2]), np.sin(T_a_b[2])
    dx, dy = T_b_c[0], T_b_c[1]
    F = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    G = _R3(T_a_b[2])
    return compose(T_a_b, T_b_c), F @ cov_a_b @ F.T + G @ cov_b_c @ G.T


def inverse_cov(T_a_b: np.ndarray, cov_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``T_b_a`` and its covariance."""
    x, y, t = T_a_b
    c, s = np.cos(t), np.sin(t)
    # d(T_b_a)/d(x, y, t) of T_b_a = [-c x - s y, s x - c y, -t]
    J = np.array([[-c, -s, s * x - c * y], [s, -c, c * x + s * y], [0.0, 0.0, -1.0]])
    return inverse(T_a_b), J @ cov_a_b @ J.T


def to_tangent(T_a_b: np.ndarray, cov_a_b: np.ndarray) -> np.ndarray:
    """The additive covariance of ``T_a_b`` in Pose2's tangent space (x, y in frame b)."""
    R = _R3(T_a_b[2])
    return R.T @ cov_a_b @ R


def from_tangent(T_a_b: np.ndarray, cov_tangent: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_tangent`."""
    R = _R3(T_a_b[2])
    return R @ cov_tangent @ R.T


def symmetrise(cov: np.ndarray, floor: np.ndarray | None = None) -> np.ndarray:
    """``(C + Cᵀ) / 2``, plus a diagonal floor of variances if given (keeps it definite)."""
    C = 0.5 * (cov + cov.T)
    return C if floor is None else C + np.diag(floor)
