"""Monte Carlo comparison of the three merges: classical EKF, the paper's WLS, the factor graph.

Two set-ups (issue 5), their scenes in ``merge_scenes``, their figures in ``merge_metrics``:

* **(a) the paper's Fig. 2** (here): one seeded scene per trial, merged by every method and
  the variants;
* **(b) routes** (``merge_routes``): the simulated robot's route through the cycle, with the
  synthetic corner sensor or the real pipeline.

``compare_merges`` runs both and gives the verdicts (the ``summary.json`` doc); the table is
``merge_table.table_markdown``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict

import numpy as np

from diktiometric.evaluation.merge_metrics import METHODS, Errors, timed
from diktiometric.evaluation.merge_routes import run_routes
from diktiometric.evaluation.merge_scenes import Fig2Config, Fig2Scene, RouteConfig, fig2_scene
from diktiometric.lasmap.merging import merge_classical, merge_factor_graph, merge_wls
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.world import World

log = logging.getLogger(__name__)

# The paper's literal WLS (one linearisation, widths as law-of-cosines distances) and the
# all-C++ factor graph (the same width form), run beside the defaults in set-up (a).
VARIANTS = ("wls_paper_literal", "factor_graph_cpp")


def fig2_merges(
    scene: Fig2Scene, config: Fig2Config = Fig2Config()
) -> dict[str, tuple[LocalView, float]]:
    """The merges of one scene, the variants too: method -> (new extended view, time in ms)."""
    pr = {"place_relations": config.place_relations}
    merges = {
        "classical": (merge_classical, {}),
        "wls": (merge_wls, pr),
        "factor_graph": (merge_factor_graph, pr),
        "wls_paper_literal": (merge_wls, {**pr, "iterations": 1, "width_as": "distance"}),
        "factor_graph_cpp": (merge_factor_graph, {**pr, "width_as": "distance"}),
    }
    s = scene
    out = {}
    for name, (merge, options) in merges.items():
        r, t = timed(
            lambda merge=merge, options=options: merge(
                s.place, s.view, s.pairs, s.T_place_view, s.cov_T, **options
            )
        )
        out[name] = (r.view, t)
    return out


def run_fig2(trials: int, rng: np.random.Generator, config: Fig2Config = Fig2Config()) -> dict:
    """Monte Carlo over the Fig. 2 set-up; returns per-method summaries and the input errors."""
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    errs = {m: Errors() for m in (*METHODS, *VARIANTS)}
    before = Errors()
    for _ in range(trials):
        scene = fig2_scene(rng, config)
        before.add_view(scene.place, scene.truth)
        for m, (view, t) in fig2_merges(scene, config).items():
            errs[m].add_view(view, scene.truth)
            errs[m].time_ms.append(t)
    out = {m: e.summary() for m, e in errs.items()}
    out["extended_view_before"] = before.summary()
    out["trials"] = trials
    out["config"] = asdict(config)
    return out


# ---------------------------------------------------------------------------------------------
# The whole comparison

# "Well under": the paper's claim counts as holding when the WLS's orthogonality deviation is
# under half the classical fusion's.
CLAIM_RATIO = 0.5


def compare_merges(
    trials: int,
    seed: int,
    route_trials: int,
    worlds: Sequence[World],
    fig2_config: Fig2Config = Fig2Config(),
    route_config: RouteConfig = RouteConfig(),
    feature_trials: int = 0,
) -> dict:
    """Both set-ups, seeded, and the verdicts the issue asks for (the ``summary.json`` doc).

    ``feature_trials`` > 0 adds (b′): the routes again with extracted views and the matcher."""
    if route_trials > 0 or feature_trials > 0:
        for world in worlds:  # before the long part, not after it
            if len(world.route_xy) == 0:
                raise ConfigError(f"world {world.name!r} has no route")
    rng = np.random.default_rng(seed)
    seeds = rng.integers(2**63, size=3)
    fig2 = run_fig2(trials, np.random.default_rng(seeds[0]), fig2_config)
    routes = (
        run_routes(worlds, route_trials, np.random.default_rng(seeds[1]), route_config)
        if route_trials > 0 and worlds
        else None
    )
    features = (
        run_routes(
            worlds, feature_trials, np.random.default_rng(seeds[2]), route_config, "features"
        )
        if feature_trials > 0 and worlds
        else None
    )
    verdicts = {}
    cl, w = fig2["classical"]["orthogonality_deg"]["mean"], fig2["wls"]["orthogonality_deg"]["mean"]
    verdicts["paper_claim_orthogonality"] = {
        "holds": bool(w < CLAIM_RATIO * cl),
        "wls_deg": w,
        "classical_deg": cl,
        "ratio": w / cl if cl else None,
    }
    for name, doc in (("fig2", fig2), ("routes", routes), ("features", features)):
        if doc is None:
            continue
        fg, wl = doc["factor_graph"], doc["wls"]
        verdicts[f"{name}_factor_graph_at_least_as_accurate"] = {
            "holds": bool(fg["rmse_m"] <= wl["rmse_m"] * (1 + 1e-3)),
            "factor_graph_rmse_m": fg["rmse_m"],
            "wls_rmse_m": wl["rmse_m"],
        }
        verdicts[f"{name}_nees_in_interval"] = {m: doc[m]["nees_in_interval"] for m in METHODS}
    return {
        "seed": seed,
        "trials": trials,
        "route_trials": route_trials,
        "feature_trials": feature_trials,
        "fig2": fig2,
        "routes": routes,
        "features": features,
        "verdicts": verdicts,
    }
