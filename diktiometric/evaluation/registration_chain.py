"""The registration experiment: a logged run's keyframes chained by one registration method,
optionally closed into loops and optimised over place frames, measured against a reference.

Methods (``ChainConfig.method``), each kept runnable for a reproducible comparison:

* ``odometry`` — the keyframes' odometric increments alone;
* ``corners-icp`` — the paper's corner self-location between consecutive keyframes (with the
  odometric prior to break ties), scan-to-scan ICP (``icp_register``) where corners refuse,
  odometry where both refuse;
* ``scan-to-place`` — every keyframe registered against the current place's accumulated points
  (:func:`~diktiometric.lasmap.matching.scan_to_map.register_scan`), from the odometric prior;
  a place is bounded in extent (``place_extent_m`` from its origin, or ``place_max_keyframes``);
  a new place starts at the keyframe that leaves it, seeded with the old place's points within
  ``seed_radius_m`` (so tracking never starts from an empty map), joined by an arc holding the
  registered pose and its covariance. A fit that is refused or does not converge ends the
  place too (``new_place_on_doubt``, the paper's rule that a view which cannot self-locate
  starts a new place): the keyframe is placed by odometry and starts an unseeded place, so a
  slip becomes an arc the loops can correct instead of a distortion inside a rigid place.

With ``loop_closure`` a place that is left is registered against the older places whose
centres lie within ``loop_gate_m`` of its own (current estimate; places fewer than
``loop_min_gap`` apart in the chain share seeded points and are skipped), and each accepted
registration becomes a loop arc. The place frames are then optimised by a pose
graph (``graph.network.PlaceNetwork``'s batch Levenberg–Marquardt with a Cauchy kernel on
loop arcs, re-run after each accepted closure so the next gate sees a corrected map).

Poses ``[x, y, theta]`` in metres and radians; the world frame is the first place's.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from diktiometric.evaluation.trajectory import TrajectoryErrors, trajectory_errors
from diktiometric.lasmap.matching.scan_to_map import PlaceMap, ScanToMapConfig, register_scan
from diktiometric.map.keyframes import (
    Keyframe,
    KeyframeConfig,
    poses_of_all_scans,
    select_keyframes,
)
from graph.network import PlaceNetwork
from sensors.errors import ConfigError
from sensors.geometry import between, compose, inverse, transform_points
from sensors.types import Observation

log = logging.getLogger(__name__)

METHODS = ("odometry", "corners-icp", "scan-to-place")


@dataclass(frozen=True)
class OdometryModel:
    """Odometry's σ per step: a floor plus a share of the motion (m, rad)."""

    sigma_xy_m: float = 0.05
    sigma_xy_per_m: float = 0.2
    sigma_theta_rad: float = float(np.deg2rad(2.0))
    sigma_theta_per_rad: float = 0.2

    def cov(self, T_increment: np.ndarray) -> np.ndarray:
        d = float(np.hypot(T_increment[0], T_increment[1]))
        sxy = self.sigma_xy_m + self.sigma_xy_per_m * d
        sth = self.sigma_theta_rad + self.sigma_theta_per_rad * abs(float(T_increment[2]))
        return np.diag([sxy**2, sxy**2, sth**2])


@dataclass(frozen=True)
class ChainConfig:
    """What the experiment runs; see the module docstring."""

    method: str = "scan-to-place"
    keyframes: KeyframeConfig = KeyframeConfig()
    registration: ScanToMapConfig = ScanToMapConfig()
    odometry: OdometryModel = OdometryModel()
    use_odometry_prior: bool = False  # add the odometry as a Gaussian term to the registration
    voxel_m: float = 0.05
    normal_neighbours: int = 8
    map_rebuild_fraction: float = 0.0  # PlaceMap.rebuild_fraction
    place_extent_m: float = 8.0
    place_max_keyframes: int = 0  # 0: unbounded
    new_place_on_doubt: bool = True  # a refused or unconverged fit starts an unseeded place
    seed_radius_m: float = 8.0
    loop_closure: bool = False
    loop_gate_m: float = 4.0
    loop_min_gap: int = 3
    loop_voxel_m: float = 0.1
    loop_registration: ScanToMapConfig = ScanToMapConfig(
        gates_m=(1.0, 0.5, 0.25, 0.1), min_inlier_fraction=0.5, max_rmse_m=0.05
    )
    loop_kernel_c: float = 1.0  # Cauchy scale on a loop arc's whitened residual
    loop_cov_inflation: float = 10.0  # a map-to-map fit's residuals are far from independent
    # A chain arc (place to next place) is as uncertain as the drift over the path driven in
    # the place: σ = floor + share of the path (m, rad per m).
    chain_sigma_xy_m: float = 0.01
    chain_sigma_xy_per_m: float = 0.01
    chain_sigma_theta_rad: float = float(np.deg2rad(0.2))
    chain_sigma_theta_per_m: float = float(np.deg2rad(0.1))
    optimise_every_closure: bool = True

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"ChainConfig.method must be one of {', '.join(METHODS)}")
        if self.place_extent_m <= 0 or self.voxel_m <= 0 or self.loop_voxel_m <= 0:
            raise ConfigError("ChainConfig: place_extent_m and voxel sizes must be positive")

    def as_dict(self) -> dict:
        return asdict(self)

    def new_place_map(self) -> PlaceMap:
        return PlaceMap(self.voxel_m, self.normal_neighbours, self.map_rebuild_fraction)


@dataclass(frozen=True)
class Arc:
    """``T_source_target`` between place frames with its covariance (gtsam Pose2 tangent)."""

    source: int
    target: int
    T_source_target: np.ndarray
    cov: np.ndarray
    kind: str  # "registration" | "odometry" | "corners" | "icp" | "loop"


@dataclass
class ChainResult:
    """The experiment's outcome: poses of every scan, places, arcs, counts, timing, errors."""

    config: ChainConfig
    stamps_s: np.ndarray
    poses: np.ndarray  # T_world_robot (N, 3) of every observation
    odometry_poses: np.ndarray  # T_odom_robot (N, 3)
    keyframe_indices: np.ndarray
    place_of_keyframe: np.ndarray
    T_world_place: np.ndarray  # (P, 3)
    arcs: list[Arc]
    counts: dict[str, int]
    wall_time_s: float
    cpu_time_s: float = 0.0  # this process's CPU time: steadier than wall time on a shared box
    loop_candidates: int = 0
    iterations: int = 0  # Gauss–Newton steps of the keyframes' registrations
    errors: TrajectoryErrors | None = None
    odometry_errors: TrajectoryErrors | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def scans_per_s(self) -> float:
        return len(self.stamps_s) / max(self.wall_time_s, 1e-9)

    def arcs_by_kind(self) -> dict[str, int]:
        """How many arcs came from where: registration, odometry, corners, icp, loop."""
        out: dict[str, int] = {}
        for arc in self.arcs:
            out[arc.kind] = out.get(arc.kind, 0) + 1
        return out

    def summary(self) -> dict:
        """The stable keys of ``summary.json``."""
        out = {
            "method": self.config.method,
            "loop_closure": self.config.loop_closure,
            "scans": len(self.stamps_s),
            "keyframes": len(self.keyframe_indices),
            "places": len(self.T_world_place),
            "arcs": self.arcs_by_kind(),
            "keyframe_registrations": dict(self.counts),
            "loop_candidates": self.loop_candidates,
            "registration_iterations": self.iterations,
            "wall_time_s": self.wall_time_s,
            "scans_per_s": self.scans_per_s,
            "cpu_time_s": self.cpu_time_s,
            "scans_per_cpu_s": len(self.stamps_s) / max(self.cpu_time_s, 1e-9),
            "notes": list(self.notes),
        }
        if self.errors is not None:
            out["errors"] = self.errors.as_dict()
        if self.odometry_errors is not None:
            out["odometry_errors"] = self.odometry_errors.as_dict()
        return out


def _robot_points(obs: Observation) -> np.ndarray:
    scan = obs.scan
    return transform_points(scan.T_robot_sensor, scan.points_sensor_xy())


# --- the pose graph of place frames (graph.network's batch solve) ---------------------------


def optimise_places(
    T_world_place: np.ndarray, arcs: Sequence[Arc], kernel_c: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Place frames after a batch solve of the arcs (``graph.network.PlaceNetwork``,
    Levenberg–Marquardt, the first place anchored, a Cauchy kernel of scale ``kernel_c`` on
    loop arcs), started from ``T_world_place``. Returns the poses and each arc's inlier weight
    (1 for a non-loop arc; for a loop arc, 1 when its residual is within χ²(3) 99 %, else 0)."""
    X = np.array(T_world_place, float).reshape(-1, 3)
    if len(X) < 2 or not arcs:
        return X, np.ones(len(arcs))
    net = PlaceNetwork(loop_kernel="cauchy", loop_kernel_k=kernel_c)
    for p, T in enumerate(X):
        net.add_place(p, T)
    for a in arcs:
        net.add_arc(a.source, a.target, a.T_source_target, a.cov, loop=a.kind == "loop")
    sol = net.solve_batch("cauchy")  # IndeterminateSystemError if a place is unlinked
    weights = np.array([sol.loop_weights.get(k, 1.0) for k in range(len(arcs))])
    return np.array([sol.poses[p] for p in range(len(X))]), weights


# --- the chains ----------------------------------------------------------------------------


class _Places:
    """The scan-to-place front end: the current place, the list of places and their arcs."""

    def __init__(self, c: ChainConfig) -> None:
        self.c = c
        self.T_world_place: list[np.ndarray] = [np.zeros(3)]
        self.members: list[list[tuple[int, np.ndarray]]] = [[]]  # (keyframe #, T_place_key)
        self.maps: list[PlaceMap] = [c.new_place_map()]
        self.arcs: list[Arc] = []
        # keyframe registrations: accepted, refused, and places ended on a doubtful fit
        self.counts = {"accepted": 0, "refused": 0, "doubt_places": 0}
        self.iterations = 0
        self.loop_candidates = 0
        self.T_place_robot = np.zeros(3)
        self.last_cov = np.diag([1e-4, 1e-4, 1e-5])
        self.last_kind = "registration"
        self.path_m = 0.0  # driven in the current place

    def step(self, k: int, key: Keyframe, points_robot: np.ndarray) -> None:
        c = self.c
        place = self.maps[-1]
        prior = compose(self.T_place_robot, key.T_prev_key)
        odo_cov = c.odometry.cov(key.T_prev_key)
        before = self.T_place_robot
        if len(place):
            info = None
            if c.use_odometry_prior:
                # the increment's covariance moved into the place's [x, y, θ] coordinates
                ct, st = math.cos(prior[2]), math.sin(prior[2])
                A = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
                info = np.linalg.inv(A @ odo_cov @ A.T)
            res = register_scan(points_robot, place, prior, c.registration, info)
            self.iterations += res.iterations
            doubt = not res.accepted or not res.converged
            if doubt and c.new_place_on_doubt and self.members[-1]:
                # A fit that slipped would corrupt the place for every later scan: end the
                # place here, on odometry, and start afresh, so the slip is an arc the loops
                # can correct rather than a distortion inside a rigid place.
                self.T_place_robot = prior
                self.last_cov, self.last_kind = self.last_cov + odo_cov, "odometry"
                self.counts["doubt_places"] += 1
                self._new_place(seed=False)
                place, before = self.maps[-1], self.T_place_robot
                res = None
        else:
            res = None
        if res is not None:
            if res.accepted:
                self.T_place_robot = res.T_place_scan
                self.last_cov, self.last_kind = res.cov, "registration"
                self.counts["accepted"] += 1
            else:
                self.T_place_robot = prior
                self.last_cov, self.last_kind = odo_cov, "odometry"
                self.counts["refused"] += 1
        elif len(self.members[-1]):
            self.T_place_robot = prior
        place.add(transform_points(self.T_place_robot, points_robot))
        self.path_m += math.hypot(*(self.T_place_robot[:2] - before[:2]))
        self.members[-1].append((k, self.T_place_robot.copy()))
        far = math.hypot(self.T_place_robot[0], self.T_place_robot[1]) > c.place_extent_m
        full = 0 < c.place_max_keyframes <= len(self.members[-1])
        if far or full:
            self._new_place()

    def _new_place(self, seed: bool = True) -> None:
        c = self.c
        T_old_new = self.T_place_robot.copy()
        new = c.new_place_map()
        if seed:
            points = self.maps[-1].within(T_old_new[:2], c.seed_radius_m)
            new.add(transform_points(inverse(T_old_new), points))
        old = len(self.maps) - 1
        self.maps.append(new)
        self.T_world_place.append(compose(self.T_world_place[-1], T_old_new))
        self.members.append([])
        sxy = c.chain_sigma_xy_m + c.chain_sigma_xy_per_m * self.path_m
        sth = c.chain_sigma_theta_rad + c.chain_sigma_theta_per_m * self.path_m
        drift = np.diag([sxy**2, sxy**2, sth**2])
        self.arcs.append(Arc(old, old + 1, T_old_new, self.last_cov + drift, self.last_kind))
        self.T_place_robot = np.zeros(3)
        self.path_m = 0.0
        if c.loop_closure:
            self._close_loops(old)

    def own_points(self, p: int, points_of) -> np.ndarray:
        m = PlaceMap(self.c.loop_voxel_m)
        for k, T in self.members[p]:
            m.add(transform_points(T, points_of(k)))
        return m.points_xy

    def _close_loops(self, p: int) -> None:
        c = self.c
        if not self.members[p]:
            return
        src = self.own_points(p, self.points_of)
        if len(src) < c.loop_registration.min_points:
            return
        center_p = transform_points(self.T_world_place[p], src.mean(0, keepdims=True))[0]
        accepted = False
        for j in range(p - c.loop_min_gap + 1):
            if not len(self.maps[j]):
                continue
            center_j = transform_points(
                self.T_world_place[j], self.maps[j].points_xy.mean(0, keepdims=True)
            )[0]
            if np.hypot(*(center_j - center_p)) > c.loop_gate_m:
                continue
            self.loop_candidates += 1
            prior = between(self.T_world_place[j], self.T_world_place[p])
            res = register_scan(src, self.maps[j], prior, c.loop_registration)
            if not res.accepted:
                continue
            cov = res.cov * c.loop_cov_inflation
            self.arcs.append(Arc(j, p, res.T_place_scan, cov, "loop"))
            accepted = True
        if accepted and c.optimise_every_closure:
            self._optimise()

    def _optimise(self) -> None:
        X, _ = optimise_places(np.array(self.T_world_place), self.arcs, self.c.loop_kernel_c)
        self.T_world_place = [x for x in X]


def _chain_scan_to_place(obs, keys, c: ChainConfig, bar) -> tuple[np.ndarray, dict]:
    places = _Places(c)
    points = {}

    def points_of(k: int) -> np.ndarray:
        if k not in points:
            points[k] = _robot_points(obs[keys[k].index])
        return points[k]

    places.points_of = points_of
    for k, key in enumerate(keys):
        places.step(k, key, points_of(k))
        bar.update(1)
    if c.loop_closure:
        places._optimise()
    place_of = np.empty(len(keys), int)
    T_place_key = np.empty((len(keys), 3))
    for p, members in enumerate(places.members):
        for k, T in members:
            place_of[k] = p
            T_place_key[k] = T
    T_wp = np.array(places.T_world_place)
    T_world_key = np.array([compose(T_wp[place_of[k]], T_place_key[k]) for k in range(len(keys))])
    counts = dict(places.counts)
    return T_world_key, {
        "place_of": place_of,
        "T_world_place": T_wp,
        "arcs": places.arcs,
        "counts": counts,
        "loop_candidates": places.loop_candidates,
        "iterations": places.iterations,
    }


def _chain_corners_icp(obs, keys, c: ChainConfig, bar) -> tuple[np.ndarray, dict]:
    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.lasmap.matching import icp_register, match_views

    counts = {"corners": 0, "icp": 0, "odometry": 0}
    T = np.zeros(3)
    out = [T]
    arcs = []
    # An experiment on the arcs alone (no merge, no grid): the keyframes' views first, then
    # each consecutive pair registered, as match-eval does for its pairs.
    views = [extract_local_view(obs[key.index].scan, index=key.index) for key in keys]
    prev_view = views[0]
    prev_pts = _robot_points(obs[keys[0].index])
    for k in range(1, len(keys)):
        o = obs[keys[k].index]
        view = views[k]
        pts = _robot_points(o)
        odo = keys[k].T_prev_key
        odo_cov = c.odometry.cov(odo)
        m = match_views(view, prev_view, odo, odo_cov)
        if m.matched:
            D, cov, kind = m.T_place_view, m.cov, "corners"
        else:
            r = icp_register(pts, prev_pts, odo)
            if r.matched:
                D, cov, kind = r.T_place_view, r.cov, "icp"
            else:
                D, cov, kind = odo, odo_cov, "odometry"
        counts[kind] += 1
        arcs.append(Arc(k - 1, k, D, cov, kind))
        T = compose(T, D)
        out.append(T)
        prev_view, prev_pts = view, pts
        bar.update(1)
    T_world_key = np.array(out)
    return T_world_key, {
        "place_of": np.arange(len(keys)),
        "T_world_place": T_world_key,
        "arcs": arcs,
        "counts": counts,
        "loop_candidates": 0,
    }


def _chain_odometry(obs, keys, c: ChainConfig, bar) -> tuple[np.ndarray, dict]:
    T_world_key = np.array([k.T_odom_robot for k in keys])
    T_world_key = np.array([between(T_world_key[0], T) for T in T_world_key])
    arcs = [
        Arc(k - 1, k, keys[k].T_prev_key, c.odometry.cov(keys[k].T_prev_key), "odometry")
        for k in range(1, len(keys))
    ]
    return T_world_key, {
        "place_of": np.arange(len(keys)),
        "T_world_place": T_world_key,
        "arcs": arcs,
        "counts": {"odometry": len(arcs)},
        "loop_candidates": 0,
    }


_CHAINS = {
    "odometry": _chain_odometry,
    "corners-icp": _chain_corners_icp,
    "scan-to-place": _chain_scan_to_place,
}


def run_chain(
    observations: Sequence[Observation],
    config: ChainConfig = ChainConfig(),
    reference: tuple[np.ndarray, np.ndarray] | None = None,
    progress: bool = False,
) -> ChainResult:
    """Run the experiment on a log's observations (file order); ``reference`` is
    ``(stamps_s, poses)`` to measure against (e.g. from ``read_tum``); ``progress`` shows a
    bar over the keyframes on stderr."""
    obs = list(observations)
    if not obs:
        raise ConfigError("the log has no observations")
    start = time.perf_counter()
    cpu_start = time.process_time()
    keys = select_keyframes(obs, config.keyframes)
    if not keys:
        raise ConfigError("the log has no laser scans: no keyframes")
    from tqdm import tqdm

    with tqdm(total=len(keys), unit="keyframe", disable=not progress, leave=False) as bar:
        T_world_key, info = _CHAINS[config.method](obs, keys, config, bar)
    poses = poses_of_all_scans(obs, keys, T_world_key)
    wall = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    stamps = np.array([o.stamp_s for o in obs])
    odom = np.array([o.odom_pose for o in obs])
    result = ChainResult(
        config=config,
        stamps_s=stamps,
        poses=poses,
        odometry_poses=odom,
        keyframe_indices=np.array([k.index for k in keys]),
        place_of_keyframe=info["place_of"],
        T_world_place=info["T_world_place"],
        arcs=info["arcs"],
        counts=info["counts"],
        wall_time_s=wall,
        cpu_time_s=cpu,
        loop_candidates=info["loop_candidates"],
        iterations=info.get("iterations", 0),
    )
    if reference is not None:
        ref_stamps, ref_poses = reference
        result.errors = trajectory_errors(stamps, poses, ref_stamps, ref_poses)
        result.odometry_errors = trajectory_errors(stamps, odom, ref_stamps, ref_poses)
    return result


def with_overrides(config: ChainConfig, **overrides) -> ChainConfig:
    """A copy of ``config`` with dotted overrides (``registration.huber_m=0.05``)."""
    nested: dict[str, dict] = {}
    flat = {}
    for key, value in overrides.items():
        head, _, tail = key.partition(".")
        if tail:
            nested.setdefault(head, {})[tail] = value
        else:
            flat[key] = value

    def checked(obj, changes: dict, where: str):
        names = {f.name for f in fields(obj)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ConfigError(
                f"{where}{unknown[0]}: no such setting (have {', '.join(sorted(names))})"
            )
        return replace(obj, **changes)

    for head, sub in nested.items():
        if head not in {f.name for f in fields(config)} or not hasattr(
            getattr(config, head), "__dataclass_fields__"
        ):
            raise ConfigError(f"{head}: not a group of settings of ChainConfig")
        flat[head] = checked(getattr(config, head), sub, f"{head}.")
    return checked(config, flat, "")


__all__ = [
    "METHODS",
    "Arc",
    "ChainConfig",
    "ChainResult",
    "OdometryModel",
    "optimise_places",
    "run_chain",
    "with_overrides",
]
