"""The ``diktiometric`` command: parses arguments and calls the library, nothing else."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from sensors.errors import DiktiometricError

# name -> (module in diktiometric.commands, one-line help). Each module is imported only to
# declare its arguments; heavy imports happen inside its run().
COMMANDS: dict[str, tuple[str, str]] = {
    "worlds": ("worlds", "list the built-in worlds"),
    "simulate": ("simulate", "drive the simulated robot along a route and record a run log"),
    "features": ("features", "local views (corners) of laser scans, with a figure"),
    "match-eval": ("match_eval", "evaluate corner matching and ICP on pairs of views"),
    "compare-merge": ("compare_merge", "compare the classical, paper WLS and factor-graph merges"),
    "occupancy": ("occupancy", "build the sonar occupancy grid of a run"),
    "optimize": ("optimize", "optimise a logged run offline: the map of places, exports, errors"),
    "view": ("view", "replay a run log or CARMEN log into rerun"),
    "explore": ("explore", "explore a world autonomously: the agents negotiate where to go"),
    "bench": ("bench", "measure speed: sensors, features, match, merge, occupancy, viz"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="diktiometric",
        description="Autonomous map learning for a multi-sensor mobile robot (after EXPLORER).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        try:
            module = importlib.import_module(f"diktiometric.commands.{module_name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"diktiometric.commands.{module_name}":
                raise
            continue  # that capability is not built yet
        p = sub.add_parser(name, help=help_text, description=module.__doc__)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except DiktiometricError as exc:
        print(f"diktiometric {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"diktiometric {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
