"""GUIEX speed: what the rerun sink adds to the time per simulated step (goal: at most 10 %).

A step is one observation on fig3's route (seed 1; ``steps`` says how many), at three levels:

- ``robot``: move and sense (``drive_route``) and hand the observation to the sink;
  ``robot_marginal``: the same step without the once-per-run costs (from 1 and 3 laps);
- ``simulate``: the runner (``simulate_run``), which also writes the run log;
- ``simulate_full``: what ``diktiometric simulate --rrd`` does, also computing every scan's
  local view, its place (match and merge) and fusing the sonar into the occupancy grid;
  ``simulate_full_3laps`` the same over three laps of the route (``simulate_full_marginal``:
  from 1 and 3 laps).

Each runs with the do-nothing sink and with the rerun sink saving an ``.rrd`` (``robot`` also
into memory, and with the sink's worker thread, ``_thread``). The sink is opened before the
clock starts; handing it the world, every step, and closing it and its recording (which waits
until everything is written) are timed. Variants alternate so that drift on a shared machine
hits all alike. Each figure is the median (``_min_``: the minimum) over ``repeats`` runs of
the mean time per step: wall time (what a user waits) and process CPU time (``_cpu_``: all
threads, including rerun's encoders; less disturbed by other processes on a shared machine).
``load_average_1min`` says how busy the machine was.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

WORLD = "fig3"
SEED = 1


def _finish(sink) -> None:
    """Close the sink and, for rerun, end its recording (an .rrd's footer is written then):
    timed here, so that no run's teardown falls into the next run's time."""
    sink.close()
    rec = getattr(sink, "rec", None)
    if rec is not None:
        rec.disconnect()


def _robot_run(world, sink, laps: int = 1) -> tuple[float, float, int]:
    from diktiometric.cycle import Cycle, CycleConfig
    from diktiometric.runners.simulate import segments_by_material
    from sensors.robot import SimRobot, drive_route

    robot = SimRobot(world, np.random.default_rng(SEED))
    t0, c0 = time.perf_counter(), time.process_time()
    sink.world(segments_by_material(world), world.start_pose, robot.radius_m)
    cycle = Cycle(CycleConfig(lasmap=False), sink=sink, radius_m=robot.radius_m)
    steps = 0
    for _ in range(laps):  # a later lap drives the route again from where the last ended
        for obs, _ in drive_route(robot, world.route_xy):
            cycle.step(obs)
            steps += 1
    _finish(sink)
    return time.perf_counter() - t0, time.process_time() - c0, steps


def _simulate_run(
    world, out: Path, sink, full: bool = False, laps: int = 1
) -> tuple[float, float, int]:
    from diktiometric.cycle import CycleConfig
    from diktiometric.runners.simulate import simulate_run
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

    grid = OccupancyGrid(GridSpec.for_world(world)) if full else None
    route = np.vstack([world.route_xy] * laps)  # a later lap drives the route again
    t0, c0 = time.perf_counter(), time.process_time()
    result = simulate_run(
        world,
        out,
        seed=SEED,
        route_xy=route,
        figure=False,
        sink=sink,
        grid=grid,
        cycle_config=CycleConfig(lasmap=full),
    )
    if sink is not None:
        _finish(sink)
    return time.perf_counter() - t0, time.process_time() - c0, result.steps


def run(repeats: int = 15) -> dict:
    from diktiometric.sink import NullSink
    from sensors.world import resolve_world
    from viz.rerun.sink import RerunSink, new_recording, open_rerun_sink

    world = resolve_world(WORLD)
    with tempfile.TemporaryDirectory(prefix="bench-viz-") as tmp:
        tmp = Path(tmp)

        def rrd_sink(name: str, background: bool = False):
            sink, _ = open_rerun_sink(rrd=tmp / f"{name}.rrd", background=background)
            return sink

        memory: list = []  # keep the memory recording alive (a dropped one discards data)

        def memory_sink():
            rec = new_recording()
            memory[:] = [rec.memory_recording()]
            return RerunSink(rec)

        variants = {
            "robot_null": lambda: _robot_run(world, NullSink()),
            "robot_rerun_memory": lambda: _robot_run(world, memory_sink()),
            "robot_rerun_rrd": lambda: _robot_run(world, rrd_sink("robot")),
            "robot_rerun_rrd_thread": lambda: _robot_run(world, rrd_sink("thread", True)),
            "robot_3laps_null": lambda: _robot_run(world, NullSink(), laps=3),
            "robot_3laps_rerun_rrd": lambda: _robot_run(world, rrd_sink("laps"), laps=3),
            "simulate_null": lambda: _simulate_run(world, tmp / "s0", None),
            "simulate_rerun_rrd": lambda: _simulate_run(world, tmp / "s1", rrd_sink("sim")),
            "simulate_full_null": lambda: _simulate_run(world, tmp / "f0", NullSink(), True),
            "simulate_full_rerun_rrd": lambda: _simulate_run(
                world, tmp / "f1", rrd_sink("full"), True
            ),
            "simulate_full_3laps_null": lambda: _simulate_run(
                world, tmp / "g0", NullSink(), True, laps=3
            ),
            "simulate_full_3laps_rerun_rrd": lambda: _simulate_run(
                world, tmp / "g1", rrd_sink("full3"), True, laps=3
            ),
        }
        for fn in variants.values():  # warm-up: imports, caches
            fn()
        per_step: dict[str, list[float]] = {k: [] for k in variants}
        cpu_per_step: dict[str, list[float]] = {k: [] for k in variants}
        totals: dict[str, list[tuple[float, float, int]]] = {k: [] for k in variants}
        for _ in range(repeats):
            for name, fn in variants.items():
                dt, cpu, n = fn()
                per_step[name].append(dt / n * 1e3)
                cpu_per_step[name].append(cpu / n * 1e3)
                totals[name].append((dt, cpu, n))
        steps = totals["robot_null"][0][2]
        rrd_bytes = {k: (tmp / f"{k}.rrd").stat().st_size for k in ("robot", "full")}
    med = {k: float(np.median(v)) for k, v in per_step.items()}
    cpu = {k: float(np.median(v)) for k, v in cpu_per_step.items()}
    out: dict = {"world": WORLD, "seed": SEED, "steps": steps, "repeats": repeats}
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    for name, value in med.items():
        out[f"{name}_ms_per_step"] = round(value, 4)
        out[f"{name}_cpu_ms_per_step"] = round(cpu[name], 4)
    for base, variant in (
        ("robot_null", "robot_rerun_memory"),
        ("robot_null", "robot_rerun_rrd"),
        ("robot_null", "robot_rerun_rrd_thread"),
        ("simulate_null", "simulate_rerun_rrd"),
        ("simulate_full_null", "simulate_full_rerun_rrd"),
        ("robot_3laps_null", "robot_3laps_rerun_rrd"),
        ("simulate_full_3laps_null", "simulate_full_3laps_rerun_rrd"),
    ):
        out[f"{variant}_overhead_pct"] = round(100.0 * (med[variant] / med[base] - 1.0), 2)
        out[f"{variant}_added_ms_per_step"] = round(med[variant] - med[base], 4)
        out[f"{variant}_cpu_overhead_pct"] = round(100.0 * (cpu[variant] / cpu[base] - 1.0), 2)
        # the least disturbed runs: on a shared machine the minimum is the steadiest figure
        low = {k: min(per_step[k]) for k in (base, variant)}
        out[f"{variant}_min_overhead_pct"] = round(100.0 * (low[variant] / low[base] - 1.0), 2)
    # the marginal step: (3 laps - 1 lap) / (their difference in steps), without the sink's
    # once-per-run costs (the world, the last batch, the file's end)
    for level in ("robot", "simulate_full"):
        one_steps = totals[f"{level}_null"][0][2]
        for sink_name in ("null", "rerun_rrd"):
            one = np.median(np.array([t[:2] for t in totals[f"{level}_{sink_name}"]]), axis=0)
            three = np.median(
                np.array([t[:2] for t in totals[f"{level}_3laps_{sink_name}"]]), axis=0
            )
            extra = totals[f"{level}_3laps_{sink_name}"][0][2] - one_steps
            name = f"{level}_marginal_{sink_name}"
            out[f"{name}_ms_per_step"] = round((three[0] - one[0]) / extra * 1e3, 4)
            out[f"{name}_cpu_ms_per_step"] = round((three[1] - one[1]) / extra * 1e3, 4)
        for kind in ("", "cpu_"):
            null = out[f"{level}_marginal_null_{kind}ms_per_step"]
            rerun = out[f"{level}_marginal_rerun_rrd_{kind}ms_per_step"]
            out[f"{level}_marginal_rerun_rrd_{kind}overhead_pct"] = round(
                100 * (rerun / null - 1), 2
            )
    out["robot_rrd_bytes"] = rrd_bytes["robot"]
    out["simulate_full_rrd_bytes"] = rrd_bytes["full"]
    out["simulate_full_3laps_steps"] = totals["simulate_full_3laps_null"][0][2]
    out["goal_overhead_pct"] = 10.0
    return out
