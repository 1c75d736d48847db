"""Synthetic local views for the matcher's unit tests: corners of known polygons seen from a
known pose, with seeded noise (no occlusion model: a vertex is seen if within range)."""

from __future__ import annotations

import numpy as np

from diktiometric.views import Chain, Corner, CornerKind, EndingReason, LocalView
from sensors.geometry import inverse, transform_points


def polygon_corners(poly_xy: np.ndarray) -> tuple[list[CornerKind], np.ndarray]:
    """Kinds and free-space widths of a room polygon's vertices seen from inside (CCW)."""
    n = len(poly_xy)
    kinds, widths = [], []
    for k in range(n):
        a, b, c = poly_xy[k - 1], poly_xy[k], poly_xy[(k + 1) % n]
        u, v = a - b, c - b
        ang = float(np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v)) % (2 * np.pi)
        # interior angle of the free space at b, CCW from (c - b) to (a - b)
        free = (2 * np.pi - ang) % (2 * np.pi)
        widths.append(free)
        kinds.append(CornerKind.CONCAVE if free < np.pi else CornerKind.CONVEX)
    return kinds, np.array(widths)


def make_view(
    polys_world: list[np.ndarray],
    T_world_view: np.ndarray,
    rng: np.random.Generator,
    sigma_m: float = 0.01,
    max_range_m: float = 8.0,
    index: int = 0,
) -> LocalView:
    """The corners of closed polygons within ``max_range_m`` of the view, in the view frame.

    A run of visible vertices is a chain; where the next vertex is out of range the chain ends
    in an ending corner on that edge, where the edge leaves the range circle.
    """
    T_view_world = inverse(np.asarray(T_world_view, float))
    centre = np.asarray(T_world_view[:2], float)
    corners: list[Corner] = []
    chains: list[Chain] = []
    cov = sigma_m**2 * np.eye(2)
    next_id = 0

    def add(xy_world, kind, width=float("nan"), reason=None):
        nonlocal next_id
        xy = transform_points(T_view_world, xy_world)[0] + rng.normal(0, sigma_m, 2)
        corners.append(
            Corner(
                next_id,
                xy,
                cov.copy(),
                kind,
                width + (0 if np.isnan(width) else rng.normal(0, 0.01)),
                0.01**2 if not np.isnan(width) else float("nan"),
                reason,
            )
        )
        next_id += 1
        return next_id - 1

    def cut(a, b):
        """Point where segment a→b (a inside) leaves the range circle."""
        d = b - a
        f = a - centre
        A, B, Cc = d @ d, 2 * f @ d, f @ f - max_range_m**2
        t = (-B + np.sqrt(max(B * B - 4 * A * Cc, 0))) / (2 * A)
        return a + min(max(t, 0.0), 1.0) * d * 0.98

    for poly in polys_world:
        poly = np.asarray(poly, float)
        kinds, widths = polygon_corners(poly)
        n = len(poly)
        seen = np.hypot(*(poly - centre).T) <= max_range_m
        if seen.all():
            ids = [add(poly[k], kinds[k], widths[k]) for k in range(n)]
            chains.append(Chain(tuple(ids), closed=True))
            continue
        if not seen.any():
            continue
        start = int(np.flatnonzero(~seen)[0])
        order = [(start + k) % n for k in range(n)]
        run: list[int] = []
        for k in order + [order[0]]:
            if seen[k]:
                run.append(k)
            elif run:
                first, last = run[0], run[-1]
                ids = [
                    add(
                        cut(poly[first], poly[first - 1]),
                        CornerKind.ENDING,
                        reason=EndingReason.NO_ECHO,
                    )
                ]
                ids += [add(poly[j], kinds[j], widths[j]) for j in run]
                ids.append(
                    add(
                        cut(poly[last], poly[(last + 1) % n]),
                        CornerKind.ENDING,
                        reason=EndingReason.NO_ECHO,
                    )
                )
                chains.append(Chain(tuple(ids)))
                run = []
    return LocalView(tuple(corners), tuple(chains), index=index)
