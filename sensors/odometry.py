"""Wheel odometry: the four-parameter motion model plus an optional systematic bias.

A motion is decomposed into ``rot1`` (turn towards the new position), ``trans`` and ``rot2``
(the remaining turn). Odometry reports each with zero-mean Gaussian noise of variance

    var(rot1)  = a1 rot1^2 + a2 trans^2
    var(trans) = a3 trans^2 + a4 (rot1^2 + rot2^2)
    var(rot2)  = a1 rot2^2 + a2 trans^2

(Thrun, Burgard and Fox, Probabilistic Robotics, 5.4), after a systematic bias: translations
scaled by ``1 + scale_bias`` and every turn by ``1 + rot_bias`` (e.g. a wrong wheel diameter or
wheel base).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sensors.geometry import between, compose, rot2, wrap_angle


@dataclass(frozen=True)
class OdometryConfig:
    alpha1: float = 0.02  # rad^2 of rot per rad^2 of rot
    alpha2: float = 0.0005  # rad^2 of rot per m^2 of trans
    alpha3: float = 0.005  # m^2 of trans per m^2 of trans
    alpha4: float = 0.0005  # m^2 of trans per rad^2 of rot
    scale_bias: float = 0.0
    rot_bias: float = 0.0


# The model assumed for a real robot's raw odometry (measured on the Intel log: about 0.3 m and
# 7° of error between reference scans 2.4 s apart): far noisier than the simulator's.
REAL_ODOMETRY = OdometryConfig(alpha1=0.05, alpha2=0.02, alpha3=0.05, alpha4=0.02)


def decompose(delta_robot: np.ndarray) -> tuple[float, float, float]:
    """(rot1, trans, rot2) of a relative motion T_prev_next."""
    dx, dy, dth = delta_robot
    trans = float(np.hypot(dx, dy))
    rot1 = float(np.arctan2(dy, dx)) if trans > 1e-9 else 0.0
    rot2 = float(wrap_angle(dth - rot1))
    return rot1, trans, rot2


def recompose(rot1: float, trans: float, rot2: float) -> np.ndarray:
    return np.array([trans * np.cos(rot1), trans * np.sin(rot1), float(wrap_angle(rot1 + rot2))])


def motion_sigmas(
    config: OdometryConfig, rot1: float, trans: float, rot2: float
) -> tuple[float, float, float]:
    c = config
    return (
        float(np.sqrt(c.alpha1 * rot1**2 + c.alpha2 * trans**2)),
        float(np.sqrt(c.alpha3 * trans**2 + c.alpha4 * (rot1**2 + rot2**2))),
        float(np.sqrt(c.alpha1 * rot2**2 + c.alpha2 * trans**2)),
    )


class Odometry:
    """Integrates noisy, biased measurements of the true relative motions."""

    def __init__(
        self, config: OdometryConfig = OdometryConfig(), start_pose: np.ndarray | None = None
    ) -> None:
        self.config = config
        self.pose = np.zeros(3) if start_pose is None else np.asarray(start_pose, float).copy()

    def measure(self, delta_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The odometric estimate of one true relative motion T_prev_next."""
        rot1, trans, rot2 = decompose(delta_true)
        s1, st, s2 = motion_sigmas(self.config, rot1, trans, rot2)
        n1, nt, n2 = rng.normal(0.0, 1.0, 3)
        k_rot = 1.0 + self.config.rot_bias
        return recompose(
            k_rot * rot1 + s1 * n1,
            (1.0 + self.config.scale_bias) * trans + st * nt,
            k_rot * rot2 + s2 * n2,
        )

    def update(self, delta_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Advance the odometric pose by one measured motion; returns the new T_odom_robot."""
        self.pose = compose(self.pose, self.measure(delta_true, rng))
        return self.pose


# ---------------------------------------------------------------------------------------------
# The covariance of odometric motion under this model (what a matcher's prior, a factor
# graph's odometry factor and an arc between places need)

# Under this translation a motion is a turn on the spot: a few mm of noise give no rot1.
PURE_ROTATION_M = 0.02
# Added to every single-motion covariance so that a zero motion stays invertible.
COVARIANCE_FLOOR = 1e-6


def motion_jacobian(rot1: float, trans: float) -> np.ndarray:
    """d(x, y, theta)/d(rot1, trans, rot2) of ``recompose`` (frame of the robot before it)."""
    return np.array(
        [
            [-trans * np.sin(rot1), np.cos(rot1), 0.0],
            [trans * np.cos(rot1), np.sin(rot1), 0.0],
            [1.0, 0.0, 1.0],
        ]
    )


def _to_tangent(delta: np.ndarray, cov_before: np.ndarray) -> np.ndarray:
    """A covariance in the frame before a motion, moved to gtsam's Pose2 tangent frame at the
    motion (translation in the frame after it), plus the floor."""
    A = np.eye(3)
    A[:2, :2] = rot2(delta[2]).T
    return A @ cov_before @ A.T + np.eye(3) * COVARIANCE_FLOOR


def motion_covariance(delta: np.ndarray, config: OdometryConfig = OdometryConfig()) -> np.ndarray:
    """First-order covariance of one odometric relative motion ``delta`` = T_prev_next.

    From the rot1-trans-rot2 sigmas of the model, in gtsam's Pose2 tangent frame at the motion
    (translation in the frame of the robot after the motion), with ``COVARIANCE_FLOOR`` on the
    diagonal so a zero motion stays invertible."""
    r1, t, r2 = decompose(delta)
    if t < PURE_ROTATION_M:
        r1, r2 = 0.0, float(delta[2])  # a turn on the spot: the heading is no rot1
    s1, st, s2 = motion_sigmas(config, r1, t, r2)
    J = motion_jacobian(r1, t)
    return _to_tangent(delta, J @ np.diag([s1**2, st**2, s2**2]) @ J.T)


def motion_covariance_mc(
    delta: np.ndarray,
    rng: np.random.Generator,
    config: OdometryConfig = OdometryConfig(),
    samples: int = 500,
) -> np.ndarray:
    """The covariance of ``motion_covariance`` (same frame and floor) by Monte Carlo over the
    four-parameter model.

    Why: first order is optimistic after big turns — over the four routes, the odometry between
    consecutive views has mean NEES 12.1 (3 DOF) on turns over 1 rad with it, 3.3 with this
    (3.5 against 2.9 over all steps). A turn on the spot keeps the first order, which is exact
    for it (the heading is linear in the noise)."""
    if decompose(delta)[1] < PURE_ROTATION_M:
        return motion_covariance(delta, config)
    _, cov = path_covariance_mc(np.array([np.zeros(3), delta]), config, rng, samples)
    return _to_tangent(delta, cov)


def path_covariance(
    odom_poses: np.ndarray, config: OdometryConfig = OdometryConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """T_first_last and its 3×3 covariance (frame of the first pose) from a run of odometric
    poses (K, 3).

    Each step's measured motion is decomposed into (rot1, trans, rot2) with the model's
    variances and propagated to first order: P <- F P F^T + G Q G^T.
    """
    poses = np.asarray(odom_poses, float).reshape(-1, 3)
    T = np.zeros(3)
    P = np.zeros((3, 3))
    for k in range(len(poses) - 1):
        delta = between(poses[k], poses[k + 1])
        r1, tr, r2 = decompose(delta)
        s1, st, s2 = motion_sigmas(config, r1, tr, r2)
        J = motion_jacobian(r1, tr)
        Q = J @ np.diag([s1**2, st**2, s2**2]) @ J.T
        c, s = np.cos(T[2]), np.sin(T[2])
        F = np.array(
            [[1, 0, -s * delta[0] - c * delta[1]], [0, 1, c * delta[0] - s * delta[1]], [0, 0, 1]]
        )
        G = np.eye(3)
        G[:2, :2] = rot2(T[2])
        P = F @ P @ F.T + G @ Q @ G.T
        T = compose(T, delta)
    return T, P


def path_covariance_mc(
    odom_poses: np.ndarray,
    config: OdometryConfig,
    rng: np.random.Generator,
    samples: int = 300,
) -> tuple[np.ndarray, np.ndarray]:
    """T_first_last and its covariance (frame of the first pose) by Monte Carlo over the model.

    After a U-turn the model's rotation noise reaches ~0.4 rad (alpha1 · pi^2), where the
    first-order propagation is badly optimistic (a correct match then looks implausible);
    sampling every step's (rot1, trans, rot2) noise keeps the banana-shaped spread honest.
    """
    poses = np.asarray(odom_poses, float).reshape(-1, 3)
    x = np.zeros((samples, 3))
    for k in range(len(poses) - 1):
        r1, tr, r2 = decompose(between(poses[k], poses[k + 1]))
        s1, st, s2 = motion_sigmas(config, r1, tr, r2)
        n = rng.normal(size=(samples, 3))
        a1, t, a2 = r1 + s1 * n[:, 0], tr + st * n[:, 1], r2 + s2 * n[:, 2]
        c, s = np.cos(x[:, 2] + a1), np.sin(x[:, 2] + a1)
        x = np.column_stack([x[:, 0] + t * c, x[:, 1] + t * s, x[:, 2] + a1 + a2])
    T = between(poses[0], poses[-1])
    d = x - T
    d[:, 2] = wrap_angle(d[:, 2])
    return T, d.T @ d / samples
