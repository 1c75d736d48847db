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
  WLS merges comes from ``diktiometric.lasmap.matching.ekf.estimate_displacement`` on those pairs,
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
from functools import partial

import numpy as np

from diktiometric.lasmap.merging import (
    FactorGraphPlace,
    merge_classical,
    merge_factor_graph,
    merge_wls,
)
from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    EndingReason,
    InternalRelation,
    LocalView,
)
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
    relations: bool = True  # internal relations in the WLS and factor-graph merges
    # covariance of the factor graph's odometry factor: "monte_carlo" samples the motion model
    # (``evaluation.matching.odometry_covariance_mc``); "first_order" is the first round's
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


_PURE_ROTATION_M = 0.02


def _odometry_cov(delta: np.ndarray, config: OdometryConfig = OdometryConfig()) -> np.ndarray:
    """First-order covariance of an odometric relative motion from the sensor model's
    rot1-trans-rot2 sigmas, in gtsam's Pose2 tangent frame at the motion (translation in the
    frame of the robot after the motion), with a floor so a zero motion stays invertible."""
    r1, t, r2 = decompose(delta)
    if t < _PURE_ROTATION_M:
        # a turn on the spot: the heading of a few mm of noise is no rot1
        r1, r2 = 0.0, float(delta[2])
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


def _odometry_cov_mc(
    delta: np.ndarray,
    rng: np.random.Generator,
    config: OdometryConfig = OdometryConfig(),
    samples: int = 500,
) -> np.ndarray:
    """The same covariance as ``_odometry_cov`` (Pose2 tangent frame at the motion, same floor)
    but by Monte Carlo over the four-parameter motion model, shared with the matching
    evaluation (``evaluation.matching.odometry_covariance_mc``).

    Why: first order is optimistic after big turns — over the four routes, the odometry
    between consecutive views has mean NEES 12.1 (3 DOF) on turns over 1 rad with it, 3.3 with
    this (3.5 against 2.9 over all steps). A turn on the spot keeps the first order, which is
    exact for it (the heading is linear in the noise)."""
    from diktiometric.evaluation.matching import odometry_covariance_mc

    if decompose(delta)[1] < _PURE_ROTATION_M:
        return _odometry_cov(delta, config)
    _, cov = odometry_covariance_mc(np.array([np.zeros(3), delta]), config, rng, samples)
    A = np.eye(3)
    c, s = math.cos(delta[2]), math.sin(delta[2])
    A[:2, :2] = [[c, s], [-s, c]]
    return A @ cov @ A.T + np.diag([1e-6, 1e-6, 1e-6])


def _odometry_cov_of(
    config: RouteConfig, odometry: OdometryConfig, rng: np.random.Generator
) -> Callable[[np.ndarray], np.ndarray]:
    """The factor graph's odometry covariance as ``config`` asks (``rng``: Monte Carlo's)."""
    if config.odometry_covariance == "first_order":
        return partial(_odometry_cov, config=odometry)
    return partial(_odometry_cov_mc, rng=rng, config=odometry, samples=config.odometry_mc_samples)


class _PlaceRun:
    """One place being built by the three methods side by side from the same views.

    ``tags`` maps a view's corner ids to the world vertex each stands for (None: no true
    corner, e.g. an ending or a spurious corner); a new corner of the place inherits the tag of
    the view corner that created it.
    """

    def __init__(
        self,
        first: LocalView,
        first_pose_true: np.ndarray,
        errs: dict[str, Errors],
        tags: dict[int, int | None],
        relations: bool = True,
        odometry_cov: Callable[[np.ndarray], np.ndarray] = _odometry_cov,
        locate: bool = True,
    ):
        self.relations = relations
        self.locate = locate
        self.odometry_cov = odometry_cov
        self.first_pose_true = first_pose_true
        self.errs = errs
        self.n_views = 1
        (w, t_w) = _timed(
            lambda: merge_wls(
                LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)), relations=relations
            )
        )
        (c, t_c) = _timed(
            lambda: merge_classical(LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)))
        )
        fg = FactorGraphPlace()
        (f, t_f) = _timed(
            lambda: fg.merge(first, [], np.zeros(3), view_index=first.index, relations=relations)
        )
        self.views = {"wls": w.view, "classical": c.view, "factor_graph": f.view}
        self.fg = fg
        self.vertex_of = {
            m: self._vertices({}, r.topology, tags)
            for m, r in (("wls", w), ("classical", c), ("factor_graph", f))
        }
        self.D = {"wls": np.zeros(3), "classical": np.zeros(3)}
        self.D_cov = np.zeros((3, 3))
        self.prev_index = first.index
        for m, t in (("wls", t_w), ("classical", t_c), ("factor_graph", t_f)):
            errs[m].time_ms.append(t)

    @staticmethod
    def _vertices(vertex_of: dict[int, int], topology, tags: dict[int, int | None]):
        out = dict(vertex_of)
        for v, n in topology.view_measured().items():
            if tags.get(v) is not None:
                out.setdefault(n, tags[v])
        return out

    def common(self, view: LocalView) -> list[tuple[int, int]]:
        """Ground-truth pairs of a synthetic view (its ids are world vertices)."""
        by_vertex = {v: n for n, v in self.vertex_of["wls"].items()}
        return [(by_vertex[c.id], c.id) for c in view.corners if c.id in by_vertex]

    def merge(
        self,
        view: LocalView,
        pairs: list[tuple[int, int]],
        displacement: Callable[[str, LocalView, np.ndarray], tuple[np.ndarray, np.ndarray]],
        odom_delta: np.ndarray,
        tags: dict[int, int | None],
        fg_guess: np.ndarray | None = None,
    ) -> None:
        """Merge one view by all three methods; ``displacement(method, E, T0)`` gives D and its
        covariance for the classical and WLS merges (the matcher's work, not timed)."""
        wls = partial(merge_wls, relations=self.relations)
        for m, fn in (("classical", merge_classical), ("wls", wls)):
            E = self.views[m]
            D, cov = displacement(m, E, compose(self.D[m], odom_delta))
            r, t = _timed(lambda E=E, fn=fn, D=D, cov=cov: fn(E, view, pairs, D, cov))
            self.D[m] = D
            if m == "wls":
                self.D_cov = cov
            self.views[m] = r.view
            self.vertex_of[m] = self._vertices(self.vertex_of[m], r.topology, tags)
            self.errs[m].time_ms.append(t)
        if fg_guess is None:
            fg_guess = compose(self.fg.graph.view_pose(self.prev_index), odom_delta)
        odo = (self.prev_index, odom_delta, self.odometry_cov(odom_delta))
        r, t = _timed(
            lambda: self.fg.merge(
                view,
                pairs,
                fg_guess,
                view_index=view.index,
                odometry=odo,
                relations=self.relations,
                locate=self.locate,
            )
        )
        self.views["factor_graph"] = r.view
        self.vertex_of["factor_graph"] = self._vertices(
            self.vertex_of["factor_graph"], r.topology, tags
        )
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
                        if o >= 0 and o in new_of:
                            walls.add(tuple(sorted((new_of[o], new_of[b]))))
                    if a >= 0 and c >= 0 and a in new_of and c in new_of:
                        tri.append((new_of[a], new_of[b], new_of[c]))
            self.errs[m].add_view(self.views[m], Truth(xy, tuple(sorted(walls)), tuple(tri)))


def _gt_displacement(
    method: str, E: LocalView, T0: np.ndarray, *, view: LocalView, pairs: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """D and its covariance from known pairs: the matcher's EKF estimate, without its search."""
    from diktiometric.lasmap.matching.ekf import estimate_displacement

    idx_p = {c.id: k for k, c in enumerate(E.corners)}
    idx_v = {c.id: k for k, c in enumerate(view.corners)}
    return estimate_displacement(
        E.corners_xy,
        E.corner_covs,
        view.corners_xy,
        view.corner_covs,
        [(idx_p[p], idx_v[v]) for p, v in pairs],
        T0,
    )


def _route_setup(world: World, rng: np.random.Generator, config):
    """What both route runners start from: the world's corners, a robot on the route's start
    and the odometry factor's covariance function."""
    from sensors.robot import SimRobot

    if len(world.route_xy) == 0:
        raise ConfigError(f"world {world.name!r} has no route")
    corners = world_corners(world)
    robot = SimRobot(world, rng)
    # the Monte Carlo covariances draw from their own generator, so they leave the scene's alone
    odo_cov = _odometry_cov_of(
        config, robot.config.odometry, np.random.default_rng(rng.integers(2**63))
    )
    return corners, robot, odo_cov


def run_route(
    world: World, rng: np.random.Generator, config: RouteConfig = RouteConfig()
) -> tuple[dict[str, Errors], int, int]:
    """Drive one world's route once and merge its views into places with all three methods.

    Returns the errors per method, the number of places and of merges.
    """
    from sensors.robot import drive_route

    corners, robot, odo_cov = _route_setup(world, rng, config)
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
                place.merge(
                    view,
                    pairs,
                    partial(_gt_displacement, view=view, pairs=pairs),
                    between(prev_odom, obs.odom_pose),
                    {c.id: c.id for c in view.corners},
                )
                n_merges += 1
                prev_odom = obs.odom_pose
                continue
            place.close(corners[0], corners)
        place = _PlaceRun(
            view,
            obs.true_pose,
            errs,
            {c.id: c.id for c in view.corners},
            config.relations,
            odo_cov,
            config.locate_views,
        )
        n_places += 1
        prev_odom = obs.odom_pose
    if place is not None:
        place.close(corners[0], corners)
    return errs, n_places, n_merges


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


def run_route_features(
    world: World,
    rng: np.random.Generator,
    config: RouteConfig = RouteConfig(),
    truth_radius_m: float = 0.15,
) -> tuple[dict[str, Errors], int, int]:
    """Like ``run_route`` but with the real pipeline: views from
    ``diktiometric.lasmap.features.extract_local_view`` on the simulated scans, pairs and D from
    ``diktiometric.lasmap.matching.matcher.match_views`` against the paper-WLS place (the same pairs
    and D go to all three merges; the factor graph uses D only as a starting value, with
    odometry as its factor). A refused match starts a new place. Only real corners within
    ``truth_radius_m`` of a world vertex are scored."""
    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.lasmap.matching.matcher import match_views
    from sensors.robot import drive_route

    corners, robot, odo_cov = _route_setup(world, rng, config)
    errs = {m: Errors() for m in METHODS}
    place: _PlaceRun | None = None
    prev_odom = None
    n_places = n_merges = 0
    for k, (obs, _) in enumerate(drive_route(robot, world.route_xy)):
        view = extract_local_view(obs.scan, index=k, stamp_s=obs.stamp_s)
        tags = truth_tags(view, obs.true_pose, corners[0], truth_radius_m)
        if place is not None:
            odom = between(prev_odom, obs.odom_pose)
            prior = compose(place.D["wls"], odom)
            R = np.eye(3)
            R[:2, :2] = [
                [math.cos(prior[2]), -math.sin(prior[2])],
                [math.sin(prior[2]), math.cos(prior[2])],
            ]
            prior_cov = R @ _odometry_cov(odom) @ R.T + place.D_cov
            match = match_views(view, place.views["wls"], prior, prior_cov)
            if match.matched and place.n_views < config.max_views_per_place:
                D, cov = match.T_place_view, match.cov
                place.merge(
                    view,
                    [tuple(map(int, p)) for p in match.pairs],
                    lambda m, E, T0, D=D, cov=cov: (D, cov),
                    odom,
                    tags,
                    fg_guess=D,
                )
                n_merges += 1
                prev_odom = obs.odom_pose
                continue
            place.close(corners[0], corners)
            place = None
        prev_odom = obs.odom_pose
        if len(view.real_corners()) < config.min_corners:
            continue
        place = _PlaceRun(
            view, obs.true_pose, errs, tags, config.relations, odo_cov, config.locate_views
        )
        n_places += 1
    if place is not None:
        place.close(corners[0], corners)
    return errs, n_places, n_merges


def run_routes(
    worlds: Sequence[World],
    trials: int,
    rng: np.random.Generator,
    config: RouteConfig = RouteConfig(),
    source: str = "synthetic",
) -> dict:
    """Monte Carlo over the routes: each trial drives every world once with fresh noise.

    ``source``: ``"synthetic"`` (corner views from the world, ground-truth association) or
    ``"features"`` (extracted views and the matcher)."""
    runner = {"synthetic": run_route, "features": run_route_features}.get(source)
    if runner is None:
        raise ConfigError(f"route source must be 'synthetic' or 'features', got {source!r}")
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    total = {m: Errors() for m in METHODS}
    per_world = {}
    for world in worlds:
        acc = {m: Errors() for m in METHODS}
        places = merges = 0
        for _ in range(trials):
            errs, p, n = runner(world, rng, config)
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
    out["source"] = source
    out["config"] = asdict(config)
    return out


# ---------------------------------------------------------------------------------------------
# The whole comparison and its table

# "Well under": the paper's claim counts as holding when the WLS's orthogonality deviation is
# under half the classical fusion's.
CLAIM_RATIO = 0.5


def compare_merges(
    trials: int,
    seed: int,
    route_trials: int,
    worlds: Sequence[World],
    fig2_config: Fig2Config = Fig2Config(),
    route_config: RouteConfig = RouteConfig(),
    feature_trials: int = 0,
) -> dict:
    """Both set-ups, seeded, and the verdicts the issue asks for (the ``summary.json`` doc).

    ``feature_trials`` > 0 adds (b′): the routes again with extracted views and the matcher."""
    rng = np.random.default_rng(seed)
    seeds = rng.integers(2**63, size=3)
    fig2 = run_fig2(trials, np.random.default_rng(seeds[0]), fig2_config)
    routes = (
        run_routes(worlds, route_trials, np.random.default_rng(seeds[1]), route_config)
        if route_trials > 0 and worlds
        else None
    )
    features = (
        run_routes(
            worlds, feature_trials, np.random.default_rng(seeds[2]), route_config, "features"
        )
        if feature_trials > 0 and worlds
        else None
    )
    verdicts = {}
    cl, w = fig2["classical"]["orthogonality_deg"]["mean"], fig2["wls"]["orthogonality_deg"]["mean"]
    verdicts["paper_claim_orthogonality"] = {
        "holds": bool(w < CLAIM_RATIO * cl),
        "wls_deg": w,
        "classical_deg": cl,
        "ratio": w / cl if cl else None,
    }
    for name, doc in (("fig2", fig2), ("routes", routes), ("features", features)):
        if doc is None:
            continue
        fg, wl = doc["factor_graph"], doc["wls"]
        verdicts[f"{name}_factor_graph_at_least_as_accurate"] = {
            "holds": bool(fg["rmse_m"] <= wl["rmse_m"] * (1 + 1e-3)),
            "factor_graph_rmse_m": fg["rmse_m"],
            "wls_rmse_m": wl["rmse_m"],
        }
        verdicts[f"{name}_nees_in_interval"] = {m: doc[m]["nees_in_interval"] for m in METHODS}
    return {
        "seed": seed,
        "trials": trials,
        "route_trials": route_trials,
        "feature_trials": feature_trials,
        "fig2": fig2,
        "routes": routes,
        "features": features,
        "verdicts": verdicts,
    }


def _row(name: str, s: dict) -> str:
    def f(x, scale=1.0, nd=3):
        return "–" if x is None else f"{x * scale:.{nd}f}"

    lo, hi = s["nees_interval_95"]
    honest = "yes" if s["nees_in_interval"] else "no"
    return (
        f"| {name} | {f(s['rmse_m'], 100, 2)} | {f(s['angle_error_deg']['mean'])} | "
        f"{f(s['orthogonality_deg']['mean'])} | {f(s['anees'], nd=2)} "
        f"[{f(lo, nd=2)}, {f(hi, nd=2)}] {honest} | {f(s['time_per_merge_ms']['median'], nd=2)} |"
    )


_HEADER = (
    "| method | corner RMSE (cm) | corner angle error (deg, mean) | orthogonality deviation "
    "(deg, mean) | ANEES [95 % interval] honest? | time per merge (ms, median) |\n"
    "|---|---|---|---|---|---|"
)

_NAMES = {
    "classical": "classical EKF fusion (Fig. 2.b)",
    "wls": "paper WLS, internal relations (Fig. 2.c)",
    "factor_graph": "factor graph, iSAM2 (Fig. 2.d)",
    "wls_paper_literal": "paper WLS literal: 1 step, widths as distances",
    "factor_graph_cpp": "factor graph, widths as distances (all C++)",
    "extended_view_before": "old extended view E (before merging)",
}


def table_markdown(summary: dict) -> str:
    """``table.md``: both set-ups and the verdicts, in words and numbers."""
    fig2, routes, v = summary["fig2"], summary["routes"], summary["verdicts"]
    lines = [
        "# compare-merge",
        "",
        f"seed {summary['seed']}; (a) {summary['trials']} trials; "
        f"(b) {summary['route_trials']} trials per route; "
        f"(b′) {summary.get('feature_trials', 0)} trials per route.",
        "",
        "## (a) the paper's Fig. 2 set-up",
        "",
        "Orthogonal walls (an L-shaped room, 6 corners), widths measured to "
        f"{math.degrees(fig2['config']['sigma_width_rad']):.2f}°, the extended view's corners off "
        f"by σ {fig2['config']['sigma_place_m'] * 100:.1f} cm (edges only roughly parallel), "
        f"D off by σ {fig2['config']['sigma_D_xy_m'] * 100:.1f} cm / "
        f"{math.degrees(fig2['config']['sigma_D_theta_rad']):.1f}°.",
        "",
        _HEADER,
    ]
    for m in ("extended_view_before", *METHODS, *VARIANTS):
        lines.append(_row(_NAMES[m], fig2[m]))
    c = v["paper_claim_orthogonality"]
    lines += [
        "",
        "**The paper's claim** (with internal relations, walls stay orthogonal): "
        + ("**holds**" if c["holds"] else "**refuted**")
        + f" — WLS {c['wls_deg']:.3f}° against classical {c['classical_deg']:.3f}° "
        f"(ratio {c['ratio']:.3f}; 'well under' means below {CLAIM_RATIO}).",
    ]
    features = summary.get("features")
    for name, doc, key in (
        ("(a)", fig2, "fig2"),
        ("(b)", routes, "routes"),
        ("(b′)", features, "features"),
    ):
        if doc is None:
            continue
        a = v[f"{key}_factor_graph_at_least_as_accurate"]
        n = v[f"{key}_nees_in_interval"]
        lines.append(
            f"\n**{name} factor graph at least as accurate as the paper's WLS**: "
            + ("yes" if a["holds"] else "no")
            + f" (RMSE {a['factor_graph_rmse_m'] * 100:.2f} cm against "
            f"{a['wls_rmse_m'] * 100:.2f} cm). NEES in its 95 % interval: "
            + ", ".join(f"{m} {'yes' if ok else 'no'}" for m, ok in n.items())
            + "."
        )
    sections = (
        (
            routes,
            "## (b) views along the built-in routes",
            "Synthetic corner views of the world's corners along each route (ground-truth "
            "association; D for classical and WLS from the matcher's EKF estimate on the pairs, "
            "odometry for the factor graph).",
        ),
        (
            features,
            "## (b′) the same routes with the real pipeline",
            "Views extracted from the simulated scans (`features.extract_local_view`), pairs and "
            "D from `matching.match_views` against the WLS place (the same for all three "
            "merges; the factor graph takes D only as a starting value and odometry as its "
            "factor). Only real corners within 15 cm of a world corner are scored. The views' "
            "internal relations come from the same line fits as their corners (correlated).",
        ),
    )
    for doc_routes, title, text in sections:
        if doc_routes is None:
            continue
        lines += ["", title, "", text, "", _HEADER]
        for m in METHODS:
            lines.append(_row(_NAMES[m] + ", all routes", doc_routes[m]))
        for wname, doc in doc_routes["worlds"].items():
            lines += [
                "",
                f"### {wname}: {doc['places']} places, {doc['merges']} merges",
                "",
                _HEADER,
            ]
            for m in METHODS:
                lines.append(_row(_NAMES[m], doc[m]))
    lines += [
        "",
        "ANEES: mean over corners of eᵀP⁻¹e (2 DOF) with P the covariance the method reports; "
        "the interval is χ²(2M)/M at 2.5 % and 97.5 % for M corner samples (corners of one "
        "trial are correlated, so the interval is a little narrow).",
        "",
    ]
    return "\n".join(lines)
