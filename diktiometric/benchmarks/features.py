"""Model step speed: ms per scan of :func:`diktiometric.lasmap.features.extract_local_view`.

Scans: the 360-beam simulated scans along ``fig3``'s and ``office``'s routes (seed 1), and real
scans of the logs in ``$DIKTIOMETRIC_DATA`` (default ``../shared/data`` beside the checkout):
180 beams (Intel raw log) and 361 beams (Seattle). Every scan is timed once per round, round
after round, so the median is over the variety of real scenes, not one easy scan.
"""

from __future__ import annotations

import os
from pathlib import Path

from diktiometric.benchmarks import time_ms

GOAL_MS = 1.0


def _data_dir() -> Path:
    repo = Path(__file__).resolve().parents[2]
    return Path(os.environ.get("DIKTIOMETRIC_DATA", repo.parent / "shared" / "data"))


def _real_scans(name: str, limit: int) -> list:
    path = _data_dir() / name
    if not path.exists():
        return []
    from sensors.logs.carmen import read_carmen

    scans = [o.scan for o in read_carmen(path) if o.scan is not None]
    step = max(1, len(scans) // limit)
    return scans[::step][:limit]


def _sim_scans() -> list:
    from diktiometric.runners.simulate import observations_of
    from sensors.world import resolve_world

    scans = []
    for name in ("fig3", "office"):
        scans += [o.scan for o in observations_of(resolve_world(name), seed=1)]
    return scans


def _bench(scans: list, repeats: int, config) -> dict:
    from diktiometric.lasmap.features import extract_local_view

    k = iter(range(10**12))

    def one():
        extract_local_view(scans[next(k) % len(scans)], config)

    return {
        **time_ms(one, repeats),
        "scans": len(scans),
        "beams": sorted({s.n_beams for s in scans}),
        "goal_ms": GOAL_MS,
    }


def run(repeats: int = 1000) -> dict:
    from diktiometric.lasmap.features import FeatureConfig

    out: dict = {}
    sim = _sim_scans()
    out["sim_360_beams"] = _bench(sim, repeats, FeatureConfig())
    out["sim_360_beams_no_relations"] = _bench(sim, repeats, FeatureConfig(relations="none"))
    for key, name in (
        ("real_180_beams_intel", "intel-raw.clf"),
        ("real_361_beams_seattle", "seattle-corrected.log.gz"),
    ):
        scans = _real_scans(name, 400)
        out[key] = _bench(scans, repeats, FeatureConfig()) if scans else "log not found"
    return out
