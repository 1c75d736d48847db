"""Compare the classical EKF fusion, the paper's weighted-least-squares merge and the
factor-graph merge by Monte Carlo: (a) the paper's Fig. 2 set-up, (b) views along the built-in
routes (synthetic corner views, and again with the feature extractor and the matcher).
Writes table.md, summary.json, config.json and fig2.png (after the paper's Fig. 2) to
--out."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger(__name__)

DEFAULT_WORLDS = ("fig3", "office", "corridor", "symmetric")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--trials", type=int, default=300, help="Monte Carlo trials of (a)")
    parser.add_argument(
        "--route-trials", type=int, default=5, help="drives of every route in (b); 0 skips (b)"
    )
    parser.add_argument(
        "--feature-trials",
        type=int,
        default=2,
        help="drives of every route with extracted views and the matcher (b'); 0 skips",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    parser.add_argument(
        "--worlds", nargs="+", default=list(DEFAULT_WORLDS), help="worlds (names or files) of (b)"
    )
    parser.add_argument(
        "--odometry-covariance",
        choices=("monte_carlo", "first_order"),
        default="monte_carlo",
        help="covariance of the factor graph's odometry factor in (b) and (b'): sampled from "
        "the motion model (default) or first order (the first round's)",
    )
    parser.add_argument(
        "--no-locate",
        action="store_true",
        help="the factor graph starts a view from odometry (or the matcher's D) as given, "
        "without re-estimating it from the paired corners first (the first round's)",
    )
    parser.add_argument("--out", required=True, help="results folder")


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict
    from pathlib import Path

    import numpy as np

    from diktiometric.evaluation.merge_scenes import Fig2Config, RouteConfig, fig2_scene
    from diktiometric.evaluation.merge_table import table_markdown
    from diktiometric.evaluation.merging import compare_merges, fig2_merges
    from diktiometric.results import write_json, write_text
    from sensors.errors import ConfigError
    from sensors.world import resolve_world

    if args.trials < 1:
        raise ConfigError(f"--trials must be at least 1, got {args.trials}")
    if args.route_trials < 0 or args.feature_trials < 0:
        raise ConfigError("--route-trials and --feature-trials must be 0 or more")
    out = Path(args.out)
    worlds = (
        [resolve_world(w) for w in args.worlds] if args.route_trials or args.feature_trials else []
    )
    fig2_config = Fig2Config()
    route_config = RouteConfig(
        odometry_covariance=args.odometry_covariance, locate_views=not args.no_locate
    )
    write_json(
        out / "config.json",
        {
            "trials": args.trials,
            "route_trials": args.route_trials,
            "feature_trials": args.feature_trials,
            "seed": args.seed,
            "worlds": args.worlds,
            "fig2": asdict(fig2_config),
            "routes": asdict(route_config),
        },
    )
    summary = compare_merges(
        args.trials,
        args.seed,
        args.route_trials,
        worlds,
        fig2_config,
        route_config,
        feature_trials=args.feature_trials,
    )
    write_json(out / "summary.json", summary)
    write_text(out / "table.md", table_markdown(summary))
    scene = fig2_scene(np.random.default_rng(args.seed), fig2_config)
    _figure_fig2(scene, fig2_merges(scene, fig2_config), out / "fig2.png")
    print(table_markdown(summary))
    print(f"wrote {out / 'table.md'}, {out / 'summary.json'}, {out / 'fig2.png'}")
    return 0


def _figure_fig2(scene, merges: dict, path) -> None:
    """fig2.png from one Fig. 2 scene: its parts as plain data, drawn by viz."""
    from sensors.geometry import transform_points
    from viz.figures import plot_fig2

    plot_fig2(
        path,
        true_xy_by_id=dict(scene.truth.xy),
        place=scene.place,
        # L's corners through the matcher's D, next to the place corners they were paired with
        view_place_xy=transform_points(scene.T_place_view, scene.view.corners_xy),
        view_ids=[p for p, _ in scene.pairs],
        robot_place_xy=scene.T_place_view_true[:2],
        merges=merges,
    )
