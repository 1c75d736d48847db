"""GUIEX speed: what the rerun sink adds to the time per simulated step (goal: at most 10 %).

One "step" is what ``diktiometric simulate`` does per observation on fig3's route (seed 1):
``robot`` — move and sense only (``drive_route``) plus handing the observation to the sink;
``simulate`` — the whole runner (``simulate_run``: also writes the run log and summary).
Each is timed with the do-nothing sink and with the rerun sink saving an ``.rrd`` file (and,
for ``robot``, into memory). Runs alternate between sinks so that drift hits both alike; the
figure is the median over ``repeats`` runs of the mean time per step.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

WORLD = "fig3"
SEED = 1


def _robot_run(world, sink) -> tuple[float, int]:
    from diktiometric.simulation import segments_by_material
    from diktiometric.sink import log_observation
    from sensors.robot import SimRobot, drive_route

    robot = SimRobot(world, np.random.default_rng(SEED))
    t0 = time.perf_counter()
    sink.world(segments_by_material(world), world.start_pose, robot.radius_m)
    steps = 0
    for obs, _ in drive_route(robot, world.route_xy):
        log_observation(sink, obs)
        steps += 1
    sink.close()
    return time.perf_counter() - t0, steps


def _simulate_run(world, out: Path, sink) -> tuple[float, int]:
    from diktiometric.simulation import simulate_run

    t0 = time.perf_counter()
    result = simulate_run(world, out, seed=SEED, figure=False, sink=sink)
    if sink is not None:
        sink.close()
    return time.perf_counter() - t0, result.steps


def run(repeats: int = 15) -> dict:
    from diktiometric.sink import NullSink
    from sensors.world import resolve_world
    from viz.rerun_sink import RerunSink, new_recording, open_rerun_sink

    world = resolve_world(WORLD)
    with tempfile.TemporaryDirectory(prefix="bench-viz-") as tmp:
        tmp = Path(tmp)

        def rrd_sink(name: str):
            sink, _ = open_rerun_sink(rrd=tmp / f"{name}.rrd")
            return sink

        memory: list = []  # keep the memory recordings alive (a dropped one discards data)

        def memory_sink():
            rec = new_recording()
            memory[:] = [rec.memory_recording()]
            return RerunSink(rec)

        variants = {
            "robot_null": lambda: _robot_run(world, NullSink()),
            "robot_rerun_memory": lambda: _robot_run(world, memory_sink()),
            "robot_rerun_rrd": lambda: _robot_run(world, rrd_sink("robot")),
            "simulate_null": lambda: _simulate_run(world, tmp / "sim-null", None),
            "simulate_rerun_rrd": lambda: _simulate_run(world, tmp / "sim-rrd", rrd_sink("sim")),
        }
        for fn in variants.values():  # warm-up: imports, caches
            fn()
        per_step: dict[str, list[float]] = {k: [] for k in variants}
        steps = 0
        for _ in range(repeats):
            for name, fn in variants.items():
                dt, steps = fn()
                per_step[name].append(dt / steps * 1e3)
        rrd_bytes = (tmp / "sim.rrd").stat().st_size
    med = {k: float(np.median(v)) for k, v in per_step.items()}
    out: dict = {"world": WORLD, "seed": SEED, "steps": steps, "repeats": repeats}
    for name, value in med.items():
        out[f"{name}_ms_per_step"] = round(value, 4)
    for base, variant in (
        ("robot_null", "robot_rerun_memory"),
        ("robot_null", "robot_rerun_rrd"),
        ("simulate_null", "simulate_rerun_rrd"),
    ):
        out[f"{variant}_overhead_pct"] = round(100.0 * (med[variant] / med[base] - 1.0), 2)
    out["rrd_bytes"] = int(rrd_bytes)
    out["goal_overhead_pct"] = 10.0
    return out
