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

from sensors.geometry import compose, wrap_angle


@dataclass(frozen=True)
class OdometryConfig:
    alpha1: float = 0.02  # rad^2 of rot per rad^2 of rot
    alpha2: float = 0.0005  # rad^2 of rot per m^2 of trans
    alpha3: float = 0.005  # m^2 of trans per m^2 of trans
    alpha4: float = 0.0005  # m^2 of trans per rad^2 of rot
    scale_bias: float = 0.0
    rot_bias: float = 0.0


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
