"""Local views (corners) of laser scans: a figure of one scan and summary.json of all.

Reads a log (CARMEN ``.clf``/``.log[.gz]`` or this project's run log) or simulates a world's
route (``--world``), extracts the local view of every scan, draws scan ``--scan K`` (points,
fitted edges, corners coloured by kind, ending corners marked with their reason) and writes
``summary.json`` with the counts; on simulated data (``--world``, or a run log that names its
world and holds true poses) also the detection precision and recall against the true visible
corners and the position RMSE and NEES (docs/features.md).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("log", nargs="?", type=Path, help="a CARMEN log or a run log")
    src.add_argument("--world", help="simulate this world's route (built-in name or file)")
    parser.add_argument(
        "--scan",
        type=int,
        action="append",
        default=None,
        help="index of the scan to draw (repeatable; default 0)",
    )
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument("--seed", type=int, default=1, help="simulation seed (with --world)")
    parser.add_argument(
        "--radius",
        type=float,
        default=6.0,
        help="evaluation radius round the robot, m (with --world)",
    )
    parser.add_argument(
        "--range-sigma", type=float, default=None, help="override the scan's range noise, m"
    )


def _scans_of_log(path: Path):
    """(scans, true poses or None, world name or None) of a CARMEN log or a run log."""
    from sensors.logs import open_log

    log_doc = open_log(path)
    obs = [o for o in log_doc if o.scan is not None]
    poses = [o.true_pose for o in obs]
    header = getattr(log_doc, "header", None)
    world_name = getattr(header, "world", None)
    has_poses = bool(obs) and all(p is not None for p in poses)
    return [o.scan for o in obs], (poses if has_poses else None), world_name


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    import numpy as np

    from diktiometric.lasmap.features import FeatureConfig, extract_local_view
    from diktiometric.results import write_json
    from sensors.errors import ConfigError

    if not args.radius > 0:
        raise ConfigError(f"--radius must be positive, got {args.radius}")
    config = FeatureConfig(range_sigma_m=args.range_sigma)
    world = None
    if args.world:
        from sensors.robot import SimRobot, drive_route
        from sensors.world import resolve_world

        world = resolve_world(args.world)
        if len(world.route_xy) == 0:
            raise ConfigError(f"world {world.name} has no route to drive")
        robot = SimRobot(world, np.random.default_rng(args.seed))
        obs = [o for o, _ in drive_route(robot, world.route_xy)]
        scans, poses = [o.scan for o in obs], [o.true_pose for o in obs]
        source = f"world {world.name}, seed {args.seed}"
    else:
        scans, poses, world_name = _scans_of_log(args.log)
        source = str(args.log)
        if world_name and poses is not None:
            # A simulated run log knows its world and true poses: evaluate it too.
            from sensors.world import resolve_world

            world = resolve_world(world_name)
    if not scans:
        raise ConfigError(f"{source}: no laser scans")
    draw = args.scan or [0]
    for k in draw:
        if not -len(scans) <= k < len(scans):
            raise ConfigError(f"--scan {k}: the source has {len(scans)} scans")

    t0 = time.perf_counter()
    views = [extract_local_view(s, config, index=i) for i, s in enumerate(scans)]
    elapsed_ms = (time.perf_counter() - t0) * 1e3
    kinds = {"convex": 0, "concave": 0, "ending": 0}
    reasons: dict[str, int] = {}
    for v in views:
        for c in v.corners:
            kinds[str(c.kind)] += 1
            if c.ending_reason is not None:
                reasons[str(c.ending_reason)] = reasons.get(str(c.ending_reason), 0) + 1
    summary: dict = {
        "source": source,
        "scans": len(scans),
        "beams_per_scan": sorted({s.n_beams for s in scans}),
        "corners": sum(len(v) for v in views),
        "corners_by_kind": kinds,
        "ending_reasons": reasons,
        "chains": sum(len(v.chains) for v in views),
        "closed_chains": sum(ch.closed for v in views for ch in v.chains),
        "relations": sum(len(v.relations) for v in views),
        "empty_views": sum(1 for v in views if len(v) == 0),
        "mean_ms_per_scan": elapsed_ms / len(scans),
    }
    truth_vis = {}
    if world is not None:
        from diktiometric.evaluation.corners import (
            CornerScore,
            score_view,
            true_corners,
            visible_corners,
        )

        truth = true_corners(world, config.min_turn_rad)
        total = CornerScore()
        for i, (T, s, v) in enumerate(zip(poses, scans, views, strict=True)):
            vis = visible_corners(world, truth, T, s, args.radius, config.min_points)
            total.add(score_view(v, vis, args.radius))
            truth_vis[i] = vis
        summary["evaluation"] = {"radius_m": args.radius, "tolerance_m": 0.1, **total.summary()}

    from viz.figures import plot_scan_features

    args.out.mkdir(parents=True, exist_ok=True)
    figures = []
    for k in draw:
        k = k % len(scans)
        path = args.out / f"scan_{k:05d}.png"
        vis = truth_vis.get(k)
        # ambiguous true corners are neither to be found nor false if found: not drawn
        truth_xy = None if vis is None else vis.xy[~vis.ambiguous]
        plot_scan_features(path, views[k], f"{source} — scan {k}", truth_xy)
        figures.append(path.name)
    summary["figures"] = figures
    cfg_doc = dataclasses.asdict(config)
    write_json(
        args.out / "config.json",
        {"features": cfg_doc, "seed": args.seed, "world": args.world, "log": args.log},
    )
    write_json(args.out / "summary.json", summary)
    ev = summary.get("evaluation")
    line = f"{len(scans)} scans, {summary['corners']} corners {kinds}"
    if ev and ev["precision"] is not None and ev["recall"] is not None and ev["mean_nees"]:
        line += (
            f"; precision {ev['precision']:.3f} recall {ev['recall']:.3f} "
            f"RMSE {ev['position_rmse_m'] * 100:.2f} cm mean NEES {ev['mean_nees']:.2f}"
        )
    print(line)
    print(f"wrote {args.out / 'summary.json'} and {', '.join(figures)}")
    return 0
