"""CPU time of each part of an exploration cycle, per cycle (the split of docs/explore.md).

    python scripts/cycle_times.py [--cycles 150]

Runs ``diktiometric bench explore``'s exploration (fig3, seed 1, the default strategy) with
the cycle step's parts wrapped by CPU timers (``time.process_time``) summed within each step.
Times are inclusive (the tracking fit contains the tracking map's flush, the grid its laser
normals). Prints one JSON object: the bench's medians and, per part, the median over the steps
that ran it and the number of those steps, in ms.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict

import cpu_timers
import numpy as np

import diktiometric.cycle as cycle
import diktiometric.lasmap.matching.scan_to_map as scan_to_map
import diktiometric.map.mapping as mapping
import diktiometric.runners.explore as explore
import diktiometric.sonmap.occupancy as occupancy
import diktiometric.sonmap.sonar_model as sonar_model
import sensors.logs.runlog as runlog

_STEP: dict[str, float] = defaultdict(float)
_STEPS: list[dict[str, float]] = []


def _timed(owner, name: str, label: str) -> None:
    """Add ``owner.name``'s CPU time within a step under ``label``."""

    def record(seconds: float) -> None:
        _STEP[label] += seconds

    cpu_timers.wrap(owner, name, record)


def _instrument() -> None:
    step = cycle.Cycle.step

    def timed_step(self, obs):
        _STEP.clear()
        t0 = time.process_time()
        record = step(self, obs)
        _STEP["step"] = time.process_time() - t0
        _STEPS.append(dict(_STEP))
        return record

    cycle.Cycle.step = timed_step
    _timed(runlog.RunLogWriter, "write", "run log record")
    _timed(explore, "extract_local_view", "Model (extract_local_view)")
    _timed(mapping, "register_scan", "tracking fit (register_scan)")
    _timed(scan_to_map.PlaceMap, "_flush", "  clouds' trees and normals (PlaceMap flush)")
    _timed(mapping, "match_views", "corner match (match_views)")
    _timed(mapping, "merge_wls", "WLS merge (merge_wls)")
    _timed(mapping, "grow", "a place's cloud grown")
    _timed(mapping.TrackingMap, "add", "the tracking map grown")
    _timed(mapping, "close_loops", "loop closure")
    _timed(cycle, "update_grid", "grid (update_grid)")
    _timed(occupancy, "scan_points", "  laser points and normals")
    _timed(sonar_model, "_free_cones", "  free cones")
    _timed(sonar_model, "_explained_cells", "  echoes the laser explains")
    _timed(sonar_model, "_occupied_arcs", "  occupied arcs")


def main() -> None:
    r = cpu_timers.bench_exploration(__doc__.splitlines()[0], _instrument)
    split = {}
    for part in sorted({k for got in _STEPS for k in got}):
        ms = np.array([got[part] for got in _STEPS if part in got]) * 1e3
        split[part] = {"median_ms": round(float(np.median(ms)), 3), "steps": int(ms.size)}
    out = {
        "cycles": r.cycles,
        "median_cycle_cpu_ms": round(r.cycle_cpu_ms, 3),
        "cycle_parts_cpu": split,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
