"""The replay runner: recorded observations (a run log or a CARMEN log) through the cycle.

Library first: ``replay`` steps every kept observation through ``diktiometric.cycle.Cycle``
(local views, matching and merging into places, the occupancy grid) and hands what happens to
a sink; the ``view`` command only parses, opens the log and the sink, and prints.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from diktiometric.cycle import Cycle, CycleConfig, StepRecord
from diktiometric.sink import GridLike, Sink
from sensors.errors import ConfigError
from sensors.types import Observation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayResult:
    """How many observations were handed over, and the record of each step."""

    count: int
    records: tuple[StepRecord, ...]


def replay(
    observations: Iterable[Observation],
    sink: Sink,
    config: CycleConfig = CycleConfig(),
    every: int = 1,
    limit: int | None = None,
    radius_m: float = 0.3,
    segments_by_material: Mapping[str, np.ndarray] | None = None,
    grid: GridLike | None = None,
) -> ReplayResult:
    """Replay recorded observations through the cycle into a sink.

    ``config.lasmap`` False skips the local views and the places (sense and grid only); a
    ``grid`` fuses every sonar ring (sent every ``config.grid_every`` cycles and after the
    last). ``every`` keeps one observation in ``every``; ``limit`` stops after that many kept
    ones. The sink is flushed, not closed.
    """
    if every < 1:
        raise ConfigError(f"replay: every must be >= 1, got {every}")
    if limit is not None and limit < 1:
        raise ConfigError(f"replay: limit must be >= 1, got {limit}")
    cycle = Cycle(config, sink=sink, grid=grid, radius_m=radius_m)
    records = []
    for k, obs in enumerate(observations):
        if k % every:
            continue
        if limit is not None and len(records) >= limit:
            break
        if not records:
            start = obs.true_pose if obs.true_pose is not None else obs.odom_pose
            sink.world(dict(segments_by_material or {}), start, radius_m)
        records.append(cycle.step(obs))
    cycle.finish()
    log.info("replayed %d observations", len(records))
    return ReplayResult(len(records), tuple(records))


__all__ = ["ReplayResult", "replay"]
