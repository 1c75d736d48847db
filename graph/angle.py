"""An angular-width factor: the unsigned angle at corner b between its walls to a and c.

gtsam has no built-in angle factor between three Point2 (TECH-NOTES), so this one is a
``gtsam.CustomFactor``: Python, called with a copy of the whole Values at each linearisation —
fine for a place of tens of corners, slow for thousands. For large places use the C++ form, a
``RangeFactor2`` between a and c (law of cosines). Every Jacobian asked for is filled (an unset
one crashes the process instead of raising).
"""

from __future__ import annotations

import math
from functools import partial

import gtsam
import numpy as np

from graph.noise import sigma


def _error(measured_rad: float, this: gtsam.CustomFactor, values: gtsam.Values, jacobians):
    ka, kb, kc = this.keys()
    a, b, c = values.atPoint2(ka), values.atPoint2(kb), values.atPoint2(kc)
    u, v = a - b, c - b
    s = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))
    sign = 1.0 if s >= 0 else -1.0
    if jacobians is not None:
        du = np.array([[u[1], -u[0]]]) / float(u @ u)
        dv = np.array([[-v[1], v[0]]]) / float(v @ v)
        jacobians[0] = sign * du
        jacobians[1] = -sign * (du + dv)
        jacobians[2] = sign * dv
    return np.array([abs(s) - measured_rad])


def angle_factor(
    key_a: int, key_b: int, key_c: int, inner_rad: float, var_rad2: float
) -> gtsam.CustomFactor:
    """Factor on the unsigned angle (rad, [0, π]) at ``key_b`` between ``key_a`` and ``key_c``."""
    noise = sigma(math.sqrt(var_rad2), "sigma of an angular width")
    return gtsam.CustomFactor(noise, [key_a, key_b, key_c], partial(_error, float(inner_rad)))
