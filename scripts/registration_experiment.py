"""Run the registration experiment on a log and write config.json, summary.json and the TUM
trajectory into --out DIR (see docs/registration.md for the table this produced).

    python scripts/registration_experiment.py ../shared/data/intel-raw.clf \\
        --reference ../shared/data/intel-raw.reference.tum --method scan-to-place \\
        --loop-closure --out /tmp/reg

``--set key=value`` overrides any ChainConfig field, dotted for nested ones
(``--set registration.huber_m=0.05 --set keyframes.min_distance_m=0.1``).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path


def _value(text: str):
    try:
        v = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text
    return tuple(v) if isinstance(v, list) else v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--reference", help="TUM reference (else a corrected log's own poses)")
    ap.add_argument("--method", default="scan-to-place")
    ap.add_argument("--loop-closure", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument(
        "--synthetic-odometry",
        metavar="SIGMAS",
        help="xy_per_m,xy_per_rad,theta_per_m,theta_per_rad (sensors/logs/synthetic.py)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)

    import numpy as np

    from diktiometric.evaluation.registration_chain import ChainConfig, run_chain, with_overrides
    from diktiometric.results import write_json
    from sensors.errors import DiktiometricError
    from sensors.logs import open_log, read_tum, write_tum
    from sensors.logs.synthetic import parse_sigmas, synthetic_odometry

    try:
        overrides = {}
        for item in args.set:
            key, _, text = item.partition("=")
            overrides[key] = _value(text)
        config = with_overrides(
            ChainConfig(method=args.method, loop_closure=args.loop_closure), **overrides
        )
        log = open_log(args.log)
        obs = list(log.observations)
        notes = []
        if args.synthetic_odometry:
            synth = synthetic_odometry(obs, parse_sigmas(args.synthetic_odometry), args.seed)
            obs = synth.observations
            notes.append(synth.note)
        if args.reference:
            reference = read_tum(args.reference)
        else:
            with_truth = [o for o in obs if o.true_pose is not None]
            if not with_truth:
                raise DiktiometricError(f"{args.log}: no reference poses; give --reference")
            reference = (
                np.array([o.stamp_s for o in with_truth]),
                np.array([o.true_pose for o in with_truth]),
            )
            notes.append("reference: the log's own corrected poses")
        result = run_chain(obs, config, reference, progress=True)
        result.notes.extend(notes)
    except DiktiometricError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "config.json", {"argv": sys.argv[1:], "chain": config.as_dict()})
    summary = result.summary()
    write_json(out / "summary.json", summary)
    order = np.argsort(result.stamps_s, kind="stable")
    stamps, keep = np.unique(result.stamps_s[order], return_index=True)
    write_tum(
        out / "trajectory.tum",
        stamps,
        result.poses[order][keep],
        comment="\n".join(["registration experiment", *result.notes]),
    )
    line = {k: summary[k] for k in ("method", "keyframes", "places", "arcs", "scans_per_s")}
    print(json.dumps(line))
    if result.errors is not None:
        print("estimate:", result.errors.line())
        print("odometry:", result.odometry_errors.line())
    return 0


if __name__ == "__main__":
    sys.exit(main())
