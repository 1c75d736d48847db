"""CPU time of each part of a negotiation round, per round (the split of docs/explore.md).

    python scripts/round_times.py [--cycles 150]

Runs ``diktiometric bench explore``'s exploration (fig3, seed 1, the default strategy) with
the agents' parts wrapped by CPU timers (``time.process_time``) that count only inside a
round (from EXPLORER's call for proposals to a target with a path, or to nothing
acceptable). Times are inclusive (SONMAP's targets contain its stand, gain and smoothing).
Prints one JSON object: the bench's medians and, per part, the median and the mean over the
rounds in ms.
"""

from __future__ import annotations

import json
import time
from collections import defaultdict

import cpu_timers
import numpy as np

import diktiometric.agents.control as control
import diktiometric.agents.representation as representation
import diktiometric.sonmap.separable as separable
import diktiometric.sonmap.strategy as strategy

_IN_ROUND = [False]
_ROUND: dict[str, float] = defaultdict(float)
_ROUNDS: list[dict[str, float]] = []


def _timed(owner, name: str, label: str) -> None:
    """Add ``owner.name``'s CPU time, within a round, under ``label``."""

    def record(seconds: float) -> None:
        _ROUND[label] += seconds

    cpu_timers.wrap(owner, name, record, when=lambda: _IN_ROUND[0])


def _instrument() -> None:
    explorer = control.ExplorerAgent
    tick, timed = explorer.tick, explorer._timed

    def start(self) -> None:
        _ROUND.clear()
        _ROUND["_start"] = time.process_time()
        _IN_ROUND[0] = True
        tick(self)

    def end(self) -> None:
        timed(self)
        _IN_ROUND[0] = False
        got = dict(_ROUND)
        got["round"] = time.process_time() - got.pop("_start")
        _ROUNDS.append(got)

    explorer.tick, explorer._timed = start, end
    sonmap, lasmap = representation.SonmapAgent, representation.LasmapAgent
    for agent in (sonmap, lasmap):
        for part in ("propose", "review", "counter"):
            _timed(agent, part, f"{agent.name} {part}")
    _timed(control, "plan", "PP plan")
    _timed(representation, "choose_stand", "  SONMAP's stand and targets (choose_stand)")
    _timed(strategy, "stand_mask", "    stand mask")
    _timed(strategy, "reducible_entropy", "    reducible entropy")
    _timed(strategy, "information_gain", "    information gain")
    _timed(separable.Separable, "__call__", "    smoothing and the maxima's window (Separable)")
    _timed(sonmap, "_reviewer", "  SONMAP's reviewer (costmap, reach)")


def main() -> None:
    r = cpu_timers.bench_exploration(__doc__.splitlines()[0], _instrument)
    parts = sorted({k for got in _ROUNDS for k in got})
    split = {}
    for part in parts:
        ms = np.array([got.get(part, 0.0) for got in _ROUNDS]) * 1e3
        split[part] = {"median_ms": round(float(np.median(ms)), 2), "mean_ms": round(ms.mean(), 2)}
    out = {
        "rounds": r.stats.rounds,
        "median_cycle_cpu_ms": round(r.cycle_cpu_ms, 2),
        "median_round_cpu_ms": round(r.round_cpu_ms, 2),
        "round_parts_cpu": split,
    }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
