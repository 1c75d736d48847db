"""Replay a recorded run (this project's run log, or a CARMEN log) into rerun, computing each
scan's local view on the way: --viewer spawns a viewer, --serve serves the web viewer, --rrd
FILE saves a recording. A run log of a simulated world also shows that world and, when it has
sonar, the occupancy grid. --snapshot PNG also renders what was saved at one cycle (--rrd)."""

from __future__ import annotations

import argparse

from diktiometric.commands.simulate import add_live_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_log", help="run log (run.jsonl[.gz]) or CARMEN log (.log/.clf[.gz])")
    parser.add_argument("--every", type=int, default=1, help="replay one observation in N")
    parser.add_argument("--limit", type=int, default=None, help="stop after N observations")
    parser.add_argument(
        "--reference",
        choices=("auto", "yes", "no"),
        default="auto",
        help="CARMEN: the logged poses are SLAM-corrected reference poses "
        "(auto: when the file name says 'corrected')",
    )
    parser.add_argument("--radius", type=float, default=None, help="robot radius [m] for a log")
    parser.add_argument(
        "--snapshot",
        default=None,
        metavar="PNG",
        help="with --rrd: render the saved recording at --snapshot-cycle into a PNG",
    )
    parser.add_argument(
        "--snapshot-cycle", type=int, default=None, help="cycle to render (default: the last)"
    )
    add_live_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from diktiometric.commands.simulate import close_live_sink, open_live_sink
    from diktiometric.cycle import CycleConfig, summary_of
    from diktiometric.runners.replay import replay
    from diktiometric.runners.simulate import segments_by_material
    from sensors.errors import ConfigError, WorldError
    from sensors.logs import open_log
    from sensors.odometry import REAL_ODOMETRY, OdometryConfig
    from sensors.world import resolve_world

    if not (args.viewer or args.serve or args.rrd):
        raise ConfigError("view: choose where to: --viewer, --serve or --rrd FILE")
    if args.every < 1:
        raise ConfigError(f"view: --every must be >= 1, got {args.every}")
    if args.limit is not None and args.limit < 1:
        raise ConfigError(f"view: --limit must be >= 1, got {args.limit}")
    if args.grid_every < 1:
        raise ConfigError(f"view: --grid-every must be >= 1, got {args.grid_every}")
    if args.snapshot and not args.rrd:
        raise ConfigError("view: --snapshot renders the saved recording: give --rrd FILE too")
    options = {}
    if args.reference != "auto":
        options["reference"] = args.reference == "yes"
    log = open_log(args.run_log, **options)
    observations = log.observations
    world = None
    radius_m = args.radius
    if log.world:
        try:
            world = resolve_world(log.world)
        except WorldError as exc:
            print(f"view: world of the run not drawn: {exc}")
    if radius_m is None:
        radius_m = world.robot_radius_m if world is not None else 0.3
    has_sonar = any(o.sonar is not None for o in observations)
    grid = _grid_for(observations, world) if has_sonar else None

    sink = open_live_sink(args, occupancy=grid is not None)
    result = replay(
        observations,
        sink,
        config=CycleConfig(
            grid_every=args.grid_every,
            lasmap=not args.no_local_views,
            # a real robot's log: its odometry is far noisier than the simulator's
            odometry=OdometryConfig() if log.world else REAL_ODOMETRY,
        ),
        every=args.every,
        limit=args.limit,
        radius_m=radius_m,
        segments_by_material=segments_by_material(world) if world is not None else None,
        grid=grid,
    )
    close_live_sink(args, sink)
    print(
        f"replayed {result.count} of {len(observations)} observations of the {log.source} "
        f"{args.run_log}"
    )
    if not args.no_local_views:
        c = summary_of(list(result.records))
        print(f"{c['places']} places, {c['merges']} views merged, {c['refused']} refused")
    if args.rrd:
        print(f"recording in {args.rrd}")
    if args.snapshot:
        from viz.snapshot import render_rrd_snapshot

        path = render_rrd_snapshot(args.rrd, args.snapshot, cycle=args.snapshot_cycle)
        print(f"snapshot in {path}")
    return 0


def _grid_for(observations, world):
    """A SONMAP grid over the world, or over the poses plus the sonar's reach."""
    import numpy as np

    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

    if world is not None:
        return OccupancyGrid(GridSpec.for_world(world))
    poses = np.array(
        [o.true_pose if o.true_pose is not None else o.odom_pose for o in observations]
    )
    reach = max(o.sonar.max_range_m for o in observations if o.sonar is not None)
    xy = poses[:, :2]
    bounds = (*(xy.min(axis=0) - reach), *(xy.max(axis=0) + reach))
    return OccupancyGrid(GridSpec.around(bounds, 0.05, margin_m=0.0))
