"""Building the diktiometric map from a stream of observations (Model→Match→Merge per keyframe).

``Mapper`` is a map of places the cycle step drives (``diktiometric.map.places.MapOfPlaces``):
each keyframe (``diktiometric.map.keyframes``) goes through ``diktiometric.cycle.Cycle``, which
senses, models the local view and hands it to :meth:`Mapper.locate_and_merge` — the network
of places is the cycle's map, not a second copy of its loop. One keyframe at a time:

1. **Model** — the scan's local view (corners) and its echo points, robot frame.
2. **Track** (ours, ``MappingConfig.tracking``) — the view's points registered against the
   tracking map (``diktiometric.map.tracking``: the echoes of the keyframes of the last metres,
   in the frame of a recent place) from the odometric prediction: the robot's pose in its
   place, ``T_place_view``, to the centimetre. A fit refused or unconverged is a *doubt*.
3. **Match** — the corners' self-location in the *current* place, with the tracked (else the
   odometric) prediction of ``T_place_view`` as the matcher's prior.
4. **Merge** — matched, tracked (not degenerate; with ``TrackingConfig.loose_places`` not into
   a place a degenerate fit opened: its frame is loose along the free axis), and the place
   policy lets the place grow: the view is merged into the place's extended view (the paper's
   weighted least squares) at the tracked D (the corners' D without tracking). Otherwise a
   **new place** opens at the view's frame, with an arc from the place it leaves holding the
   tracked D (source ``icp``; covariance the registration's plus a drift term over the path
   driven in the place), or after a doubt the corners' D if they matched, else odometry (and a
   fresh tracking map, so the slip is an arc the loops can correct). Without tracking the arc
   is registered as the paper's view is located: the corners if they matched (a bound closed
   the place), else ICP of the scan against the place's points, else odometry. The paper
   computes this arc from odometry alone; ``arc_source="odometry"``
   (``MappingConfig.paper()``, no tracking) keeps that.
5. **Loop** — a new place's view is matched against older places the network's estimate and
   marginals say may overlap (``diktiometric.map.loop_closure``; by scans alone, not corners,
   for a place of the same tracking map); each match adds a robust loop arc. The network is
   updated (iSAM2) after every new place.

The place policy (paper: a new place only when the view cannot self-locate) gains two bounds
in :class:`PolicyConfig`: a place's **extent** (a view predicted farther than
``max_place_extent_m`` from the place frame starts a new place: the corners' error grows with
their lever arm from the frame, and a new frame keeps it local, as the paper wants uncertainty
"locally bounded") and its **number of views** (the dense weighted least squares costs O(k³)
in the place's corners). ``PolicyConfig.paper()`` has neither.

The robot is located relative to its current place: every observation (keyframe or not) is
recorded as ``(place id, T_place_robot)``; skipped scans by odometry from their keyframe.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass, field

import numpy as np

from diktiometric.cycle import Cycle, CycleConfig
from diktiometric.cycle import StepRecord as CycleRecord
from diktiometric.lasmap.features import FeatureConfig
from diktiometric.lasmap.matching import MatchConfig, match_views
from diktiometric.lasmap.matching.scan_to_map import PlaceMap as PointMap
from diktiometric.lasmap.matching.scan_to_map import (
    ScanToMapConfig,
    register_scan,
    without_free_axis,
)
from diktiometric.lasmap.merging import merge_wls
from diktiometric.lasmap.views import LocalView
from diktiometric.map import se2
from diktiometric.map.keyframes import KeyframeConfig, KeyframeSelector
from diktiometric.map.loop_closure import LoopConfig, close_loops
from diktiometric.map.network import ARC_SOURCES, Arc, DiktiometricMap, Place, register_points
from diktiometric.map.places import Located
from diktiometric.map.tracking import TrackingConfig, TrackingMap, grow
from diktiometric.sink import NullSink, Sink
from graph.network import BatchSolution, IndeterminateSystemError
from sensors.errors import ConfigError
from sensors.geometry import between, compose, inverse, transform_points, wrap_angle
from sensors.odometry import OdometryConfig, motion_covariance
from sensors.types import Observation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PolicyConfig:
    """When a place stops growing, and where a new place's arc comes from."""

    max_place_extent_m: float | None = 2.0
    max_place_views: int | None = 10
    arc_source: str = "registered"  # "registered" (corners, then ICP, then odometry) | "odometry"

    def __post_init__(self) -> None:
        if self.arc_source not in ("registered", "odometry"):
            raise ConfigError(
                f"arc_source must be 'registered' or 'odometry', got {self.arc_source!r}"
            )
        if self.max_place_views is not None and self.max_place_views < 1:
            raise ConfigError("max_place_views must be >= 1")

    @classmethod
    def paper(cls) -> PolicyConfig:
        """The paper's policy: a new place only on refusal, its arc from odometry."""
        return cls(max_place_extent_m=None, max_place_views=None, arc_source="odometry")


@dataclass(frozen=True)
class MappingConfig:
    """Everything the map builder uses (metres, radians)."""

    features: FeatureConfig = FeatureConfig()
    match: MatchConfig = MatchConfig()
    registration: ScanToMapConfig = ScanToMapConfig()  # scan-to-place, "icp" arcs
    # A loop is registered from a looser prediction (wider gates) and must be well posed in
    # every direction: a corridor's scans fix nothing along it, and a wrong loop costs more
    # than a missed one (information ratio 0.1, five times the sequential arcs').
    loop_registration: ScanToMapConfig = ScanToMapConfig(
        gates_m=(1.0, 0.5, 0.25, 0.1),
        min_inlier_fraction=0.5,
        max_rmse_m=0.05,
        min_information_ratio=0.1,
    )
    keyframes: KeyframeConfig = KeyframeConfig()
    policy: PolicyConfig = PolicyConfig()
    loop: LoopConfig = LoopConfig()
    odometry: OdometryConfig = OdometryConfig(alpha1=0.05, alpha2=0.002, alpha3=0.02, alpha4=0.002)
    odometry_floor_sigmas: tuple[float, float, float] = (0.02, 0.02, float(np.deg2rad(1.0)))
    # Registered covariances (ICP's from its residuals, the matcher's EKF) assume independent
    # errors and are optimistic on real scans; this floor keeps one arc from dominating.
    arc_floor_sigmas: tuple[float, float, float] = (0.01, 0.01, float(np.deg2rad(0.25)))
    point_cell_m: float = 0.05  # a place's echo points: one per voxel of this size
    # A new place's cloud starts with the points of the place it leaves within this radius of
    # the new frame, so registration never starts from a single scan.
    seed_radius_m: float = 4.0
    loop_kernel: str = "cauchy"  # robust kernel of loop arcs in iSAM2
    loop_kernel_k: float = 3.0
    batch_method: str = "gnc"  # the offline solve at the end
    # Not in the paper: every keyframe is registered against a point map that outlives the
    # places (diktiometric.map.tracking), and that fit is a merged view's D and an arc's
    # displacement (real corners are few and noisy; a place's own cloud is too small to track).
    tracking: TrackingConfig = TrackingConfig()
    # Linearisations of the weighted least squares merge: the paper takes one (D is fixed, so
    # further Gauss–Newton steps only re-linearise the internal relations, and cost as much).
    merge_iterations: int = 1

    @classmethod
    def paper(cls) -> MappingConfig:
        """The paper's map: its place policy, odometric arcs, D from the corners alone."""
        return cls(policy=PolicyConfig.paper(), tracking=TrackingConfig(enabled=False))

    def odometry_cov(self, delta: np.ndarray) -> np.ndarray:
        """Covariance of one odometric increment ``T_prev_next`` (additive, prev frame)."""
        P = se2.from_tangent(delta, motion_covariance(delta, self.odometry))
        return P + np.diag(np.square(self.odometry_floor_sigmas))

    @property
    def arc_floor(self) -> np.ndarray:
        return np.square(np.asarray(self.arc_floor_sigmas, float))


@dataclass(frozen=True)
class MapStep:
    """What one keyframe did to the map: ``action`` is ``first``, ``merged`` or ``new_place``
    (with the arc's source in ``arc_kind`` and why the place was left in ``reason``)."""

    index: int
    stamp_s: float
    place_id: int
    action: str
    arc_kind: str = ""
    reason: str = ""
    loop_closures: int = 0


@dataclass
class RobotState:
    """Where the robot is: its place and ``T_place_robot`` at the last keyframe, with its
    covariance (additive form, place frame), and the path driven in the place (m, for the
    drift term of the arc that will leave it)."""

    place_id: int
    T_place_key: np.ndarray
    cov_place_key: np.ndarray
    path_m: float = 0.0


@dataclass(frozen=True)
class Fit:
    """A keyframe's registration against the tracking map: ``tracked`` (accepted and
    converged) or why not; then its ``D`` = ``T_place_key`` and covariance ``C`` (additive,
    floored), ``T_anchor_key`` and the registration's own tangent covariance; ``degenerate``:
    the scan left one translation to the prediction."""

    tracked: bool
    reason: str = ""
    D: np.ndarray | None = None
    C: np.ndarray | None = None
    T_anchor_key: np.ndarray | None = None
    cov_tangent: np.ndarray | None = None
    degenerate: bool = False  # tracked, one translation held by the prediction alone


@dataclass
class Trajectory:
    """Every observation's ``(place id, T_place_robot)``, in log order."""

    indices: list[int] = field(default_factory=list)
    stamps_s: list[float] = field(default_factory=list)
    place_ids: list[int] = field(default_factory=list)
    T_place_robot: list[np.ndarray] = field(default_factory=list)
    keyframe: list[bool] = field(default_factory=list)

    def append(self, obs: Observation, place_id: int, T: np.ndarray, key: bool) -> None:
        self.indices.append(int(obs.index))
        self.stamps_s.append(float(obs.stamp_s))
        self.place_ids.append(int(place_id))
        self.T_place_robot.append(np.asarray(T, float).copy())
        self.keyframe.append(bool(key))

    def __len__(self) -> int:
        return len(self.indices)


class Mapper:
    """Builds the diktiometric map one observation at a time (see the module docstring)."""

    def __init__(self, config: MappingConfig = MappingConfig(), sink: Sink | None = None) -> None:
        self.config = config
        self.sink = sink if sink is not None else NullSink()
        self.map = DiktiometricMap(config.loop_kernel, config.loop_kernel_k)
        self.selector = KeyframeSelector(config.keyframes)
        # The cycle step (Sense, Model, then this map's Match and Merge) runs every keyframe.
        self.cycle = Cycle(
            CycleConfig(features=config.features, match=config.match, odometry=config.odometry),
            sink=self.sink,
            place_map=self,
        )
        self.robot: RobotState | None = None
        self.tracking: TrackingMap | None = None  # None: tracking off (or no keyframe yet)
        self.odom_key = np.zeros(3)  # odometry at the last keyframe
        self.trajectory = Trajectory()
        self.steps: list[MapStep] = []
        self.refusals: dict[str, int] = {}
        self.indeterminate: str | None = None
        self.last_stamp_s = -np.inf
        self.first_stamp_s: float | None = None
        self.n_observations = 0
        self.n_scans = 0

    # -- one observation -----------------------------------------------------------------
    def process(self, obs: Observation) -> CycleRecord | None:
        """Take one observation: a keyframe steps through the cycle (whose Match and Merge are
        :meth:`locate_and_merge`), another is posed by odometry from the last keyframe.
        Returns the cycle's record of a keyframe, None for a skipped observation."""
        self.last_stamp_s = max(self.last_stamp_s, float(obs.stamp_s))
        if self.first_stamp_s is None:
            self.first_stamp_s = float(obs.stamp_s)
        self.n_observations += 1
        if obs.scan is not None:
            self.n_scans += 1
        key = self.selector.offer(obs)
        if key is None:
            if self.robot is not None:
                r = self.robot
                T = compose(r.T_place_key, between(self.odom_key, obs.odom_pose))
                self.trajectory.append(obs, r.place_id, T, key=False)
            return None
        if self.robot is None:
            self.odom_key = np.array(obs.odom_pose, float)  # anchors the first place
        record = self.cycle.step(obs)
        self.odom_key = np.array(obs.odom_pose, float)
        self.trajectory.append(obs, self.robot.place_id, self.robot.T_place_key, key=True)
        return record

    # -- the map's part of one cycle (diktiometric.map.places.MapOfPlaces) ---------------
    @property
    def places(self) -> list[Place]:
        return list(self.map.places.values())

    @property
    def arcs(self) -> list[Arc]:
        return self.map.arcs

    @property
    def current_id(self) -> int | None:
        return None if self.robot is None else self.robot.place_id

    related_id = current_id

    @property
    def T_place_robot(self) -> np.ndarray:
        return np.zeros(3) if self.robot is None else self.robot.T_place_key

    def world_frames(self, T_world_first: np.ndarray) -> dict[int, np.ndarray]:
        """The network's current frames, moved so the first place sits at ``T_world_first``."""
        if not self.map.places:
            return {}
        first = min(self.map.places)
        T_shift = compose(np.asarray(T_world_first, float), inverse(self.map.T_world_place(first)))
        return {p: compose(T_shift, self.map.T_world_place(p)) for p in self.map.places}

    def locate_and_merge(self, view: LocalView, odom_delta: np.ndarray) -> Located:
        """Track the view against the tracking map, match its corners in the current place;
        merge it, or open a new place with its arc and seek loop closures (see the module
        docstring)."""
        pts = view.points_xy
        t0 = time.perf_counter()
        if self.robot is None:
            return self._first(view, pts)
        cfg, r = self.config, self.robot
        delta = np.asarray(odom_delta, float)
        T0, P0 = se2.compose_cov(r.T_place_key, r.cov_place_key, delta, cfg.odometry_cov(delta))
        P0 = se2.symmetrise(P0)
        place = self.map.places[r.place_id]
        fit = self._track(pts, place.id, T0, P0)
        doubt = fit is not None and not fit.tracked and cfg.tracking.new_place_on_doubt
        prior = fit.D if fit is not None and fit.tracked else T0
        m = match_views(view, place.view, prior, P0, cfg.match)
        match_ms = _ms(t0)
        full = self._full(place, prior)
        t1 = time.perf_counter()
        partial = fit is not None and fit.degenerate
        loose = fit is not None and place.id in self.tracking.loose
        if m.matched and not full and not doubt and not partial and not loose:
            if fit is not None and fit.tracked:
                D, C = fit.D, fit.C
                self.tracking.add(fit.T_anchor_key, pts)
            else:
                D, C = m.T_place_view, m.cov
            merged = merge_wls(
                place.view, view, m.pairs, D, C, solver="sparse", iterations=cfg.merge_iterations
            )
            place.view = merged.view
            grow(place.cloud, place.cloud_sizes, transform_points(D, pts))
            place.keyframes.append(view.index)
            place.view_poses.append(D.copy())
            path_m = r.path_m + float(np.hypot(*(D[:2] - r.T_place_key[:2])))
            self.robot = RobotState(place.id, D, C, path_m)
            self.steps.append(MapStep(view.index, view.stamp_s, place.id, "merged"))
            return Located.merged_into(place.id, len(m.pairs), D, C, match_ms, _ms(t1))
        if doubt:
            reason = f"tracking: {fit.reason}"
        elif partial:
            reason = f"degenerate fit: {fit.reason}"
        elif loose and m.matched and not full:
            reason = "loose frame: a degenerate fit opened the place"
        else:
            reason = full if (m.matched and full) else m.reason
        self.refusals[_reason_class(reason)] = self.refusals.get(_reason_class(reason), 0) + 1
        D, C, kind = self._arc_displacement(m, place, pts, T0, P0, fit)
        new = Place(len(self.map.places), view, PointMap(cfg.point_cell_m), [view.index])
        new.view_poses.append(np.zeros(3))
        grow(new.cloud, new.cloud_sizes, np.vstack([pts, self._seed(place, D, fit, doubt)]))
        self.map.add_place(new, compose(self.map.T_world_place(place.id), D))
        arc = Arc(place.id, new.id, D, C, kind)
        self.map.add_arc(arc)
        self._retrack(new.id, pts, fit, doubt)
        self.update_network()
        loops = []
        if self.indeterminate is None and cfg.loop.enabled:
            loops = close_loops(
                self.map,
                new,
                cfg.loop,
                cfg.match,
                cfg.loop_registration,
                cfg.arc_floor,
                scans_only=self._related(new.id),
            )
            for loop in loops:
                self.map.add_arc(loop)
            if loops:
                self.update_network()
        self.robot = RobotState(new.id, np.zeros(3), np.zeros((3, 3)), 0.0)
        self.steps.append(
            MapStep(view.index, view.stamp_s, new.id, "new_place", kind, reason, len(loops))
        )
        return Located.opened(
            new.id, m.matched, reason, len(m.pairs), place.id, arc, match_ms, _ms(t1)
        )

    def _first(self, view: LocalView, pts: np.ndarray) -> Located:
        place = Place(0, view, PointMap(self.config.point_cell_m), [view.index], [np.zeros(3)])
        grow(place.cloud, place.cloud_sizes, pts)
        self.map.add_place(place, self.odom_key)  # the map's world frame: odometry's
        if self.config.tracking.enabled:
            self.tracking = TrackingMap.anchored(0, self.config.point_cell_m)
            self.tracking.add(np.zeros(3), pts)
        self.update_network()
        self.robot = RobotState(0, np.zeros(3), np.zeros((3, 3)), 0.0)
        self.steps.append(MapStep(view.index, view.stamp_s, 0, "first"))
        return Located.opened(0, None, "", 0, None, None, 0.0, 0.0)

    def _track(self, pts: np.ndarray, place_id: int, T0: np.ndarray, P0: np.ndarray) -> Fit | None:
        """The keyframe registered against the tracking map from the odometric prediction
        ``T0`` (covariance ``P0``, place frame), the prediction a Gaussian term of the fit
        (``odometry_prior``); None without a tracking map. Refused or unconverged, it is not
        tracked: a slip. With ``degenerate_prior`` a fit refused only as degenerate (a corridor
        fixes nothing along itself) is kept, the prediction holding the free direction: its
        covariance is the scan's information without that direction plus the prediction's."""
        if self.tracking is None:
            return None
        cfg, tr = self.config, self.tracking
        T_ap = tr.T_anchor_place[place_id]
        T0a, P0a = se2.compose_cov(T_ap, np.zeros((3, 3)), T0, P0)
        P0a = se2.symmetrise(P0a)
        fit = _register(pts, tr.cloud, T0a, P0a, cfg.registration, cfg.tracking)
        if fit.degenerate:
            return self._fit(place_id, fit.T_place_scan, fit.cov_tangent, fit.degenerate)
        agrees = _agrees(fit, T0a, P0a, cfg.tracking.agree_chi2)
        if not agrees or _doubted(fit, cfg.tracking):
            start = fit if agrees else None
            found = _heading_search(pts, tr.cloud, T0a, P0a, cfg.registration, cfg.tracking, start)
            if found is None:
                reason = "ambiguous: headings fit alike" if agrees else None
                return Fit(False, reason or fit.res.reason or _disagreement(fit.res))
            fit = found
        return self._fit(place_id, fit.T_place_scan, fit.cov_tangent, fit.degenerate)

    def _fit(self, place_id: int, T_anchor_key, cov_tangent, degenerate: str = "") -> Fit:
        D = self.tracking.T_place_key(place_id, T_anchor_key)
        # A right perturbation of T_anchor_key is one of T_place_key: the same tangent cov.
        C = se2.symmetrise(se2.from_tangent(D, cov_tangent), self.config.arc_floor)
        return Fit(True, degenerate, D, C, T_anchor_key, cov_tangent, bool(degenerate))

    def _seed(self, place: Place, D: np.ndarray, fit: Fit | None, doubt: bool) -> np.ndarray:
        """Points (new place's frame) a new place's cloud starts with besides its own view's:
        the tracking map's (else the place it leaves) within ``seed_radius_m``; none after a
        slip."""
        r = self.config.seed_radius_m
        if doubt or r <= 0:
            return np.zeros((0, 2))
        if fit is not None and fit.tracked:
            T = fit.T_anchor_key
            return transform_points(inverse(T), self.tracking.cloud.within(T[:2], r))
        return transform_points(inverse(D), place.cloud.within(D[:2], r))

    def _retrack(self, new_id: int, pts: np.ndarray, fit: Fit | None, doubt: bool) -> None:
        """The tracking map after a new place: the place's frame recorded in it and the view added,
        anchored anew when the place lies beyond its extent; fresh after a slip. With
        ``loose_places`` a degenerate fit's place is *loose* (along the free axis its frame is
        where odometry put it): no view is merged into it, for a view tracked against the points
        would sit in it off by the frame's error (the office explored with seed 2: a place's
        views 0.24 m apart), and the map is not anchored anew at it, which would carry that
        error into every later frame."""
        tc = self.config.tracking
        if fit is None:
            return
        if doubt or not fit.tracked:
            self.tracking = TrackingMap.anchored(new_id, self.config.point_cell_m)
            self.tracking.add(np.zeros(3), pts)
            return
        self.tracking.T_anchor_place[new_id] = fit.T_anchor_key
        self.tracking.add(fit.T_anchor_key, pts)
        if fit.degenerate and tc.loose_places:
            self.tracking.loose.add(new_id)
        elif self.tracking.extent_m(new_id) > tc.extent_m:
            self.tracking = self.tracking.reanchored(new_id, tc.seed_radius_m)

    def _related(self, place_id: int) -> frozenset[int]:
        """The other places whose frames the tracking map holds with ``place_id``'s (none
        with ``corner_loops_within_map``): fits against the same points relate them, so a loop
        to them is sought by scans alone, not by the corners' coarser match."""
        tr = self.tracking
        if self.config.tracking.corner_loops_within_map or tr is None:
            return frozenset()
        if place_id not in tr.T_anchor_place:
            return frozenset()
        return frozenset(tr.T_anchor_place) - {place_id}

    def _full(self, place: Place, T_place_view: np.ndarray) -> str:
        """Why the policy closes ``place`` to a view predicted at ``T_place_view`` ('' if not)."""
        pol = self.config.policy
        if pol.max_place_views is not None and place.n_views >= pol.max_place_views:
            return f"place full: {place.n_views} views"
        if pol.max_place_extent_m is not None:
            d = float(np.hypot(T_place_view[0], T_place_view[1]))
            if d > pol.max_place_extent_m:
                return f"place extent: view {d:.2f} m from the place frame"
        return ""

    def _arc_displacement(self, m, place: Place, pts, T0, P0, fit: Fit | None):
        """``T_place_new``, its covariance and its source (see the module docstring)."""
        cfg = self.config
        if cfg.policy.arc_source == "odometry":
            return T0, P0, "odometry"
        if fit is not None:
            drift = cfg.tracking.drift_cov(self.robot.path_m)
            if fit.tracked:
                return fit.D, se2.from_tangent(fit.D, fit.cov_tangent + drift), "icp"
            if m.matched:
                return m.T_place_view, se2.symmetrise(m.cov, cfg.arc_floor), "corners"
            return T0, P0 + drift, "odometry"
        if m.matched:
            return m.T_place_view, se2.symmetrise(m.cov, cfg.arc_floor), "corners"
        reg = register_points(pts, place.cloud, T0, cfg.registration, cfg.arc_floor, P0)
        if reg is not None:
            return reg[0], reg[1], "icp"
        return T0, P0, "odometry"

    def update_network(self) -> None:
        """An iSAM2 update of the network (a failure is recorded in ``indeterminate``)."""
        if self.indeterminate is not None:
            return
        try:
            self.map.update()
        except IndeterminateSystemError as exc:
            self.indeterminate = str(exc)
            log.warning("%s", exc)

    def _draw(self) -> None:
        places, arcs = self.map.drawings()
        self.sink.map(places, arcs, self.current_id)

    # -- the end -------------------------------------------------------------------------
    def finish(self) -> BatchSolution | None:
        """The offline robust batch solve over every arc (None if the system is indeterminate:
        ``indeterminate`` then says why and the frames stay at their last estimate)."""
        if self.indeterminate is not None or not self.map.places:
            return None
        try:
            sol = self.map.solve_offline(self.config.batch_method)
        except IndeterminateSystemError as exc:
            self.indeterminate = str(exc)
            return None
        self._draw()
        self.sink.flush()
        return sol

    def poses_world(self) -> np.ndarray:
        """``T_world_robot`` (N, 3) of every recorded observation, from the current frames."""
        frames = {p: self.map.T_world_place(p) for p in self.map.places}
        return np.array(
            [
                compose(frames[p], T)
                for p, T in zip(
                    self.trajectory.place_ids, self.trajectory.T_place_robot, strict=True
                )
            ]
        ).reshape(-1, 3)

    def summary(self) -> dict:
        loops = [k for k, a in enumerate(self.map.arcs) if a.loop]
        rejected = [k for k in loops if k in self.map.rejected_loops]
        return {
            "keyframes": sum(self.trajectory.keyframe),
            "places": len(self.map.places),
            "arcs": self.map.arcs_by_source(),
            "loop_closures": len(loops) - len(rejected),
            "rejected_loop_closures": len(rejected),
            "loop_closures_by_source": self.map.loop_arcs_by_source(),
            "merges": sum(1 for s in self.steps if s.action == "merged"),
            "new_place_reasons": dict(sorted(self.refusals.items())),
            "indeterminate": self.indeterminate,
        }


@dataclass(frozen=True)
class _Registered:
    """One registration against the tracking map: the result, its tangent covariance (with the
    prediction's information along a direction the scan leaves free) and, if it left one,
    why (``degenerate``); ``ok``: usable (accepted, or refused only as degenerate; converged)."""

    res: object  # ScanToMapResult
    cov_tangent: np.ndarray | None
    degenerate: str = ""

    @property
    def ok(self) -> bool:
        return self.res.converged and (self.res.accepted or bool(self.degenerate))

    @property
    def T_place_scan(self) -> np.ndarray:
        return self.res.T_place_scan


def _register(pts, cloud, T0a, P0a, reg: ScanToMapConfig, tc: TrackingConfig) -> _Registered:
    """The scan registered from the prediction ``T0a`` (covariance ``P0a``), the prediction a
    Gaussian term with ``odometry_prior``; refused only as degenerate, again with the
    prediction holding the free direction (``degenerate_prior``)."""
    info_a = np.linalg.inv(P0a)
    prior = info_a if tc.odometry_prior else None
    res = register_scan(pts, cloud, T0a, reg, prior_information=prior)
    if tc.degenerate_prior and _only_degenerate(res, reg):
        # The prediction holds the axis the verdict found free; by the slide's information
        # Gauss–Newton's own ratio test may not see it, so it is held at every step.
        # A held fit the slide finds fixed at its pose (a door frame's edge) is taken as
        # accepted: counted degenerate still, the office's seed 6 and the corridor's seed 4
        # lost wall coverage (docs/mapping.md, "The weak axis: the slide").
        slide = bool(reg.slide_steps_m)
        if prior is None or slide:
            res = register_scan(pts, cloud, T0a, reg, info_a, hold_free_axis=slide)
        if res.converged and _only_degenerate(res, reg):
            info_t = np.linalg.inv(se2.to_tangent(res.T_place_scan, P0a))
            cov_t = np.linalg.inv(without_free_axis(np.linalg.inv(res.cov)) + info_t)
            return _Registered(res, cov_t, res.reason)
    return _Registered(res, res.cov)


def _agrees(fit: _Registered, T0a: np.ndarray, P0a: np.ndarray, chi2: float | None) -> bool:
    """Usable (:attr:`_Registered.ok`) and (``chi2`` not None) its position where the
    prediction ``T0a`` (covariance ``P0a``, additive) allows: Mahalanobis d² of the translation
    under the sum of the two covariances within ``chi2`` (2 dof). The heading is left out: a
    turn's odometry can be tens of degrees off (the heading search is for that), while where the
    robot stands it knows to centimetres. Along a corridor's repeating structure a fit can slide
    metres from the prediction into a near-perfect alias (the office explored with seed 2:
    2.1 m, d² 202, against at most 4.7 for the 327 other fits of its first 150 m)."""
    if not fit.ok:
        return False
    if chi2 is None:
        return True
    C = se2.from_tangent(fit.T_place_scan, fit.cov_tangent)
    e = np.asarray(fit.T_place_scan[:2], float) - np.asarray(T0a[:2], float)
    return float(e @ np.linalg.solve(P0a[:2, :2] + C[:2, :2], e)) <= chi2


def _disagreement(res) -> str:
    return "far from the prediction" if res.accepted and res.converged else "did not converge"


def _position_only(P: np.ndarray, sigma_theta_rad: float = 1e3) -> np.ndarray:
    """``P`` with its heading made uninformative (its position block kept, no correlation):
    the prior of a fit started away from the predicted heading, which is in doubt."""
    out = np.zeros((3, 3))
    out[:2, :2] = P[:2, :2]
    out[2, 2] = sigma_theta_rad**2
    return out


def _doubted(fit: _Registered, tc: TrackingConfig) -> bool:
    """A usable fit with too few inliers for its pose to be trusted without the search."""
    low = tc.search_below_inliers
    return low is not None and fit.res.inlier_fraction < low


def _heading_search(
    pts, cloud, T0a, P0a, reg, tc: TrackingConfig, start: _Registered | None = None
) -> _Registered | None:
    """The scan registered from headings ``search_step_rad`` apart within ``search_sigmas``
    of the prediction's heading σ, on either side (a turn on the spot can leave odometry's
    heading tens of degrees off, outside one fit's basin), the prediction's position alone held
    as its prior (its heading is what is in doubt): a corridor's fit, degenerate along it, is
    usable here as from the prediction. The usable fit with the most inliers among those where
    the prediction allows (:func:`_agrees`); None if there is none, or if another pose is
    usable with nearly as many (an ambiguous place, e.g. a symmetric room: a wrong fit merged
    into the tracking map would bend every later one). ``start``: the fit from the
    prediction itself, when it is doubted (:func:`_doubted`), a candidate like the others."""
    half = min(tc.search_sigmas * float(np.sqrt(max(float(P0a[2, 2]), 0.0))), np.pi)
    n = int(half // tc.search_step_rad)
    P_pos = _position_only(P0a)
    fits = [] if start is None else [start]
    for j in [k for i in range(1, n + 1) for k in (i, -i)]:
        T = np.asarray(T0a, float).copy()
        T[2] = wrap_angle(T[2] + j * tc.search_step_rad)
        fit = _register(pts, cloud, T, P_pos, reg, tc)
        if _agrees(fit, T0a, P0a, tc.agree_chi2):
            fits.append(fit)
    if not fits:
        return None
    best = max(fits, key=lambda f: (f.res.inlier_fraction, -f.res.rmse_m))
    for f in fits:
        e = between(best.T_place_scan, f.T_place_scan)
        other = np.hypot(e[0], e[1]) > tc.search_agree_m or abs(e[2]) > tc.search_agree_rad
        if other and f.res.inlier_fraction > best.res.inlier_fraction - tc.search_margin:
            return None
    return best


def _only_degenerate(res, config: ScanToMapConfig) -> bool:
    """Refused only because the scan does not fix one translation (inliers and RMSE good)."""
    return (
        not res.accepted
        and res.cov is not None
        and res.inlier_fraction >= config.min_inlier_fraction
        and res.rmse_m <= config.max_rmse_m
        and res.information_ratio < config.min_information_ratio
    )


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def _reason_class(reason: str) -> str:
    """A refusal's reason without its numbers and details (to count them)."""
    head = re.sub(r"\(.*?\)", "", reason.split(":")[0])
    head = re.sub(r"^\d+ ", "", head.strip())
    return re.sub(r"\s+", " ", head).strip() or "unknown"


__all__ = [
    "ARC_SOURCES",
    "MappingConfig",
    "Mapper",
    "PolicyConfig",
    "Fit",
    "MapStep",
    "RobotState",
    "Trajectory",
]
