"""Loop closure: the places a new place's view may self-locate in, and the attempt.

Candidates come from the network's estimate and marginal covariances, not from a search of
every place: for a new place Q and an older place C the predicted ``T_C_Q`` and its covariance
are composed from the two frames' marginals (first order, taken as independent — which
over-states the uncertainty of two places that share a chain of arcs, so the gate errs on the
side of trying). C is a candidate when the predicted distance between the two frames, less
``overlap_m`` (how far apart two views can be and still share corners), is within the gate in
Mahalanobis terms along the line joining them (1 degree of freedom). The nearest few in that
sense are matched: corners first, with the prediction as the matcher's odometric prior;
scan-to-place registration (``lasmap.matching.scan_to_map``) of the new view's scan from the
prediction where corners refuse and the prediction is tight enough for its small basin.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from diktiometric.lasmap.matching import MatchConfig, match_views
from diktiometric.lasmap.matching.scan_to_map import ScanToMapConfig
from diktiometric.map import se2
from diktiometric.map.network import Arc, DiktiometricMap, Place, register_points
from sensors.errors import ConfigError
from sensors.geometry import wrap_angle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoopConfig:
    """How loop closures are sought (metres; gates in χ² of the degrees of freedom named)."""

    enabled: bool = True
    overlap_m: float = 3.0  # frames this close may share a view's corners
    gate_chi2: float = 9.0  # 3σ along the line between the frames (1 degree of freedom)
    skip_recent: int = 3  # the last places before the new one are its neighbours, not loops
    max_candidates: int = 3  # matched per new place, nearest (Mahalanobis) first
    max_closures: int = 1  # accepted per new place
    icp: bool = True  # try scan registration where corners refuse
    icp_max_sigma_m: float = 0.3  # ... only if the prediction is this certain (its basin)
    # The predicted T_C_Q from the joint marginal of the two frames (False: from their
    # independent marginals, which count the uncertainty they share twice).
    joint_marginals: bool = True
    # Variance scale of the network's covariances wherever a prediction is judged: sequential
    # arcs' covariances are optimistic on real scans (on aces-corrected the registered arcs'
    # errors against the reference have median d² 11.3 where χ²(3) has 2.4).
    chain_cov_scale: float = 5.0
    max_joint: int = 40  # places past the independent gate whose joint marginal is computed
    # A registered loop must agree with its prediction: Mahalanobis d² of the difference under
    # the sum of the two covariances, χ²(3) (None: no check).
    verify_chi2: float | None = 16.27  # χ²(3) at 99.9 %
    # A loop is kept only if a second loop closes a consistent cycle with it (pairwise
    # consistency, as PCM): one of the ``pair_window`` places before the new one, registered
    # against a place within ``pair_radius`` of the candidate, must agree with the loop through
    # the two short chains joining them, χ²(3) ``pair_chi2``. The chains are short, so the
    # check is tight however far the map has drifted. 0: every verified loop is kept.
    pair_window: int = 3
    pair_radius: int = 3
    pair_chi2: float = 11.34  # χ²(3) at 99 %

    def __post_init__(self) -> None:
        if not (self.overlap_m >= 0 and self.gate_chi2 > 0):
            raise ConfigError("LoopConfig: overlap_m must be >= 0 and gate_chi2 > 0")
        if self.max_candidates < 0 or self.max_closures < 0 or self.skip_recent < 0:
            raise ConfigError("LoopConfig: counts must be >= 0")
        if not self.chain_cov_scale >= 1.0:
            raise ConfigError("LoopConfig: chain_cov_scale must be >= 1")
        if self.max_joint < 1:
            raise ConfigError("LoopConfig: max_joint must be >= 1")
        if self.pair_window < 0 or self.pair_radius < 0 or not self.pair_chi2 > 0:
            raise ConfigError("LoopConfig: pair_window, pair_radius >= 0 and pair_chi2 > 0")
        if self.verify_chi2 is not None and not self.verify_chi2 > 0:
            raise ConfigError("LoopConfig: verify_chi2 must be positive or None")


@dataclass(frozen=True)
class Candidate:
    place_id: int
    d2: float  # Mahalanobis distance² of the predicted frames' separation beyond overlap_m
    T_C_Q: np.ndarray  # predicted displacement from the candidate's frame to the new place's
    cov: np.ndarray  # its 3×3 covariance (additive form, candidate frame)


def _gate_d2(T_C_Q: np.ndarray, cov: np.ndarray, overlap_m: float) -> float:
    """Mahalanobis d² (1 dof, along the line joining the frames) of their separation beyond
    ``overlap_m``; 0 when they are predicted within it."""
    dist = float(np.hypot(T_C_Q[0], T_C_Q[1]))
    excess = max(0.0, dist - overlap_m)
    if excess == 0.0:
        return 0.0
    u = T_C_Q[:2] / dist
    return excess**2 / max(float(u @ cov[:2, :2] @ u), 1e-12)


def _gate_d2_many(T_C_Q: np.ndarray, cov: np.ndarray, overlap_m: float) -> np.ndarray:
    """:func:`_gate_d2` of many (N, 3) and (N, 3, 3) at once, to the last bits (a pre-filter:
    the gate is decided by :func:`_gate_d2` on what passes with a margin)."""
    dist = np.hypot(T_C_Q[:, 0], T_C_Q[:, 1])
    excess = np.maximum(0.0, dist - overlap_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = T_C_Q[:, :2] / dist[:, None]
    var = np.einsum("ni,nij,nj->n", u, cov[:, :2, :2], u)
    return np.where(excess == 0.0, 0.0, excess**2 / np.maximum(var, 1e-12))


def _independent(dmap: DiktiometricMap, new_id: int, config: LoopConfig) -> list[Candidate]:
    """The gate on the two frames' independent marginals (cached, cheap; it over-states the
    uncertainty of places sharing a chain of arcs, so it never hides a joint candidate).
    Every older place at once."""
    ids = [cid for cid in dmap.places if cid < new_id - config.skip_recent]
    if not ids:
        return []
    T_wQ = np.asarray(dmap.T_world_place(new_id), float)
    cov_wQ = np.asarray(dmap.cov_world_place(new_id), float)
    T_wC, cov_wC = dmap.T_world_places(ids), dmap.cov_world_places(ids)
    T_Cw, cov_Cw = se2.inverse_cov_many(T_wC, cov_wC)
    T_CQ, cov = se2.compose_cov_many(T_Cw, cov_Cw, T_wQ, cov_wQ)
    cov = config.chain_cov_scale * cov
    out = []
    for k in np.flatnonzero(_gate_d2_many(T_CQ, cov, config.overlap_m) <= config.gate_chi2 * 1.01):
        cid = ids[k]
        d2 = _gate_d2(T_CQ[k], cov[k], config.overlap_m)  # the exact gate, on the few left
        if d2 <= config.gate_chi2:
            out.append(Candidate(cid, d2, T_CQ[k], se2.symmetrise(cov[k])))
    return out


def _sorted(cands: list[Candidate]) -> list[Candidate]:
    return sorted(cands, key=lambda c: (c.d2, float(np.hypot(c.T_C_Q[0], c.T_C_Q[1]))))


def candidates(
    dmap: DiktiometricMap, new_id: int, config: LoopConfig, among: set[int] | None = None
) -> list[Candidate]:
    """Older places the new place ``new_id`` may close a loop with, best first (``among``:
    only these places)."""
    cands = _independent(dmap, new_id, config)
    if among is not None:
        cands = [c for c in cands if c.place_id in among]
    cands = _sorted(cands)
    if config.joint_marginals and cands:
        cands = cands[: config.max_joint]
        joint = []
        rel = dmap.network.relative(new_id, [c.place_id for c in cands])
        for c, (T_QC, cov_t) in zip(cands, rel, strict=True):
            T_CQ, cov = se2.inverse_cov(T_QC, se2.from_tangent(T_QC, cov_t))
            cov = config.chain_cov_scale * se2.symmetrise(cov)
            d2 = _gate_d2(T_CQ, cov, config.overlap_m)
            if d2 <= config.gate_chi2:
                joint.append(Candidate(c.place_id, d2, T_CQ, cov))
        cands = _sorted(joint)
    return cands[: config.max_candidates]


def prediction_d2(cand: Candidate, T_C_Q: np.ndarray, cov: np.ndarray) -> float:
    """Mahalanobis d² (3 dof) of a registered ``T_C_Q`` (additive covariance ``cov``) from the
    candidate's prediction."""
    e = np.asarray(T_C_Q, float) - cand.T_C_Q
    e[2] = wrap_angle(e[2])
    return float(e @ np.linalg.solve(cand.cov + cov, e))


@dataclass(frozen=True)
class Loop:
    """A registered loop hypothesis: ``T_C_Q`` from candidate C to place Q, its covariance
    (additive form, C frame) and its source."""

    q: int
    c: int
    T_C_Q: np.ndarray
    cov: np.ndarray
    kind: str

    def arc(self) -> Arc:
        T_QC, cov_QC = se2.inverse_cov(self.T_C_Q, self.cov)
        return Arc(self.q, self.c, T_QC, se2.symmetrise(cov_QC), self.kind, loop=True)

    @classmethod
    def of_arc(cls, arc: Arc) -> Loop:
        T_CQ, cov = se2.inverse_cov(arc.T_source_target, arc.cov)
        return cls(arc.source, arc.target, T_CQ, se2.symmetrise(cov), arc.kind)


def _attempt(
    dmap: DiktiometricMap,
    place: Place,
    cand: Candidate,
    config: LoopConfig,
    match: MatchConfig,
    registration: ScanToMapConfig,
    cov_floor: np.ndarray,
    corners: bool = True,
) -> Loop | None:
    """Register ``place``'s view in the candidate: corners first (unless not ``corners``),
    scans where they refuse; None if both refuse or the result is not where the prediction
    says."""
    target = dmap.places[cand.place_id]
    m = match_views(place.view, target.view, cand.T_C_Q, cand.cov, match) if corners else None
    if m is not None and m.matched:
        D, C, kind = m.T_place_view, se2.symmetrise(m.cov, cov_floor), "corners"
    else:
        sigma = float(np.sqrt(np.max(np.linalg.eigvalsh(cand.cov[:2, :2]))))
        if not config.icp or sigma > config.icp_max_sigma_m:
            return None
        # The place's own view only: its cloud also holds seed points of its neighbours.
        reg = register_points(
            place.view.points_xy, target.cloud, cand.T_C_Q, registration, cov_floor
        )
        if reg is None:
            return None
        D, C, kind = reg[0], reg[1], "icp"
    d2 = prediction_d2(cand, D, C)
    log.debug("loop %d->%d %s: d² %.1f from the prediction", place.id, cand.place_id, kind, d2)
    if config.verify_chi2 is not None and d2 > config.verify_chi2:
        return None
    return Loop(place.id, cand.place_id, D, C, kind)


def _chain(dmap: DiktiometricMap, a: int, b: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The network's ``T_a_b`` and its covariance (additive form, joint marginal, scaled)."""
    if a == b:
        return np.zeros(3), np.zeros((3, 3))
    ((T, cov_t),) = dmap.network.relative(a, [b])
    return T, scale * se2.from_tangent(T, cov_t)


def cycle_d2(dmap: DiktiometricMap, one: Loop, two: Loop, chain_cov_scale: float = 1.0) -> float:
    """Mahalanobis d² (3 dof) of the cycle ``C1 → Q1`` (loop one) against ``C1 → C2 → Q2 →
    Q1`` (chain, loop two, chain): zero for two loops that agree."""
    T_c1c2, P_c = _chain(dmap, one.c, two.c, chain_cov_scale)
    T_q2q1, P_q = _chain(dmap, two.q, one.q, chain_cov_scale)
    T, P = se2.compose_cov(T_c1c2, P_c, two.T_C_Q, two.cov)
    T, P = se2.compose_cov(T, P, T_q2q1, P_q)
    e = one.T_C_Q - T
    e[2] = wrap_angle(e[2])
    return float(e @ np.linalg.solve(one.cov + P, e))


def _partner(
    dmap: DiktiometricMap,
    loop: Loop,
    config: LoopConfig,
    match: MatchConfig,
    registration: ScanToMapConfig,
    cov_floor: np.ndarray,
) -> tuple[bool, Loop | None]:
    """Whether a second loop closes a consistent cycle with ``loop``: first among the loop arcs
    already in the map, else by registering the places just before ``loop.q`` near ``loop.c``.
    Returns (consistent, the new partner loop to add, if one was registered)."""
    near = set(range(loop.c - config.pair_radius, loop.c + config.pair_radius + 1))
    recent = range(loop.q - config.pair_window, loop.q)
    for arc in dmap.arcs:
        if arc.loop and arc.source in recent and arc.target in near:
            if cycle_d2(dmap, loop, Loop.of_arc(arc), config.chain_cov_scale) <= config.pair_chi2:
                return True, None
    for p in reversed(recent):
        if p not in dmap.places:
            continue
        for cand in candidates(dmap, p, config, among=near & set(dmap.places)):
            two = _attempt(dmap, dmap.places[p], cand, config, match, registration, cov_floor)
            if (
                two is not None
                and cycle_d2(dmap, loop, two, config.chain_cov_scale) <= config.pair_chi2
            ):
                return True, two
    return False, None


def close_loops(
    dmap: DiktiometricMap,
    new: Place,
    config: LoopConfig,
    match: MatchConfig,
    registration: ScanToMapConfig,
    cov_floor: np.ndarray,
    scans_only: frozenset[int] = frozenset(),
) -> list[Arc]:
    """Try the candidates of the new place (those in ``scans_only`` by scan registration
    alone, not corners); the loop arcs found (``new`` → candidate, and a partner loop of an
    older place that confirmed one), not yet added to the map."""
    if not config.enabled or config.max_closures == 0:
        return []
    found: list[Arc] = []
    closed = 0
    for cand in candidates(dmap, new.id, config):
        corners = cand.place_id not in scans_only
        loop = _attempt(dmap, new, cand, config, match, registration, cov_floor, corners)
        if loop is None:
            continue
        if config.pair_window > 0:
            ok, two = _partner(dmap, loop, config, match, registration, cov_floor)
            if not ok:
                log.debug("loop %d->%d: no consistent second loop", loop.q, loop.c)
                continue
            if two is not None:
                found.append(two.arc())
        found.append(loop.arc())
        closed += 1
        if closed >= config.max_closures:
            break
    return found
