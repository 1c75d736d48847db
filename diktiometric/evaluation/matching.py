"""Evaluation of self-location: pairs of views at increasing separations, matched by the corner
matcher (paper, section 2.1) and by the ICP baseline, scored against the truth.

A *pair* is a place view ``i`` and a new view ``j``; the truth is ``T_i_j`` from the true poses
(simulation) or the reference trajectory (a real log), the odometric prior is ``T_i_j`` from the
odometry with a covariance from the odometry model. A match is *false* when its error is over
0.2 m or 3°; a *success* is a match that is not false; a *refusal* is the matcher saying it
cannot locate. Separation bands are of the true translation, in metres: ``[lo, hi)``.

``summary.json`` (stable keys)::

    {"source": str, "n_pairs": int, "bands": [[lo, hi], ...],
     "methods": {METHOD: {"bands": {"lo-hi": FIG, ...}, "up_to_1.5m": FIG, "all": FIG}}}

    FIG = {"n", "success_rate", "false_match_rate", "refusal_rate", "ambiguous",
           "err_m_median", "err_m_p95", "err_deg_median", "err_deg_p95" (over matches),
           "time_ms_median", "time_ms_p95", "rotation_deg_median", "rotation_deg_max"}

Methods: ``corners`` (this project's matcher: the paper's plus the free-space check and the
odometric plausibility gate),
``corners-paper`` (the paper's verification only: no free-space check, the prior only
breaks ties), ``icp`` (open3d point-to-plane from the
odometric prior), ``corners+icp`` (ICP where the corners refuse for want of corners, not
for want of information or for ambiguity).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from diktiometric.lasmap.matching import IcpConfig, MatchConfig, icp_register, match_views
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.geometry import between, inverse, wrap_angle
from sensors.odometry import REAL_ODOMETRY, OdometryConfig, path_covariance_mc

log = logging.getLogger(__name__)

BANDS_M: tuple[tuple[float, float], ...] = (
    (0.25, 0.5),
    (0.5, 1.0),
    (1.0, 1.5),
    (1.5, 2.0),
    (2.0, 3.0),
)
FALSE_M = 0.2
FALSE_RAD = float(np.deg2rad(3.0))
METHODS = ("corners", "corners-paper", "icp", "corners+icp")


@dataclass(frozen=True, eq=False)
class ViewPair:
    """A place view and a new view with the truth and the odometric prior of T_place_view."""

    place: LocalView
    view: LocalView
    T_true: np.ndarray
    prior: np.ndarray
    prior_cov: np.ndarray
    band: int


@dataclass(frozen=True)
class PairOutcome:
    method: str
    band: int
    status: str  # "success" | "false" | "refused"
    ambiguous: bool
    err_m: float  # nan when refused
    err_rad: float
    time_ms: float
    rotation_rad: float
    reason: str = ""


def _band_of(sep_m: float, bands: tuple[tuple[float, float], ...]) -> int:
    for k, (lo, hi) in enumerate(bands):
        if lo - 1e-6 <= sep_m < hi - 1e-6 or (k == len(bands) - 1 and abs(sep_m - hi) < 1e-6):
            return k
    return -1


def _choose_pairs(candidates: list[tuple[int, int, int]], per_band: int, n_bands: int, rng):
    """At most ``per_band`` pairs a band, drawn without replacement by the seeded generator."""
    out = []
    for b in range(n_bands):
        rows = [c for c in candidates if c[2] == b]
        if len(rows) > per_band:
            keep = np.sort(rng.choice(len(rows), size=per_band, replace=False))
            rows = [rows[k] for k in keep]
        out.extend(rows)
    return out


def simulated_pairs(
    world_name: str,
    seed: int,
    per_band: int = 120,
    step_m: float = 0.25,
    bands: tuple[tuple[float, float], ...] = BANDS_M,
) -> tuple[list[ViewPair], dict]:
    """Pairs of views of a simulated run along a world's route (seeded), and run facts."""
    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.runners.simulate import observations_of
    from sensors.robot import RobotConfig
    from sensors.world import resolve_world

    world = resolve_world(world_name)
    if len(world.route_xy) == 0:
        raise ConfigError(f"world '{world.name}' has no built-in route to take views along")
    robot_config = RobotConfig()
    obs = observations_of(world, seed, step_m, robot_config)
    views = [extract_local_view(o.scan, index=o.index, stamp_s=o.stamp_s) for o in obs]
    true = np.array([o.true_pose for o in obs])
    odom = np.array([o.odom_pose for o in obs])
    cands = []
    for i in range(len(obs)):
        for j in range(i + 1, len(obs)):
            sep = float(np.hypot(*(true[j, :2] - true[i, :2])))
            b = _band_of(sep, bands)
            if b >= 0:
                cands.append((i, j, b))
    chosen = _choose_pairs(cands, per_band, len(bands), np.random.default_rng(seed + 1))
    odo_cfg = robot_config.odometry
    mc = np.random.default_rng(seed + 2)
    pairs = []
    for i, j, b in chosen:
        prior, cov = path_covariance_mc(odom[i : j + 1], odo_cfg, mc)
        cov = cov + np.diag([1e-6, 1e-6, 1e-8])  # never a singular prior
        pairs.append(ViewPair(views[i], views[j], between(true[i], true[j]), prior, cov, b))
    facts = {"world": world.name, "seed": seed, "n_observations": len(obs), "step_m": step_m}
    return pairs, facts


def log_pairs(
    log_path: str | Path,
    reference_path: str | Path,
    seed: int,
    per_band: int = 120,
    bands: tuple[tuple[float, float], ...] = BANDS_M,
    odometry: OdometryConfig = REAL_ODOMETRY,
) -> tuple[list[ViewPair], dict]:
    """Pairs of scans of a CARMEN log that have reference poses (TUM, keyed by the scans'
    stamps): truth from the reference, prior from the log's odometry over every scan between."""
    from diktiometric.lasmap.features import extract_local_view
    from sensors.logs.carmen import read_carmen
    from sensors.logs.tum import read_tum

    clf = read_carmen(log_path)
    stamps, ref = read_tum(reference_path)
    obs_stamps = np.array([o.stamp_s for o in clf.observations])
    order = np.argsort(obs_stamps, kind="stable")
    pos = np.searchsorted(obs_stamps[order], stamps)
    rows = []
    for k, t in enumerate(stamps):
        p = int(pos[k])
        if p < len(order) and abs(obs_stamps[order[p]] - t) < 1e-3:
            rows.append((k, int(order[p])))
    if len(rows) < 2:
        raise ConfigError(
            f"{reference_path}: fewer than 2 reference stamps match scans of {log_path}"
        )
    odom_all = np.array([o.odom_pose for o in clf.observations])
    views = {}
    for _, oi in rows:
        o = clf.observations[oi]
        views[oi] = extract_local_view(o.scan, index=oi, stamp_s=o.stamp_s)
    cands = []
    for a in range(len(rows)):
        for b_ in range(a + 1, len(rows)):
            sep = float(np.hypot(*(ref[rows[b_][0], :2] - ref[rows[a][0], :2])))
            band = _band_of(sep, bands)
            if band >= 0:
                cands.append((a, b_, band))
    chosen = _choose_pairs(cands, per_band, len(bands), np.random.default_rng(seed + 1))
    mc = np.random.default_rng(seed + 2)
    pairs = []
    for a, b_, band in chosen:
        (ka, oa), (kb, ob) = rows[a], rows[b_]
        lo, hi = min(oa, ob), max(oa, ob)
        prior, cov = path_covariance_mc(odom_all[lo : hi + 1], odometry, mc)
        if oa > ob:  # file order reversed: the prior runs the other way
            prior = inverse(prior)
        cov = cov + np.diag([0.05**2, 0.05**2, np.deg2rad(2.0) ** 2])  # unmodelled slip
        pairs.append(ViewPair(views[oa], views[ob], between(ref[ka], ref[kb]), prior, cov, band))
    facts = {
        "log": str(log_path),
        "reference": str(reference_path),
        "n_reference_scans": len(rows),
        "seed": seed,
    }
    return pairs, facts


def with_prior_sigma(
    pairs: list[ViewPair], sigma_m: float, sigma_rad: float, rng: np.random.Generator
) -> list[ViewPair]:
    """The same pairs with a synthetic odometric prior: the truth plus seeded Gaussian noise of
    σ ``sigma_m`` (x and y) and ``sigma_rad``, with that diagonal covariance (to test how well
    an odometric estimate of known quality breaks symmetric ties)."""
    cov = np.diag([sigma_m**2, sigma_m**2, sigma_rad**2])
    out = []
    for p in pairs:
        prior = p.T_true + rng.normal(0.0, 1.0, 3) * np.sqrt(np.diag(cov))
        prior[2] = float(wrap_angle(prior[2]))
        out.append(replace(p, prior=prior, prior_cov=cov))
    return out


def _score(T: np.ndarray | None, truth: np.ndarray) -> tuple[str, float, float]:
    if T is None:
        return "refused", float("nan"), float("nan")
    e_m = float(np.hypot(*(T[:2] - truth[:2])))
    e_r = float(abs(wrap_angle(T[2] - truth[2])))
    return ("false" if e_m > FALSE_M or e_r > FALSE_RAD else "success"), e_m, e_r


def run_method(
    method: str, pair: ViewPair, match_config: MatchConfig, icp_config: IcpConfig
) -> PairOutcome:
    """Match one pair by one method, timed (wall clock, ms)."""
    rot = float(abs(wrap_angle(pair.T_true[2])))
    t0 = time.perf_counter()
    ambiguous, reason, T = False, "", None
    if method in ("corners", "corners-paper", "corners+icp"):
        cfg = (
            match_config
            if method != "corners-paper"
            else replace(match_config, free_space_check=False)
        )
        r = match_views(pair.view, pair.place, pair.prior, pair.prior_cov, cfg)
        ambiguous, reason = r.ambiguous, r.reason
        T = r.T_place_view if r.matched else None
        lacks = "lacks information" in r.reason or "cannot support" in r.reason
        if T is None and method == "corners+icp" and not (r.ambiguous or lacks):
            ri = icp_register(pair.view.points_xy, pair.place.points_xy, pair.prior, icp_config)
            T, reason = (ri.T_place_view if ri.matched else None), "icp: " + ri.reason
    elif method == "icp":
        ri = icp_register(pair.view.points_xy, pair.place.points_xy, pair.prior, icp_config)
        T, reason = (ri.T_place_view if ri.matched else None), ri.reason
    else:
        raise ConfigError(f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    dt = (time.perf_counter() - t0) * 1e3
    status, e_m, e_r = _score(T, pair.T_true)
    return PairOutcome(method, pair.band, status, ambiguous, e_m, e_r, dt, rot, reason)


def evaluate(
    pairs: list[ViewPair],
    methods: tuple[str, ...] = METHODS,
    match_config: MatchConfig = MatchConfig(),
    icp_config: IcpConfig = IcpConfig(),
) -> list[PairOutcome]:
    """Every pair by every method."""
    for m in methods:
        if m not in METHODS:
            raise ConfigError(f"unknown method {m!r}; choose from {', '.join(METHODS)}")
    return [run_method(m, p, match_config, icp_config) for m in methods for p in pairs]


def _figures(rows: list[PairOutcome]) -> dict:
    n = len(rows)
    if n == 0:
        return {"n": 0}
    st = np.array([r.status for r in rows])
    matched = st != "refused"
    e_m = np.array([r.err_m for r in rows])[matched]
    e_d = np.rad2deg(np.array([r.err_rad for r in rows]))[matched]
    t = np.array([r.time_ms for r in rows])
    rot = np.rad2deg(np.array([r.rotation_rad for r in rows]))

    def pct(a, q):
        return float(np.percentile(a, q)) if a.size else None

    return {
        "n": n,
        "success_rate": float(np.mean(st == "success")),
        "false_match_rate": float(np.mean(st == "false")),
        "refusal_rate": float(np.mean(st == "refused")),
        "ambiguous": int(sum(r.ambiguous for r in rows)),
        "err_m_median": pct(e_m, 50),
        "err_m_p95": pct(e_m, 95),
        "err_deg_median": pct(e_d, 50),
        "err_deg_p95": pct(e_d, 95),
        "time_ms_median": pct(t, 50),
        "time_ms_p95": pct(t, 95),
        "rotation_deg_median": pct(rot, 50),
        "rotation_deg_max": pct(rot, 100),
    }


def summarise(
    outcomes: list[PairOutcome], bands: tuple[tuple[float, float], ...] = BANDS_M
) -> dict:
    """Figures per method and band, for pairs up to 1.5 m, and overall (see module doc)."""
    out: dict = {"bands": [list(b) for b in bands], "methods": {}}
    for m in dict.fromkeys(o.method for o in outcomes):
        rows = [o for o in outcomes if o.method == m]
        per = {
            f"{lo:g}-{hi:g}": _figures([o for o in rows if o.band == k])
            for k, (lo, hi) in enumerate(bands)
        }
        near = [o for o in rows if bands[o.band][1] <= 1.5 + 1e-9]
        out["methods"][m] = {"bands": per, "up_to_1.5m": _figures(near), "all": _figures(rows)}
    return out


def _cm_deg(f: dict, a: str, b: str) -> str:
    return "–" if f[a] is None else f"{100 * f[a]:.1f}, {f[b]:.2f}"


def table(summary: dict) -> str:
    """A Markdown table of the summary: one row per method and band."""
    head = (
        "| method | band (m) | n | success | false | refused | ambiguous | err median "
        "(cm, °) | err p95 (cm, °) | ms/match |\n|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for m, d in summary["methods"].items():
        for name, f in [*d["bands"].items(), ("≤ 1.5", d["up_to_1.5m"]), ("all", d["all"])]:
            if not f.get("n"):
                continue

            lines.append(
                f"| {m} | {name} | {f['n']} | {100 * f['success_rate']:.1f} % | "
                f"{100 * f['false_match_rate']:.1f} % | {100 * f['refusal_rate']:.1f} % | "
                f"{f['ambiguous']} | {_cm_deg(f, 'err_m_median', 'err_deg_median')} | "
                f"{_cm_deg(f, 'err_m_p95', 'err_deg_p95')} | {f['time_ms_median']:.2f} |"
            )
    return head + "\n".join(lines) + "\n"
