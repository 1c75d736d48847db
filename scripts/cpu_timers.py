"""CPU timers wrapped round functions, for the split scripts (``cycle_times.py``,
``round_times.py``, ``stage_times.py``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wrap(
    owner, name: str, record: Callable[[float], None], when: Callable[[], bool] | None = None
) -> None:
    """Replace ``owner.name`` by the same function handing its CPU seconds
    (``time.process_time``) to ``record``; with ``when``, only the calls made while it holds."""
    f = getattr(owner, name)

    def timed(*args, **kwargs):
        if when is not None and not when():
            return f(*args, **kwargs)
        t0 = time.process_time()
        try:
            return f(*args, **kwargs)
        finally:
            record(time.process_time() - t0)

    setattr(owner, name, timed)


def bench_exploration(description: str, instrument: Callable[[], None]):
    """``diktiometric bench explore``'s exploration (fig3, seed 1, the default strategy;
    ``--cycles``, 150 by default, from the command line) with ``instrument()``'s timers in;
    its ``ExploreResult``."""
    import argparse
    import logging
    import tempfile

    from diktiometric.runners.explore import ExploreConfig, explore_run
    from sensors.world import resolve_world

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--cycles", type=int, default=150)
    args = parser.parse_args()
    logging.getLogger("diktiometric.lasmap").setLevel(logging.ERROR)
    instrument()
    with tempfile.TemporaryDirectory() as tmp:
        return explore_run(
            resolve_world("fig3"), tmp, ExploreConfig(seed=1, max_cycles=args.cycles)
        )
