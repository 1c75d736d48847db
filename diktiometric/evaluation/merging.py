"""Monte Carlo comparison of the three merges: classical EKF, the paper's WLS, the factor graph.

Two set-ups (issue 5):

* **(a) the paper's Fig. 2** — an L-shaped room of mutually orthogonal walls (6 corners). The
  old extended view ``E`` holds all of them, each displaced by the accumulated uncertainty
  (σ ``sigma_place_m``, so its edges are only roughly parallel), with precise angular widths;
  a local view ``L`` from a known true pose sees four of them precisely (σ ``sigma_view_m``,
  widths σ ``sigma_width_rad``, distances σ ``sigma_distance_m``); D is the true displacement
  plus a draw from its covariance (the matcher's "good" estimate). Every reported covariance is
  the one the draws came from, so an honest estimator has NEES ≈ 2 per corner.
* **(b) routes** — the simulated robot drives a built-in world's route; at each stop a
  synthetic local view holds the world's corners it can see (both walls of the corner in line
  of sight, within range), in its frame with seeded noise, chained along their obstacle, with
  widths and consecutive distances measured independently. Views join the current place while
  they share ``min_common`` corners with it (ground-truth association: this module does not
  exercise the feature extractor or the matcher's hypothesis search); D for the classical and
  WLS merges comes from ``diktiometric.matching.ekf.estimate_displacement`` on those pairs,
  the factor graph gets odometry between consecutive views instead and estimates D itself.

Figures per method: corner position RMSE (m), angular error of corners (deg: estimated angle
between a corner's two walls against the true one), deviation from orthogonality (deg, over all
pairs of truly orthogonal walls), ANEES per corner (2 DOF) against its 95 % interval, and time
per merge (ms).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from diktiometric.merging import FactorGraphPlace, merge_classical, merge_factor_graph, merge_wls
from diktiometric.views import Chain, Corner, CornerKind, InternalRelation, LocalView
from sensors.errors import ConfigError
from sensors.geometry import between, compose, inverse, transform_points
from sensors.odometry import OdometryConfig, decompose, motion_sigmas
from sensors.world import LASER_MATERIALS, World

log = logging.getLogger(__name__)

METHODS = ("classical", "wls", "factor_graph")
# The paper's literal WLS (one linearisation, widths as law-of-cosines distances) and the
# all-C++ factor graph (the same width form), run beside the defaults in set-up (a).
VARIANTS = ("wls_paper_literal", "factor_graph_cpp")


# ---------------------------------------------------------------------------------------------
# Ground truth and metrics


@dataclass(frozen=True)
class Truth:
    """True corners (place frame) keyed like the estimate's corner ids, and the walls."""

    xy: dict[int, np.ndarray]
    walls: tuple[tuple[int, int], ...]  # corner ids joined by a true wall
    triples: tuple[tuple[int, int, int], ...]  # (a, b, c): corner b between walls b-a, b-c


def _angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    u, v = a - b, c - b
    return math.atan2(abs(u[0] * v[1] - u[1] * v[0]), float(u @ v))


@dataclass
class Errors:
    """Samples of every figure, accumulated over trials for one method."""

    position_m: list[float] = field(default_factory=list)
    angle_deg: list[float] = field(default_factory=list)
    orthogonality_deg: list[float] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    time_ms: list[float] = field(default_factory=list)

    def add_view(self, view: LocalView, truth: Truth) -> None:
        ids = {c.id: c for c in view.corners}
        for cid, xy_true in truth.xy.items():
            c = ids.get(cid)
            if c is None:
                continue
            e = c.xy - xy_true
            self.position_m.append(float(np.hypot(*e)))
            self.nees.append(float(e @ np.linalg.solve(c.cov, e)))
        for a, b, cc in truth.triples:
            if a in ids and b in ids and cc in ids:
                est = _angle(ids[a].xy, ids[b].xy, ids[cc].xy)
                tru = _angle(truth.xy[a], truth.xy[b], truth.xy[cc])
                self.angle_deg.append(math.degrees(abs(est - tru)))
        walls = [(a, b) for a, b in truth.walls if a in ids and b in ids]
        for i in range(len(walls)):
            for j in range(i + 1, len(walls)):
                (a1, b1), (a2, b2) = walls[i], walls[j]
                t1, t2 = truth.xy[b1] - truth.xy[a1], truth.xy[b2] - truth.xy[a2]
                if abs(t1 @ t2) > 1e-6 * np.linalg.norm(t1) * np.linalg.norm(t2):
                    continue  # not truly orthogonal
                e1, e2 = ids[b1].xy - ids[a1].xy, ids[b2].xy - ids[a2].xy
                ang = math.degrees(_angle(e1, np.zeros(2), e2))
                self.orthogonality_deg.append(abs(ang - 90.0))

    def summary(self) -> dict:
        from scipy.stats import chi2

        def stats(x: list[float]) -> dict:
            a = np.asarray(x, float)
            if a.size == 0:
                return {"n": 0, "mean": None, "median": None, "p90": None}
            return {
                "n": int(a.size),
                "mean": float(a.mean()),
                "median": float(np.median(a)),
                "p90": float(np.percentile(a, 90)),
            }

        pos = np.asarray(self.position_m)
        m = len(self.nees)
        anees = float(np.mean(self.nees)) if m else None
        lo, hi = (chi2.ppf([0.025, 0.975], 2 * m) / m).tolist() if m else (None, None)
        return {
            "rmse_m": float(np.sqrt(np.mean(pos**2))) if pos.size else None,
            "position_m": stats(self.position_m),
            "angle_error_deg": stats(self.angle_deg),
            "orthogonality_deg": stats(self.orthogonality_deg),
            "anees": anees,
            "nees_interval_95": [lo, hi],
            "nees_in_interval": bool(lo <= anees <= hi) if m else None,
            "time_per_merge_ms": stats(self.time_ms),
        }


def _timed(fn: Callable[[], object]) -> tuple[object, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t0) * 1e3


# ---------------------------------------------------------------------------------------------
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


def fig2_merges(
    scene: Fig2Scene, config: Fig2Config = Fig2Config()
) -> dict[str, tuple[LocalView, float]]:
    """The three merges of one scene: method -> (new extended view, time in ms)."""
    s, pr = scene, config.place_relations
    out = {}
    r, t = _timed(lambda: merge_classical(s.place, s.view, s.pairs, s.T_place_view, s.cov_T))
    out["classical"] = (r.view, t)
    r, t = _timed(
        lambda: merge_wls(s.place, s.view, s.pairs, s.T_place_view, s.cov_T, place_relations=pr)
    )
    out["wls"] = (r.view, t)
    r, t = _timed(
        lambda: merge_factor_graph(
            s.place, s.view, s.pairs, s.T_place_view, s.cov_T, place_relations=pr
        )
    )
    out["factor_graph"] = (r.view, t)
    r, t = _timed(
        lambda: merge_wls(
            s.place,
            s.view,
            s.pairs,
            s.T_place_view,
            s.cov_T,
            place_relations=pr,
            iterations=1,
            width_as="distance",
        )
    )
    out["wls_paper_literal"] = (r.view, t)
    r, t = _timed(
        lambda: merge_factor_graph(
            s.place,
            s.view,
            s.pairs,
            s.T_place_view,
            s.cov_T,
            place_relations=pr,
            width_as="distance",
        )
    )
    out["factor_graph_cpp"] = (r.view, t)
    return out


def run_fig2(trials: int, rng: np.random.Generator, config: Fig2Config = Fig2Config()) -> dict:
    """Monte Carlo over the Fig. 2 set-up; returns per-method summaries and the input errors."""
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    errs = {m: Errors() for m in (*METHODS, *VARIANTS)}
    before = Errors()
    for _ in range(trials):
        scene = fig2_scene(rng, config)
        before.add_view(scene.place, scene.truth)
        for m, (view, t) in fig2_merges(scene, config).items():
            errs[m].add_view(view, scene.truth)
            errs[m].time_ms.append(t)
    out = {m: e.summary() for m, e in errs.items()}
    out["extended_view_before"] = before.summary()
    out["trials"] = trials
    out["config"] = asdict(config)
    return out


# ---------------------------------------------------------------------------------------------
# (b) views along the built-in routes


@dataclass(frozen=True)
class RouteConfig:
    sigma_view_m: float = 0.01  # a corner's position noise at zero range
    sigma_view_per_m: float = 0.002  # growing with range
    sigma_width_rad: float = math.radians(0.2)
    sigma_distance_m: float = 0.01
    max_range_m: float = 8.0
    min_common: int = 2  # corners shared with the place to merge into it (Fig. 2 has two)
    max_views_per_place: int = 10
    min_corners: int = 2

    def __post_init__(self) -> None:
        if self.min_common < 2:
            raise ConfigError(f"RouteConfig.min_common must be at least 2, got {self.min_common}")


def world_corners(world: World) -> tuple[np.ndarray, list[tuple[int, int, int]], list[int]]:
    """Corners of a world's laser-visible obstacles: (V, 2) xy, (prev, this, next) vertex indices
    and which obstacle each belongs to. A polyline's two free ends are not corners."""
    xy, triples, owner = [], [], []
    for k, ob in enumerate(world.obstacles):
        if ob.material not in LASER_MATERIALS:
            continue
        v = np.asarray(ob.vertices_xy, float)
        n = len(v)
        base = len(xy)
        xy.extend(v)
        owner.extend([k] * n)
        rng_ = range(n) if ob.closed else range(1, n - 1)
        for i in rng_:
            triples.append((base + (i - 1) % n, base + i, base + (i + 1) % n))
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

    A corner is seen when it and a point on each of its two walls (a quarter along) are in line
    of sight within range. Chains are runs of seen corners that are consecutive on one obstacle.
    """
    xy, triples, _ = corners
    origin = T_world_robot[:2]
    seen: dict[int, tuple[int, int]] = {}
    for a, b, c in triples:
        pts = np.array([xy[b], 0.75 * xy[b] + 0.25 * xy[a], 0.75 * xy[b] + 0.25 * xy[c]])
        if np.linalg.norm(xy[b] - origin) > config.max_range_m:
            continue
        if world.line_of_sight(origin, pts, LASER_MATERIALS, tolerance_m=1e-3).all():
            seen[b] = (a, c)
    ids = sorted(seen)
    R_inv = inverse(T_world_robot)
    cs, rels = [], []
    var_w = config.sigma_width_rad**2
    for b in ids:
        a, c = seen[b]
        r = float(np.linalg.norm(xy[b] - origin))
        s = config.sigma_view_m + config.sigma_view_per_m * r
        p = transform_points(R_inv, xy[b])[0] + rng.normal(0.0, s, 2)
        u, v = xy[a] - xy[b], xy[c] - xy[b]
        inner = _angle(xy[a], xy[b], xy[c])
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
    # chains: runs of seen corners consecutive on their obstacle; what is left are polygons
    # seen whole
    nxt = {b: seen[b][1] for b in ids}
    chains, used = [], set()
    starts = [b for b in ids if seen[b][0] not in seen] + ids
    for b in starts:
        if b in used:
            continue
        run = [b]
        used.add(b)
        while nxt[run[-1]] in seen and nxt[run[-1]] not in used:
            run.append(nxt[run[-1]])
            used.add(run[-1])
        closed = len(run) > 2 and nxt[run[-1]] == run[0]
        if len(run) >= 2:
            chains.append(Chain(tuple(run), closed=closed))
    sd = config.sigma_distance_m
    for ch in chains:
        seq = list(ch.corner_ids) + ([ch.corner_ids[0]] if ch.closed else [])
        for a, b in zip(seq[:-1], seq[1:], strict=True):
            d = float(np.linalg.norm(xy[b] - xy[a]) + rng.normal(0.0, sd))
            rels.append(InternalRelation("distance", (a, b), d, sd**2))
    return LocalView(tuple(cs), tuple(chains), tuple(rels), index=index)


def _odometry_cov(delta: np.ndarray, config: OdometryConfig = OdometryConfig()) -> np.ndarray:
    """First-order covariance of an odometric relative motion from the sensor model's
    rot1-trans-rot2 sigmas, in gtsam's Pose2 tangent frame at the motion (translation in the
    frame of the robot after the motion), with a floor so a zero motion stays invertible."""
    r1, t, r2 = decompose(delta)
    s1, st, s2 = motion_sigmas(config, r1, t, r2)
    J = np.array(
        [
            [-t * math.sin(r1), math.cos(r1), 0.0],
            [t * math.cos(r1), math.sin(r1), 0.0],
            [1.0, 0.0, 1.0],
        ]
    )
    cov = J @ np.diag([s1**2, st**2, s2**2]) @ J.T
    A = np.eye(3)
    c, s = math.cos(delta[2]), math.sin(delta[2])
    A[:2, :2] = [[c, s], [-s, c]]
    return A @ cov @ A.T + np.diag([1e-6, 1e-6, 1e-6])


class _PlaceRun:
    """One place being built by the three methods side by side from the same views."""

    def __init__(self, first: LocalView, first_pose_true: np.ndarray, errs: dict[str, Errors]):
        self.first_pose_true = first_pose_true
        self.errs = errs
        self.n_views = 1
        (w, t_w) = _timed(
            lambda: merge_wls(LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)))
        )
        (c, t_c) = _timed(
            lambda: merge_classical(LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)))
        )
        fg = FactorGraphPlace()
        (f, t_f) = _timed(lambda: fg.merge(first, [], np.zeros(3), view_index=first.index))
        self.views = {"wls": w.view, "classical": c.view, "factor_graph": f.view}
        self.fg = fg
        self.vertex_of = {
            m: self._vertices({}, r.topology)
            for m, r in (("wls", w), ("classical", c), ("factor_graph", f))
        }
        self.D = {"wls": np.zeros(3), "classical": np.zeros(3)}
        self.prev_index = first.index
        for m, t in (("wls", t_w), ("classical", t_c), ("factor_graph", t_f)):
            errs[m].time_ms.append(t)

    @staticmethod
    def _vertices(vertex_of: dict[int, int], topology) -> dict[int, int]:
        out = dict(vertex_of)
        for v, n in topology.view_measured().items():
            out.setdefault(n, v)
        return out

    def common(self, view: LocalView) -> list[tuple[int, int]]:
        by_vertex = {v: n for n, v in self.vertex_of["wls"].items()}
        return [(by_vertex[c.id], c.id) for c in view.corners if c.id in by_vertex]

    def merge(self, view: LocalView, odom_delta: np.ndarray) -> None:
        from diktiometric.matching.ekf import estimate_displacement

        pairs = self.common(view)
        for m, fn in (("classical", merge_classical), ("wls", merge_wls)):
            E = self.views[m]
            idx_p = {c.id: k for k, c in enumerate(E.corners)}
            idx_v = {c.id: k for k, c in enumerate(view.corners)}
            T0 = compose(self.D[m], odom_delta)

            D, cov = estimate_displacement(
                E.corners_xy,
                E.corner_covs,
                view.corners_xy,
                view.corner_covs,
                [(idx_p[p], idx_v[v]) for p, v in pairs],
                T0,
            )
            # timed: the merge itself (D is the matcher's work, done for both alike)
            r, t = _timed(lambda E=E, fn=fn, D=D, cov=cov: fn(E, view, pairs, D, cov))
            self.D[m] = D
            self.views[m] = r.view
            self.vertex_of[m] = self._vertices(self.vertex_of[m], r.topology)
            self.errs[m].time_ms.append(t)
        guess = compose(self.fg.graph.view_pose(self.prev_index), odom_delta)
        odo = (self.prev_index, odom_delta, _odometry_cov(odom_delta))
        r, t = _timed(
            lambda: self.fg.merge(view, pairs, guess, view_index=view.index, odometry=odo)
        )
        self.views["factor_graph"] = r.view
        self.vertex_of["factor_graph"] = self._vertices(self.vertex_of["factor_graph"], r.topology)
        self.errs["factor_graph"].time_ms.append(t)
        self.prev_index = view.index
        self.n_views += 1

    def close(self, world_xy: np.ndarray, corners) -> None:
        _, triples, _ = corners
        T_place_world = inverse(self.first_pose_true)
        for m in METHODS:
            vertex_of = self.vertex_of[m]
            new_of = {v: n for n, v in vertex_of.items()}
            xy = {n: transform_points(T_place_world, world_xy[v])[0] for n, v in vertex_of.items()}
            walls = set()
            tri = []
            for a, b, c in triples:
                if b in new_of:
                    for o in (a, c):
                        if o in new_of:
                            walls.add(tuple(sorted((new_of[o], new_of[b]))))
                    if a in new_of and c in new_of:
                        tri.append((new_of[a], new_of[b], new_of[c]))
            self.errs[m].add_view(self.views[m], Truth(xy, tuple(sorted(walls)), tuple(tri)))


def run_route(
    world: World, rng: np.random.Generator, config: RouteConfig = RouteConfig()
) -> tuple[dict[str, Errors], int, int]:
    """Drive one world's route once and merge its views into places with all three methods.

    Returns the errors per method, the number of places and of merges.
    """
    from sensors.robot import SimRobot, drive_route

    if len(world.route_xy) == 0:
        raise ConfigError(f"world {world.name!r} has no route")
    corners = world_corners(world)
    robot = SimRobot(world, rng)
    errs = {m: Errors() for m in METHODS}
    place: _PlaceRun | None = None
    prev_odom = None
    n_places = n_merges = 0
    for k, (obs, _) in enumerate(drive_route(robot, world.route_xy)):
        view = synthetic_view(world, corners, obs.true_pose, rng, config, index=k)
        if len(view) < config.min_corners:
            if place is not None:
                place.close(corners[0], corners)
                place = None
            prev_odom = obs.odom_pose
            continue
        if place is not None:
            pairs = place.common(view)
            if len(pairs) >= config.min_common and place.n_views < config.max_views_per_place:
                place.merge(view, between(prev_odom, obs.odom_pose))
                n_merges += 1
                prev_odom = obs.odom_pose
                continue
            place.close(corners[0], corners)
        place = _PlaceRun(view, obs.true_pose, errs)
        n_places += 1
        prev_odom = obs.odom_pose
    if place is not None:
        place.close(corners[0], corners)
    return errs, n_places, n_merges


def run_routes(
    worlds: Sequence[World],
    trials: int,
    rng: np.random.Generator,
    config: RouteConfig = RouteConfig(),
) -> dict:
    """Monte Carlo over the routes: each trial drives every world once with fresh noise."""
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    total = {m: Errors() for m in METHODS}
    per_world = {}
    for world in worlds:
        acc = {m: Errors() for m in METHODS}
        places = merges = 0
        for _ in range(trials):
            errs, p, n = run_route(world, rng, config)
            places, merges = places + p, merges + n
            for m in METHODS:
                for f in ("position_m", "angle_deg", "orthogonality_deg", "nees", "time_ms"):
                    getattr(acc[m], f).extend(getattr(errs[m], f))
                    getattr(total[m], f).extend(getattr(errs[m], f))
        per_world[world.name] = {
            "places": places,
            "merges": merges,
            **{m: acc[m].summary() for m in METHODS},
        }
    out = {m: total[m].summary() for m in METHODS}
    out["worlds"] = per_world
    out["trials"] = trials
    out["config"] = asdict(config)
    return out
