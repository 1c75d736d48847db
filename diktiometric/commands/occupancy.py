"""Build SONMAP's occupancy grid from the sonar ring along a run (a run log, or a simulated run
of a world's built-in route) and write map.yaml + map.pgm (ROS map_server), map.png, grid.png
(probability, entropy and the SONMAP targets), config.json and summary.json to --out."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("run_log", nargs="?", default=None, help="run log (simulate writes one)")
    src.add_argument("--world", default=None, help="simulate this world's built-in route")
    parser.add_argument("--seed", type=int, default=1, help="simulation seed (default 1)")
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--resolution", type=float, default=0.05, help="cell size [m]")
    parser.add_argument(
        "--pose",
        choices=("true", "odom"),
        default=None,
        help="pose that places each ring (default: true when the run has it, else odom)",
    )
    parser.add_argument(
        "--model",
        choices=("default", "elfes", "bayes-arc", "first-round", "fused"),
        default="default",
        help="sonar model: this project's (default), Elfes' as he wrote it, the default with "
        "the arc shared by Bayes' rule, the first round's, or fused with the laser as "
        "exploration uses it (docs/occupancy.md)",
    )
    parser.add_argument(
        "--goal",
        type=float,
        nargs=2,
        action="append",
        metavar=("X", "Y"),
        default=None,
        help="a goal for the planner check (repeatable; default: the world's, if any)",
    )


def run(args: argparse.Namespace) -> int:
    import json

    from diktiometric.sonmap.report import OccupancyRunConfig, occupancy_run, write_results

    observations, world, source = _observations(args)
    config = OccupancyRunConfig(
        resolution_m=args.resolution,
        pose=args.pose,
        model=args.model,
        goals=tuple(tuple(g) for g in args.goal) if args.goal else None,
    )
    result = occupancy_run(observations, world, source, config)
    out = write_results(result, args.out)
    _figure(out / "grid.png", result)
    summary = result.summary
    print(json.dumps({k: v for k, v in summary.items() if k != "targets"}, indent=2))
    print(f"results in {out}")
    return 0


def _observations(args: argparse.Namespace):
    """(observations, world or None, source) of ``--world`` (its route simulated) or of a
    run log (its world too, when the log names one we have)."""
    from sensors.errors import WorldError
    from sensors.world import resolve_world

    if args.world is not None:
        from diktiometric.runners.simulate import observations_of

        world = resolve_world(args.world)
        return observations_of(world, args.seed), world, {"world": world.name, "seed": args.seed}
    from sensors.logs import open_log

    log = open_log(args.run_log)
    observations = list(log)
    world_name = getattr(getattr(log, "header", None), "world", None)
    world = None
    if world_name:
        try:
            world = resolve_world(world_name)
        except WorldError:
            world = None  # a log may name a world file we do not have: no evaluation then
    return observations, world, {"run_log": str(args.run_log), "world": world_name}


def _figure(path, result) -> None:
    """grid.png: the grid's probability and smoothed entropy as plain arrays, drawn by viz."""
    from diktiometric.sonmap.strategy import SonmapConfig, smoothed_entropy
    from viz.figures import plot_occupancy

    grid, summary = result.grid, result.summary
    segments = None
    if result.world is not None:
        from diktiometric.runners.simulate import segments_by_material

        segments = segments_by_material(result.world)
    plot_occupancy(
        path,
        probability=grid.probability(),
        entropy_bits=smoothed_entropy(grid, SonmapConfig().smooth_sigma_m),
        extent_xy=grid.spec.extent_xy(),
        segments_by_material=segments,
        path_xy=result.poses,
        path_kind="true" if result.pose == "true" else "odometry",
        targets=[(t["xy"], t["gain_bits"]) for t in summary["targets"]],
        goals=[
            (c["goal_xy"], c["unknown_allowed"]["reachable"]) for c in summary["planner_checks"]
        ],
    )
