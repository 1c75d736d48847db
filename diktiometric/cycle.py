"""The robot's cycle, one step at a time: Sense → Model → Match → Merge (paper, section 1).

Move is the runner's (the simulated robot driving its route, or the next record of a log, or
the explorer's plan); the step takes what the robot sensed after it.

Every runner (simulate, replay, the benchmarks, the merge comparison's routes; next optimize
and explore) hands each observation to one ``Cycle``; none writes the loop again. The API::

    cycle = Cycle(CycleConfig(), sink=NullSink(), grid=None, run_log=None, radius_m=0.3)
    record = cycle.step(obs)   # one sensors.types.Observation -> a frozen StepRecord
    cycle.finish()             # the last grid and map to the sink, flushed
    cycle.map                  # the places, arcs and the robot's place (map.places.PlaceMap)

One step, in order:

1. **Sense**: the observation goes to the run log (``run_log.write``) and to the sink.
2. **Model** (LASMAP): the scan's local view (``lasmap.features.extract_local_view``, robot
   frame), sent to the sink.
3. **Match** and **Merge** (LASMAP, the map's part): ``PlaceMap.locate_and_merge`` matches the
   view against the current place from the odometric prior, merges it or closes the place by
   the place policy (``map.policy``), and opens a new place with an arc where it must.
4. **SONMAP**: the sonar ring is fused into the occupancy grid (if one is given) at the true
   pose in simulation, else at the odometric pose; the grid frame is the world frame.
5. The sink receives the grid every ``grid_every`` cycles and the map of places whenever it
   changed (``sink.map`` with ``PlaceDrawing``/``ArcDrawing``).

The ``StepRecord`` says what happened: matched or refused and why, the place, a new place or
not, D = T_place_view and its covariance, the robot's pose in its place, and the time of each
stage in ms. Where a view comes from and which merge grows a place are pluggable (``model``,
``CycleConfig.merge`` or a ``PlaceMap`` of one's own), so an evaluation with a synthetic
sensor steps through the same cycle.

Frames: ``T_a_b`` = [x, y, theta] maps frame-b points into frame a (metres, radians).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.features import FeatureConfig, extract_local_view
from diktiometric.lasmap.matching import MatchConfig
from diktiometric.lasmap.views import LocalView
from diktiometric.map.mergers import MERGE_METHODS, merger_factory
from diktiometric.map.places import Located, MapOfPlaces, PlaceMap, corner_locator
from diktiometric.map.policy import PlacePolicy
from diktiometric.sink import (
    ArcDrawing,
    GridLike,
    NullSink,
    PlaceDrawing,
    Sink,
    log_local_view,
    log_observation,
    send_grid,
)
from sensors.errors import ConfigError
from sensors.geometry import between, compose
from sensors.odometry import OdometryConfig
from sensors.types import Observation

# Model: an observation's local view (robot frame), or None when it has no scan.
ViewModel = Callable[[Observation], LocalView | None]


@dataclass(frozen=True)
class CycleConfig:
    """What one step does.

    ``lasmap`` False leaves Model, Match and Merge out (sense and SONMAP only: a cycle that only
    records and draws the sensors). ``merge``: ``"wls"`` (the paper's, the default),
    ``"factor_graph"`` or ``"classical"``. ``odometry``: the motion model of the odometric
    prior and of the arcs. ``grid_every``: the grid goes to the sink every N cycles."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    match: MatchConfig = field(default_factory=MatchConfig)
    policy: PlacePolicy = field(default_factory=PlacePolicy)
    merge: str = "wls"
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    grid_every: int = 10
    lasmap: bool = True

    def __post_init__(self) -> None:
        if self.merge not in MERGE_METHODS:
            raise ConfigError(
                f"CycleConfig.merge must be one of {', '.join(MERGE_METHODS)}, got {self.merge!r}"
            )
        if self.grid_every < 1:
            raise ConfigError(f"CycleConfig.grid_every must be >= 1, got {self.grid_every}")


@dataclass(frozen=True)
class StageTimes:
    """Wall time of each stage of one step [ms] (0 for a stage that did not run)."""

    model_ms: float
    match_ms: float
    merge_ms: float
    grid_ms: float
    sink_ms: float


@dataclass(frozen=True, eq=False)
class StepRecord:
    """What one step did (see the module doc).

    ``matched``: the matcher's verdict against the current place (None: no view, or no place
    to match against); ``reason``: its refusal, or why the place policy closed the place;
    ``place_id``: the place the robot is related to after the step (None: none);
    ``T_place_view``/``cov_place_view``: D of this step's view in that place (the identity for
    a new place; None without a view or a place); ``T_place_robot``: the robot in its place
    (D, or the last D moved by odometry when this step located no view)."""

    cycle: int
    index: int
    stamp_s: float
    has_view: bool
    n_corners: int
    matched: bool | None
    reason: str
    n_pairs: int
    place_id: int | None
    new_place: bool
    merged: bool
    closed_place_id: int | None
    arc_kind: str | None
    T_place_view: np.ndarray | None
    cov_place_view: np.ndarray | None
    T_place_robot: np.ndarray | None
    times: StageTimes


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


class Cycle:
    """The step every runner calls; holds the map of places and the robot's state in it.

    ``sink`` receives what happens (default: nothing); ``grid`` (an ``OccupancyGrid`` in the
    world frame) is fused from the sonar; ``run_log`` (anything with ``write(obs)``, e.g.
    ``sensors.logs.runlog.RunLogWriter``) records every observation; ``radius_m`` is the robot's
    (its footprint is cleared in the grid). ``model`` replaces the local-view extraction (a
    synthetic sensor); ``place_map`` replaces the map built from ``config`` (another locator or
    merger, or any ``map.places.MapOfPlaces``: a network of places).
    """

    def __init__(
        self,
        config: CycleConfig = CycleConfig(),
        sink: Sink | None = None,
        grid: GridLike | None = None,
        run_log=None,
        radius_m: float = 0.3,
        model: ViewModel | None = None,
        place_map: MapOfPlaces | None = None,
    ) -> None:
        self.config = config
        self.sink = NullSink() if sink is None else sink
        self.grid = grid
        self.run_log = run_log
        self.radius_m = radius_m
        if model is None:
            features = config.features

            def model(obs: Observation) -> LocalView | None:
                if obs.scan is None:
                    return None
                return extract_local_view(obs.scan, features, index=obs.index, stamp_s=obs.stamp_s)

        self.model = model
        if place_map is None:
            place_map = PlaceMap(
                config.policy,
                merger_factory(config.merge, config.odometry),
                corner_locator(config.match),
                config.odometry,
            )
        self.map = place_map
        self.n_cycles = 0
        self._odom_last_view: np.ndarray | None = None  # odometric pose of the last view
        self._T_world_first: np.ndarray | None = None  # the first place's frame, for drawing

    def step(self, obs: Observation) -> StepRecord:
        """One cycle on one observation (see the module doc)."""
        sink, t_sink = self.sink, 0.0
        if self.run_log is not None:
            self.run_log.write(obs)
        t0 = time.perf_counter()
        log_observation(sink, obs)
        t_sink += _ms(t0)
        view, located, t_model = None, None, 0.0
        if self.config.lasmap:
            t0 = time.perf_counter()
            view = self.model(obs)
            t_model = _ms(t0)
        if view is not None:
            t0 = time.perf_counter()
            log_local_view(sink, view)
            t_sink += _ms(t0)
            odom_delta = (
                np.zeros(3)
                if self._odom_last_view is None
                else between(self._odom_last_view, obs.odom_pose)
            )
            self._odom_last_view = np.asarray(obs.odom_pose, float)
            located = self.map.locate_and_merge(view, odom_delta)
            if located.new_place and self._T_world_first is None:
                self._T_world_first = obs.true_pose if obs.true_pose is not None else obs.odom_pose
        t_grid = 0.0
        if self.grid is not None and obs.sonar is not None:
            t0 = time.perf_counter()
            update_grid(self.grid, obs, self.radius_m)
            t_grid = _ms(t0)
        t0 = time.perf_counter()
        if self.grid is not None and obs.sonar is not None:
            if self.n_cycles % self.config.grid_every == 0:
                send_grid(sink, self.grid)
        if located is not None and (
            located.merged or located.new_place or located.closed_place_id is not None
        ):
            self.send_map()  # the map changed: a place grew, opened or closed
        t_sink += _ms(t0)
        record = self._record(obs, view, located, t_model, t_grid, t_sink)
        self.n_cycles += 1
        return record

    def resume(
        self, n_cycles: int, odom_last_view: np.ndarray | None, T_world_first: np.ndarray | None
    ) -> None:
        """Continue a saved run: the cycles done, the odometry of the last view (the next odometric
        increment starts there) and the first place's frame (for drawing)."""
        self.n_cycles = int(n_cycles)
        self._odom_last_view = None if odom_last_view is None else np.asarray(odom_last_view, float)
        self._T_world_first = None if T_world_first is None else np.asarray(T_world_first, float)

    def finish(self) -> None:
        """After the last step: the grid and the map to the sink, and flush it."""
        if self.grid is not None and self.n_cycles:
            send_grid(self.sink, self.grid)
        if self.map.places:
            self.send_map()
        self.sink.flush()

    def send_map(self) -> None:
        """The map of places to the sink: each place's frame in the world frame (composed along
        the arcs from the first place's pose), its view, its arcs. Not derived for the
        do-nothing sink: composing every frame each keyframe grows with the map."""
        if type(self.sink) is NullSink:
            return
        places, arcs = map_drawings(self.map, self._T_world_first)
        self.sink.map(places, arcs, self.map.current_id)

    def _record(
        self,
        obs: Observation,
        view: LocalView | None,
        located: Located | None,
        t_model: float,
        t_grid: float,
        t_sink: float,
    ) -> StepRecord:
        m = self.map
        T_place_robot = None
        if m.related_id is not None:
            T_place_robot = m.T_place_robot
            if located is None and self._odom_last_view is not None:
                # no view this cycle: the robot has moved by odometry since the last one
                moved = between(self._odom_last_view, obs.odom_pose)
                T_place_robot = compose(m.T_place_robot, moved)
        times = StageTimes(
            t_model,
            located.match_ms if located else 0.0,
            located.merge_ms if located else 0.0,
            t_grid,
            t_sink,
        )
        L = located
        return StepRecord(
            cycle=self.n_cycles,
            index=obs.index,
            stamp_s=obs.stamp_s,
            has_view=view is not None,
            n_corners=0 if view is None else len(view),
            matched=None if L is None else L.matched,
            reason="" if L is None else L.reason,
            n_pairs=0 if L is None else L.n_pairs,
            place_id=m.related_id if L is None else L.place_id,
            new_place=False if L is None else L.new_place,
            merged=False if L is None else L.merged,
            closed_place_id=None if L is None else L.closed_place_id,
            arc_kind=None if L is None or L.arc is None else L.arc.kind,
            T_place_view=None if L is None else L.T_place_view,
            cov_place_view=None if L is None else L.cov,
            T_place_robot=T_place_robot,
            times=times,
        )


def map_drawings(
    place_map: MapOfPlaces, T_world_first: np.ndarray
) -> tuple[list[PlaceDrawing], list[ArcDrawing]]:
    """The map of places as the sink and the figures draw it: each place's frame in the world
    frame (the first place at ``T_world_first``) with its view, and each arc by its source."""
    frames = place_map.world_frames(T_world_first)
    places = [
        PlaceDrawing(p.id, frames[p.id], p.view, p.n_views)
        for p in place_map.places
        if p.id in frames
    ]
    arcs = [
        ArcDrawing(a.source_id, a.target_id, "loop" if a.loop else a.kind) for a in place_map.arcs
    ]
    return places, arcs


def update_grid(grid: GridLike, obs: Observation, radius_m: float) -> None:
    """SONMAP: fuse an observation's sonar ring into ``grid`` at the true pose (simulation, or a
    log's reference pose), else at the odometric pose, with the laser scan taken there (a model
    that fuses the two reads it), and clear the robot's footprint. The grid frame is the world
    frame (the odometry frame without a reference)."""
    if obs.sonar is None:
        return
    T_grid_robot = obs.true_pose if obs.true_pose is not None else obs.odom_pose
    grid.update_sonar(T_grid_robot, obs.sonar, obs.scan)
    grid.clear_footprint(T_grid_robot, radius_m)


def summary_of(records: list[StepRecord]) -> dict:
    """The cycle's figures over a run (stable keys): views, places, merges, refusals."""
    located = [r for r in records if r.matched is not None]
    return {
        "views": sum(r.has_view for r in records),
        "places": sum(r.new_place for r in records),
        "merges": sum(r.merged for r in records),
        "matched": sum(bool(r.matched) for r in located),
        "refused": sum(r.matched is False for r in located),
    }


__all__ = [
    "Cycle",
    "CycleConfig",
    "StageTimes",
    "StepRecord",
    "ViewModel",
    "summary_of",
    "update_grid",
]
