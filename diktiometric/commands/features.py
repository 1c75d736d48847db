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


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from diktiometric.evaluation.features import features_run
    from diktiometric.lasmap.features import FeatureConfig
    from diktiometric.results import write_json
    from sensors.errors import ConfigError

    if not args.radius > 0:
        raise ConfigError(f"--radius must be positive, got {args.radius}")
    config = FeatureConfig(range_sigma_m=args.range_sigma)
    scans, poses, world, source = _scans(args)
    result = features_run(scans, config, source, world, poses, args.radius)
    draw = args.scan or [0]
    for k in draw:
        if not -len(scans) <= k < len(scans):
            raise ConfigError(f"--scan {k}: the source has {len(scans)} scans")

    from viz.figures import plot_scan_features

    args.out.mkdir(parents=True, exist_ok=True)
    figures = []
    for k in draw:
        k = k % len(scans)
        path = args.out / f"scan_{k:05d}.png"
        plot_scan_features(path, result.views[k], f"{source} — scan {k}", result.truth_xy(k))
        figures.append(path.name)
    summary = {**result.summary, "figures": figures}
    cfg_doc = dataclasses.asdict(config)
    write_json(
        args.out / "config.json",
        {"features": cfg_doc, "seed": args.seed, "world": args.world, "log": args.log},
    )
    write_json(args.out / "summary.json", summary)
    ev = summary.get("evaluation")
    kinds = summary["corners_by_kind"]
    line = f"{len(scans)} scans, {summary['corners']} corners {kinds}"
    if ev and ev["precision"] is not None and ev["recall"] is not None and ev["mean_nees"]:
        line += (
            f"; precision {ev['precision']:.3f} recall {ev['recall']:.3f} "
            f"RMSE {ev['position_rmse_m'] * 100:.2f} cm mean NEES {ev['mean_nees']:.2f}"
        )
    print(line)
    print(f"wrote {args.out / 'summary.json'} and {', '.join(figures)}")
    return 0


def _scans(args: argparse.Namespace):
    """(scans, true poses or None, world or None, source) of ``--world`` (its route simulated;
    a world without a route gives the one scan at the start) or of a log (a simulated run log
    knows its world and true poses, so it is evaluated too)."""
    from sensors.world import resolve_world

    if args.world:
        from diktiometric.runners.simulate import observations_of

        world = resolve_world(args.world)
        obs = observations_of(world, args.seed)
        source = f"world {world.name}, seed {args.seed}"
        return [o.scan for o in obs], [o.true_pose for o in obs], world, source
    from sensors.logs import open_log

    log_doc = open_log(args.log)
    obs = [o for o in log_doc if o.scan is not None]
    poses = [o.true_pose for o in obs]
    world_name = getattr(getattr(log_doc, "header", None), "world", None)
    has_poses = bool(obs) and all(p is not None for p in poses)
    world = resolve_world(world_name) if world_name and has_poses else None
    return [o.scan for o in obs], (poses if has_poses else None), world, str(args.log)
