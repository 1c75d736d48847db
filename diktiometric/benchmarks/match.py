"""Self-location speed: a ~20-corner local view against a ~100-corner extended view (place).

The place is built from simulated ``office`` local views merged into one frame with the true
poses (what the merger would hold), the view is a further local view inside it. Timed:
``match_views`` with the place's tables cached (a place is matched many times; its corner
arrays and k-d tree are built once) and cold (fresh objects each call); with and without the
odometric prior; the EKF alone; ICP on the two scans for comparison.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from diktiometric.benchmarks import time_ms

GOAL_MS = 2.0


def _scene(target_place_corners: int = 100):
    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.lasmap.views import Chain, LocalView
    from diktiometric.runners.simulate import observations_of
    from sensors.geometry import between, rot2, transform_points
    from sensors.world import resolve_world

    world = resolve_world("office")
    obs = observations_of(world, seed=0, step_m=0.5)
    views = [extract_local_view(o.scan) for o in obs]
    # the new view: the richest one; the place: it and its neighbours along the route, merged
    k0 = int(np.argmax([len(v) for v in views]))
    T_w_place = obs[max(k0 - 2, 0)].true_pose
    corners, chains, off = [], [], 0
    for k in sorted(range(len(obs)), key=lambda k: abs(k - k0)):
        if k == k0:
            continue
        T = between(T_w_place, obs[k].true_pose)
        R = rot2(T[2])
        for cr in views[k].corners:
            corners.append(
                replace(cr, id=cr.id + off, xy=transform_points(T, cr.xy)[0], cov=R @ cr.cov @ R.T)
            )
        chains += [
            Chain(tuple(i + off for i in ch.corner_ids), closed=ch.closed) for ch in views[k].chains
        ]
        off += 1000
        if len(corners) >= target_place_corners:
            break
    place = LocalView(tuple(corners), tuple(chains))
    truth = between(T_w_place, obs[k0].true_pose)
    return views[k0], place, truth, views[max(k0 - 2, 0)]


def run(repeats: int = 300) -> dict:
    from diktiometric.lasmap.matching import MatchConfig, icp_register, match_views
    from diktiometric.lasmap.matching.ekf import estimate_displacement
    from diktiometric.lasmap.matching.matcher import table_of

    view, place, truth, place_local = _scene()
    prior_cov = np.diag([0.1**2, 0.1**2, np.deg2rad(3.0) ** 2])
    r = match_views(view, place, truth, prior_cov)
    err = None if not r.matched else float(np.hypot(*(r.T_place_view[:2] - truth[:2])))

    def cold():
        match_views(replace(view), replace(place))

    tv, tp = table_of(view, MatchConfig()), table_of(place, MatchConfig())
    pairs = np.array(r.pairs_rows if hasattr(r, "pairs_rows") else [], int)
    rows = {int(c): k for k, c in enumerate(tp.ids)}
    rows_v = {int(c): k for k, c in enumerate(tv.ids)}
    pairs = np.array([(rows[p], rows_v[v]) for p, v in r.pairs], int).reshape(-1, 2)

    return {
        "scene": "office: local view vs extended view (merged local views, true poses)",
        "view_corners": len(view),
        "place_corners": len(place),
        "matched": r.matched,
        "pairs": len(r.pairs),
        "error_m": err,
        "match_cached_no_prior": {
            **time_ms(lambda: match_views(view, place), repeats),
            "goal_ms": GOAL_MS,
        },
        "match_cached_with_prior": time_ms(
            lambda: match_views(view, place, truth, prior_cov), repeats
        ),
        "match_cold": time_ms(cold, max(repeats // 3, 10)),
        "ekf_all_pairs": time_ms(
            lambda: estimate_displacement(tp.xy, tp.cov, tv.xy, tv.cov, pairs, r.T_place_view),
            repeats,
        ),
        "local_vs_local_with_free_space": time_ms(lambda: match_views(view, place_local), repeats),
        "icp_local_scans": time_ms(
            lambda: icp_register(view.points_xy, place_local.points_xy, np.zeros(3)),
            max(repeats // 3, 10),
        ),
    }
