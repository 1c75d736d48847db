"""How well a trajectory lays a log's scans onto each other: a check of the reference itself.

A reference trajectory from a SLAM solution (not a survey) has errors of its own, at the
scale of the relative-error goals. Where the reference misplaces a scan, its points sit off
the walls the other scans draw; where an estimate does, the same. :func:`scan_consistency`
measures it per scan: each scan's echo points placed by a trajectory, the distance of each to
the nearest point of any *other* scan placed by the same trajectory (points with none within
``radius_m`` not counted: they see what no other scan sees), and the median of those. The
scans' own noise (about a centimetre for a SICK) is the floor; a misplaced scan is above it.

:func:`self_registration` asks the same with the registration of the refinement: each scan
registered (``lasmap.matching.scan_to_map``, point-to-line) onto the other scans within
``radius_m`` laid by the same trajectory, from its own pose; the fit's offset from that pose is
how far the trajectory sets the scan off where its neighbours put it (a corridor's fit, whose
offset along the corridor means nothing, not counted). The relative error of the moved poses
against the unmoved ones is what that disagreement alone costs in the relative-error figure:
for a reference, a part of any estimate's error against it that no estimate can remove.

``python -m diktiometric.evaluation.scan_consistency LOG ESTIMATE.tum [REFERENCE.tum]``
(REFERENCE default: the log's own poses, a corrected log's): the scans both trajectories pose
(paired by stamp), the median consistency of each, on how many scans the estimate lays tighter
(also against other passes' scans only: more than ``ACROSS_PASSES`` apart, the revisits, where
a warped trajectory misplaces a scan most), the self-registration offsets of each and the
relative error they cost, and the worst consecutive reference pairs (the relative error) with
their scans' consistency under both (metres, degrees).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.spatial import cKDTree

from diktiometric.evaluation.trajectory import DEFAULT_MAX_DT_S, associate, relative_errors
from diktiometric.lasmap.matching.scan_to_map import PlaceMap, ScanToMapConfig, register_scan
from sensors.errors import ConfigError
from sensors.geometry import between, transform_points, wrap_angle

# The refinement's registration (diktiometric.map.refine.RefineConfig.registration); a fit
# whose information ratio is under MIN_RATIO is a corridor's.
REGISTRATION = ScanToMapConfig(
    gates_m=(0.5, 0.25, 0.1), min_inlier_fraction=0.5, max_rmse_m=0.05, min_information_ratio=0.0
)
MIN_RATIO = 0.1
# Scans more than this many apart (in the order both pose) are another pass's.
ACROSS_PASSES = 20


def _placed(T_world_scan, points_scan, what: str) -> tuple[np.ndarray, list[np.ndarray]]:
    """The poses (N, 3) and each scan's points placed by its pose (world frame)."""
    T = np.asarray(T_world_scan, float).reshape(-1, 3)
    if len(T) != len(points_scan):
        raise ConfigError(f"{what}: {len(T)} poses, {len(points_scan)} scans")
    world = [
        transform_points(T[i], np.asarray(p, float).reshape(-1, 2))
        for i, p in enumerate(points_scan)
    ]
    return T, world


def scan_consistency(
    T_world_scan: np.ndarray,
    points_scan: list[np.ndarray],
    radius_m: float = 0.15,
    min_gap: int = 0,
) -> np.ndarray:
    """Per scan (N,): the median distance (m) of its points ``points_scan[i]`` (scan frame),
    placed at ``T_world_scan[i]``, to the nearest point of another scan ``j`` placed by the
    same poses, ``|i - j| > min_gap`` (e.g. 20: other passes only, the revisits), over its
    points with such a neighbour within ``radius_m`` (NaN if none has one)."""
    T, world = _placed(T_world_scan, points_scan, "scan_consistency")
    empty = np.array([np.inf, np.inf, -np.inf, -np.inf])
    box = np.array([np.r_[w.min(0), w.max(0)] if len(w) else empty for w in world])
    out = np.full(len(T), np.nan)
    for i, w in enumerate(world):
        # The scans whose points can lie within radius_m of this one's (boxes overlapping).
        near = np.all(box[:, :2] <= box[i, 2:] + radius_m, axis=1) & np.all(
            box[:, 2:] >= box[i, :2] - radius_m, axis=1
        )
        near &= np.abs(np.arange(len(T)) - i) > min_gap
        if not len(w) or not near.any():
            continue
        d, _ = cKDTree(np.vstack([world[j] for j in np.flatnonzero(near)])).query(
            w, distance_upper_bound=radius_m
        )
        d = d[np.isfinite(d)]
        if len(d):
            out[i] = float(np.median(d))
    return out


def self_registration(
    T_world_scan: np.ndarray,
    points_scan: list[np.ndarray],
    radius_m: float = 8.0,
    config: ScanToMapConfig = REGISTRATION,
) -> np.ndarray:
    """Per scan (N, 3): the pose ``T_world_scan[i]`` the scan is registered at onto the other
    scans within ``radius_m`` laid by the same poses (from its own), NaN where the fit is
    refused or a corridor's (see the module docstring)."""
    T, world = _placed(T_world_scan, points_scan, "self_registration")
    out = np.full_like(T, np.nan)
    for i in range(len(T)):
        near = np.flatnonzero(np.hypot(*(T[:, :2] - T[i, :2]).T) < radius_m)
        others = PlaceMap()
        for j in near[near != i]:
            others.add(world[j])
        fit = register_scan(points_scan[i], others, T[i], config)
        if fit.accepted and fit.information_ratio >= MIN_RATIO:
            out[i] = fit.T_place_scan
    return out


def _offsets(T: np.ndarray, fitted: np.ndarray, ok: np.ndarray) -> dict:
    e = np.array([between(a, b) for a, b in zip(T[ok], fitted[ok], strict=True)])
    d_m, d_deg = np.hypot(e[:, 0], e[:, 1]), np.abs(np.rad2deg(wrap_angle(e[:, 2])))
    moved = np.where(ok[:, None], fitted, T)
    et, er = relative_errors(moved, T)
    return {
        "offset_median_m": round(float(np.median(d_m)), 4),
        "offset_mean_m": round(float(d_m.mean()), 4),
        "offset_median_deg": round(float(np.median(d_deg)), 3),
        "offset_mean_deg": round(float(d_deg.mean()), 3),
        "rpe_of_moving_m": round(float(et.mean()), 4),
        "rpe_of_moving_deg": round(float(er.mean()), 3),
    }


def compare(
    log_path: str, estimate_tum: str, reference_tum: str | None = None, worst: int = 10
) -> dict:
    """The estimate's and the reference's consistency on the scans both pose, and the worst
    consecutive reference pairs (see the module docstring). ``reference_tum`` None: the log's
    own reference poses (a corrected log's)."""
    from sensors.logs import open_log, read_tum

    scans = [o for o in open_log(log_path).observations if o.scan is not None]
    stamps = np.array([o.stamp_s for o in scans])
    est_stamps, est = read_tum(estimate_tum)
    if reference_tum is None:
        ref_stamps = np.array([o.stamp_s for o in scans if o.true_pose is not None])
        ref = np.array([o.true_pose for o in scans if o.true_pose is not None]).reshape(-1, 3)
    else:
        ref_stamps, ref = read_tum(reference_tum)
    i_ref, i_scan = associate(ref_stamps, stamps, DEFAULT_MAX_DT_S)
    i_est, i_ref2 = associate(est_stamps, ref_stamps[i_ref], DEFAULT_MAX_DT_S)
    i_ref, i_scan = i_ref[i_ref2], i_scan[i_ref2]
    if len(i_ref) < 2:
        raise ConfigError(
            f"{estimate_tum} and {reference_tum or log_path}: fewer than 2 scans posed by both"
        )
    points = []
    for n in i_scan:
        s = scans[n].scan
        points.append(transform_points(s.T_robot_sensor, s.points_sensor_xy()))
    P, Q = est[i_est], ref[i_ref]
    c_est, c_ref = scan_consistency(P, points), scan_consistency(Q, points)
    x_est, x_ref = (scan_consistency(T, points, min_gap=ACROSS_PASSES) for T in (P, Q))
    across = np.isfinite(x_est) & np.isfinite(x_ref)
    f_est, f_ref = self_registration(P, points), self_registration(Q, points)
    fitted = np.isfinite(f_est[:, 0]) & np.isfinite(f_ref[:, 0])
    et, er = relative_errors(P, Q)
    order = np.argsort(-et)[:worst]
    both = np.isfinite(c_est) & np.isfinite(c_ref)
    return {
        "scans": len(points),
        "rpe_m": round(float(et.mean()), 4),
        "rpe_deg": round(float(er.mean()), 3),
        "median_consistency_m": {
            "estimate": round(float(np.nanmedian(c_est)), 4),
            "reference": round(float(np.nanmedian(c_ref)), 4),
        },
        "estimate_tighter_on": int(np.sum(c_est[both] < c_ref[both])),
        "across_passes": {
            "scans": int(across.sum()),
            "estimate_median_m": round(float(np.median(x_est[across])), 4),
            "reference_median_m": round(float(np.median(x_ref[across])), 4),
            "estimate_tighter_on": int(np.sum(x_est[across] < x_ref[across])),
        },
        "self_registered": int(fitted.sum()),
        "self_registration": {
            "estimate": _offsets(P, f_est, fitted),
            "reference": _offsets(Q, f_ref, fitted),
        },
        "worst_pairs": [
            {
                "t_s": round(float(ref_stamps[i_ref[k]]), 2),
                "rpe_m": round(float(et[k]), 4),
                "rpe_deg": round(float(er[k]), 3),
                "consistency_estimate_m": [round(float(c_est[j]), 4) for j in (k, k + 1)],
                "consistency_reference_m": [round(float(c_ref[j]), 4) for j in (k, k + 1)],
            }
            for k in order
        ],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("log", help="the log whose scans are laid (CARMEN or run log)")
    parser.add_argument("estimate", help="TUM trajectory, e.g. optimize's trajectory.tum")
    parser.add_argument(
        "reference", nargs="?", default=None, help="TUM reference (default: the log's own poses)"
    )
    parser.add_argument("--worst", type=int, default=10, help="worst reference pairs listed")
    args = parser.parse_args(argv)
    print(json.dumps(compare(args.log, args.estimate, args.reference, args.worst), indent=1))
    return 0


__all__ = ["compare", "scan_consistency", "self_registration"]

if __name__ == "__main__":
    raise SystemExit(main())
