"""Offline refinement of a logged run: every keyframe re-registered at the optimised estimate.

The network of places fixes place frames from the arcs and loops the online mapping found;
inside a place the views stay at their tracked D, and loops are only sought where the gates
of a *new* place let them. Offline, with the whole run optimised, every keyframe can be looked
at again from where it now stands:

1. **Sequential**: each keyframe's scan registered against the points of the ``window``
   keyframes before it, drawn in the frame of the one just before at the current estimate
   (``lasmap.matching.scan_to_map``, from the estimate's relative pose);
2. **Overlap**: each keyframe registered against a short stretch (``partner_half`` either
   side) of every older keyframe within ``radius_m`` of it under the estimate and at least
   ``min_gap`` keyframes back — not only the loops the online gates found. At most
   ``max_partners`` stretches per keyframe, the nearest first, ``2 partner_half + 1``
   keyframes apart so each is a different pass.
3. A registration is kept only if it agrees with the estimate as far as the estimate is known
   (``gate="marginal"``): the fit's offset from the estimated ``T_source_target``, under the
   joint marginal of the two keyframes (the keyframe graph linearised at the estimate,
   ``graph.network.PlaceNetwork.relative_batch``, scaled by ``marginal_cov_scale``) plus the
   fit's own covariance, within χ²(3) ``gate_chi2``, and never beyond ``max_gate_m`` /
   ``max_gate_rad``. Two keyframes a long corridor apart, joined only by far loops, get a wide
   gate; two that many fits already tie, a tight one (an alias lands outside it). The
   sequential fits are gated under the graph of the odometry, the network's arcs and the
   previous round's kept pairs; the overlaps under that graph with this round's sequential fits
   in place of the previous ones, so the gates shrink as the rounds converge (the fit itself
   starts from the estimate with the registration's own correspondence gates: from 1 m,
   measured, it did worse on aces). ``gate="fixed"``: within ``gate_m`` / ``gate_rad`` of the
   estimate whatever its uncertainty. A corridor's fit is kept with the scan's own information:
   weak along the corridor, so the odometry and the other pairs hold that direction (dropping
   it outright was worse, measured in docs/mapping.md).
4. A pose graph over the keyframes: the odometric increment between consecutive keyframes
   (the mapping's odometry model, known inliers), the network's kept loop arcs between the
   keyframes that opened their places (without them a closure the tight gate of step 3 does
   not find again would be lost, and the map would spring back towards its open shape), and
   every kept registration as a ``BetweenFactorPose2`` (covariance scaled by ``cov_scale``,
   floored), solved by graduated non-convexity (``graph.network.PlaceNetwork`` with the
   keyframes as its nodes; loops and registrations are GNC's outlier candidates). Then again
   from the new estimate (``iterations``).

A recorded observation that is not a keyframe follows its keyframe rigidly: its pose is moved
by the same correction. Poses ``[x, y, theta]`` (metres, radians); covariances of registered
pairs in gtsam's tangent form, the odometry's in the additive form converted by
``diktiometric.map.se2``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from diktiometric.lasmap.features import extract_local_view
from diktiometric.lasmap.matching.scan_to_map import PlaceMap as PointMap
from diktiometric.lasmap.matching.scan_to_map import ScanToMapConfig, register_scan
from diktiometric.map import se2
from graph.network import PlaceNetwork
from sensors.errors import ConfigError
from sensors.geometry import between, compose, inverse, transform_points, wrap_angle

# A fit with a smaller information ratio is counted as a corridor's (the mapping's tracking
# fit calls it degenerate: ScanToMapConfig.min_information_ratio).
CORRIDOR_RATIO = ScanToMapConfig().min_information_ratio


@dataclass(frozen=True)
class RefineConfig:
    """The refinement's settings (metres, radians)."""

    enabled: bool = True
    iterations: int = 2
    window: int = 3  # keyframes before one whose points its sequential fit is registered on
    radius_m: float = 3.0  # older keyframes this close under the estimate are tried
    min_gap: int = 10  # ... when at least this many keyframes back (nearer: the window's)
    max_partners: int = 2
    partner_half: int = 2  # a partner's stretch: its keyframes this many either side
    # "marginal": the fit's Mahalanobis distance from the estimate under the two keyframes'
    # joint marginal (scaled, as the loop closure's chain_cov_scale) plus the fit's
    # covariance, within gate_chi2 (χ²(3) 99.9 %), never beyond max_gate_m / max_gate_rad.
    # "fixed": within gate_m / gate_rad of the estimate. Fixed gates 1 m / 10° halved aces'
    # ATE but let aliased fits bend intel-raw (docs/mapping.md).
    gate: str = "marginal"
    gate_chi2: float = 16.27
    marginal_cov_scale: float = 5.0
    max_gate_m: float = 1.0
    max_gate_rad: float = float(np.deg2rad(10.0))
    gate_m: float = 0.3
    gate_rad: float = float(np.deg2rad(5.0))
    # Registration: the mapping's loop settings, a corridor's fit kept.
    registration: ScanToMapConfig = ScanToMapConfig(
        gates_m=(0.5, 0.25, 0.1),
        min_inlier_fraction=0.5,
        max_rmse_m=0.05,
        min_information_ratio=0.0,
    )
    # A fit's covariance assumes independent residuals; neighbouring ones are not (variance
    # scale), and no fit is trusted beyond the floor.
    cov_scale: float = 5.0
    # The network's arcs in the keyframe graph, their covariances scaled (variance). 5, as the
    # loop closure judges them, did better on intel but worse on aces seed 1 and the office
    # (docs/mapping.md).
    network_cov_scale: float = 1.0
    floor_sigmas: tuple[float, float, float] = (0.01, 0.01, float(np.deg2rad(0.25)))
    point_cell_m: float = 0.05

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.window < 1 or self.max_partners < 0:
            raise ConfigError("RefineConfig: iterations and window >= 1, max_partners >= 0")
        if self.partner_half < 0 or self.min_gap <= self.window:
            raise ConfigError("RefineConfig: partner_half >= 0 and min_gap > window")
        if not (self.radius_m > 0 and self.gate_m > 0 and self.gate_rad > 0):
            raise ConfigError("RefineConfig: radius_m, gate_m and gate_rad must be positive")
        if not (self.cov_scale >= 1.0 and self.network_cov_scale >= 1.0):
            raise ConfigError("RefineConfig: cov_scale and network_cov_scale must be >= 1")
        if self.gate not in ("marginal", "fixed"):
            raise ConfigError(f"RefineConfig.gate must be marginal or fixed, got {self.gate!r}")
        if not (self.gate_chi2 > 0 and self.max_gate_m > 0 and self.max_gate_rad > 0):
            raise ConfigError("RefineConfig: gate_chi2, max_gate_m, max_gate_rad must be > 0")
        if self.marginal_cov_scale <= 0:
            raise ConfigError("RefineConfig.marginal_cov_scale must be positive")


@dataclass(frozen=True)
class Pair:
    """A kept registration: keyframe ``target`` (position in the keyframe list) in the frame of
    keyframe ``source``, ``T_source_target`` with its tangent covariance; ``kind`` is
    ``sequential`` or ``overlap`` (for the network's arcs ``arc`` or ``loop``);
    ``information_ratio``: the fit's smallest over largest translational information (a
    corridor's is near 0)."""

    source: int
    target: int
    T_source_target: np.ndarray
    cov: np.ndarray
    kind: str
    information_ratio: float


@dataclass
class RefineResult:
    """Refined ``T_world_key`` of every keyframe (in the order given), what each round added
    and kept, and the time spent (wall and CPU seconds)."""

    poses: np.ndarray
    pairs: list[Pair] = field(repr=False)
    rejected: set[int] = field(repr=False)  # indices in ``pairs`` GNC gave weight < 0.5
    rounds: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    # Kept overlap pairs between keyframes of two places no arc of the network joins: the
    # links the online loop closure did not find (filled by refine_mapped).
    new_links: int | None = None

    def summary(self) -> dict:
        def count(kind: str, corridor: bool | None = None, rejected: bool | None = None):
            return sum(
                1
                for k, p in enumerate(self.pairs)
                if p.kind == kind
                and (corridor is None or (p.information_ratio < CORRIDOR_RATIO) == corridor)
                and (rejected is None or (k in self.rejected) == rejected)
            )

        return {
            "keyframes": len(self.poses),
            "sequential": count("sequential"),
            "sequential_corridor": count("sequential", corridor=True),
            "overlap": count("overlap"),
            "overlap_corridor": count("overlap", corridor=True),
            "rejected_sequential": count("sequential", rejected=True),
            "rejected_overlap": count("overlap", rejected=True),
            "overlap_between_unjoined_places": self.new_links,
            "rounds": self.rounds,
            "wall_time_s": round(self.wall_s, 3),
            "cpu_time_s": round(self.cpu_s, 3),
        }


def refine(
    T_world_key: np.ndarray,
    points_key: list[np.ndarray],
    odom_key: np.ndarray,
    odometry_cov,
    config: RefineConfig = RefineConfig(),
    network: list[Pair] = (),
) -> RefineResult:
    """Refine keyframe poses (see the module docstring).

    ``T_world_key`` (N, 3): the optimised estimate; ``points_key``: each keyframe's echo points
    (robot frame); ``odom_key`` (N, 3): its odometric pose; ``odometry_cov(delta)``: the 3×3
    covariance (additive form) of an odometric increment ``T_prev_next``; ``network``: the
    network's arcs between keyframes (kind ``arc``: known inliers; ``loop``: GNC candidates),
    in every round's graph.
    """
    t0, c0 = time.perf_counter(), time.process_time()
    poses = np.asarray(T_world_key, float).reshape(-1, 3).copy()
    odom = np.asarray(odom_key, float).reshape(-1, 3)
    if len(points_key) != len(poses) or len(odom) != len(poses):
        raise ConfigError("refine: one pose, one scan and one odometric pose a keyframe")
    network = list(network)
    pairs: list[Pair] = []
    rejected: set[int] = set()
    rounds = []
    for _ in range(config.iterations):
        if len(poses) < 2:
            break
        tried = {"sequential": 0, "overlap": 0}
        held = [p for k, p in enumerate(pairs) if k not in rejected]
        seq_queries = [(i - 1, i) for i in range(1, len(poses))]
        seq_covs, seq_s = _marginals(poses, odom, held, odometry_cov, network, seq_queries, config)
        seq = _sequential(poses, points_key, config, tried, seq_covs)
        ovl_queries = _overlap_partners(poses, config)
        given = seq + [p for p in held if p.kind == "overlap"]
        ovl_covs, ovl_s = _marginals(poses, odom, given, odometry_cov, network, ovl_queries, config)
        marginal_s = seq_s + ovl_s
        ovl = _overlaps(poses, points_key, config, tried, ovl_queries, ovl_covs)
        pairs = seq + ovl
        poses, rejected, error = _solve(poses, odom, pairs, odometry_cov, network)
        rounds.append(
            {
                "tried": tried,
                "kept": {k: sum(1 for p in pairs if p.kind == k) for k in tried},
                "rejected": len(rejected),
                "error_initial": error[0],
                "error_final": error[1],
                "marginals_cpu_s": round(marginal_s, 3),
            }
        )
    return RefineResult(
        poses,
        pairs,
        rejected,
        rounds,
        time.perf_counter() - t0,
        time.process_time() - c0,
    )


def _cloud(poses, points_key, members, frame: int, cell_m: float) -> PointMap:
    """The points of keyframes ``members`` in the frame of keyframe ``frame``."""
    cloud = PointMap(cell_m)
    T_frame_world = inverse(poses[frame])
    for k in members:
        cloud.add(transform_points(compose(T_frame_world, poses[k]), points_key[k]))
    return cloud


def within_gate(
    e: np.ndarray, cov_fit: np.ndarray, cov_relative: np.ndarray | None, c: RefineConfig
) -> bool:
    """Whether a fit ``e`` = ``T_pred⁻¹ T_fit`` off the estimate is kept: under the fixed gate
    (``cov_relative`` None), within ``gate_m`` / ``gate_rad``; else within ``max_gate_m`` /
    ``max_gate_rad`` and χ²(3) ``gate_chi2`` under the scaled joint marginal of the relative
    pose plus the fit's covariance (see the module docstring)."""
    e = np.array([e[0], e[1], wrap_angle(e[2])], float)
    if cov_relative is None:
        return bool(np.hypot(e[0], e[1]) <= c.gate_m and abs(e[2]) <= c.gate_rad)
    if np.hypot(e[0], e[1]) > c.max_gate_m or abs(e[2]) > c.max_gate_rad:
        return False
    S = c.marginal_cov_scale * np.asarray(cov_relative, float) + np.asarray(cov_fit, float)
    return bool(e @ np.linalg.solve(S, e) <= c.gate_chi2)


def _register(
    poses,
    points_key,
    i: int,
    frame: int,
    cloud,
    kind: str,
    c: RefineConfig,
    cov_relative: np.ndarray | None = None,
):
    """Keyframe ``i`` registered on ``cloud`` (frame of keyframe ``frame``) from the estimate;
    the kept pair or None. ``cov_relative``: the joint marginal's covariance of the estimated
    ``T_frame_i`` (None under the fixed gate)."""
    T_pred = between(poses[frame], poses[i])
    res = register_scan(points_key[i], cloud, T_pred, c.registration)
    if not res.accepted or not res.converged or res.cov is None:
        return None
    floor = np.square(np.asarray(c.floor_sigmas, float))
    cov = se2.symmetrise(res.cov * c.cov_scale, floor)
    if not within_gate(between(T_pred, res.T_place_scan), cov, cov_relative, c):
        return None
    return Pair(frame, i, res.T_place_scan, cov, kind, float(res.information_ratio))


def _marginals(poses, odom, given: list[Pair], odometry_cov, network, queries, c: RefineConfig):
    """The gate's relative covariance of each ``(source, target)`` of ``queries`` in the
    keyframe graph of the odometry, the network's arcs and ``given`` pairs (None each under the
    fixed gate), and the CPU seconds they took."""
    if c.gate == "fixed" or not queries:
        return [None] * len(queries), 0.0
    c0 = time.process_time()
    net, _ = _keyframe_graph(poses, odom, given, odometry_cov, network)
    covs = [cov for _, cov in net.relative_batch(queries, dict(enumerate(poses)))]
    return covs, time.process_time() - c0


def _sequential(poses, points_key, c: RefineConfig, tried: dict, covs) -> list[Pair]:
    """Each keyframe against the ``window`` before it (``covs``: the gate's relative
    covariance of each ``(i - 1, i)``)."""
    out = []
    for i, cov_relative in zip(range(1, len(poses)), covs, strict=True):
        members = range(max(0, i - c.window), i)
        cloud = _cloud(poses, points_key, members, i - 1, c.point_cell_m)
        tried["sequential"] += 1
        p = _register(poses, points_key, i, i - 1, cloud, "sequential", c, cov_relative)
        if p is not None:
            out.append(p)
    return out


def _overlaps(poses, points_key, c: RefineConfig, tried: dict, queries, covs) -> list[Pair]:
    """Each keyframe ``i`` registered on the stretch round its partner ``j``, for each
    ``(j, i)`` of ``queries`` (``covs``: the gate's relative covariances)."""
    out = []
    clouds: dict[tuple[int, int, int], PointMap] = {}  # neighbours share a partner's stretch
    for (j, i), cov_relative in zip(queries, covs, strict=True):
        lo, hi = max(0, j - c.partner_half), min(i - c.min_gap, j + c.partner_half)
        cloud = clouds.get((lo, hi, j))
        if cloud is None:
            cloud = clouds[lo, hi, j] = _cloud(
                poses, points_key, range(lo, hi + 1), j, c.point_cell_m
            )
        tried["overlap"] += 1
        p = _register(poses, points_key, i, j, cloud, "overlap", c, cov_relative)
        if p is not None:
            out.append(p)
    return out


def _overlap_partners(poses, c: RefineConfig) -> list[tuple[int, int]]:
    """``(partner, keyframe)`` pairs: each keyframe's up to ``max_partners`` nearest older
    stretches within ``radius_m``."""
    if c.max_partners == 0 or len(poses) <= c.min_gap:
        return []
    n = len(poses)
    tree = cKDTree(poses[:, :2])
    out = []
    for i in range(c.min_gap, n):
        near = np.array(tree.query_ball_point(poses[i, :2], c.radius_m), int)
        near = near[near <= i - c.min_gap]
        if not len(near):
            continue
        d_m = np.hypot(*(poses[near, :2] - poses[i, :2]).T)
        near = near[np.lexsort((near, d_m))].tolist()  # nearest first, then the older
        chosen: list[int] = []
        for j in near:
            if all(abs(j - k) > 2 * c.partner_half for k in chosen):
                chosen.append(j)
            if len(chosen) == c.max_partners:
                break
        out.extend((j, i) for j in chosen)
    return out


def _solve(poses, odom, pairs: list[Pair], odometry_cov, network: list[Pair]):
    """The keyframe pose graph solved by GNC: new poses, the rejected pairs' indices, and the
    graph's error before and after."""
    net, first_pair = _keyframe_graph(poses, odom, pairs, odometry_cov, network)
    sol = net.solve_batch("gnc")
    new = np.array([sol.poses[k] for k in range(len(poses))])
    rejected = {k - first_pair for k, w in sol.loop_weights.items() if w < 0.5 and k >= first_pair}
    return new, rejected, (round(sol.error_initial, 3), round(sol.error_final, 3))


def _keyframe_graph(poses, odom, pairs: list[Pair], odometry_cov, network: list[Pair]):
    """The keyframe pose graph (odometry, the network's arcs, ``pairs``) and the index of its
    first pair's arc."""
    net = PlaceNetwork()
    for k, T in enumerate(poses):
        net.add_place(k, T)
    for k in range(1, len(poses)):
        delta = between(odom[k - 1], odom[k])
        cov = se2.to_tangent(delta, se2.symmetrise(odometry_cov(delta)))
        net.add_arc(k - 1, k, delta, cov)
    for p in network:
        net.add_arc(p.source, p.target, p.T_source_target, p.cov, loop=p.kind == "loop")
    first_pair = len(net.arcs)
    for p in pairs:
        net.add_arc(p.source, p.target, p.T_source_target, p.cov, loop=True)
    return net, first_pair


def follow_keyframes(
    T_world_robot: np.ndarray, keyframe: list[bool], T_world_key_new: np.ndarray
) -> np.ndarray:
    """Every recorded pose moved with its keyframe: a keyframe takes its refined pose, an
    observation after it the same correction ``T_new T_old⁻¹`` applied on the left of its own
    pose relative to that keyframe (``T_world_key_new`` in keyframe order)."""
    old = np.asarray(T_world_robot, float).reshape(-1, 3)
    out = old.copy()
    k = -1
    T_key_old = T_key_new = None
    for n, is_key in enumerate(keyframe):
        if is_key:
            k += 1
            T_key_old, T_key_new = old[n], T_world_key_new[k]
            out[n] = T_key_new
        elif T_key_old is not None:
            out[n] = compose(T_key_new, between(T_key_old, old[n]))
    if k + 1 != len(T_world_key_new):
        raise ConfigError(f"follow_keyframes: {k + 1} keyframes, {len(T_world_key_new)} poses")
    return out


def refine_mapped(mapper, observations, config: RefineConfig = RefineConfig()):
    """Refine a mapped run: its keyframes' scans (their local views' echo points, robot frame)
    from ``observations``, their poses from ``mapper`` after its offline solve. Returns every
    recorded observation's refined ``T_world_robot`` and the :class:`RefineResult`, or
    ``(None, reason)`` when it cannot run (a keyframe whose scan is not in ``observations``:
    a map continued from another log)."""
    traj = mapper.trajectory
    by_index = {o.index: o for o in observations if o.scan is not None}
    keys = [i for i, k in zip(traj.indices, traj.keyframe, strict=True) if k]
    missing = [i for i in keys if i not in by_index]
    if missing:
        return None, f"{len(missing)} keyframe scan(s) not in this log (first index {missing[0]})"
    poses_all = mapper.poses_world()
    at_key = np.flatnonzero(np.asarray(traj.keyframe, bool))
    features = mapper.config.features
    points = [extract_local_view(by_index[i].scan, features, index=i).points_xy for i in keys]
    odom = np.array([by_index[i].odom_pose for i in keys], float).reshape(-1, 3)
    place_of = [traj.place_ids[n] for n in at_key]
    network = _network_arcs(mapper, keys, config.network_cov_scale)
    result = refine(poses_all[at_key], points, odom, mapper.config.odometry_cov, config, network)
    joined = {frozenset((a.source, a.target)) for a in mapper.map.arcs}
    result.new_links = sum(
        1
        for k, p in enumerate(result.pairs)
        if p.kind == "overlap"
        and k not in result.rejected
        and place_of[p.source] != place_of[p.target]
        and frozenset((place_of[p.source], place_of[p.target])) not in joined
    )
    return follow_keyframes(poses_all, traj.keyframe, result.poses), result


def _network_arcs(mapper, keys: list[int], cov_scale: float) -> list[Pair]:
    """The network's arcs (sequential, and loops the robust solve kept) as pairs between the
    keyframes that opened their places (a place's frame is its first view's), covariances
    scaled by ``cov_scale``: the refinement adds to the network's closures, never drops one
    its own tight gate does not find again."""
    position = {i: k for k, i in enumerate(keys)}
    opened = {p.id: position[p.keyframes[0]] for p in mapper.map.places.values()}
    out = []
    for k, a in enumerate(mapper.map.arcs):
        if k not in mapper.map.rejected_loops:
            cov = se2.to_tangent(a.T_source_target, a.cov) * cov_scale
            s, t = opened[a.source], opened[a.target]
            kind = "loop" if a.loop else "arc"
            out.append(Pair(s, t, np.asarray(a.T_source_target, float), cov, kind, 1.0))
    return out
