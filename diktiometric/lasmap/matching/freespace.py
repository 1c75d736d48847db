"""Free-space consistency of a hypothesis (an addition to the paper's verification).

Corners alone cannot see that a hypothesis puts a wall where the other scan looked straight
through: in rectilinear buildings a quarter turn or a shift of a room often lines up enough
corners and edges. Each local view keeps its echo points (``LocalView.points_xy``, in its own
frame, seen from its origin). Predicted into the other view's frame, a point that lies well in
front of that view's first echo along the same bearing is a violation: the other laser saw free
space there. The test is symmetric (view into place and place into view) and only counts
bearings where the looking scan has an echo (no echo may be glass, an absorber or range).
"""

from __future__ import annotations

import numpy as np

from sensors.geometry import inverse, rot2, transform_points

N_BINS = 360  # 1° bearing bins (a real scanner's beam spacing is 0.25–1°)


def first_echo_by_bearing(points_xy: np.ndarray) -> np.ndarray:
    """(N_BINS,) range of the nearest echo in each bearing bin (inf where none), metres."""
    out = np.full(N_BINS, np.inf)
    if points_xy.size == 0:
        return out
    r = np.hypot(points_xy[:, 0], points_xy[:, 1])
    b = _bins(points_xy)
    np.minimum.at(out, b, r)
    return out


def _bins(xy: np.ndarray) -> np.ndarray:
    ang = np.arctan2(xy[:, 1], xy[:, 0])
    return np.minimum(((ang + np.pi) / (2 * np.pi) * N_BINS).astype(int), N_BINS - 1)


def violation_fraction(
    T_a_b: np.ndarray,
    points_b_xy: np.ndarray,
    first_echo_a: np.ndarray,
    margin_m: float,
    normals_b: np.ndarray | None = None,
    min_range_m: float = 0.3,
    max_incidence_rad: float = np.deg2rad(75.0),
) -> tuple[float, int]:
    """Fraction of b's points (moved into a) that lie ``margin_m`` short of a's first echo on
    their bearing, among those a can judge; and how many it could judge.

    With ``normals_b``, points on surfaces that a's beams would graze (incidence over
    ``max_incidence_rad``, e.g. a thin wall seen end-on) are not judged: a's beam can run
    along such a surface without an echo."""
    if points_b_xy.size == 0:
        return 0.0, 0
    pa = transform_points(T_a_b, points_b_xy)
    r = np.hypot(pa[:, 0], pa[:, 1])
    echo = first_echo_by_bearing_lookup(first_echo_a, pa)
    judged = np.isfinite(echo) & (r > min_range_m)
    if normals_b is not None:
        n = normals_b @ rot2(-T_a_b[2])  # rows R(theta) n: R(-theta) is R(theta)^T
        cos_inc = np.abs(np.einsum("ij,ij->i", n, pa)) / np.maximum(r, 1e-9)
        judged &= cos_inc >= np.cos(max_incidence_rad)
    n = int(judged.sum())
    if n == 0:
        return 0.0, 0
    bad = judged & (r < echo - margin_m)
    return float(bad.sum()) / n, n


def first_echo_by_bearing_lookup(first_echo: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """First echo on the bearings of ``xy``: the nearest over the bin and its two neighbours,
    so a point near a bin's edge (or an occluding edge) is judged by the nearer surface."""
    b = _bins(xy)
    return np.minimum(
        np.minimum(first_echo[b], first_echo[(b - 1) % N_BINS]), first_echo[(b + 1) % N_BINS]
    )


def free_space_violation(
    T_place_view: np.ndarray,
    view_points_xy: np.ndarray,
    place_points_xy: np.ndarray,
    view_echo: np.ndarray,
    place_echo: np.ndarray,
    margin_m: float,
    view_normals: np.ndarray | None = None,
    place_normals: np.ndarray | None = None,
) -> float:
    """The larger violation fraction of the two directions (0 when neither can judge)."""
    f1, _ = violation_fraction(T_place_view, view_points_xy, place_echo, margin_m, view_normals)
    f2, _ = violation_fraction(
        inverse(T_place_view), place_points_xy, view_echo, margin_m, place_normals
    )
    return max(f1, f2)
