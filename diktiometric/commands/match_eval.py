"""Evaluate self-location on pairs of views: the corner matcher (paper, section 2.1) and the
ICP baseline, at separations from 0.25 m to 3 m. Source: a simulated world's route
(``--world``) or a CARMEN log with a reference trajectory (``LOG --reference TUM``). Writes
``summary.json`` (per method and separation band: success, false matches, refusals,
ambiguous cases, error median and 95th percentile, time per match), ``table.md``,
``match-eval.png``, ``pairs.json`` (one row per pair and method) and ``config.json``
(docs/matching.md)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", nargs="?", type=Path, help="a CARMEN log (with --reference)")
    parser.add_argument("--reference", type=Path, help="TUM reference poses keyed by scan stamps")
    parser.add_argument("--world", help="simulate this world's route (built-in name or file)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulation and sampling")
    parser.add_argument("--out", type=Path, required=True, help="results folder")
    parser.add_argument(
        "--pairs-per-band", type=int, default=120, help="most pairs drawn per separation band"
    )
    parser.add_argument(
        "--bands",
        default="0.25,0.5,1,1.5,2,3",
        help="edges of the separation bands, m (comma-separated, increasing)",
    )
    parser.add_argument(
        "--prior-sigma",
        type=float,
        default=None,
        help="replace the odometric prior by the truth plus seeded noise of this σ (m; 5° in "
        "theta), e.g. 0.5 to test symmetric ties",
    )
    parser.add_argument(
        "--methods",
        default="corners,corners-paper,icp,corners+icp",
        help="comma-separated: corners, corners-paper, icp, corners+icp",
    )


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from diktiometric.evaluation import matching as ev
    from diktiometric.lasmap.matching import IcpConfig, MatchConfig
    from diktiometric.results import write_json, write_text
    from sensors.errors import ConfigError

    if (args.log is None) == (args.world is None):
        raise ConfigError("match-eval: give either LOG --reference TUM or --world NAME")
    if args.log is not None and args.reference is None:
        raise ConfigError("match-eval: LOG needs --reference TUM (the truth of the pairs)")
    if args.pairs_per_band < 1:
        raise ConfigError("match-eval: --pairs-per-band must be >= 1")
    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    for m in methods:
        if m not in ev.METHODS:
            raise ConfigError(f"match-eval: unknown method {m!r} ({', '.join(ev.METHODS)})")
    try:
        edges = [float(x) for x in args.bands.split(",")]
    except ValueError as exc:
        raise ConfigError(f"match-eval: --bands {args.bands!r}: {exc}") from exc
    if (
        len(edges) < 2
        or any(b <= a for a, b in zip(edges[:-1], edges[1:], strict=True))
        or edges[0] <= 0
    ):
        raise ConfigError(f"match-eval: --bands {args.bands!r} must be increasing and positive")
    bands = tuple(zip(edges[:-1], edges[1:], strict=True))
    if args.world is not None:
        pairs, facts = ev.simulated_pairs(args.world, args.seed, args.pairs_per_band, bands=bands)
        source = f"simulated {args.world} (seed {args.seed})"
    else:
        for p in (args.log, args.reference):
            if not p.exists():
                raise ConfigError(f"match-eval: {p}: no such file")
        pairs, facts = ev.log_pairs(
            args.log, args.reference, args.seed, args.pairs_per_band, bands=bands
        )
        source = f"{args.log.name} against {args.reference.name}"
    if args.prior_sigma is not None:
        if not args.prior_sigma > 0:
            raise ConfigError("match-eval: --prior-sigma must be > 0")
        rng = ev.np.random.default_rng(args.seed + 3)
        pairs = ev.with_prior_sigma(pairs, args.prior_sigma, float(ev.np.deg2rad(5.0)), rng)
        facts = {**facts, "prior_sigma_m": args.prior_sigma, "prior_sigma_deg": 5.0}
    match_config, icp_config = MatchConfig(), IcpConfig()
    outcomes = ev.evaluate(pairs, methods, match_config, icp_config)
    summary = {
        "source": source,
        "n_pairs": len(pairs),
        **facts,
        **ev.summarise(outcomes, bands),
    }
    out = args.out
    write_json(
        out / "config.json",
        {
            "match": dataclasses.asdict(match_config),
            "icp": dataclasses.asdict(icp_config),
            "methods": methods,
            "pairs_per_band": args.pairs_per_band,
            "false_match": {"m": ev.FALSE_M, "deg": float(ev.np.rad2deg(ev.FALSE_RAD))},
            **facts,
        },
    )
    write_json(out / "summary.json", summary)
    rows = [
        {
            k: (None if isinstance(v, float) and v != v else v)
            for k, v in dataclasses.asdict(o).items()
        }
        for o in outcomes
    ]  # NaN (no error when refused) is null in JSON
    write_json(out / "pairs.json", rows)
    text = ev.table(summary)
    write_text(out / "table.md", f"# match-eval: {source}\n\n{text}")
    from viz.figures import plot_match_eval

    plot_match_eval(summary, out / "match-eval.png", f"match-eval: {source}")
    print(f"match-eval: {source}, {len(pairs)} pairs\n{text}")
    print(f"results in {out}")
    return 0
