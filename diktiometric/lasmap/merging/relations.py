"""Internal relations of a local view as distance measurements between corners of the new view.

The paper (section 2.2.B) lists distances between corners and angular widths between edges, and
notes that "the distance between not consecutive corners provide constraints on angular width".
That is how a width enters every estimator here: the width ``w`` of corner ``b`` between its chain
neighbours ``a`` and ``c`` becomes, by the law of cosines, the distance

    d_ac = sqrt(d_ab² + d_bc² − 2 d_ab d_bc cos w)

with its variance propagated from ``var(w)`` and the variances of ``d_ab`` and ``d_bc``. So the
paper's WLS and the factor graph receive exactly the same relations, and the factor graph keeps
them in C++ (``RangeFactor2``).

Correlation (documented choice): a relation is treated as independent of the corner
measurements of its view and of the other relations. For the synthetic views of the comparison
that is true by construction (the simulated sensor measures widths and distances on their own);
for views extracted from one scan it is not (the same points give both). The comparison measures
what this costs with NEES rather than hiding it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diktiometric.lasmap.views import LocalView


@dataclass(frozen=True)
class DistanceMeasurement:
    """A measured distance (m, variance m²) between two corners of the new extended view."""

    a: int
    b: int
    distance_m: float
    var_m2: float
    source: str  # "distance" or "width" (law of cosines)


def _corner_distance(view: LocalView, a: int, b: int) -> tuple[float, float]:
    """Distance between two corners of a view and its variance from their position covariances."""
    ca, cb = view.corner(a), view.corner(b)
    d = cb.xy - ca.xy
    r = float(np.linalg.norm(d))
    u = d / r if r > 0 else np.zeros(2)
    return r, float(u @ (ca.cov + cb.cov) @ u)


def view_distances(
    view: LocalView, view_to_new: dict[int, int], *, widths: bool = True
) -> list[DistanceMeasurement]:
    """The view's internal relations as distances between new-view corner ids.

    Relations whose corners are not (both) in the new view, or that collapse onto one corner,
    are left out. A width needs both chain neighbours of its corner.
    """
    measured: dict[tuple[int, int], tuple[float, float]] = {}
    for rel in view.relations:
        if rel.kind == "distance" and len(rel.ids) == 2:
            a, b = rel.ids
            measured[(a, b)] = measured[(b, a)] = (float(rel.value), float(rel.var))
    out: list[DistanceMeasurement] = []

    def emit(a: int, b: int, d: float, var: float, source: str) -> None:
        na, nb = view_to_new.get(a), view_to_new.get(b)
        if na is None or nb is None or na == nb or not (var > 0) or not (d > 0):
            return
        out.append(DistanceMeasurement(na, nb, d, var, source))

    for rel in view.relations:
        if rel.kind == "distance" and len(rel.ids) == 2:
            emit(rel.ids[0], rel.ids[1], float(rel.value), float(rel.var), "distance")
        elif rel.kind == "width" and widths and len(rel.ids) >= 1:
            b = rel.ids[0]
            a, c = view.neighbours(b)
            if a is None or c is None or a == c:
                continue
            d_ab, v_ab = measured.get((a, b)) or _corner_distance(view, a, b)
            d_bc, v_bc = measured.get((b, c)) or _corner_distance(view, b, c)
            # the interior angle at b: cos is the same for the free-space width and its
            # complement to 2π; the derivative uses the angle in [0, π]
            w = float(rel.value) % (2 * math.pi)
            w = min(w, 2 * math.pi - w)
            d_ac2 = d_ab**2 + d_bc**2 - 2 * d_ab * d_bc * math.cos(w)
            if d_ac2 <= 0:
                continue
            d_ac = math.sqrt(d_ac2)
            g_w = d_ab * d_bc * math.sin(w) / d_ac
            g_ab = (d_ab - d_bc * math.cos(w)) / d_ac
            g_bc = (d_bc - d_ab * math.cos(w)) / d_ac
            var = g_w**2 * float(rel.var) + g_ab**2 * v_ab + g_bc**2 * v_bc
            emit(a, c, d_ac, var, "width")
    return out


@dataclass(frozen=True)
class WidthMeasurement:
    """A measured angle at corner ``b`` between its walls to ``a`` and ``c`` (new-view ids).

    ``inner_rad`` is the unsigned angle in [0, π] (the free-space width or its complement to
    2π, whichever is smaller: corners' frames and chain orientations then do not matter).
    """

    a: int
    b: int
    c: int
    inner_rad: float
    var_rad2: float


# An angle this close to 0 or π has an ill-defined unsigned gradient: such widths are left out.
_MIN_ANGLE_FROM_FLAT = math.radians(2.0)


def view_widths(view: LocalView, view_to_new: dict[int, int]) -> list[WidthMeasurement]:
    """The view's width relations as angle measurements between new-view corner ids."""
    out = []
    for rel in view.relations:
        if rel.kind != "width" or len(rel.ids) < 1:
            continue
        b = rel.ids[0]
        a, c = view.neighbours(b)
        if a is None or c is None or a == c:
            continue
        na, nb, nc = view_to_new.get(a), view_to_new.get(b), view_to_new.get(c)
        if na is None or nb is None or nc is None or len({na, nb, nc}) < 3:
            continue
        w = float(rel.value) % (2 * math.pi)
        w = min(w, 2 * math.pi - w)
        if not (_MIN_ANGLE_FROM_FLAT < w < math.pi - _MIN_ANGLE_FROM_FLAT) or not (rel.var > 0):
            continue
        out.append(WidthMeasurement(na, nb, nc, w, float(rel.var)))
    return out


def inner_angle_and_gradient(
    a_xy: np.ndarray, b_xy: np.ndarray, c_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unsigned angle at b between b→a and b→c (rad, arrays of shape (n,)) and its gradients
    (n, 2) with respect to a, b and c."""
    u = np.atleast_2d(a_xy) - np.atleast_2d(b_xy)
    v = np.atleast_2d(c_xy) - np.atleast_2d(b_xy)
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    dot = np.sum(u * v, axis=1)
    s = np.arctan2(cross, dot)  # signed angle from u to v
    sign = np.where(s >= 0, 1.0, -1.0)[:, None]
    du = np.column_stack([u[:, 1], -u[:, 0]]) / np.sum(u * u, axis=1)[:, None]  # ∂s/∂a
    dv = np.column_stack([-v[:, 1], v[:, 0]]) / np.sum(v * v, axis=1)[:, None]  # ∂s/∂c
    return np.abs(s), sign * du, -sign * (du + dv), sign * dv
