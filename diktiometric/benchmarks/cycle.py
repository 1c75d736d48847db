"""The cycle's speed: ms per step and per stage (model, match, merge, grid, sink) of
``diktiometric.cycle.Cycle`` on office's route (seed 1), for each merge method.

Each repeat steps the whole route through a fresh cycle with the do-nothing sink and the
occupancy grid; a figure is the median over every step of every repeat (``_p90``: the 90th
percentile), so a place's growing cost shows in the tail. The places and merges of the run are
reported beside (the same every repeat: the run is seeded).
"""

from __future__ import annotations

import numpy as np

WORLD = "office"
SEED = 1
STAGES = ("model_ms", "match_ms", "merge_ms", "grid_ms", "sink_ms")


def _run_once(observations, world, method: str):
    from diktiometric.cycle import Cycle, CycleConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

    grid = OccupancyGrid(GridSpec.for_world(world))
    cycle = Cycle(CycleConfig(merge=method), grid=grid, radius_m=world.robot_radius_m)
    return [cycle.step(o) for o in observations]


def run(repeats: int = 3) -> dict:
    import time

    from diktiometric.cycle import summary_of
    from diktiometric.map.mergers import MERGE_METHODS
    from diktiometric.runners.simulate import observations_of
    from sensors.world import resolve_world

    world = resolve_world(WORLD)
    observations = observations_of(world, seed=SEED)
    out: dict = {"world": WORLD, "seed": SEED, "steps": len(observations), "repeats": repeats}
    for method in MERGE_METHODS:
        _run_once(observations[:10], world, method)  # warm-up: imports, caches
        per_stage: dict[str, list[float]] = {s: [] for s in STAGES}
        step_ms: list[float] = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            records = _run_once(observations, world, method)
            step_ms.append((time.perf_counter() - t0) * 1e3 / len(observations))
            for r in records:
                for s in STAGES:
                    per_stage[s].append(getattr(r.times, s))
        out[method] = {
            **summary_of(records),
            "step_ms_mean": float(np.median(step_ms)),  # median over repeats of the mean
            **{f"{s[:-3]}_ms_median": float(np.median(v)) for s, v in per_stage.items()},
            **{f"{s[:-3]}_ms_p90": float(np.percentile(v, 90)) for s, v in per_stage.items()},
        }
    return out
