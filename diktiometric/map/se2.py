"""Covariances of planar rigid motions, to first order.

A covariance here is of the pose's parameters ``[x, y, theta]`` as written (the "additive"
form the matcher, ICP and the odometry model report): for ``T_a_b`` the (x, y) part is in frame
``a``. gtsam's ``Pose2`` takes covariances in its tangent space (perturbation on the right, so
the (x, y) part is in frame ``b``); :func:`to_tangent` and :func:`from_tangent` convert at the
boundary of ``graph/``.
"""

from __future__ import annotations

import numpy as np

from sensors.geometry import compose, inverse, wrap_angle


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


def inverse_cov_many(T_a_b: np.ndarray, cov_a_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`inverse_cov` of N motions at once: ``T_a_b`` (N, 3), ``cov_a_b`` (N, 3, 3)."""
    x, y, t = np.asarray(T_a_b, float).reshape(-1, 3).T
    c, s = np.cos(t), np.sin(t)
    T_b_a = np.stack([-c * x - s * y, s * x - c * y, -t], axis=1)
    J = np.zeros((len(t), 3, 3))
    J[:, 0] = np.stack([-c, -s, s * x - c * y], axis=1)
    J[:, 1] = np.stack([s, -c, c * x + s * y], axis=1)
    J[:, 2, 2] = -1.0
    return T_b_a, J @ cov_a_b @ J.transpose(0, 2, 1)


def compose_cov_many(
    T_a_b: np.ndarray, cov_a_b: np.ndarray, T_b_c: np.ndarray, cov_b_c: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`compose_cov` of N motions ``T_a_b`` (N, 3), ``cov_a_b`` (N, 3, 3) each followed
    by the one ``T_b_c`` (3,), ``cov_b_c`` (3, 3)."""
    T_a_b = np.asarray(T_a_b, float).reshape(-1, 3)
    c, s = np.cos(T_a_b[:, 2]), np.sin(T_a_b[:, 2])
    dx, dy, dt = (float(v) for v in T_b_c)
    T_a_c = np.stack(
        [T_a_b[:, 0] + c * dx - s * dy, T_a_b[:, 1] + s * dx + c * dy, T_a_b[:, 2] + dt], axis=1
    )
    T_a_c[:, 2] = wrap_angle(T_a_c[:, 2])
    F = np.zeros((len(c), 3, 3))
    F[:, 0, 0] = F[:, 1, 1] = F[:, 2, 2] = 1.0
    F[:, 0, 2] = -s * dx - c * dy
    F[:, 1, 2] = c * dx - s * dy
    G = np.zeros((len(c), 3, 3))
    G[:, 0, 0] = G[:, 1, 1] = c
    G[:, 0, 1], G[:, 1, 0] = -s, s
    G[:, 2, 2] = 1.0
    return T_a_c, F @ cov_a_b @ F.transpose(0, 2, 1) + G @ cov_b_c @ G.transpose(0, 2, 1)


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
