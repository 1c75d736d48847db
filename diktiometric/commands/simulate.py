"""Drive the simulated robot along a world's built-in route (or a waypoint file) and record a
run log (run.jsonl), summary.json, config.json and a figure (run.png) in --out."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", required=True, help="built-in world name or world file")
    parser.add_argument(
        "--route", default=None, help="waypoint file (JSON [[x, y], ...] or 'x y' lines)"
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--step", type=float, default=0.5, help="max step between scans [m]")
    parser.add_argument("--no-figure", action="store_true", help="skip run.png")
    add_live_arguments(parser)


def add_live_arguments(parser: argparse.ArgumentParser) -> None:
    """--viewer | --serve | --rrd FILE and their options (shared with ``view``)."""
    live = parser.add_argument_group("live views (rerun)")
    where = live.add_mutually_exclusive_group()
    where.add_argument("--viewer", action="store_true", help="stream to a spawned rerun viewer")
    where.add_argument(
        "--serve",
        action="store_true",
        help="serve the web viewer (gRPC + web ports, all interfaces) and stream to it",
    )
    where.add_argument("--rrd", default=None, metavar="FILE", help="save the stream to an .rrd")
    live.add_argument("--grpc-port", type=int, default=None, help="--serve: gRPC port (9876)")
    live.add_argument("--web-port", type=int, default=None, help="--serve: web port (9090)")
    live.add_argument(
        "--serve-linger",
        type=float,
        default=None,
        metavar="S",
        help="--serve: keep serving S seconds after the run (default: until Ctrl-C)",
    )
    live.add_argument(
        "--no-local-views",
        action="store_true",
        help="sense only: no local views, no places (Model, Match, Merge off)",
    )
    live.add_argument(
        "--grid-every", type=int, default=10, metavar="N", help="send the grid every N cycles"
    )


def open_live_sink(args: argparse.Namespace, occupancy: bool):
    """The rerun sink the live options ask for, or None (no live view asked for)."""
    if not (args.viewer or args.serve or args.rrd):
        return None
    from viz.rerun.sink import open_rerun_sink

    sink, info = open_rerun_sink(
        rrd=args.rrd,
        viewer=args.viewer,
        serve=args.serve,
        grpc_port=args.grpc_port,
        web_port=args.web_port,
        occupancy=occupancy,
    )
    if info is not None:
        print(f"web viewer: {info.web_url}", flush=True)
    return sink


def close_live_sink(args: argparse.Namespace, sink) -> None:
    """Flush; when serving, keep the servers up for the browser (--serve-linger or Ctrl-C)."""
    import time

    if sink is None:
        return
    sink.close()
    if args.serve:
        if args.serve_linger is None:
            print("serving; Ctrl-C to stop", flush=True)
            try:
                while True:
                    time.sleep(1.0)
            except KeyboardInterrupt:
                pass
        else:
            time.sleep(max(0.0, args.serve_linger))
    sink.rec.disconnect()


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from diktiometric.runners.simulate import simulate_run
    from sensors.world import load_route, resolve_world

    world = resolve_world(args.world)
    route = load_route(args.route) if args.route else None
    if args.grid_every < 1:
        from sensors.errors import ConfigError

        raise ConfigError(f"simulate: --grid-every must be >= 1, got {args.grid_every}")
    from diktiometric.cycle import CycleConfig

    sink = open_live_sink(args, occupancy=True)
    grid = None
    if sink is not None:
        from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

        grid = OccupancyGrid(GridSpec.for_world(world))
    result = simulate_run(
        world,
        args.out,
        seed=args.seed,
        route_xy=route,
        step_m=args.step,
        figure=not args.no_figure,
        progress=sys.stderr.isatty(),
        sink=sink,
        grid=grid,
        cycle_config=CycleConfig(grid_every=args.grid_every, lasmap=not args.no_local_views),
    )
    close_live_sink(args, sink)
    if result.figure_path is not None:
        from diktiometric.runners.simulate import segments_by_material
        from viz.figures import plot_simulated_run

        plot_simulated_run(
            result.figure_path,
            segments_by_material(world),
            result.true_xy,
            result.odom_xy,
            result.laser_world_xy,
            result.sonar_world_xy,
            title=f"{world.name}: seed {args.seed}, {result.steps} steps, "
            f"{result.collisions} collisions",
        )
    print(json.dumps(result.summary(), indent=2))
    print(f"results in {result.out_dir}")
    return 0
