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


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from diktiometric.simulation import simulate_run
    from sensors.world import load_route, resolve_world

    world = resolve_world(args.world)
    route = load_route(args.route) if args.route else None
    result = simulate_run(
        world,
        args.out,
        seed=args.seed,
        route_xy=route,
        step_m=args.step,
        figure=not args.no_figure,
        progress=sys.stderr.isatty(),
    )
    if result.figure_path is not None:
        from diktiometric.simulation import segments_by_material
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
