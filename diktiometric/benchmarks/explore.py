"""Exploration speed: the median time of one cycle (sense, model, match, merge, grid — the
cycle step) and of one negotiation round (from EXPLORER's call for proposals to a target with
a path, or to nothing acceptable), on an exploration of ``fig3`` (seed 1, the default
strategy). Goals on 2 cores: a cycle <= 10 ms, a round <= 20 ms.

``repeats`` is the exploration's budget in cycles. The round's time includes every agent's
part: LASMAP's viewpoints and reviews, SONMAP's entropy targets and its reviews (one
``SonmapReviewer`` a round), counter-proposals, PP's A*. The ``*_cpu_ms``
figures are the process's CPU time over the same spans: on a shared machine they say what
the code costs when the wall-clock figures are inflated by other processes.
"""

from __future__ import annotations

import tempfile

CYCLE_GOAL_MS = 10.0
ROUND_GOAL_MS = 20.0


def run(repeats: int = 150) -> dict:
    import logging

    from diktiometric.runners.explore import ExploreConfig, explore_run
    from sensors.world import resolve_world

    logging.getLogger("diktiometric.lasmap").setLevel(logging.ERROR)
    world = resolve_world("fig3")
    with tempfile.TemporaryDirectory() as tmp:
        r = explore_run(world, tmp, ExploreConfig(seed=1, max_cycles=repeats))
    return {
        "world": "fig3",
        "strategy": "negotiated",
        "cycles": r.cycles,
        "rounds": r.stats.rounds,
        "median_cycle_ms": round(r.cycle_ms, 3),
        "cycle_goal_ms": CYCLE_GOAL_MS,
        "median_cycle_stages_ms": r.stage_ms,
        "median_round_ms": round(r.round_ms, 3),
        "round_goal_ms": ROUND_GOAL_MS,
        "median_cycle_cpu_ms": round(r.cycle_cpu_ms, 3),
        "median_round_cpu_ms": round(r.round_cpu_ms, 3),
        "agent_messages": r.agent_messages,
        "blackboard_writes": r.blackboard_writes,
        "wall_time_s": round(r.wall_time_s, 3),
    }
