"""``table.md`` of the merge comparison: both set-ups and the verdicts, in words and numbers."""

from __future__ import annotations

import math

from diktiometric.evaluation.merge_metrics import METHODS
from diktiometric.evaluation.merging import CLAIM_RATIO, VARIANTS


def _row(name: str, s: dict) -> str:
    def f(x, scale=1.0, nd=3):
        return "–" if x is None else f"{x * scale:.{nd}f}"

    lo, hi = s["nees_interval_95"]
    honest = "yes" if s["nees_in_interval"] else "no"
    return (
        f"| {name} | {f(s['rmse_m'], 100, 2)} | {f(s['angle_error_deg']['mean'])} | "
        f"{f(s['orthogonality_deg']['mean'])} | {f(s['anees'], nd=2)} "
        f"[{f(lo, nd=2)}, {f(hi, nd=2)}] {honest} | {f(s['time_per_merge_ms']['median'], nd=2)} |"
    )


_HEADER = (
    "| method | corner RMSE (cm) | corner angle error (deg, mean) | orthogonality deviation "
    "(deg, mean) | ANEES [95 % interval] honest? | time per merge (ms, median) |\n"
    "|---|---|---|---|---|---|"
)

_NAMES = {
    "classical": "classical EKF fusion (Fig. 2.b)",
    "wls": "paper WLS, internal relations (Fig. 2.c)",
    "factor_graph": "factor graph, iSAM2 (Fig. 2.d)",
    "wls_paper_literal": "paper WLS literal: 1 step, widths as distances",
    "factor_graph_cpp": "factor graph, widths as distances (all C++)",
    "extended_view_before": "old extended view E (before merging)",
}


def table_markdown(summary: dict) -> str:
    """``table.md``: both set-ups and the verdicts, in words and numbers."""
    fig2, routes, v = summary["fig2"], summary["routes"], summary["verdicts"]
    lines = [
        "# compare-merge",
        "",
        f"seed {summary['seed']}; (a) {summary['trials']} trials; "
        f"(b) {summary['route_trials']} trials per route; "
        f"(b′) {summary.get('feature_trials', 0)} trials per route.",
        "",
        "## (a) the paper's Fig. 2 set-up",
        "",
        "Orthogonal walls (an L-shaped room, 6 corners), widths measured to "
        f"{math.degrees(fig2['config']['sigma_width_rad']):.2f}°, the extended view's corners off "
        f"by σ {fig2['config']['sigma_place_m'] * 100:.1f} cm (edges only roughly parallel), "
        f"D off by σ {fig2['config']['sigma_D_xy_m'] * 100:.1f} cm / "
        f"{math.degrees(fig2['config']['sigma_D_theta_rad']):.1f}°.",
        "",
        _HEADER,
    ]
    for m in ("extended_view_before", *METHODS, *VARIANTS):
        lines.append(_row(_NAMES[m], fig2[m]))
    c = v["paper_claim_orthogonality"]
    lines += [
        "",
        "**The paper's claim** (with internal relations, walls stay orthogonal): "
        + ("**holds**" if c["holds"] else "**refuted**")
        + f" — WLS {c['wls_deg']:.3f}° against classical {c['classical_deg']:.3f}° "
        f"(ratio {c['ratio']:.3f}; 'well under' means below {CLAIM_RATIO}).",
    ]
    features = summary.get("features")
    for name, doc, key in (
        ("(a)", fig2, "fig2"),
        ("(b)", routes, "routes"),
        ("(b′)", features, "features"),
    ):
        if doc is None:
            continue
        a = v[f"{key}_factor_graph_at_least_as_accurate"]
        n = v[f"{key}_nees_in_interval"]
        lines.append(
            f"\n**{name} factor graph at least as accurate as the paper's WLS**: "
            + ("yes" if a["holds"] else "no")
            + f" (RMSE {a['factor_graph_rmse_m'] * 100:.2f} cm against "
            f"{a['wls_rmse_m'] * 100:.2f} cm). NEES in its 95 % interval: "
            + ", ".join(f"{m} {'yes' if ok else 'no'}" for m, ok in n.items())
            + "."
        )
    sections = (
        (
            routes,
            "## (b) views along the built-in routes",
            "Synthetic corner views of the world's corners along each route (ground-truth "
            "association; D for classical and WLS from the matcher's EKF estimate on the pairs, "
            "odometry for the factor graph).",
        ),
        (
            features,
            "## (b′) the same routes with the real pipeline",
            "Views extracted from the simulated scans (`features.extract_local_view`), pairs and "
            "D from `matching.match_views` against the WLS place (the same for all three "
            "merges; the factor graph takes D only as a starting value and odometry as its "
            "factor). Only real corners within 15 cm of a world corner are scored. The views' "
            "internal relations come from the same line fits as their corners (correlated).",
        ),
    )
    for doc_routes, title, text in sections:
        if doc_routes is None:
            continue
        lines += ["", title, "", text, "", _HEADER]
        for m in METHODS:
            lines.append(_row(_NAMES[m] + ", all routes", doc_routes[m]))
        for wname, doc in doc_routes["worlds"].items():
            lines += [
                "",
                f"### {wname}: {doc['places']} places, {doc['merges']} merges",
                "",
                _HEADER,
            ]
            for m in METHODS:
                lines.append(_row(_NAMES[m], doc[m]))
    lines += [
        "",
        "ANEES: mean over corners of eᵀP⁻¹e (2 DOF) with P the covariance the method reports; "
        "the interval is χ²(2M)/M at 2.5 % and 97.5 % for M corner samples (corners of one "
        "trial are correlated, so the interval is a little narrow).",
        "",
    ]
    return "\n".join(lines)
