"""What the views draw, as plain numpy (no rerun, no matplotlib): shared by the rerun sink and
the static figures so that both show the same thing."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diktiometric.lasmap.views import CornerKind, EndingReason, LocalView
from sensors.geometry import transform_points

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


@dataclass(frozen=True, eq=False)
class ViewArrays:
    """The drawable parts of one or more local views, stacked view after view, each in its own
    view frame; ``*_counts`` say how many rows belong to each view.

    Corners: ``corners_xy`` (N, 2), ``covs`` (N, 2, 2), ``class_ids`` (N,) (``CORNER_CLASS_IDS``);
    scan points: ``points_xy`` (P, 2); chains: the polylines through their corners (closed
    ones back to their start), as all their vertices ``edge_vertices_xy`` (V, 2) and each
    strip's vertex count ``edge_lengths`` (E,); ending corners: ``ending_xy`` (K, 2) and their
    reasons as class ids ``ending_class_ids`` (K,) (``ENDING_CLASS_IDS``)."""

    corners_xy: np.ndarray
    covs: np.ndarray
    class_ids: np.ndarray
    corner_counts: list[int]
    points_xy: np.ndarray
    point_counts: list[int]
    edge_vertices_xy: np.ndarray
    edge_lengths: np.ndarray
    edge_counts: list[int]
    ending_xy: np.ndarray
    ending_class_ids: np.ndarray
    ending_counts: list[int]

    def edges(self) -> list[np.ndarray]:
        """The chain polylines, one (n_i, 2) array each."""
        if not len(self.edge_lengths):
            return []
        return np.split(self.edge_vertices_xy, np.cumsum(self.edge_lengths)[:-1])


def stack_xy(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """(sum n_i, 2) of (n_i, 2) arrays; (0, 2) for none."""
    non_empty = [a for a in arrays if len(a)]
    return np.vstack(non_empty) if non_empty else np.zeros((0, 2))


def local_view_arrays(views: Sequence[LocalView]) -> ViewArrays:
    """The drawable parts of many local views at once (the rerun sink turns a whole batch of
    cycles into arrays in one pass; a figure passes one view). Per view, the small numpy
    calls would cost more than the numbers they move."""
    corners = [c for view in views for c in view.corners]
    n = len(corners)
    counts = [len(view.corners) for view in views]
    if n:
        xy = np.array([c.xy for c in corners], dtype=float).reshape(n, 2)
        covs = np.array([c.cov for c in corners], dtype=float).reshape(n, 2, 2)
    else:
        xy, covs = np.zeros((0, 2)), np.zeros((0, 2, 2))
    kinds = np.fromiter((CORNER_CLASS_IDS[c.kind] for c in corners), dtype=np.uint16, count=n)
    ending = kinds == CORNER_CLASS_IDS[CornerKind.ENDING]
    ending_ids = np.fromiter(
        (
            ENDING_CLASS_IDS.get(c.ending_reason, UNKNOWN_ENDING_CLASS_ID)
            for c, e in zip(corners, ending, strict=True)
            if e
        ),
        dtype=np.uint16,
    )
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    ending_so_far = np.concatenate([[0], np.cumsum(ending)])
    n_ending = (ending_so_far[first[1:]] - ending_so_far[first[:-1]]).tolist()
    # the chains' polylines as one gather of corner rows: ``index`` lists every vertex
    index: list[int] = []
    strip_lengths: list[int] = []
    n_edges = []
    ids = [c.id for c in corners]
    for view, base, count in zip(views, first[:-1].tolist(), counts, strict=True):
        before = len(strip_lengths)
        sequential = ids[base : base + count] == list(range(count))  # as extraction numbers
        row = None if sequential else {c.id: base + k for k, c in enumerate(view.corners)}
        for chain in view.chains:
            if row is None:
                rows = [base + i for i in chain.corner_ids if 0 <= i < count]
            else:
                rows = [row[i] for i in chain.corner_ids if i in row]
            if len(rows) < 2:
                continue
            if chain.closed:
                rows.append(rows[0])
            index += rows
            strip_lengths.append(len(rows))
        n_edges.append(len(strip_lengths) - before)
    points = [np.asarray(view.points_xy, dtype=float).reshape(-1, 2) for view in views]
    return ViewArrays(
        corners_xy=xy,
        covs=covs,
        class_ids=kinds,
        corner_counts=counts,
        points_xy=stack_xy(points),
        point_counts=[len(p) for p in points],
        edge_vertices_xy=xy[np.asarray(index, dtype=np.intp)],
        edge_lengths=np.asarray(strip_lengths, dtype=np.int32),
        edge_counts=n_edges,
        ending_xy=xy[ending],
        ending_class_ids=ending_ids,
        ending_counts=n_ending,
    )


def place_extent_place_xy(view: LocalView, pad_m: float = 0.2) -> np.ndarray:
    """(5, 2) closed outline of a place's extent in the place frame: the rectangle along the
    place frame's axes round its corners (its scan points if it has none; the far single
    echoes of a scan would make every place look huge), ``pad_m`` wider on every side
    ((0, 2) for an empty view)."""
    xy = np.array([c.xy for c in view.corners], dtype=float).reshape(-1, 2)
    if not len(xy):
        xy = np.asarray(view.points_xy, dtype=float).reshape(-1, 2)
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


CONE_ARC_POINTS = 7  # points on a sonar cone's arc


def disk_outline(radius_m: float, n: int = 33) -> np.ndarray:
    """(n, 2) closed circle of the robot's disk, robot frame."""
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return radius_m * np.column_stack([np.cos(t), np.sin(t)])


def sonar_cones_world_xy(
    T_world_robot: np.ndarray,
    ranges_m: np.ndarray,
    angles_rad: np.ndarray,
    offsets_robot_xy: np.ndarray,
    half_angle_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cone outlines ``(K, CONE_ARC_POINTS + 2, 2)`` of the K echoing transducers,
    and their echo points ``(K, 2)``, in the world frame."""
    ok = np.isfinite(ranges_m)
    r = ranges_m[ok][:, None]
    a = angles_rad[ok]
    spread = np.linspace(-half_angle_rad, half_angle_rad, CONE_ARC_POINTS)
    arc_a = a[:, None] + spread[None, :]
    apex = offsets_robot_xy[ok]
    arc = apex[:, None, :] + np.stack([r * np.cos(arc_a), r * np.sin(arc_a)], axis=-1)
    cones = np.concatenate([apex[:, None, :], arc, apex[:, None, :]], axis=1)
    echoes = apex + np.column_stack([r[:, 0] * np.cos(a), r[:, 0] * np.sin(a)])
    shape = cones.shape
    cones_w = transform_points(T_world_robot, cones.reshape(-1, 2)).reshape(shape)
    return cones_w, transform_points(T_world_robot, echoes)


def sonar_rows(rows: list, world: bool = True) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Cone outlines ``(K, CONE_ARC_POINTS + 2, 2)`` and echoes ``(K, 2)`` of the echoing
    transducers of many rings, and how many belong to each ring: in the world frame, or
    (``world=False``) each in its own ring's robot frame."""
    n_vertices = CONE_ARC_POINTS + 2
    if not rows:
        return np.zeros((0, n_vertices, 2)), np.zeros((0, 2)), []
    geometry = {(r[1].shape, r[2].tobytes(), r[3].tobytes(), r[4]) for r in rows}
    if len(geometry) > 1:  # rings of different make: one at a time
        parts = [sonar_cones_world_xy(r[0] if world else np.zeros(3), *r[1:]) for r in rows]
        return (
            np.concatenate([c for c, _ in parts]),
            stack_xy([e for _, e in parts]),
            [len(e) for _, e in parts],
        )
    _, _, angles, offsets, half = rows[0]
    # every ring has the same make: the arc's unit directions are computed once
    spread = np.linspace(-half, half, CONE_ARC_POINTS)
    arc_a = angles[:, None] + spread[None, :]  # (m, P)
    unit = np.stack([np.cos(arc_a), np.sin(arc_a)], axis=-1)  # (m, P, 2)
    ranges = np.stack([r[1] for r in rows])  # (n, m)
    ok = np.isfinite(ranges)
    ring_of, sensor_of = np.nonzero(ok)
    r = ranges[ok]
    apex = offsets[sensor_of]  # (K, 2), robot frame
    cones = np.empty((len(r), n_vertices, 2))
    cones[:, 0] = apex
    cones[:, -1] = apex
    cones[:, 1:-1] = apex[:, None, :] + r[:, None, None] * unit[sensor_of]
    middle = 1 + CONE_ARC_POINTS // 2  # the arc's middle point lies on the axis: the echo
    if not world:
        return cones, cones[:, middle], ok.sum(axis=1).tolist()
    T = np.stack([row[0] for row in rows])[ring_of]  # (K, 3)
    c, s = np.cos(T[:, 2])[:, None], np.sin(T[:, 2])[:, None]
    x, y = cones[..., 0], cones[..., 1]
    world_xy = np.empty_like(cones)
    world_xy[..., 0] = T[:, 0, None] + c * x - s * y
    world_xy[..., 1] = T[:, 1, None] + s * x + c * y
    return world_xy, world_xy[:, middle], ok.sum(axis=1).tolist()
