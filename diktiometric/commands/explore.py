"""Explore a world autonomously: the agents negotiate where the robot goes next (the
Proposal Mechanism) until nothing acceptable is left or a budget runs out. Writes run.jsonl
(the observations and every message and blackboard write among them), map.json (the map of
places), map.yaml + map.pgm (the grid), fig3.png, coverage.png, config.json and summary.json
into --out."""

from __future__ import annotations

import argparse

from diktiometric.commands.simulate import add_live_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default="fig3", help="built-in world name or world file")
    parser.add_argument(
        "--strategy",
        default="negotiated",
        choices=("negotiated", "lasmap", "sonmap", "frontier"),
        help="who proposes targets (default: negotiated, LASMAP and SONMAP)",
    )
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument("--max-cycles", type=int, default=2000, help="budget: sensing cycles")
    parser.add_argument("--max-distance", type=float, default=500.0, help="budget: metres")
    parser.add_argument("--max-time", type=float, default=None, help="budget: wall seconds")
    parser.add_argument(
        "--places",
        choices=("ours", "paper"),
        default="ours",
        help="the map of places: ours (registered arcs, loop closure) or the paper's "
        "(odometric arcs); default ours",
    )
    parser.add_argument(
        "--sonar-model",
        choices=("fused", "sonar"),
        default="fused",
        help="SONMAP's grid: fused (default: echoes the laser explains narrowed to their "
        "points, so doors stay open) or sonar (the sonar's readings alone, the paper's "
        "SONMAP; docs/explore.md)",
    )
    parser.add_argument("--out", required=True, help="results folder")
    parser.add_argument("--no-figures", action="store_true", help="skip fig3.png, coverage.png")
    add_live_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import json
    import sys
    from dataclasses import replace

    from diktiometric.commands.simulate import close_live_sink, open_live_sink
    from diktiometric.cycle import CycleConfig
    from diktiometric.runners.explore import ExploreConfig, explore_run
    from diktiometric.sonmap.sonar_model import SonarModel
    from sensors.errors import ConfigError
    from sensors.world import resolve_world

    if args.no_local_views:
        raise ConfigError(
            "explore: LASMAP works on the local views; --no-local-views does not apply"
        )
    world = resolve_world(args.world)
    config = ExploreConfig(
        cycle=replace(CycleConfig(), grid_every=args.grid_every),
        strategy=args.strategy,
        seed=args.seed,
        max_cycles=args.max_cycles,
        max_distance_m=args.max_distance,
        max_time_s=args.max_time,
        places=args.places,
        sonar_model=SonarModel.fused()
        if args.sonar_model == "fused"
        else SonarModel(occlusion_logodds=None),
    )
    sink = open_live_sink(args, occupancy=True)
    try:
        result = explore_run(world, args.out, config, sink=sink, progress=sys.stderr.isatty())
    finally:
        close_live_sink(args, sink)
    if not args.no_figures:
        draw_figures(result, world, f"{world.name}: {args.strategy}, seed {args.seed}")
    summary = result.summary()
    print(json.dumps(summary, indent=2))
    print(
        f"exit: {result.exit_reason}" + (f" ({result.exit_detail})" if result.exit_detail else "")
    )
    print(f"results in {result.out_dir}")
    return 0


def draw_figures(result, world, title: str) -> None:
    """fig3.png (world, map of places, grid) and coverage.png, from the result's plain data."""
    from pathlib import Path

    from diktiometric.runners.explore import COVERAGE_FIGURE_NAME, FIGURE_NAME
    from diktiometric.runners.simulate import segments_by_material
    from viz.figures import plot_coverage, plot_fig3

    out = Path(result.out_dir)
    if result.spec is not None:
        plot_fig3(
            out / FIGURE_NAME,
            segments_by_material(world),
            result.place_drawings,
            result.arc_drawings,
            result.prob_grid,
            result.spec.origin_xy,
            result.spec.resolution_m,
            robot_path_world_xy=result.true_xy,
            title=f"{title}: {result.exit_reason}",
        )
    plot_coverage(
        out / COVERAGE_FIGURE_NAME,
        {title: (result.distance_curve_m, result.coverage_curve)},
        title=f"{title}: reachable area known",
        target=0.9,
    )
