"""What the views draw, as plain numpy (no rerun, no matplotlib): shared by the rerun sink and
the static figures so that both show the same thing."""

from __future__ import annotations

import numpy as np

from diktiometric.lasmap.views import CornerKind, EndingReason, LocalView

CORNER_CLASS_IDS = {CornerKind.CONVEX: 1, CornerKind.CONCAVE: 2, CornerKind.ENDING: 3}
# ending corners carry their reason as a class: its annotation label is the text shown, so no
# string is sent per point (strings cost ~1 us each to send)
ENDING_CLASS_IDS = {reason: 10 + k for k, reason in enumerate(EndingReason)}
UNKNOWN_ENDING_CLASS_ID = 19
ELLIPSE_POINTS = 17


def covariance_ellipses(
    centres_xy: np.ndarray, covs: np.ndarray, n_sigma: float = 2.0, n_points: int = ELLIPSE_POINTS
) -> np.ndarray:
    """(N, n_points, 2) closed n-sigma ellipses of 2x2 covariances (static figures ask for
    more points than the live views' ELLIPSE_POINTS, which are sent every cycle).

    Closed form for symmetric 2x2 matrices [[a, b], [b, c]] (``np.linalg.eigh`` costs ~10 us a
    matrix here): eigenvalues (a + c) / 2 +- sqrt(((a - c) / 2)^2 + b^2), major axis at
    atan2(2b, a - c) / 2.
    """
    centres_xy = np.asarray(centres_xy, dtype=float).reshape(-1, 2)
    covs = np.asarray(covs, dtype=float).reshape(-1, 2, 2)
    a, c = covs[:, 0, 0], covs[:, 1, 1]
    b = 0.5 * (covs[:, 0, 1] + covs[:, 1, 0])
    mid, half = 0.5 * (a + c), np.hypot(0.5 * (a - c), b)
    major = n_sigma * np.sqrt(np.clip(mid + half, 0.0, None))
    minor = n_sigma * np.sqrt(np.clip(mid - half, 0.0, None))
    phi = 0.5 * np.arctan2(2.0 * b, a - c)
    t = np.linspace(0.0, 2.0 * np.pi, n_points)
    u = major[:, None] * np.cos(t)[None, :]
    v = minor[:, None] * np.sin(t)[None, :]
    cp, sp = np.cos(phi)[:, None], np.sin(phi)[:, None]
    x = centres_xy[:, 0, None] + cp * u - sp * v
    y = centres_xy[:, 1, None] + sp * u + cp * v
    return np.stack([x, y], axis=-1)


def local_view_arrays(view: LocalView) -> dict[str, np.ndarray | list]:
    """The drawable parts of a local view (view frame): corner xy, covariances and class ids,
    chain polylines, ending corners with their reasons."""
    corners = view.corners
    n = len(corners)
    if n:
        xy = np.array([c.xy for c in corners], dtype=float).reshape(n, 2)
        covs = np.array([c.cov for c in corners], dtype=float).reshape(n, 2, 2)
    else:
        xy, covs = np.zeros((0, 2)), np.zeros((0, 2, 2))
    kinds = np.fromiter((CORNER_CLASS_IDS[c.kind] for c in corners), dtype=np.uint16, count=n)
    row = {c.id: k for k, c in enumerate(corners)}
    edges = []
    for chain in view.chains:
        rows = [row[i] for i in chain.corner_ids if i in row]
        if len(rows) < 2:
            continue
        if chain.closed:
            rows.append(rows[0])
        edges.append(xy[rows])
    ending = kinds == CORNER_CLASS_IDS[CornerKind.ENDING]
    return {
        "corners_xy": xy,
        "covs": covs,
        "class_ids": kinds,
        "edges": edges,
        "ending_xy": xy[ending],
        "ending_class_ids": np.fromiter(
            (
                ENDING_CLASS_IDS.get(c.ending_reason, UNKNOWN_ENDING_CLASS_ID)
                for c, e in zip(corners, ending, strict=True)
                if e
            ),
            dtype=np.uint16,
        ),
    }


def place_extent_place_xy(view: LocalView, pad_m: float = 0.2) -> np.ndarray:
    """(5, 2) closed outline of a place's extent in the place frame: the rectangle along the
    place frame's axes round its corners and scan points, ``pad_m`` wider on every side
    ((0, 2) for an empty view)."""
    parts = [np.asarray(c.xy, dtype=float).reshape(1, 2) for c in view.corners]
    parts.append(np.asarray(view.points_xy, dtype=float).reshape(-1, 2))
    xy = np.vstack(parts)
    if not len(xy):
        return np.zeros((0, 2))
    (x0, y0), (x1, y1) = xy.min(axis=0) - pad_m, xy.max(axis=0) + pad_m
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])


def frame_axes_xy(T_world_frame: np.ndarray, length_m: float) -> np.ndarray:
    """(2, 2, 2) the x and y axes of a frame as segments from its origin, world frame."""
    x, y, theta = (float(v) for v in np.asarray(T_world_frame, dtype=float)[:3])
    c, s = np.cos(theta), np.sin(theta)
    origin = np.array([x, y])
    return np.array(
        [
            [origin, origin + length_m * np.array([c, s])],
            [origin, origin + length_m * np.array([-s, c])],
        ]
    )


def bowed_arc_xy(a_xy: np.ndarray, b_xy: np.ndarray, bow: float = 0.15, n: int = 24) -> np.ndarray:
    """(n, 2) a quadratic curve from a to b whose middle lies ``bow`` x |ab| left of the chord:
    how loop closures are drawn, so that one along the chain of places hides no arc under it."""
    a, b = np.asarray(a_xy, dtype=float)[:2], np.asarray(b_xy, dtype=float)[:2]
    chord = b - a
    control = 0.5 * (a + b) + 2.0 * bow * np.array([-chord[1], chord[0]])
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * a + 2 * (1 - t) * t * control + t**2 * b
