"""Rigid motions of the plane on numpy arrays.

A pose is ``[x, y, theta]`` (metres, radians) and names the frame it maps from, e.g.
``T_world_robot`` maps robot-frame points into the world frame. This is the numpy side; gtsam's
Pose2 is used only inside ``graph/``.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(theta_rad: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(theta_rad) + np.pi) % (2.0 * np.pi) - np.pi


def rot2(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def compose(T_a_b: np.ndarray, T_b_c: np.ndarray) -> np.ndarray:
    """T_a_c = T_a_b * T_b_c."""
    xa, ya, ta = T_a_b
    xb, yb, tb = T_b_c
    c, s = np.cos(ta), np.sin(ta)
    return np.array([xa + c * xb - s * yb, ya + s * xb + c * yb, float(wrap_angle(ta + tb))])


def inverse(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a."""
    x, y, t = T_a_b
    c, s = np.cos(t), np.sin(t)
    return np.array([-c * x - s * y, s * x - c * y, float(wrap_angle(-t))])


def between(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """T_a_b = T_w_a^-1 * T_w_b."""
    return compose(inverse(T_w_a), T_w_b)


def transform_points(T_a_b: np.ndarray, points_b_xy: np.ndarray) -> np.ndarray:
    """Points (N, 2) from frame b to frame a."""
    points_b_xy = np.asarray(points_b_xy, dtype=float).reshape(-1, 2)
    c, s = np.cos(T_a_b[2]), np.sin(T_a_b[2])
    R = np.array([[c, -s], [s, c]])
    return points_b_xy @ R.T + np.asarray(T_a_b[:2])


def polar_to_xy(ranges_m: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
    """Beam endpoints (N, 2) in the sensor frame."""
    return np.column_stack([ranges_m * np.cos(angles_rad), ranges_m * np.sin(angles_rad)])
