"""Measure speed. SUBJECT is one of the benchmark modules (sensors, features, match, merge,
occupancy, cycle, viz, optimize) or ``all``. Prints the figures and writes
``bench-SUBJECT.json`` to --out."""

from __future__ import annotations

import argparse

SUBJECTS = ("sensors", "features", "match", "merge", "occupancy", "cycle", "viz", "optimize")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("subject", choices=(*SUBJECTS, "all"))
    parser.add_argument("--repeats", type=int, default=None, help="timed repetitions")
    parser.add_argument("--out", default=None, help="folder for bench-SUBJECT.json")


def run(args: argparse.Namespace) -> int:
    import importlib
    import json
    from pathlib import Path

    from diktiometric.results import write_json

    subjects = SUBJECTS if args.subject == "all" else (args.subject,)
    for subject in subjects:
        try:
            module = importlib.import_module(f"diktiometric.benchmarks.{subject}")
        except ModuleNotFoundError as exc:
            if exc.name != f"diktiometric.benchmarks.{subject}":
                raise
            print(f"{subject}: not built yet")
            continue
        kwargs = {} if args.repeats is None else {"repeats": args.repeats}
        result = module.run(**kwargs)
        print(f"== {subject}")
        print(json.dumps(result, indent=2))
        if args.out:
            write_json(Path(args.out) / f"bench-{subject}.json", result)
    return 0
