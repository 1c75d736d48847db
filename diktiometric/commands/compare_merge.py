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
    parser.add_argument("--out", required=True, help="results folder")


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict
    from pathlib import Path

    import numpy as np

    from diktiometric.evaluation.merging import (
        Fig2Config,
        RouteConfig,
        compare_merges,
        fig2_merges,
        fig2_scene,
        table_markdown,
    )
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
    fig2_config, route_config = Fig2Config(), RouteConfig()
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
    figure_fig2(scene, fig2_merges(scene, fig2_config), out / "fig2.png")
    print(table_markdown(summary))
    print(f"wrote {out / 'table.md'}, {out / 'summary.json'}, {out / 'fig2.png'}")
    return 0


def figure_fig2(scene, merges: dict, path, magnify: float = 15.0) -> None:
    """Four panels after the paper's Fig. 2: (a) E and L, (b) classical, (c) internal relations
    (paper WLS), (d) factor graph. Errors from the true room are drawn ``magnify`` times larger
    (a few cm on a 6 m room would not show), 3σ ellipses likewise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from diktiometric.results import atomic_path
    from sensors.geometry import transform_points

    truth = scene.truth.xy
    ids = sorted(truth)
    true_xy = np.array([truth[i] for i in ids])

    def magnified(xy_by_id: dict) -> np.ndarray:
        return np.array([truth[i] + magnify * (xy_by_id[i] - truth[i]) for i in ids])

    def draw(ax, view, color, label, ellipses=True):
        by_id = {c.id: c for c in view.corners}
        xy = magnified({i: by_id[i].xy for i in ids})
        loop = np.vstack([xy, xy[:1]])
        ax.plot(loop[:, 0], loop[:, 1], "-o", color=color, ms=3, lw=1.4, label=label)
        if ellipses:
            t = np.linspace(0, 2 * np.pi, 50)
            circle = np.column_stack([np.cos(t), np.sin(t)])
            for i, p in zip(ids, xy, strict=True):
                L = np.linalg.cholesky(by_id[i].cov)
                e = p + magnify * 3.0 * circle @ L.T
                ax.plot(e[:, 0], e[:, 1], color=color, lw=0.6, alpha=0.7)

    fig, axes = plt.subplots(2, 2, figsize=(11, 9), sharex=True, sharey=True)
    panels = [
        ("(a) extended view E and local view L (through D)", None),
        ("(b) classical fusion: common corners only", "classical"),
        ("(c) internal relations: paper's WLS", "wls"),
        ("(d) factor graph (iSAM2, D estimated)", "factor_graph"),
    ]
    for ax, (title, method) in zip(axes.ravel(), panels, strict=True):
        loop = np.vstack([true_xy, true_xy[:1]])
        ax.plot(loop[:, 0], loop[:, 1], "--", color="0.6", lw=1.0, label="true walls")
        if method is None:
            draw(ax, scene.place, "tab:blue", "E (old extended view)")
            L_place = transform_points(scene.T_place_view, scene.view.corners_xy)
            seen = [p for p, _ in scene.pairs]
            lm = np.array(
                [truth[p] + magnify * (q - truth[p]) for p, q in zip(seen, L_place, strict=True)]
            )
            ax.plot(lm[:, 0], lm[:, 1], "-s", color="tab:orange", ms=4, label="L through D")
            ax.plot(*scene.T_place_view_true[:2], "k^", ms=8, label="robot (L's origin)")
        else:
            view, t_ms = merges[method]
            draw(
                ax,
                view,
                {"classical": "tab:red", "wls": "tab:green"}.get(method, "tab:purple"),
                f"N ({t_ms:.2f} ms)",
            )
            by_id = {c.id: c.xy for c in view.corners}
            worst = 0.0
            for k, i in enumerate(ids):
                a, b, c = by_id[ids[k - 1]], by_id[i], by_id[ids[(k + 1) % len(ids)]]
                u, v = a - b, c - b
                ang = np.degrees(np.arctan2(abs(u[0] * v[1] - u[1] * v[0]), u @ v))
                worst = max(worst, abs(ang - 90.0))
            title += f"\nworst wall angle off 90°: {worst:.2f}°"
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(
        f"Views integration after the paper's Fig. 2 (errors and 3σ ellipses ×{magnify:g})"
    )
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
