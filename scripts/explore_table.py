"""The table of docs/explore.md: the four strategies on every built-in world over seeds.

    python scripts/explore_table.py --out runs/explore-table [--seeds 1 2] [--jobs 3]
        [--max-cycles 500]

Runs ``explore_run`` for every (world, strategy, seed) in a process pool, writes each run's
summary and coverage curve to ``OUT/results.jsonl`` as it finishes, then ``OUT/table.md``
and one coverage plot per world (``OUT/coverage-WORLD.png``, seed = the first). Runs into an
``OUT`` that has results add to them (another strategy's rows, say); a (world, strategy, seed)
run again replaces its row.
"""

from __future__ import annotations

import argparse
import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

STRATEGIES = ("negotiated", "lasmap", "sonmap", "frontier")


def one(job: tuple) -> dict:
    world_name, strategy, seed, max_cycles, out, scoring = job
    import dataclasses
    import logging

    logging.disable(logging.WARNING)
    from diktiometric.runners.explore import ExploreConfig, explore_run
    from sensors.world import resolve_world

    world = resolve_world(world_name)
    folder = Path(out) / f"{world_name}-{strategy}-{seed}"
    config = ExploreConfig(strategy=strategy, seed=seed, max_cycles=max_cycles)
    if "lasmap_nearness" in scoring:
        agent = dataclasses.replace(config.lasmap_agent, nearness=scoring["lasmap_nearness"])
        config = dataclasses.replace(config, lasmap_agent=agent)
    sonmap = {
        k: scoring[k] for k in ("travel", "travel_scale_m", "review_clear_of_known") if k in scoring
    }
    if sonmap:
        config = dataclasses.replace(config, sonmap=dataclasses.replace(config.sonmap, **sonmap))
    r = explore_run(world, folder, config)
    return {
        "world": world_name,
        "strategy": strategy,
        "seed": seed,
        **r.summary(),
        "curve": [r.distance_curve_m.tolist(), r.coverage_curve.tolist()],
    }


def table(rows: list[dict]) -> str:
    out = [
        "| world | strategy | seeds | distance to 90 % [m] | distance to 95 % [m] | final coverage "
        "| wall coverage (map / views) | cycles | collisions "
        "| chosen, not reached / outside reach | exit |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def fmt(vals, digits=1):
        vals = list(vals)
        if any(v is None for v in vals):
            got = [v for v in vals if v is not None]
            s = "/".join(f"{v:.{digits}f}" for v in got) if got else ""
            return (s + " " if s else "") + f"(never: {sum(v is None for v in vals)})"
        return "/".join(f"{v:.{digits}f}" for v in vals)

    worlds = sorted({r["world"] for r in rows})
    for w in worlds:
        for s in STRATEGIES:
            rs = sorted(
                (r for r in rows if r["world"] == w and r["strategy"] == s), key=lambda r: r["seed"]
            )
            if not rs:
                continue
            out.append(
                f"| {w} | {s} | {','.join(str(r['seed']) for r in rs)} "
                f"| {fmt(r['distance_to_90'] for r in rs)} "
                f"| {fmt(r['distance_to_95'] for r in rs)} "
                f"| {fmt((r['coverage_reachable'] for r in rs), 3)} "
                f"| {fmt((r['wall_coverage'] for r in rs), 2)} / "
                f"{fmt((r['wall_coverage_views'] for r in rs), 2)} "
                f"| {'/'.join(str(r['cycles']) for r in rs)} "
                f"| {'/'.join(str(r['collisions']) for r in rs)} "
                f"| {'/'.join(str(r['chosen_unreachable']) for r in rs)} / "
                f"{'/'.join(str(r.get('chosen_outside_reach', '?')) for r in rs)} "
                f"| {'/'.join(r['exit_reason'] for r in rs)} |"
            )
    return "\n".join(out) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--worlds", nargs="+", default=["fig3", "office", "corridor", "symmetric"])
    ap.add_argument("--strategies", nargs="+", default=list(STRATEGIES))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--max-cycles", type=int, default=600)
    # The agents' scoring (default: ExploreConfig's).
    ap.add_argument("--lasmap-nearness", choices=("straight", "path", "planner"))
    ap.add_argument(
        "--sonmap-travel",
        nargs=2,
        metavar=("straight|path", "SCALE_M|none"),
        help="SONMAP weighs a target's gain by its travel (none: by gain alone)",
    )
    ap.add_argument(
        "--sonmap-review-known",
        action="store_true",
        help="SONMAP's review counts the clearance of observed cells only",
    )
    ap.add_argument("--render-only", action="store_true")
    args = ap.parse_args()
    out = Path(args.out)
    scoring = {}
    if args.lasmap_nearness:
        scoring["lasmap_nearness"] = args.lasmap_nearness
    if args.sonmap_travel:
        kind, scale = args.sonmap_travel
        scoring.update(travel=kind, travel_scale_m=None if scale == "none" else float(scale))
    if args.sonmap_review_known:
        scoring["review_clear_of_known"] = True
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.jsonl"
    if not args.render_only:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        jobs = [
            (w, s, seed, args.max_cycles, str(out), scoring)
            for w in args.worlds
            for s in args.strategies
            for seed in args.seeds
        ]
        with ProcessPoolExecutor(args.jobs) as pool, results.open("a") as f:
            for row in pool.map(one, jobs):
                f.write(json.dumps(row) + "\n")
                f.flush()
                print(
                    row["world"],
                    row["strategy"],
                    row["seed"],
                    row["exit_reason"],
                    row["coverage_reachable"],
                    row["distance_to_90"],
                    flush=True,
                )
    rows = [json.loads(line) for line in results.read_text().splitlines() if line.strip()]
    latest = {(r["world"], r["strategy"], r["seed"]): r for r in rows}  # a rerun replaces
    rows = list(latest.values())
    (out / "table.md").write_text(table(rows))
    from viz.figures import plot_coverage

    for w in sorted({r["world"] for r in rows}):
        seed = min(r["seed"] for r in rows if r["world"] == w)
        curves = {
            r["strategy"]: tuple(r["curve"]) for r in rows if r["world"] == w and r["seed"] == seed
        }
        plot_coverage(
            out / f"coverage-{w}.png",
            curves,
            title=f"{w}, seed {seed}: reachable area known",
            target=0.9,
        )
    print((out / "table.md").read_text())


if __name__ == "__main__":
    main()
