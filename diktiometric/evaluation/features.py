"""The figures of ``diktiometric features``: LASMAP Model run over the scans of a log or a
simulated route, counted, and on simulated data (true poses and the world) scored against the
true visible corners (:mod:`diktiometric.evaluation.corners`); docs/features.md lists the
keys of its summary."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from diktiometric.evaluation.corners import (
    CornerScore,
    VisibleCorners,
    score_view,
    true_corners,
    visible_corners,
)
from diktiometric.lasmap.features import FeatureConfig, extract_local_view
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.types import LaserScan
from sensors.world import World

TOLERANCE_M = 0.1  # a detection this close to a true corner of its kind finds it


@dataclass(frozen=True, eq=False)
class FeaturesRun:
    """The local view of every scan, the summary's figures, and on simulated data the true
    corners each scan could show (robot frame; None without a world)."""

    views: list[LocalView]
    summary: dict
    visible: list[VisibleCorners] | None

    def truth_xy(self, k: int) -> np.ndarray | None:
        """The true corners of scan ``k`` to draw: the ambiguous ones are neither to be found
        nor false if found, so they are left out."""
        if self.visible is None:
            return None
        vis = self.visible[k]
        return vis.xy[~vis.ambiguous]


def features_run(
    scans: Sequence[LaserScan],
    config: FeatureConfig,
    source: str,
    world: World | None = None,
    poses_world_robot: Sequence[np.ndarray] | None = None,
    radius_m: float = 6.0,
) -> FeaturesRun:
    """Extract the local view of every scan and count its corners; with ``world`` and the true
    pose of every scan, also the detection precision and recall within ``radius_m`` (metres)
    of the robot, the position RMSE and the NEES."""
    if not radius_m > 0:
        raise ConfigError(f"features: the evaluation radius must be positive, got {radius_m}")
    if not scans:
        raise ConfigError(f"{source}: no laser scans")
    t0 = time.perf_counter()
    views = [extract_local_view(s, config, index=i) for i, s in enumerate(scans)]
    elapsed_ms = (time.perf_counter() - t0) * 1e3
    summary: dict = {
        "source": source,
        "scans": len(scans),
        "beams_per_scan": sorted({s.n_beams for s in scans}),
        **count_features(views),
        "mean_ms_per_scan": elapsed_ms / len(scans),
    }
    visible = None
    if world is not None and poses_world_robot is not None:
        # The extractor's own bend limit says which true junctions count as corners.
        truth = true_corners(world, config.min_turn_rad)
        total = CornerScore()
        visible = []
        for T, s, v in zip(poses_world_robot, scans, views, strict=True):
            vis = visible_corners(world, truth, T, s, radius_m, config.min_points, TOLERANCE_M)
            total.add(score_view(v, vis, radius_m, TOLERANCE_M))
            visible.append(vis)
        summary["evaluation"] = {
            "radius_m": radius_m,
            "tolerance_m": TOLERANCE_M,
            **total.summary(),
        }
    return FeaturesRun(views, summary, visible)


def count_features(views: Sequence[LocalView]) -> dict:
    """Corners by kind, ending corners by reason, chains (closed ones), relations and the
    views with no corner at all."""
    kinds = {"convex": 0, "concave": 0, "ending": 0}
    reasons: dict[str, int] = {}
    for v in views:
        for c in v.corners:
            kinds[str(c.kind)] += 1
            if c.ending_reason is not None:
                reasons[str(c.ending_reason)] = reasons.get(str(c.ending_reason), 0) + 1
    return {
        "corners": sum(len(v) for v in views),
        "corners_by_kind": kinds,
        "ending_reasons": reasons,
        "chains": sum(len(v.chains) for v in views),
        "closed_chains": sum(ch.closed for v in views for ch in v.chains),
        "relations": sum(len(v.relations) for v in views),
        "empty_views": sum(1 for v in views if len(v) == 0),
    }
