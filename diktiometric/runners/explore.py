"""The exploration runner: the robot explores a world it does not know, by itself (paper,
sections 2.C, 3 and 4).

Library first: :func:`explore_run` builds the DAAR architecture (``diktiometric.agents``),
runs it until EXPLORER stops (no acceptable proposal left, or a budget) and returns an
:class:`ExploreResult`; the command only parses, opens a sink, draws the figures and prints.

The agents by strategy (``--strategy``; PP plans on the representations that take part):

=============  ==========================  =================================================
strategy       representation agents       PP's costmap
=============  ==========================  =================================================
negotiated     LASMAP + SONMAP             the sonar grid, with the laser's obstacles added
lasmap         LASMAP                      the laser's free space only (blind to glass)
sonmap         SONMAP                      the sonar grid only (blind to absorbers)
frontier       FRONTIER (Yamauchi 1997)    the sonar grid only
=============  ==========================  =================================================

Every agent is always there (LASER, SONAR, PP, MOVE, GUIEX and EXPLORER); the sonar grid and
the map of places are built in every run (the cycle step, ``diktiometric.cycle``, runs after
every motion of at most ``step_m``), so the coverage figures compare like with like.

Frames: the grid frame is the world frame — the cycle fuses the sonar at the true pose in
simulation, and LASMAP's laser free space and its chains (the views it plans on) follow the
same rule. The map of places is the cycle's own (``ExploreConfig.places``: the network of
places by default, the paper's odometric places with ``"paper"``); ``wall_coverage`` and
``median_view_error_m`` (how far the map puts each view from where it was taken) measure it as
it is. LASMAP plans on the grid's frame because the paper's places drift by metres over an
exploration's turns in place, and the network's still drift in the corridor.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diktiometric.agents.control import (
    ExplorerAgent,
    MoveAgent,
    MoveConfig,
    PlannerAgent,
    RoundStats,
)
from diktiometric.agents.frontier import FrontierConfig
from diktiometric.agents.knowledge import Knowledge
from diktiometric.agents.negotiation import Negotiation, NegotiationConfig, path_lengths
from diktiometric.agents.representation import (
    FrontierAgent,
    LasmapAgent,
    LasmapAgentConfig,
    SonmapAgent,
)
from diktiometric.agents.scheduler import Architecture
from diktiometric.agents.sensing import GuiexAgent, LaserAgent, SonarAgent
from diktiometric.cycle import Cycle, CycleConfig, StepRecord, map_drawings
from diktiometric.evaluation.coverage import (
    coverage_reachable,
    coverage_truth,
    distance_to,
    wall_coverage,
)
from diktiometric.lasmap.features import extract_local_view
from diktiometric.lasmap.matching.scan_to_map import SLIDE_STEPS_M, ScanToMapConfig
from diktiometric.lasmap.strategy import LasmapStrategyConfig, closed_polygons
from diktiometric.lasmap.views import LocalView
from diktiometric.map.loop_closure import LoopConfig
from diktiometric.map.mapping import Mapper, MappingConfig
from diktiometric.map.persistence import save_map
from diktiometric.map.tracking import TrackingConfig
from diktiometric.planner import PlannerConfig
from diktiometric.results import write_json
from diktiometric.runners.progress import progress_bar
from diktiometric.runners.simulate import robot_config_dict, segments_by_material
from diktiometric.sink import NullSink, Sink
from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid, SonarModel, write_map_server
from diktiometric.sonmap.strategy import SonmapConfig
from sensors.errors import ConfigError
from sensors.geometry import compose
from sensors.robot import RobotConfig, SimRobot
from sensors.world import World

log = logging.getLogger(__name__)

STRATEGIES = ("negotiated", "lasmap", "sonmap", "frontier")
RUN_LOG_NAME = "run.jsonl"
FIGURE_NAME = "fig3.png"
COVERAGE_FIGURE_NAME = "coverage.png"
MAP_NAME = "map.json"
# The map of places' scan registration while exploring (keyframes about 0.5 m apart): a fit
# under information ratio 0.05 (its weakest axis measured by the slide, scan_to_map) is
# degenerate, that axis left to the prediction. At the mapping's 0.02 the office with seed 6
# tracked keyframes against points a chain of degenerate fits had left 3-4 cm off along the
# corridor, and its map's wall coverage was 0.80 (0.99 at 0.05). Not the mapping's default: a
# scan a metre apart, odometry holds that axis worse than such a fit (docs/mapping.md,
# "Near-degenerate fits and loose frames").
EXPLORE_REGISTRATION = ScanToMapConfig(min_information_ratio=0.05, slide_steps_m=SLIDE_STEPS_M)
# ... and a place such a fit opened is loose (diktiometric.map.tracking.TrackingConfig).
EXPLORE_TRACKING = TrackingConfig(loose_places=True)
# exit reasons: the work is done, a budget ran out, or the run could not start
DONE = "done"
EXIT_REASONS = (
    DONE,
    "max_cycles",
    "max_distance",
    "max_time",
    "interrupted",
    "start_blocked",
    "no_free_space",
    "no_corners",
)


@dataclass(frozen=True)
class ExploreConfig:
    """One exploration. Budgets: ``max_cycles`` sensings, ``max_distance_m`` travelled,
    ``max_time_s`` of wall time (None: no limit). ``planner_margin_m`` is added to the robot's
    radius for PP's inflation; ``free_thresh`` is the p(occupied) under which PP counts a cell
    free (0.46: one sonar reading's free evidence, p 0.45 — map_server's 0.196 takes seven,
    and the robot could not leave its own disk). ``coverage_every``: cycles between two points
    of the coverage curve. ``sonar_model``: the grid's inverse sonar model:
    :meth:`SonarModel.fused` by default (the echoes the laser explains narrowed to its points,
    so the wide beam puts no phantom wall across a door, while glass the laser does not see
    keeps the sonar's whole arc), or the sonar's alone, the paper's SONMAP
    (``SonarModel(occlusion_logodds=None)``; both without occlusion, which keeps a cell once
    held occupied from being cleared by the free cones behind it). docs/explore.md compares
    them on every built-in world."""

    strategy: str = "negotiated"
    seed: int = 1
    max_cycles: int = 2000
    max_distance_m: float = 500.0
    max_time_s: float | None = None
    resolution_m: float = 0.05
    planner_margin_m: float = 0.05
    free_thresh: float = 0.46
    robot: RobotConfig = field(default_factory=RobotConfig)
    cycle: CycleConfig = field(default_factory=CycleConfig)
    move: MoveConfig = field(default_factory=MoveConfig)
    negotiation: NegotiationConfig = field(default_factory=NegotiationConfig)
    lasmap: LasmapStrategyConfig = field(default_factory=LasmapStrategyConfig)
    # The agents' scoring: LasmapAgentConfig(nearness="planner") and SonmapConfig(
    # travel_scale_m=5.0, travel="path") weigh nearness by path length (docs/explore.md,
    # "Nearness by path length in the agents' scoring": shorter on the office and the corridor,
    # one fig3 target not reached, so not the default).
    lasmap_agent: LasmapAgentConfig = field(default_factory=LasmapAgentConfig)
    sonmap: SonmapConfig = field(default_factory=SonmapConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    coverage_every: int = 1
    # The map of places the cycle grows: "ours" — the network of places with registered arcs
    # and loop closure (diktiometric.map.mapping.Mapper); "paper" — the paper's places with
    # odometric arcs (diktiometric.map.places.PlaceMap). Measured on fig3's route, seed 1:
    # median pose error 0.011 m against 0.50 m.
    places: str = "ours"
    sonar_model: SonarModel = field(default_factory=SonarModel.fused)
    # PP, with LASMAP, counts free only what the laser saw free too (Knowledge's
    # laser_gap_cells: the gaps between beams it closes); None: the sonar's free alone.
    pp_laser_gap_cells: int | None = 2

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ConfigError(
                f"explore: strategy must be one of {', '.join(STRATEGIES)}, got {self.strategy!r}"
            )
        if self.places not in ("ours", "paper"):
            raise ConfigError(f"explore: places must be 'ours' or 'paper', got {self.places!r}")
        if self.max_cycles < 1 or not self.max_distance_m > 0:
            raise ConfigError("explore: max_cycles >= 1 and max_distance_m > 0")
        if self.max_time_s is not None and not self.max_time_s > 0:
            raise ConfigError("explore: max_time_s must be positive")
        if self.pp_laser_gap_cells is not None and self.pp_laser_gap_cells < 0:
            raise ConfigError("explore: pp_laser_gap_cells must be >= 0 or None")
        if self.coverage_every < 1:
            raise ConfigError("explore: coverage_every must be >= 1")


@dataclass(frozen=True, eq=False)
class ExploreResult:
    """Figures (see :meth:`summary`) and plain data for the figures (world frame)."""

    out_dir: Path
    exit_reason: str
    exit_detail: str
    cycles: int
    distance_m: float
    collisions: int
    stats: RoundStats
    coverage_reachable: float
    wall_coverage: float
    wall_coverage_views: float
    closed_polygons: int
    corners_seen: int
    places: int
    loop_closures: int
    wall_time_s: float
    distance_curve_m: np.ndarray
    coverage_curve: np.ndarray
    true_xy: np.ndarray
    map_segments_xy: np.ndarray
    place_drawings: list
    arc_drawings: list
    prob_grid: np.ndarray
    spec: GridSpec | None
    right_side: dict
    view_error_m: float
    stage_ms: dict
    cycle_ms: float
    round_ms: float
    cycle_cpu_ms: float
    round_cpu_ms: float
    agent_messages: int
    blackboard_writes: int
    chosen_outside_reach: int
    echo_stops: int

    def summary(self) -> dict:
        s = self.stats
        d90 = distance_to(self.distance_curve_m, self.coverage_curve, 0.9)
        d95 = distance_to(self.distance_curve_m, self.coverage_curve, 0.95)
        return {
            "exit_reason": self.exit_reason,
            "exit_detail": self.exit_detail,
            "work_done": self.exit_reason == DONE,
            "coverage_reachable": round(self.coverage_reachable, 4),
            "wall_coverage": round(self.wall_coverage, 4),
            "wall_coverage_views": round(self.wall_coverage_views, 4),
            "closed_polygons": self.closed_polygons,
            "corners_seen": self.corners_seen,
            "distance_m": round(self.distance_m, 3),
            "distance_to_90": None if d90 is None else round(d90, 3),
            "distance_to_95": None if d95 is None else round(d95, 3),
            "cycles": self.cycles,
            "collisions": self.collisions,
            "rounds": s.rounds,
            "proposals": s.proposals,
            "vetoes": s.vetoes,
            "counter_proposals": s.counter_proposals,
            "chosen": s.chosen,
            "chosen_by": dict(sorted((s.chosen_by or {}).items())),
            "chosen_unreachable": s.chosen_unreachable,
            "chosen_outside_reach": self.chosen_outside_reach,
            "echo_stops": self.echo_stops,
            "pp_rejected": s.pp_rejected,
            "places": self.places,
            "loop_closures": self.loop_closures,
            "right_side": self.right_side,
            "agent_messages": self.agent_messages,
            "blackboard_writes": self.blackboard_writes,
            "median_view_error_m": round(self.view_error_m, 4),
            "median_cycle_ms": round(self.cycle_ms, 3),
            "median_round_ms": round(self.round_ms, 3),
            "median_cycle_cpu_ms": round(self.cycle_cpu_ms, 3),
            "median_round_cpu_ms": round(self.round_cpu_ms, 3),
            "wall_time_s": round(self.wall_time_s, 3),
        }


def map_segments(cycle: Cycle, T_world_first: np.ndarray) -> np.ndarray:
    """Edges of every place's view (its chains) in the world frame, (M, 2, 2)."""
    from sensors.geometry import transform_points

    frames = cycle.map.world_frames(T_world_first)
    out = []
    for place in cycle.map.places:
        if place.id not in frames:
            continue
        view = place.view
        xy = {c.id: c.xy for c in view.corners}
        for chain in view.chains:
            for a, b in chain.edge_pairs():
                out.append(transform_points(frames[place.id], np.stack([xy[a], xy[b]])))
    return np.array(out).reshape(-1, 2, 2)


def places_document(cycle: Cycle, T_world_first: np.ndarray) -> dict:
    """The map of places as JSON-able data: every place (its frame in the world frame, its
    view's corners and chains in the place frame) and every arc (its displacement, covariance
    and source), and the robot's place."""
    frames = cycle.map.world_frames(T_world_first)
    places = []
    for p in cycle.map.places:
        view = p.view
        places.append(
            {
                "id": p.id,
                "T_world_place": frames.get(p.id),
                "n_views": p.n_views,
                "corners": [
                    {
                        "id": c.id,
                        "xy": c.xy,
                        "cov": c.cov,
                        "kind": c.kind.value,
                        "ending_reason": None if c.ending_reason is None else c.ending_reason.value,
                    }
                    for c in view.corners
                ],
                "chains": [
                    {"corner_ids": list(ch.corner_ids), "closed": ch.closed} for ch in view.chains
                ],
            }
        )
    arcs = [
        {
            "source": a.source_id,
            "target": a.target_id,
            "T_source_target": a.T_source_target,
            "cov": a.cov,
            "kind": a.kind,
            "loop": a.loop,
        }
        for a in cycle.map.arcs
    ]
    return {
        "format": "diktiometric-places",
        "version": 1,
        "places": places,
        "arcs": arcs,
        "current_place": cycle.map.current_id,
    }


def _right_side_of(world: World) -> float | None:
    """fig3's glass partition: the x of a vertical glass polyline spanning the world's
    height, if the world has one (the right-hand side beyond it is unreachable)."""
    for ob in world.obstacles:
        v = ob.vertices_xy
        if ob.material == "glass" and not ob.closed and len(v) == 2 and v[0, 0] == v[1, 0]:
            _, ymin, _, ymax = world.bounds()
            if min(v[:, 1]) <= ymin + 1e-9 and max(v[:, 1]) >= ymax - 1e-9:
                return float(v[0, 0])
    return None


def explore_run(
    world: World,
    out_dir: str | Path,
    config: ExploreConfig = ExploreConfig(),
    sink: Sink | None = None,
    progress: bool = False,
) -> ExploreResult:
    """Explore ``world`` and write ``run.jsonl`` (observations and the agents' events), the
    grid (``map.yaml`` + ``map.pgm``), ``config.json`` and ``summary.json`` into ``out_dir``.
    A run stopped part-way (a budget, Ctrl-C) still writes all of them; bad input (a start
    inside an obstacle, no free space) writes its summary with the exit reason and raises
    nothing."""
    from sensors.logs.runlog import RunLogHeader, RunLogWriter

    t_start = time.perf_counter()
    sink = sink if sink is not None else NullSink()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(config.seed)
    robot = SimRobot(world, rng, config.robot)
    radius = robot.radius_m
    planner = PlannerConfig(
        robot_radius_m=radius + config.planner_margin_m, free_thresh=config.free_thresh
    )
    # The grid covers the obstacles and the start (a world's bounds are its obstacles').
    xmin, ymin, xmax, ymax = world.bounds()
    sx, sy = (float(v) for v in world.start_pose[:2])
    bounds = (min(xmin, sx), min(ymin, sy), max(xmax, sx), max(ymax, sy))
    spec = GridSpec.around(bounds, config.resolution_m, margin_m=0.5)
    grid = OccupancyGrid(spec, config.sonar_model)
    write_json(
        out_dir / "config.json",
        {
            "world": world.source,
            "explore": _config_dict(config),
            "planner": dataclasses.asdict(planner),
        },
    )
    truth = coverage_truth(world, spec, radius, config.robot.laser.max_range_m)
    right_x = _right_side_of(world)
    off_reach_m = _distance_to_reach(truth)
    members = {
        "negotiated": frozenset({"LASMAP", "SONMAP"}),
        "lasmap": frozenset({"LASMAP"}),
        "sonmap": frozenset({"SONMAP"}),
        "frontier": frozenset({"SONMAP"}),
    }[config.strategy]
    knowledge = Knowledge.create(
        spec, grid, planner, members, config.lasmap, config.pp_laser_gap_cells
    )
    knowledge.robot_xy = robot.true_pose[:2].copy()
    knowledge.T_world_robot = robot.true_pose.copy()

    if (out_dir / RUN_LOG_NAME).exists():
        (out_dir / RUN_LOG_NAME).unlink()  # a results folder holds one run
    header = RunLogHeader(
        world=world.name if world.source.endswith(f"{world.name}.json") else world.source,
        seed=config.seed,
        sensors=robot_config_dict(config.robot),
        extra={"explore": config.strategy},
    )
    sink.world(segments_by_material(world), world.start_pose, radius)
    state = _RunState()
    start_problem = _start_problem(world, radius, truth)
    # One log holds the run: the observations, and among them every message and blackboard
    # write of the agents (event records, in the scheduler's order).
    with RunLogWriter(out_dir / RUN_LOG_NAME, header) as run_log:
        features = config.cycle.features

        def model(obs) -> LocalView | None:
            # The cycle's Model, keeping the view for LASMAP (the record does not hold it).
            state.view = None
            if obs.scan is not None:
                state.view = extract_local_view(obs.scan, features, obs.index, obs.stamp_s)
            return state.view

        place_map = None
        if config.places == "ours":
            place_map = Mapper(
                MappingConfig(
                    features=features,
                    match=config.cycle.match,
                    registration=EXPLORE_REGISTRATION,
                    tracking=EXPLORE_TRACKING,
                    loop=LoopConfig(),
                )
            )
        cycle = Cycle(
            config.cycle,
            sink=sink,
            grid=grid,
            run_log=run_log,
            radius_m=radius,
            model=model,
            place_map=place_map,
        )
        guiex = GuiexAgent(sink, grid, config.cycle.grid_every)

        def record(rec: dict) -> None:
            run_log.write_event(rec)
            guiex.message(rec)

        arch = Architecture(record)
        T_world_first = robot.true_pose.copy()
        bar = progress_bar(
            progress, config.max_cycles, f"explore {world.name} ({config.strategy})", unit="cycle"
        )

        def budget() -> str | None:
            if state.cycles >= config.max_cycles:
                return "max_cycles"
            if robot.distance_m >= config.max_distance_m:
                return "max_distance"
            if config.max_time_s is not None and time.perf_counter() - t_start > config.max_time_s:
                return "max_time"
            return None

        def sense(move=None) -> None:
            prev = robot.true_pose.copy() if move is None else state.last_pose
            obs = robot.sense()
            t0, c0 = time.perf_counter(), time.process_time()
            rec = cycle.step(obs)
            state.cycle_ms.append((time.perf_counter() - t0) * 1e3)
            state.cycle_cpu_ms.append((time.process_time() - c0) * 1e3)
            state.stage_ms.append(dataclasses.astuple(rec.times))
            if move is not None:
                grid.clear_swept(prev, obs.true_pose, radius)  # it drove through them
            state.last_pose = obs.true_pose.copy()
            knowledge.robot_xy = obs.true_pose[:2].copy()
            knowledge.T_world_robot = obs.true_pose.copy()
            knowledge.version += 1
            T_world_view = _view_pose(cycle, rec, T_world_first, obs)
            view, state.view = state.view, None
            state.view_err.append(float(np.hypot(*(T_world_view[:2] - obs.true_pose[:2]))))
            if view is not None and "LASMAP" not in members:
                # No LASMAP agent: the chains still grow, for the summary's closed polygons.
                knowledge.chains.add_view(view, obs.true_pose)
            state.cycles += 1
            if state.cycles % config.coverage_every == 0 or state.cycles == 1:
                state.curve_d.append(robot.distance_m)
                state.curve_c.append(coverage_reachable(grid.logodds, truth))
            state.true_xy.append(obs.true_pose[:2].copy())
            arch.blackboard.write(
                "sensed",
                {
                    "cycle": state.cycles - 1,
                    "index": obs.index,
                    "obs": obs,
                    "view": view,
                    "T_world_view": T_world_view,
                    "T_grid_robot": obs.true_pose,
                    "place_id": rec.place_id,
                    "T_place_robot": rec.T_place_robot,
                    "matched": rec.matched,
                },
                "MOVE",
            )
            bar.update(1)

        def on_round(neg: Negotiation, chosen: int | None, path: np.ndarray) -> None:
            if chosen is not None:
                # A chosen target the robot's centre cannot come within arrival distance of in
                # the true world (inside the glass case, beyond the glass partition): a bad
                # choice, whatever became of the drive.
                (r,), (c,) = spec.cell_of(np.asarray(neg.proposals[chosen].target_xy))
                inside = spec.inside(np.array([r]), np.array([c]))[0]
                if not inside or off_reach_m[r, c] > config.move.arrive_m:
                    state.chosen_outside += 1
            # fig3's right-hand side, beyond the glass partition: proposed, vetoed, chosen.
            if right_x is not None:
                if chosen is not None and neg.proposals[chosen].target_xy[0] > right_x:
                    state.right["chosen_any_proposer"] += 1
                for p in neg.proposals.values():
                    if p.proposer == "LASMAP" and p.target_xy[0] > right_x:
                        state.right["proposed"] += 1
                        if neg.vetoes(p.proposal_id):
                            state.right["vetoed"] += 1
                        elif p.proposal_id in neg.rejected:
                            state.right["no_path"] += 1
                        if chosen == p.proposal_id:
                            state.right["chosen"] += 1

        explorer = ExplorerAgent(
            config.negotiation,
            budget,
            on_round,
            travel=lambda xy: path_lengths(knowledge.costmap(), xy),
        )
        move = MoveAgent(robot, sense, budget, config.move)
        agents = [LaserAgent(), SonarAgent()]
        if "LASMAP" in members:
            agents.append(LasmapAgent(knowledge, config.negotiation, config.lasmap_agent))
        if config.strategy in ("negotiated", "sonmap"):
            agents.append(SonmapAgent(knowledge, config.negotiation, config.sonmap))
        if config.strategy == "frontier":
            agents.append(FrontierAgent(knowledge, config.negotiation, config.frontier))
        for a in (*agents, explorer, PlannerAgent(knowledge), move, guiex):
            arch.add(a)
        exit_reason, exit_detail = None, ""
        try:
            if start_problem is not None:
                exit_reason, exit_detail = start_problem
            else:
                sense(None)
                while explorer.exit_reason is None and arch.step():
                    pass
                exit_reason = explorer.exit_reason or "done"
                exit_detail = explorer.exit_detail
                if knowledge.chains.n_corners_seen == 0:
                    exit_detail = f"the laser saw no corner at all ({exit_reason}: {exit_detail})"
                    exit_reason = "no_corners"
        except KeyboardInterrupt:
            exit_reason, exit_detail = "interrupted", "Ctrl-C"
        finally:
            bar.close()
            cycle.finish()
        segs = map_segments(cycle, T_world_first)
        place_drawings, arc_drawings = map_drawings(cycle.map, T_world_first)
        result = ExploreResult(
            out_dir=out_dir,
            exit_reason=exit_reason,
            exit_detail=exit_detail,
            cycles=state.cycles,
            distance_m=robot.distance_m,
            collisions=robot.collisions,
            stats=explorer.stats,
            coverage_reachable=coverage_reachable(grid.logodds, truth),
            wall_coverage=wall_coverage(segs, truth),
            wall_coverage_views=wall_coverage(knowledge.chains.all_edges(), truth),
            closed_polygons=closed_polygons(knowledge.chains),
            corners_seen=knowledge.chains.n_corners_seen,
            places=len(cycle.map.places),
            loop_closures=sum(1 for a in cycle.map.arcs if a.loop),
            wall_time_s=time.perf_counter() - t_start,
            distance_curve_m=np.asarray(state.curve_d),
            coverage_curve=np.asarray(state.curve_c),
            true_xy=np.asarray(state.true_xy).reshape(-1, 2),
            map_segments_xy=segs,
            place_drawings=place_drawings,
            arc_drawings=arc_drawings,
            prob_grid=grid.probability(),
            spec=spec,
            right_side=dict(state.right) if right_x is not None else {},
            view_error_m=float(np.median(state.view_err)) if state.view_err else 0.0,
            stage_ms=_stage_medians(state.stage_ms),
            cycle_ms=float(np.median(state.cycle_ms)) if state.cycle_ms else 0.0,
            round_ms=float(np.median(explorer.round_ms)) if explorer.round_ms else 0.0,
            cycle_cpu_ms=float(np.median(state.cycle_cpu_ms)) if state.cycle_cpu_ms else 0.0,
            round_cpu_ms=float(np.median(explorer.round_cpu_ms)) if explorer.round_cpu_ms else 0.0,
            agent_messages=arch.bus.sent,
            blackboard_writes=arch.blackboard.writes,
            chosen_outside_reach=state.chosen_outside,
            echo_stops=move.echo_stops,
        )
    write_map_server(grid, out_dir)
    if place_map is not None:  # the network's saved map (diktiometric.map.persistence)
        save_map(place_map, out_dir / MAP_NAME)
    else:
        write_json(out_dir / MAP_NAME, places_document(cycle, T_world_first))
    write_json(out_dir / "summary.json", result.summary())
    return result


@dataclass
class _RunState:
    cycles: int = 0
    last_pose: np.ndarray | None = None
    curve_d: list = field(default_factory=list)
    curve_c: list = field(default_factory=list)
    true_xy: list = field(default_factory=list)
    cycle_ms: list = field(default_factory=list)
    right: dict = field(
        default_factory=lambda: {
            "proposed": 0,
            "vetoed": 0,
            "no_path": 0,
            "chosen": 0,
            "chosen_any_proposer": 0,
        }
    )
    view: object = None
    view_err: list = field(default_factory=list)
    stage_ms: list = field(default_factory=list)
    cycle_cpu_ms: list = field(default_factory=list)
    chosen_outside: int = 0


def _view_pose(cycle: Cycle, rec: StepRecord, T_world_first: np.ndarray, obs) -> np.ndarray:
    """Where the map of places puts this observation's view in the world frame: its place's
    frame (composed along the arcs) and D; the true pose while no place holds it."""
    if rec.place_id is not None:
        frames = cycle.map.world_frames(T_world_first)
        T = rec.T_place_view if rec.T_place_view is not None else rec.T_place_robot
        if rec.place_id in frames and T is not None:
            return compose(frames[rec.place_id], T)
    return np.asarray(obs.true_pose, dtype=float)


def _distance_to_reach(truth) -> np.ndarray:
    """Distance [m] from every cell centre to the nearest truly reachable one (0 on them)."""
    from scipy import ndimage

    if not truth.reachable.any():
        return np.full(truth.reachable.shape, np.inf)
    return ndimage.distance_transform_edt(~truth.reachable, sampling=truth.spec.resolution_m)


def _start_problem(world: World, radius_m: float, truth) -> tuple[str, str] | None:
    start = np.asarray(world.start_pose[:2], dtype=float)
    if world.clearance(start) < radius_m:
        return (
            "start_blocked",
            f"the robot (radius {radius_m} m) at its start ({start[0]:.2f}, {start[1]:.2f}) "
            f"overlaps an obstacle",
        )
    cell_area = truth.spec.resolution_m**2
    if truth.reachable.sum() * cell_area < math.pi * radius_m**2:
        return (
            "no_free_space",
            f"less free space than the robot's own disk round its start "
            f"({truth.reachable.sum() * cell_area:.3f} m^2)",
        )
    return None


def _stage_medians(rows: list[tuple]) -> dict:
    """Median wall time [ms] of each stage of the cycle step over the run."""
    from diktiometric.cycle import StageTimes

    names = [f.name for f in dataclasses.fields(StageTimes)]
    if not rows:
        return dict.fromkeys(names, 0.0)
    a = np.asarray(rows, dtype=float)
    return {n: round(float(np.median(a[:, k])), 3) for k, n in enumerate(names)}


def _config_dict(config: ExploreConfig) -> dict:
    return dataclasses.asdict(config)


__all__ = ["EXIT_REASONS", "STRATEGIES", "ExploreConfig", "ExploreResult", "explore_run"]
