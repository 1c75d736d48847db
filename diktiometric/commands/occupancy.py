"""Build SONMAP's occupancy grid from the sonar ring along a run (a run log, or a simulated run
of a world's built-in route) and write map.yaml + map.pgm (ROS map_server), map.png, grid.png
(probability, entropy and the SONMAP targets), config.json and summary.json to --out."""

from __future__ import annotations

import argparse

# Goals the planner is asked to reach on the final grid, per built-in world: fig3's right-hand
# side lies behind its glass partition and must come out unreachable.
DEFAULT_GOALS: dict[str, list[tuple[float, float]]] = {"fig3": [(13.0, 5.0), (12.0, 8.0)]}
GLASS_BAND_M = 0.3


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
        choices=("default", "elfes", "bayes-arc", "first-round"),
        default="default",
        help="sonar model: this project's (default), Elfes' as he wrote it, the default with "
        "the arc shared by Bayes' rule, or the first round's (docs/occupancy.md)",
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
    import numpy as np

    from diktiometric.results import write_json
    from diktiometric.sonmap.occupancy import GridSpec, build_grid
    from sensors.errors import ConfigError
    from sensors.world import World, resolve_world

    world: World | None = None
    if args.world is not None:
        from sensors.robot import SimRobot, drive_route

        world = resolve_world(args.world)
        robot = SimRobot(world, np.random.default_rng(args.seed))
        observations = [obs for obs, _ in drive_route(robot, world.route_xy)]
        source = {"world": world.name, "seed": args.seed}
    else:
        from sensors.logs import open_log

        log = open_log(args.run_log)
        observations = list(log)
        header = getattr(log, "header", None)
        world_name = getattr(header, "world", None)
        if world_name:
            try:
                world = resolve_world(world_name)
            except Exception:  # noqa: BLE001 - a log may name a world file we do not have
                world = None
        source = {"run_log": str(args.run_log), "world": world_name}
    if not any(obs.sonar is not None for obs in observations):
        what = args.run_log if args.run_log is not None else f"world {args.world}"
        raise ConfigError(
            f"{what}: holds no sonar readings (CARMEN logs carry laser and odometry only)"
        )
    pose = args.pose or ("true" if all(o.true_pose is not None for o in observations) else "odom")

    if world is not None and pose == "true":
        spec = GridSpec.for_world(world, args.resolution)
    else:
        T = np.array([o.true_pose if pose == "true" else o.odom_pose for o in observations])
        reach = max(float(o.sonar.max_range_m) for o in observations if o.sonar is not None)
        lo, hi = T[:, :2].min(axis=0) - reach, T[:, :2].max(axis=0) + reach
        spec = GridSpec.around((lo[0], lo[1], hi[0], hi[1]), args.resolution, 0.0)
    radius = world.robot_radius_m if world is not None else 0.25
    from diktiometric.sonmap.occupancy import SonarModel

    model = SonarModel.preset(args.model)
    grid, poses = build_grid(observations, spec, model, pose=pose, robot_radius_m=radius)
    goals = args.goal if args.goal else DEFAULT_GOALS.get(world.name if world else "", [])
    summary = summarise(grid, poses, world if pose == "true" else None, goals, radius)
    summary["source"] = source
    summary["pose"] = pose
    summary["model"] = args.model

    from pathlib import Path

    from diktiometric.sonmap.occupancy import write_map_server, write_png

    out = Path(args.out)
    write_map_server(grid, out)
    write_png(grid, out / "map.png")
    write_json(
        out / "config.json",
        {
            "source": source,
            "pose": pose,
            "grid": {
                "origin_xy": spec.origin_xy,
                "resolution_m": spec.resolution_m,
                "shape": spec.shape,
            },
            "sonar_model": vars(grid.model),
            "robot_radius_m": radius,
            "goals": goals,
        },
    )
    _figure(out / "grid.png", grid, poses, summary, world)
    write_json(out / "summary.json", summary)
    import json

    print(json.dumps({k: v for k, v in summary.items() if k != "targets"}, indent=2))
    print(f"results in {out}")
    return 0


def summarise(grid, poses, world, goals, robot_radius_m: float) -> dict:
    """The figures of summary.json (stable keys, see docs/occupancy.md)."""
    from dataclasses import asdict, replace

    import numpy as np

    from diktiometric.planner import PlannerConfig, build_costmap, plan
    from diktiometric.sonmap.occupancy import (
        agreement,
        material_cells,
        obstacle_cell_stats,
        rasterise_world,
    )
    from diktiometric.sonmap.strategy import entropy_targets

    start = poses[0] if len(poses) else np.zeros(3)
    end = poses[-1] if len(poses) else np.zeros(3)
    summary: dict = {
        "grid_shape": list(grid.spec.shape),
        "resolution_m": grid.spec.resolution_m,
        "ring_updates": grid.n_updates,
        "observed_cells": int(grid.observed().sum()),
    }
    if world is not None:
        truth = rasterise_world(world, grid.spec)
        summary["agreement"] = asdict(agreement(grid, truth))
        summary["agreement_by_threshold"] = {
            str(th): asdict(agreement(grid, truth, th)) for th in (0.25, 1.0, 2.0)
        }
        summary["glass"] = obstacle_cell_stats(grid, world, "glass")
    p = grid.probability()
    base = PlannerConfig(robot_radius_m=robot_radius_m)
    checks = []
    for goal in goals:
        row = {"goal_xy": list(goal)}
        for allow in (False, True):
            res = plan(build_costmap(p, grid.spec, replace(base, allow_unknown=allow)), start, goal)
            key = "unknown_allowed" if allow else "unknown_not_allowed"
            row[key] = {
                "reachable": res.reachable,
                "reason": res.reason,
                "length_m": res.length_m if res.reachable else None,
            }
        if world is not None and any(ob.material == "glass" for ob in world.obstacles):
            # Control: forget what the sonar learnt within GLASS_BAND_M of the glass (its cells
            # and the arcs' smear beside them); does the way open? Then the glass is what
            # blocks it.
            from scipy import ndimage

            band = np.zeros(grid.spec.shape, dtype=bool)
            for ob in world.obstacles:
                if ob.material == "glass":
                    band |= material_cells(world, grid.spec, ob.name)
            steps = int(np.ceil(GLASS_BAND_M / grid.spec.resolution_m))
            band = ndimage.binary_dilation(band, iterations=steps)
            q = np.where(band, 0.5, p)
            res = plan(build_costmap(q, grid.spec, replace(base, allow_unknown=True)), start, goal)
            row["reachable_if_glass_unknown"] = res.reachable
        checks.append(row)
    summary["planner_checks"] = checks
    if world is not None:
        # Cells the grid lets the robot reach that it truly cannot (e.g. fig3's right-hand
        # side behind the glass): the true world's raster through the same planner.
        from diktiometric.planner import reachable_mask

        truth_cm = build_costmap(np.where(truth, 0.95, 0.05), grid.spec, base)
        true_reach = reachable_mask(truth_cm, start)
        reach_doc = {"truly_reachable_cells": int(true_reach.sum())}
        masks = {}
        for allow in (False, True):
            key = "unknown_allowed" if allow else "unknown_not_allowed"
            cm = build_costmap(p, grid.spec, replace(base, allow_unknown=allow))
            masks[key] = reachable_mask(cm, start)
            reach_doc[key] = {
                "reachable_cells": int(masks[key].sum()),
                "reachable_but_truly_unreachable": int((masks[key] & ~true_reach).sum()),
            }
        summary["reachability"] = reach_doc
        for row in checks:
            # The goal's true region (free space connected to it in the true world): how many
            # of its cells can the robot reach on the grid? 0 = the region is closed off.
            region = reachable_mask(truth_cm, np.asarray(row["goal_xy"]))
            row["goal_region_cells"] = int(region.sum())
            for key, mask in masks.items():
                row[key]["goal_region_reachable_cells"] = int((mask & region).sum())
    targets = entropy_targets(grid, end, planner=base)
    summary["targets"] = [asdict(t) for t in targets]
    summary["robot_end_xy"] = [float(end[0]), float(end[1])]
    return summary


def _figure(path, grid, poses, summary, world) -> None:
    """grid.png: the grid's probability and smoothed entropy as plain arrays, drawn by viz."""
    from diktiometric.sonmap.strategy import SonmapConfig, smoothed_entropy
    from viz.figures import plot_occupancy

    segments = None
    if world is not None:
        from diktiometric.runners.simulate import segments_by_material

        segments = segments_by_material(world)
    plot_occupancy(
        path,
        probability=grid.probability(),
        entropy_bits=smoothed_entropy(grid, SonmapConfig().smooth_sigma_m),
        extent_xy=grid.spec.extent_xy(),
        segments_by_material=segments,
        path_xy=poses,
        path_kind="true" if summary.get("pose") == "true" else "odometry",
        targets=[(t["xy"], t["gain_bits"]) for t in summary["targets"]],
        goals=[
            (c["goal_xy"], c["unknown_allowed"]["reachable"]) for c in summary["planner_checks"]
        ],
    )
