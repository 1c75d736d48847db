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

    from diktiometric.features import FeatureConfig, extract_local_view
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

    args.out.mkdir(parents=True, exist_ok=True)
    figures = []
    for k in draw:
        k = k % len(scans)
        path = args.out / f"scan_{k:05d}.png"
        _figure(path, views[k], f"{source} — scan {k}", truth_vis.get(k))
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


_COLOURS = {"convex": "tab:red", "concave": "tab:blue", "ending": "tab:orange"}
_MARKERS = {"occluded": "x", "no_echo": "s", "field_of_view": "D", "depth_jump": "^"}


def _figure(path: Path, view, title: str, visible=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from diktiometric.results import atomic_path

    fig, ax = plt.subplots(figsize=(9, 9))
    p = view.points_xy
    ax.plot(p[:, 0], p[:, 1], ".", ms=2.5, color="0.55", label="echo points")
    ax.plot(0, 0, "k^", ms=9, label="sensor")
    for chain in view.chains:
        xy = np.array([view.corner(i).xy for i in chain.corner_ids])
        if chain.closed:
            xy = np.vstack([xy, xy[:1]])
        ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.6, color="tab:green")
    seen = set()
    for c in view.corners:
        kind = str(c.kind)
        marker = _MARKERS[str(c.ending_reason)] if c.ending_reason else "o"
        label = kind if c.ending_reason is None else f"ending: {c.ending_reason}"
        ax.plot(
            *c.xy,
            marker,
            ms=8 if c.is_real else 6,
            mfc="none" if not c.is_real else _COLOURS[kind],
            mec=_COLOURS[kind],
            mew=1.5,
            label=None if label in seen else label,
        )
        seen.add(label)
        if c.is_real:
            _ellipse(ax, c.xy, c.cov, _COLOURS[kind])
    if visible is not None and visible.xy.shape[0]:
        ok = ~visible.ambiguous
        ax.plot(
            visible.xy[ok, 0], visible.xy[ok, 1], "k+", ms=14, mew=1.0, label="true visible corner"
        )
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.set_xlabel("x (m, robot frame)")
    ax.set_ylabel("y (m, robot frame)")
    n_real = len(view.real_corners())
    ax.set_title(
        f"{title}\n{n_real} corners, {len(view) - n_real} ending corners, "
        f"{len(view.chains)} chains (ellipses: 3σ × 10)",
        fontsize=10,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _ellipse(ax, xy, cov, colour) -> None:
    import numpy as np

    w, v = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, 40)
    # Scaled up so a centimetre ellipse shows at room scale.
    e = v @ (np.sqrt(np.maximum(w, 0))[:, None] * 3 * 10 * np.vstack([np.cos(t), np.sin(t)]))
    ax.plot(xy[0] + e[0], xy[1] + e[1], "-", lw=0.6, color=colour)
