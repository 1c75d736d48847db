"""List the built-in worlds with their size and description."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def run(args: argparse.Namespace) -> int:
    import json

    from sensors.world import builtin_world_names, resolve_world

    rows = []
    for name in builtin_world_names():
        w = resolve_world(name)
        x0, y0, x1, y1 = w.bounds()
        rows.append(
            {
                "name": name,
                "size_m": [round(x1 - x0, 2), round(y1 - y0, 2)],
                "obstacles": len(w.obstacles),
                "waypoints": len(w.route_xy),
                "description": w.description,
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print(
                f"{r['name']:<10} {r['size_m'][0]:>5.1f} x {r['size_m'][1]:<5.1f} m  "
                f"{r['obstacles']:>2} obstacles  {r['description']}"
            )
    return 0
