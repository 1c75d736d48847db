"""Optimise a logged run offline: the diktiometric map (places, arcs, loop closures) of a run
log or a CARMEN log, its network optimised, the trajectory evaluated against a reference, and
the exports (map.json, network.g2o, trajectory.tum, corners.ply, polylines.ply, map.png, and
for a real robot's log a laser occupancy grid map.yaml + map.pgm) in --out."""

from __future__ import annotations

import argparse

from diktiometric.commands.simulate import add_live_arguments


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", help="run log (run.jsonl[.gz]) or CARMEN log (.log/.clf[.gz])")
    parser.add_argument("--reference", default=None, metavar="TUM", help="reference trajectory")
    parser.add_argument(
        "--synthetic-odometry",
        default=None,
        metavar="SIGMAS",
        help="replace the odometry by the reference poses' increments through the motion model "
        "with these sigmas, seeded: σ_rot_per_rad,σ_rot_per_m,σ_trans_per_m,σ_trans_per_rad "
        "(e.g. 0.05,0.01,0.05,0.01), for corrected logs",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic odometry")
    parser.add_argument("--map", default=None, metavar="SAVED", help="continue a saved map.json")
    parser.add_argument(
        "--policy",
        choices=("ours", "paper"),
        default=None,
        help="place policy: ours (bounded places, tracked and registered arcs; the default) or "
        "the paper's (new place on refusal only, odometric arcs); with --map, the saved map's "
        "unless given (then it must be the saved map's)",
    )
    parser.add_argument(
        "--skip-bad-lines",
        action="store_true",
        help="skip bad log lines (counted by reason in summary.json) instead of stopping",
    )
    parser.add_argument(
        "--refine",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="after the network's solve, register every keyframe again at the optimised "
        "estimate, against its predecessors and every older keyframe it overlaps, and solve "
        "the keyframe graph (diktiometric.map.refine; the trajectory is the refined one); "
        "default: on, off with --policy paper",
    )
    parser.add_argument("--no-figure", action="store_true", help="do not draw map.png")
    parser.add_argument("--out", required=True, help="results folder")
    add_live_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from diktiometric.commands.simulate import close_live_sink, open_live_sink
    from diktiometric.map.mapping import MappingConfig
    from diktiometric.map.refine import RefineConfig
    from diktiometric.runners.optimize import FIGURE_NAME, OptimizeConfig, optimize_log
    from sensors.logs.synthetic import parse_sigmas

    config = OptimizeConfig(
        mapping=None
        if args.policy is None
        else (MappingConfig() if args.policy == "ours" else MappingConfig.paper()),
        synthetic_sigmas=None
        if args.synthetic_odometry is None
        else parse_sigmas(args.synthetic_odometry),
        seed=args.seed,
        lenient=args.skip_bad_lines,
        refine=RefineConfig(enabled=args.policy != "paper" if args.refine is None else args.refine),
    )
    sink = open_live_sink(args, occupancy=False)
    try:
        result = optimize_log(
            args.log, args.out, config, args.reference, args.map, sink=sink, progress=True
        )
    finally:
        close_live_sink(args, sink)
    s = result.summary
    if not args.no_figure and result.mapper.map.places:
        from viz.figures import plot_diktiometric_map

        places, arcs = result.mapper.map.drawings()
        policy = "paper" if result.mapper.config == MappingConfig.paper() else "ours"
        title = f"{s['log']} ({policy} policy)"
        if s["synthetic_odometry"]:
            title += ", synthetic odometry"
        plot_diktiometric_map(
            Path(args.out) / FIGURE_NAME,
            places,
            arcs,
            trajectory_world_xy=result.poses_world[:, :2],
            title=title,
        )
    arcs = ", ".join(f"{k} {v}" for k, v in s["arcs"].items())
    print(
        f"{s['scans']} scans, {s['keyframes']} keyframes, {s['places']} places, arcs: {arcs}; "
        f"{s['loop_closures']} loop closures ({s['rejected_loop_closures']} rejected); "
        f"{s['scans_per_s']} scans/s"
    )
    r = s["refinement"]
    if r and "skipped" in r:
        print(f"refinement skipped: {r['skipped']}")
    elif r:
        print(
            f"refinement: {r['sequential']} sequential and {r['overlap']} overlap pairs "
            f"({r['rejected_sequential'] + r['rejected_overlap']} rejected), "
            f"{r['cpu_time_s']:.1f} CPU-s"
        )
    if s["optimisation"]["status"] != "solved":
        print(f"optimize: warning: {s['optimisation']['message']}")
    if s["skipped_lines"]:
        print(f"skipped {s['skipped_lines']} bad lines: {s['bad_lines']}")
    if s["errors"]:
        for name, e in s["errors"].items():
            if e:
                print(
                    f"{name}: RPE {e['rpe_trans_mean_m']:.3f} ± {e['rpe_trans_std_m']:.3f} m, "
                    f"{e['rpe_rot_mean_deg']:.2f} ± {e['rpe_rot_std_deg']:.2f}°, "
                    f"ATE {e['ate_rmse_m']:.3f} m over {e['n_pairs']} pairs"
                )
    print(f"results in {args.out}")
    return 0
