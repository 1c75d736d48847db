"""LASMAP Match (paper, section 2.1): self-location of a new local view in a place.

``match_views`` follows the paper's two parts. *Hypothesis generation* (``hypotheses.py``)
proposes one-to-one correspondences from the corners' kinds, widths, adjacent edges and
internal distances. *Hypothesis verification*: for the best-supported hypotheses, the EKF of
Ayache and Faugeras (``ekf.py``) estimates D from the hypothesis' seed subset; every other
corner is accepted only if it passes the Mahalanobis gate against that estimate (one-to-one,
best first); a validated hypothesis re-estimates D and its covariance from all of its
correspondences. When several hypotheses validate with comparable support (a symmetric
scene), the odometric estimate and its covariance choose; the ambiguity is reported. When the
information about D is too small in some direction (a corridor), the matcher refuses.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from diktiometric.lasmap.matching.ekf import estimate_displacement, information, mahalanobis2
from diktiometric.lasmap.matching.freespace import first_echo_by_bearing, free_space_violation
from diktiometric.lasmap.matching.hypotheses import (
    CornerTable,
    Seeds,
    choose_seed_pairs,
    corner_table,
    directions_agree,
    seed_hypotheses,
    single_seed_hypotheses,
    unary_compatibility,
)
from diktiometric.lasmap.matching.icp import normals_2d
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.geometry import rot2, wrap_angle

log = logging.getLogger(__name__)

MATCHED = "matched"
REFUSED = "refused"


@dataclass(frozen=True)
class MatchConfig:
    """Gates, priors and thresholds of the matcher (metres, radians).

    Defaults suit the simulated laser (σ 1 cm) and real 2D scanners of a few cm alike.
    """

    floor_sigma_m: float = 0.02  # added to every corner's σ: model error of corner extraction
    ending_along_sigma_m: float = 5.0  # a viewpoint-dependent ending is free along its edge
    stable_ending_sigma_m: float = 0.03  # a depth-jump ending this precise is a point feature
    width_sigma_rad: float = float(np.deg2rad(3.0))  # width σ where the view gives none
    width_gate: float = 3.0  # widths agree within this many σ
    length_tol_m: float = 0.15  # adjacent edge lengths agree within this
    direction_tol_rad: float = float(np.deg2rad(12.0))  # edges leave matched corners alike
    distance_gate: float = 3.0  # internal distances agree within this many σ
    min_seed_baseline_m: float = 0.3  # seed pairs closer than this fix the rotation poorly
    max_seed_pairs: int = 12  # view pairs that seed hypotheses
    support_radius_m: float = 0.3  # a predicted corner supports a seed within this radius
    max_verified: int = 6  # best-supported distinct hypotheses that go to the EKF
    gate_chi2: float = 9.21  # Mahalanobis gate, χ²(2) at 99 %
    min_pairs: int = 3  # correspondences of a validated hypothesis: 2 points + 1 checked
    min_pairs_one_corner: int = 3  # ... seeded by one sharp corner (depth one); +1 if blunt
    ending_weight: float = 0.5  # support of an ending-corner correspondence
    comparable_support: float = 0.75  # rivals within this fraction of the best are "comparable"
    distinct_m: float = 0.25  # hypotheses further apart than this are different
    distinct_rad: float = float(np.deg2rad(5.0))
    prior_margin_chi2: float = 4.0  # the prior must prefer one rival by this much of d²
    prior_selects: bool = True  # not in the paper: the prior may overrule support (see below)
    free_space_check: bool = True  # not in the paper: reject hypotheses the scans contradict
    free_space_margin_m: float = 0.2  # a point this far in front of the other's echo violates
    max_free_space_violation: float = 0.05  # fraction of judged points allowed to violate
    # Not in the paper: drop hypotheses the odometric prior makes grossly implausible. A loose
    # gate (d² 36, "6σ"), not χ²(3) 99.9 % (16.3): odometry covariances are seldom honest
    # (measured on simulated pairs: first-order propagation put 15 % over 16.3; Monte Carlo
    # propagation 2.7 %, the largest d² 28). None: the prior only breaks ties, as in the paper.
    prior_gate_chi2: float | None = 36.0
    max_sigma_xy_m: float = 0.10  # refuse if D is less certain than this in some direction
    max_sigma_theta_rad: float = float(np.deg2rad(2.0))

    def __post_init__(self) -> None:
        for name in ("floor_sigma_m", "ending_along_sigma_m", "support_radius_m", "gate_chi2"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"MatchConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.min_pairs < 2:
            raise ConfigError(f"MatchConfig.min_pairs must be >= 2, got {self.min_pairs}")


@dataclass(frozen=True)
class MatchResult:
    """The outcome of matching a view against a place.

    ``T_place_view`` is D, the new view's pose in the place's frame ``[x, y, theta]``; ``cov``
    its 3×3 covariance; ``pairs`` are ``(place corner id, view corner id)``, one-to-one.
    """

    status: str  # "matched" | "refused"
    T_place_view: np.ndarray | None
    cov: np.ndarray | None
    pairs: tuple[tuple[int, int], ...]
    reason: str = ""
    ambiguous: bool = False
    n_hypotheses: int = 0

    @property
    def matched(self) -> bool:
        return self.status == MATCHED


@dataclass(frozen=True)
class _Verified:
    D: np.ndarray
    P: np.ndarray
    pairs_rows: np.ndarray  # (K, 2) place row, view row
    support: float
    n_real: int


def table_of(view: LocalView, config: MatchConfig) -> CornerTable:
    """The matcher's arrays of a view's corners under ``config`` (cached on the view)."""
    return corner_table(view, *_table_params(config))


def _table_params(config: MatchConfig) -> tuple[float, float, float, float]:
    """What a corner table depends on besides its view: the key of what is derived from it."""
    return (
        config.floor_sigma_m,
        config.ending_along_sigma_m,
        config.width_sigma_rad,
        config.stable_ending_sigma_m,
    )


def _refuse(reason: str, n_hyp: int = 0, ambiguous: bool = False) -> MatchResult:
    return MatchResult(REFUSED, None, None, (), reason, ambiguous, n_hyp)


def _sigmas(P: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Largest translational σ, its direction, and σ of theta."""
    w, V = np.linalg.eigh(P[:2, :2])
    return float(np.sqrt(max(w[-1], 0.0))), V[:, -1], float(np.sqrt(max(P[2, 2], 0.0)))


def _lacks_information(info: np.ndarray, config: MatchConfig) -> str:
    """A reason if the information matrix cannot support D, else ''."""
    if np.linalg.eigvalsh(info)[0] <= 1e-9:
        return "singular information (a direction of D is not observed at all)"
    sxy, u, sth = _sigmas(np.linalg.inv(info))
    if sxy > config.max_sigma_xy_m:
        return (
            f"σ {sxy:.2f} m along ({u[0]:+.2f}, {u[1]:+.2f}) exceeds {config.max_sigma_xy_m:.2f} m"
        )
    if sth > config.max_sigma_theta_rad:
        return f"σθ {np.rad2deg(sth):.1f}° exceeds {np.rad2deg(config.max_sigma_theta_rad):.1f}°"
    return ""


def _gate_and_assign(
    D: np.ndarray,
    P: np.ndarray,
    view: CornerTable,
    place: CornerTable,
    cand_v: np.ndarray,
    cand_p: np.ndarray,
    config: MatchConfig,
) -> np.ndarray:
    """One-to-one correspondences passing the Mahalanobis gate, best first: (K, 2) rows."""
    d2 = mahalanobis2(D, P, place.xy[cand_p], place.cov[cand_p], view.xy[cand_v], view.cov[cand_v])
    ok = d2 <= config.gate_chi2
    order = np.argsort(d2[ok], kind="stable")
    cv, cp = cand_v[ok][order], cand_p[ok][order]
    used_v: set[int] = set()
    used_p: set[int] = set()
    out = []
    for v, p in zip(cv.tolist(), cp.tolist(), strict=True):
        if v in used_v or p in used_p:
            continue
        used_v.add(v)
        used_p.add(p)
        out.append((p, v))
    return np.array(out, dtype=int).reshape(-1, 2)


def _verify(
    seed_v: np.ndarray,
    seed_p: np.ndarray,
    D_seed: np.ndarray,
    view: CornerTable,
    place: CornerTable,
    C: np.ndarray,
    config: MatchConfig,
) -> _Verified | None:
    """The paper's verification: EKF on the seed subset, gate the others, re-estimate.

    A seed of one corner (``seed_v[1] == -1``) fixes theta by its edges' directions: the EKF
    starts from that theta with the direction tolerance as its σ."""
    single = seed_v[1] < 0
    n_seed = 1 if single else 2
    pairs = np.column_stack([seed_p[:n_seed], seed_v[:n_seed]])
    P0 = None
    if single:
        P0 = np.diag([1e6, 1e6, (0.5 * config.direction_tol_rad) ** 2])
    # The seed's D is already close (exact for two noiseless corners): two iterations do.
    D, P = estimate_displacement(
        place.xy, place.cov, view.xy, view.cov, pairs, D_seed, P0, iterations=2
    )
    # Candidates: compatible pairs not absurdly far under the seed's D (cheap pre-filter): a
    # point within a metre, an ending corner within half a metre of the place corner's edge
    # line (it may lie anywhere along it), its edges leaving alike.
    cv, cp = np.nonzero(C)
    d = view.xy[cv] @ rot2(-D[2]) + D[:2] - place.xy[cp]  # rows R(theta) v - p
    slack = 3.0 * np.sqrt(np.trace(P[:2, :2]))
    u = place.dir_rad[cp, 0]
    u = np.nan_to_num(np.where(np.isnan(u), place.dir_rad[cp, 1], u))
    across = np.abs(-np.sin(u) * d[:, 0] + np.cos(u) * d[:, 1])
    near = np.where(
        view.point[cv], np.hypot(d[:, 0], d[:, 1]) <= 1.0 + slack, across <= 0.5 + slack
    )
    cv, cp = cv[near], cp[near]
    agree = directions_agree(view, place, cv, cp, np.full(cv.shape, D[2]), config.direction_tol_rad)
    cv, cp = cv[agree], cp[agree]
    for _ in range(2):
        pairs = _gate_and_assign(D, P, view, place, cv, cp, config)
        n_real = int(view.point[pairs[:, 1]].sum()) if pairs.size else 0
        need = config.min_pairs
        if single:
            # One corner fixes theta by its edges' directions; a corner of nearly 180° or a
            # lone ending also fits a half-turned place, so it needs more confirmation.
            sharp = view.real[seed_v[0]] and abs(view.width_rad[seed_v[0]] - np.pi) > np.deg2rad(30)
            need = config.min_pairs_one_corner + (0 if sharp else 1)
        if n_real < n_seed or len(pairs) < need:
            return None
        D, P = estimate_displacement(place.xy, place.cov, view.xy, view.cov, pairs, D, iterations=3)
    n_end = pairs.shape[0] - n_real
    return _Verified(D, P, pairs, n_real + config.ending_weight * n_end, n_real)


def _echoes(view: LocalView) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A view's echo points, their normals and first echo by bearing (cached on the view)."""

    def compute() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pts = np.asarray(view.points_xy, float).reshape(-1, 2)
        return pts, normals_2d(pts, 6), first_echo_by_bearing(pts)

    return view.derived.get("echoes", compute)


def _verify_best(
    seeds: Seeds,
    tv: CornerTable,
    tp: CornerTable,
    C: np.ndarray,
    config: MatchConfig,
    min_support: int,
    free_space: tuple | None = None,
    plausible: np.ndarray | None = None,
) -> tuple[list[_Verified], int]:
    """Verify the best-supported distinct seeds (stable order: support, then seed order).

    Seeds that can no longer rival the best validated hypothesis in support are skipped, except
    those ``plausible`` under the odometric prior (when the prior may select)."""
    order = np.argsort(-seeds.support, kind="stable")
    verified: list[_Verified] = []
    tried: list[np.ndarray] = []
    for k in order:
        if seeds.support[k] < min_support:
            break  # not even its own seed is consistent
        if verified and seeds.support[k] < config.comparable_support * max(
            h.support for h in verified
        ):
            # no longer a possible rival of the best validated hypothesis in support
            if plausible is None:
                break
            if not plausible[k]:
                continue
        if any(not _distinct(seeds.D[k], t, config) for t in tried):
            continue
        tried.append(seeds.D[k])
        h = _verify(seeds.view_rows[k], seeds.place_rows[k], seeds.D[k], tv, tp, C, config)
        if h is not None and free_space is not None:
            (vp, vn, ve), (pp, pn, pe) = free_space
            bad = free_space_violation(h.D, vp, pp, ve, pe, config.free_space_margin_m, vn, pn)
            if bad > config.max_free_space_violation:
                log.debug("hypothesis rejected: %.0f %% of points in free space", 100 * bad)
                h = None
        if h is not None and all(_distinct(h.D, g.D, config) for g in verified):
            verified.append(h)
        if len(tried) >= config.max_verified:
            break
    return verified, len(tried)


def _plausible(seeds: Seeds, prior, prior_cov, config: MatchConfig) -> np.ndarray:
    """(H,) bool: the seed's D is within the prior gate of the odometric estimate (the seed's
    own uncertainty taken as 10 cm and 2°)."""
    if seeds.D.shape[0] == 0:
        return np.zeros(0, dtype=bool)
    e = seeds.D - np.asarray(prior, float)
    e[:, 2] = wrap_angle(e[:, 2])
    S = np.asarray(prior_cov, float) + np.diag([0.1**2, 0.1**2, np.deg2rad(2.0) ** 2])
    d2 = np.einsum("ni,ij,nj->n", e, np.linalg.inv(S), e)
    gate = config.prior_gate_chi2 if config.prior_gate_chi2 is not None else 36.0
    return d2 <= gate


def _distinct(a: np.ndarray, b: np.ndarray, config: MatchConfig) -> bool:
    return bool(
        np.hypot(*(a[:2] - b[:2])) > config.distinct_m
        or abs(wrap_angle(a[2] - b[2])) > config.distinct_rad
    )


def _prior_d2(h: _Verified, prior: np.ndarray, prior_cov: np.ndarray) -> float:
    e = h.D - prior
    e[2] = float(wrap_angle(e[2]))
    return float(e @ np.linalg.solve(h.P + prior_cov, e))


def match_views(
    view: LocalView,
    place: LocalView,
    prior_T_place_view: np.ndarray | None = None,
    prior_cov: np.ndarray | None = None,
    config: MatchConfig = MatchConfig(),
) -> MatchResult:
    """Self-locate ``view`` in ``place``: D = T_place_view with covariance, or a refusal.

    ``place`` is a local or extended view in the place's frame. The optional odometric prior
    (``prior_T_place_view`` [x, y, theta] with 3×3 ``prior_cov``) is used only to choose
    between hypotheses of comparable support, as the paper does; it never creates a match.
    """
    if (prior_T_place_view is None) != (prior_cov is None):
        raise ConfigError("match_views: give both prior_T_place_view and prior_cov, or neither")
    tv, tp = table_of(view, config), table_of(place, config)
    if len(tv) == 0 or len(tp) == 0:
        return _refuse("no corners in the view" if len(tv) == 0 else "no corners in the place")
    # Can this view locate at all? The information D would have if every usable corner found
    # its twin (covariance counted twice, once per view): a corridor fails here, whatever
    # the number of its corners, because nothing fixes the position along it.
    u = tv.usable

    def view_checks() -> tuple[np.ndarray, np.ndarray]:
        best_info = information(np.zeros(3), tv.xy[u], tv.cov[u], tv.xy[u], tv.cov[u])
        seed_pairs = choose_seed_pairs(tv, config.min_seed_baseline_m, config.max_seed_pairs)
        return best_info, seed_pairs

    key = ("view_checks", _table_params(config), config.min_seed_baseline_m, config.max_seed_pairs)
    best_info, seed_pairs = view.derived.get(key, view_checks)
    why = _lacks_information(best_info, config)
    if why:
        return _refuse(f"the view lacks information to self-locate: {why}")
    C = unary_compatibility(tv, tp, config.width_gate, config.length_tol_m)
    place_real = np.flatnonzero(tp.point)
    tree = _place_tree(place, tp, place_real, config)
    seeds = seed_hypotheses(
        tv,
        tp,
        C,
        seed_pairs,
        config.distance_gate,
        config.support_radius_m,
        tree,
        place_real,
        config.direction_tol_rad,
    )
    free_space = None
    if config.free_space_check and len(view.points_xy) and len(place.points_xy):
        free_space = (_echoes(view), _echoes(place))
    # With a prior that may select, rivals of lower support are verified too.
    select = prior_T_place_view is not None and config.prior_selects
    plausible = _plausible(seeds, prior_T_place_view, prior_cov, config) if select else None
    verified, n_tried = _verify_best(seeds, tv, tp, C, config, 2, free_space, plausible)
    n_hyp = int(seeds.D.shape[0])
    if not verified:
        # Depth one: too few shared point corners for a pair; one corner and the directions
        # of its edges fix D, and the lines of the ending corners must confirm it.
        singles = single_seed_hypotheses(
            tv, tp, C, config.support_radius_m, tree, place_real, config.direction_tol_rad
        )
        plausible = _plausible(singles, prior_T_place_view, prior_cov, config) if select else None
        more, n_more = _verify_best(singles, tv, tp, C, config, 1, free_space, plausible)
        verified, n_tried, n_hyp = more, n_tried + n_more, n_hyp + int(singles.D.shape[0])
    if n_hyp == 0:
        return _refuse("no hypothesis: no view corner is compatible with the place")
    if not verified:
        return _refuse(
            f"no hypothesis validated ({n_tried} verified of {n_hyp}): fewer than "
            f"{config.min_pairs} consistent correspondences",
            n_hyp,
        )
    # Symmetry is judged on everything that validated, before the prior has a say.
    verified.sort(key=lambda h: -h.support)
    top = verified[0].support
    n_comparable = sum(h.support >= config.comparable_support * top for h in verified)
    gated = ""
    if prior_T_place_view is not None and config.prior_gate_chi2 is not None:
        prior = np.asarray(prior_T_place_view, float)
        pcov = np.asarray(prior_cov, float)
        kept = [h for h in verified if _prior_d2(h, prior, pcov) <= config.prior_gate_chi2]
        if not kept:
            return _refuse(
                f"{len(verified)} hypotheses validated, none plausible under the odometric "
                f"prior (d² over {config.prior_gate_chi2:g})",
                n_hyp,
                ambiguous=n_comparable > 1,
            )
        if len(kept) < len(verified):
            gated = (
                f"; the odometric prior ruled out {len(verified) - len(kept)} of "
                f"{len(verified)} validated hypotheses"
            )
        verified = kept
    best = verified[0]
    rivals = [h for h in verified if h.support >= config.comparable_support * best.support]
    reason = (
        f"validated with {best.n_real} corners ({len(best.pairs_rows)} correspondences)" + gated
    )
    ambiguous = len(rivals) > 1
    if n_comparable > 1 and gated:
        ambiguous = True  # the symmetry was there; the prior resolved it (reported)
        reason = f"ambiguous: {n_comparable} hypotheses with comparable support" + gated
    has_prior = prior_T_place_view is not None
    # The paper asks the odometry only among equivalent (comparable) hypotheses; with
    # prior_selects it may also overrule support, when it clearly prefers another validated one.
    pool = verified if (has_prior and config.prior_selects) else rivals
    if has_prior and len(pool) > 1:
        prior = np.asarray(prior_T_place_view, float)
        pcov = np.asarray(prior_cov, float)
        d2 = np.array([_prior_d2(h, prior, pcov) for h in pool])
        order2 = np.argsort(d2, kind="stable")
        first = pool[order2[0]]
        separated = d2[order2[1]] - d2[order2[0]] >= config.prior_margin_chi2
        if separated and first is not best:
            ambiguous = True
            reason = (
                f"ambiguous: {len(pool)} validated hypotheses; the odometric prior chose one "
                f"with support {first.support:g} over {best.support:g} (d² "
                f"{d2[order2[0]]:.1f} vs {d2[order2[1]]:.1f}); {first.n_real} corners"
            )
            best = first
        elif separated and ambiguous:
            reason = (
                f"ambiguous: {len(rivals)} hypotheses with comparable support; the odometric "
                f"prior chose one (d² {d2[order2[0]]:.1f} vs next {d2[order2[1]]:.1f}); "
                f"{best.n_real} corners"
            )
        elif ambiguous:
            return _refuse(
                f"ambiguous: {len(rivals)} hypotheses with comparable support and the "
                f"odometric prior does not separate them (d² {d2[order2[0]]:.1f} vs "
                f"{d2[order2[1]]:.1f})",
                n_hyp,
                ambiguous=True,
            )
    elif ambiguous and not has_prior:
        return _refuse(
            f"ambiguous: {len(rivals)} hypotheses with comparable support "
            f"({', '.join(f'{h.support:g}' for h in rivals)}) and no odometric prior",
            n_hyp,
            ambiguous=True,
        )
    why = _lacks_information(np.linalg.inv(best.P), config)
    if why:
        return _refuse(f"the correspondences cannot support D: {why}", n_hyp, ambiguous)
    pairs = tuple((int(tp.ids[p]), int(tv.ids[v])) for p, v in best.pairs_rows.tolist())
    log.debug("matched: %s", reason)
    return MatchResult(MATCHED, best.D, best.P, pairs, reason, ambiguous, n_hyp)


def _place_tree(
    place: LocalView, tp: CornerTable, rows: np.ndarray, config: MatchConfig
) -> cKDTree | None:
    """k-d tree of the place's point corners (``rows`` of its table ``tp`` under ``config``),
    cached on the place (matched many times)."""
    if rows.size == 0:
        return None
    return place.derived.get(("place_tree", _table_params(config)), lambda: cKDTree(tp.xy[rows]))
