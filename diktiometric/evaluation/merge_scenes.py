"""The scenes of the merge comparison, with their ground truth.

* **(a) the paper's Fig. 2** — an L-shaped room of mutually orthogonal walls (6 corners). The
  old extended view ``E`` holds all of them, each displaced by the accumulated uncertainty
  (σ ``sigma_place_m``, so its edges are only roughly parallel), with precise angular widths;
  a local view ``L`` from a known true pose sees four of them precisely (σ ``sigma_view_m``,
  widths σ ``sigma_width_rad``, distances σ ``sigma_distance_m``); D is the true displacement
  plus a draw from its covariance (the matcher's "good" estimate). Every reported covariance is
  the one the draws came from, so an honest estimator has NEES ≈ 2 per corner.
* **(b) the synthetic corner sensor** — at a robot pose in a built-in world, a local view of
  the world's corners it can see (both walls of the corner in line of sight, within range), in
  its frame with seeded noise, chained along their obstacle, with widths and consecutive
  distances measured independently; its corner ids are the world's vertex indices (ground-truth
  association). ``truth_tags`` gives an extracted view the same tags, by proximity.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from diktiometric.evaluation.merge_metrics import Truth, angle_rad
from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    EndingReason,
    InternalRelation,
    LocalView,
)
from diktiometric.map.policy import PlacePolicy
from sensors.errors import ConfigError
from sensors.geometry import inverse, transform_points
from sensors.world import LASER_MATERIALS, World

# (a) the paper's Fig. 2


@dataclass(frozen=True)
class Fig2Config:
    """Noise of the Fig. 2 set-up (m, rad)."""

    sigma_place_m: float = 0.05  # accumulated uncertainty of the old extended view's corners
    sigma_view_m: float = 0.01  # a local view's corner
    sigma_width_rad: float = math.radians(0.1)  # "measures angular widths precisely"
    sigma_distance_m: float = 0.01
    sigma_D_xy_m: float = 0.03
    sigma_D_theta_rad: float = math.radians(1.0)
    place_relations: bool = True  # E's own widths are used by WLS and the factor graph

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if k != "place_relations" and not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"Fig2Config.{k} must be a positive finite number, got {v}")


# The L-shaped room (place frame, counter-clockwise), and where the local view is taken.
FIG2_ROOM_XY = np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 3.0], [3.0, 3.0], [3.0, 5.0], [0.0, 5.0]])
FIG2_T_PLACE_VIEW = np.array([4.5, 1.5, 0.3])
FIG2_VIEW_SEES = (0, 1, 2, 3)
VIEW_ID_OFFSET = 100  # local view ids differ from place ids, so id mapping is exercised


@dataclass(frozen=True, eq=False)
class Fig2Scene:
    place: LocalView  # E, place frame
    view: LocalView  # L, view frame
    pairs: tuple[tuple[int, int], ...]
    T_place_view: np.ndarray  # the matcher's D (noisy)
    cov_T: np.ndarray
    T_place_view_true: np.ndarray
    truth: Truth


def _room_widths(xy: np.ndarray) -> np.ndarray:
    """Free-space (interior of the room) angle at each vertex of a CCW polygon."""
    n = len(xy)
    w = np.zeros(n)
    for i in range(n):
        a, b, c = xy[i - 1], xy[i], xy[(i + 1) % n]
        u, v = c - b, a - b
        w[i] = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v)) % (2 * math.pi)
    return w


def fig2_scene(rng: np.random.Generator, config: Fig2Config = Fig2Config()) -> Fig2Scene:
    """One seeded draw of the Fig. 2 set-up."""
    P = FIG2_ROOM_XY
    n = len(P)
    widths = _room_widths(P)
    kinds = [CornerKind.CONCAVE if w < math.pi else CornerKind.CONVEX for w in widths]
    var_w = config.sigma_width_rad**2
    sp = config.sigma_place_m
    E = LocalView(
        corners=tuple(
            Corner(i, P[i] + rng.normal(0.0, sp, 2), np.eye(2) * sp**2, kinds[i], widths[i], var_w)
            for i in range(n)
        ),
        chains=(Chain(tuple(range(n)), closed=True),),
        relations=tuple(
            InternalRelation(
                "width", (i,), float(widths[i] + rng.normal(0.0, config.sigma_width_rad)), var_w
            )
            for i in range(n)
        ),
    )
    T = FIG2_T_PLACE_VIEW
    sv, sd = config.sigma_view_m, config.sigma_distance_m
    seen = FIG2_VIEW_SEES
    L_true = transform_points(inverse(T), P[list(seen)])
    ids = [VIEW_ID_OFFSET + i for i in seen]
    rels = [
        InternalRelation(
            "width", (ids[j],), float(widths[i] + rng.normal(0.0, config.sigma_width_rad)), var_w
        )
        for j, i in enumerate(seen)
    ]
    rels += [
        InternalRelation(
            "distance",
            (ids[j], ids[j + 1]),
            float(np.linalg.norm(P[seen[j + 1]] - P[seen[j]]) + rng.normal(0.0, sd)),
            sd**2,
        )
        for j in range(len(seen) - 1)
    ]
    L = LocalView(
        corners=tuple(
            Corner(
                ids[j],
                L_true[j] + rng.normal(0.0, sv, 2),
                np.eye(2) * sv**2,
                kinds[i],
                widths[i],
                var_w,
            )
            for j, i in enumerate(seen)
        ),
        chains=(Chain(tuple(ids)),),
        relations=tuple(rels),
    )
    cov_T = np.diag([config.sigma_D_xy_m**2, config.sigma_D_xy_m**2, config.sigma_D_theta_rad**2])
    T_hat = T + rng.multivariate_normal(np.zeros(3), cov_T)
    truth = Truth(
        xy={i: P[i] for i in range(n)},
        walls=tuple((i, (i + 1) % n) for i in range(n)),
        triples=tuple(((i - 1) % n, i, (i + 1) % n) for i in range(n)),
    )
    return Fig2Scene(
        E, L, tuple((i, VIEW_ID_OFFSET + i) for i in seen), T_hat, cov_T, T.copy(), truth
    )


# (b) the synthetic corner sensor, and the routes it is driven along


@dataclass(frozen=True)
class RouteConfig:
    """The corner sensor's noise (m, rad), the place policy's bounds and the merges' options of
    the route comparison."""

    sigma_view_m: float = 0.01  # a corner's position noise at zero range
    sigma_view_per_m: float = 0.002  # growing with range
    sigma_width_rad: float = math.radians(0.2)
    sigma_distance_m: float = 0.01
    max_range_m: float = 8.0
    min_common: int = 2  # corners shared with the place to merge into it (Fig. 2 has two)
    max_views_per_place: int = 10
    min_corners: int = 2
    relations: bool = True  # internal relations in the WLS and factor-graph merges
    # covariance of the factor graph's odometry factor: "monte_carlo" samples the motion model
    # (``sensors.odometry.motion_covariance_mc``); "first_order" is the first round's
    odometry_covariance: str = "monte_carlo"
    odometry_mc_samples: int = 500
    # the factor graph re-estimates a view's starting pose from its paired corners and the
    # odometry before the merge topology (False: the first round's, odometry as given)
    locate_views: bool = True

    def __post_init__(self) -> None:
        if self.odometry_covariance not in ("monte_carlo", "first_order"):
            raise ConfigError(
                "RouteConfig.odometry_covariance must be 'monte_carlo' or 'first_order', got "
                f"{self.odometry_covariance!r}"
            )
        if self.odometry_mc_samples < 10:
            raise ConfigError(
                "RouteConfig.odometry_mc_samples must be at least 10, got "
                f"{self.odometry_mc_samples}"
            )
        if self.min_common < 2:
            raise ConfigError(f"RouteConfig.min_common must be at least 2, got {self.min_common}")

    def policy(self, count_endings: bool) -> PlacePolicy:
        """The place policy of the route runs: a place holds ``max_views_per_place`` views, a
        view opens one with ``min_corners`` corners (endings counted or not)."""
        return PlacePolicy(
            max_views=self.max_views_per_place,
            min_corners=self.min_corners,
            count_endings=count_endings,
        )


def world_corners(world: World) -> tuple[np.ndarray, list[tuple[int, int, int]], list[int]]:
    """Vertices of a world's laser-visible obstacles: (V, 2) xy, ``(prev, this, next)`` vertex
    indices (``-1`` past a polyline's free end) and the obstacle each belongs to."""
    xy, triples, owner = [], [], []
    for k, ob in enumerate(world.obstacles):
        if ob.material not in LASER_MATERIALS:
            continue
        v = np.asarray(ob.vertices_xy, float)
        n = len(v)
        base = len(xy)
        xy.extend(v)
        owner.extend([k] * n)
        for i in range(n):
            prev = base + (i - 1) % n if (ob.closed or i > 0) else -1
            nxt = base + (i + 1) % n if (ob.closed or i < n - 1) else -1
            triples.append((prev, base + i, nxt))
    return np.asarray(xy).reshape(-1, 2), triples, owner


def synthetic_view(
    world: World,
    corners: tuple[np.ndarray, list[tuple[int, int, int]], list[int]],
    T_world_robot: np.ndarray,
    rng: np.random.Generator,
    config: RouteConfig,
    index: int = -1,
) -> LocalView:
    """The corners a robot at ``T_world_robot`` sees, in its frame (ids = world vertex indices).

    A wall of a vertex counts as seen when a point a quarter along it is in line of sight. A
    vertex in line of sight within range with both walls seen is a real corner with a width;
    with one wall seen (a silhouette, a wall's free end) it is an ending corner at the vertex
    (reason ``depth_jump``; a scan's last point on that wall would be within a beam spacing of
    it). Chains are runs of seen vertices joined by seen walls.
    """
    xy, triples, _ = corners
    origin = T_world_robot[:2]
    wall_seen: dict[tuple[int, int], bool] = {}

    def wall_visible(b: int, o: int) -> bool:
        key = (min(b, o), max(b, o))
        if key not in wall_seen:
            q = 0.5 * (xy[b] + xy[o])  # the wall's middle and its quarter points
            pts = np.array([q, 0.75 * xy[b] + 0.25 * xy[o], 0.25 * xy[b] + 0.75 * xy[o]])
            wall_seen[key] = bool(
                world.line_of_sight(origin, pts, LASER_MATERIALS, tolerance_m=1e-3).any()
            )
        return wall_seen[key]

    seen: dict[int, tuple[int, int]] = {}  # vertex -> (prev, next) along seen walls, -1 if not
    for a, b, c in triples:
        if np.linalg.norm(xy[b] - origin) > config.max_range_m:
            continue
        if not world.line_of_sight(origin, xy[b][None], LASER_MATERIALS, tolerance_m=1e-3)[0]:
            continue
        pa = a if a >= 0 and wall_visible(b, a) else -1
        nc = c if c >= 0 and wall_visible(b, c) else -1
        if pa >= 0 or nc >= 0:
            seen[b] = (pa, nc)
    ids = sorted(seen)
    T_robot_world = inverse(T_world_robot)
    cs, rels = [], []
    var_w = config.sigma_width_rad**2
    for b in ids:
        a, c = seen[b]
        r = float(np.linalg.norm(xy[b] - origin))
        s = config.sigma_view_m + config.sigma_view_per_m * r
        p = transform_points(T_robot_world, xy[b])[0] + rng.normal(0.0, s, 2)
        if a < 0 or c < 0:
            cs.append(
                Corner(
                    b, p, np.eye(2) * s**2, CornerKind.ENDING, ending_reason=EndingReason.DEPTH_JUMP
                )
            )
            continue
        u, v = xy[a] - xy[b], xy[c] - xy[b]
        inner = angle_rad(xy[a], xy[b], xy[c])
        # the free side is the one the robot is on
        to_robot = origin - xy[b]
        cross = lambda p_, q_: p_[0] * q_[1] - p_[1] * q_[0]  # noqa: E731
        inside = cross(u, to_robot) * cross(u, v) > 0 and cross(v, to_robot) * cross(v, u) > 0
        w = inner if inside else 2 * math.pi - inner
        kind = CornerKind.CONCAVE if w < math.pi else CornerKind.CONVEX
        cs.append(Corner(b, p, np.eye(2) * s**2, kind, w, var_w))
        rels.append(
            InternalRelation(
                "width", (b,), float(w + rng.normal(0.0, config.sigma_width_rad)), var_w
            )
        )
    # chains: runs of seen vertices along seen walls; what is left are polygons seen whole
    nxt = {b: seen[b][1] for b in ids}
    linked = lambda b: nxt[b] in seen and seen[nxt[b]][0] == b  # noqa: E731
    has_prev = {nxt[b] for b in ids if linked(b)}
    chains, used = [], set()
    for b in [b for b in ids if b not in has_prev] + ids:
        if b in used:
            continue
        run = [b]
        used.add(b)
        while linked(run[-1]) and nxt[run[-1]] not in used:
            run.append(nxt[run[-1]])
            used.add(run[-1])
        closed = len(run) > 2 and linked(run[-1]) and nxt[run[-1]] == run[0]
        if len(run) >= 2:
            chains.append(Chain(tuple(run), closed=closed))
    sd = config.sigma_distance_m
    for ch in chains:
        seq = list(ch.corner_ids) + ([ch.corner_ids[0]] if ch.closed else [])
        for a, b in zip(seq[:-1], seq[1:], strict=True):
            d = float(np.linalg.norm(xy[b] - xy[a]) + rng.normal(0.0, sd))
            rels.append(InternalRelation("distance", (a, b), d, sd**2))
    return LocalView(tuple(cs), tuple(chains), tuple(rels), index=index)


def truth_tags(
    view: LocalView, T_world_view: np.ndarray, vertices_xy: np.ndarray, radius_m: float
) -> dict[int, int | None]:
    """For each real corner of an extracted view, the world vertex within ``radius_m`` of it
    (world frame, through the true pose), else None; ending corners get None (their position
    is the last point seen, not a point of the world)."""
    tags: dict[int, int | None] = {}
    if len(vertices_xy) == 0:
        return {c.id: None for c in view.corners}
    for c in view.corners:
        if not c.is_real:
            tags[c.id] = None
            continue
        p = transform_points(T_world_view, c.xy)[0]
        d = np.linalg.norm(vertices_xy - p, axis=1)
        k = int(np.argmin(d))
        tags[c.id] = k if d[k] <= radius_m else None
    return tags
