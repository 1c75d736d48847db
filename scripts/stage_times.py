"""CPU time of each stage of the map builder, per keyframe (the table of docs/mapping.md).

    python scripts/stage_times.py ../shared/data/intel-raw.clf [--max-observations 1000]

The log is read first; then every observation goes through ``Mapper.process`` with each
stage's function wrapped by a CPU timer (``time.process_time``). Times are inclusive: the EKF
is inside the corner match, the loop gate and the loop registration inside loop closure (the
EKF's share of loop matching is listed apart). Prints one JSON object: ms per keyframe by
stage, the total and the number of keyframes.
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict

import cpu_timers

import diktiometric.cycle as cycle
import diktiometric.lasmap.matching.matcher as matcher
import diktiometric.map.loop_closure as loop_closure
import diktiometric.map.mapping as mapping
import diktiometric.map.tracking as tracking
from sensors.logs import open_log

_CPU_S: dict[str, float] = defaultdict(float)
_IN_LOOPS = [0]  # > 0 while close_loops runs


def _timed(owner, name: str, label: str, loops_apart: bool = False) -> None:
    """Add ``owner.name``'s CPU time under ``label`` (``loops_apart``: under ``label
    (loops)`` while ``close_loops`` runs)."""

    def record(seconds: float) -> None:
        key = f"{label} (loops)" if loops_apart and _IN_LOOPS[0] else label
        _CPU_S[key] += seconds

    cpu_timers.wrap(owner, name, record)


def _instrument() -> None:
    _timed(cycle, "extract_local_view", "extraction")
    _timed(mapping, "match_views", "corner match (current place)")
    _timed(matcher, "estimate_displacement", "EKF (in corner matching)", loops_apart=True)
    _timed(mapping, "merge_wls", "WLS merge")
    _timed(mapping, "register_scan", "tracking fit")
    _timed(mapping, "_heading_search", "tracking fit's heading search")
    _timed(loop_closure, "candidates", "loop gate (candidates)")
    _timed(loop_closure, "_attempt", "loop registration (corners, else ICP)")
    _timed(mapping, "grow", "clouds (a place's)")
    _timed(tracking, "grow", "clouds (the tracking map's)")
    _timed(mapping.Mapper, "update_network", "iSAM2 updates")
    close = mapping.close_loops

    def close_loops(*args, **kwargs):
        _IN_LOOPS[0] += 1
        try:
            return close(*args, **kwargs)
        finally:
            _IN_LOOPS[0] -= 1

    mapping.close_loops = close_loops
    _timed(mapping, "close_loops", "loop closure (all)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log")
    parser.add_argument("--max-observations", type=int, default=None)
    args = parser.parse_args()
    observations = list(open_log(args.log).observations)[: args.max_observations]
    _instrument()
    mapper = mapping.Mapper(mapping.MappingConfig())
    t0 = time.process_time()
    for obs in observations:
        mapper.process(obs)
    total_s = time.process_time() - t0
    n_key = sum(mapper.trajectory.keyframe)
    out = {k: round(v / n_key * 1e3, 2) for k, v in sorted(_CPU_S.items(), key=lambda x: -x[1])}
    out["total"] = round(total_s / n_key * 1e3, 2)
    out["keyframes"] = n_key
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
