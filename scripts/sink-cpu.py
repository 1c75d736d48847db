#!/usr/bin/env python3
"""The rerun sink's own CPU time per step, without the robot: fig3's route (seed 1), its
observations, local views and grids computed once, then handed to a ``RerunSink`` (memory
recording) for three laps, ``repeats`` times; prints the median process CPU time (all
threads) per step. For comparing two versions of ``viz`` on a busy machine, where
``diktiometric bench viz``'s wall-clock figures drown in other processes' load: run it
alternately on both, e.g. with an older ``viz/`` unpacked first on the path::

    git archive REV viz | tar -x -C /tmp/viz-before
    PYTHONPATH=/tmp/viz-before:. python scripts/sink-cpu.py --label before
    PYTHONPATH=. python scripts/sink-cpu.py --label after
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--laps", type=int, default=3)
    parser.add_argument("--label", default="")
    args = parser.parse_args()

    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.runners.simulate import observations_of, segments_by_material
    from diktiometric.sink import log_local_view, log_observation
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from sensors.world import resolve_world
    from viz.rerun.sink import RerunSink, new_recording

    world = resolve_world("fig3")
    observations = observations_of(world, seed=1)
    views = [extract_local_view(o.scan) for o in observations]
    grid = OccupancyGrid(GridSpec.for_world(world))
    grids = []
    for k, obs in enumerate(observations):
        grid.update_sonar(obs.true_pose, obs.sonar)
        grid.clear_footprint(obs.true_pose, world.robot_radius_m)
        grids.append((grid.probability(), grid.entropy_bits()) if k % 10 == 0 else None)
    origin = np.asarray(grid.spec.origin_xy)

    def run() -> float:
        rec = new_recording()
        memory = rec.memory_recording()  # kept alive while the sink sends
        sink = RerunSink(rec)
        start = time.process_time()
        sink.world(segments_by_material(world), world.start_pose, world.robot_radius_m)
        cycle = 0
        for _ in range(args.laps):
            for obs, view, arrays in zip(observations, views, grids, strict=True):
                log_observation(sink, obs, cycle=cycle)
                log_local_view(sink, view)
                if arrays is not None:
                    sink.occupancy(*arrays, origin, grid.spec.resolution_m)
                cycle += 1
        sink.close()
        del memory
        return (time.process_time() - start) / cycle * 1e3

    run()  # warm-up
    per_step = [run() for _ in range(args.repeats)]
    print(
        f"{args.label} sink CPU per step: median {np.median(per_step):.4f} ms, "
        f"min {min(per_step):.4f} ms ({args.repeats} x {args.laps} laps of fig3)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
