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
    max_joint: int = 40  # places past the independent gate whose joint marginal is computed
    # A registered loop must agree with its prediction: Mahalanobis d² of the difference under
    # the sum of the two covariances, χ²(3) (None: no check).
    verify_chi2: float | None = 16.27  # χ²(3) at 99.9 %

    def __post_init__(self) -> None:
        if not (self.overlap_m >= 0 and self.gate_chi2 > 0):
            raise ConfigError("LoopConfig: overlap_m must be >= 0 and gate_chi2 > 0")
        if self.max_candidates < 0 or self.max_closures < 0 or self.skip_recent < 0:
            raise ConfigError("LoopConfig: counts must be >= 0")
        if self.max_joint < 1:
            raise ConfigError("LoopConfig: max_joint must be >= 1")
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


def _independent(dmap: DiktiometricMap, new_id: int, config: LoopConfig) -> list[Candidate]:
    """The gate on the two frames' independent marginals (cached, cheap; it over-states the
    uncertainty of places sharing a chain of arcs, so it never hides a joint candidate)."""
    T_wQ = dmap.T_world_place(new_id)
    cov_wQ = dmap.cov_world_place(new_id)
    out = []
    for cid in dmap.places:
        if cid >= new_id - config.skip_recent:
            continue
        T_wC = dmap.T_world_place(cid)
        T_Cw, cov_Cw = se2.inverse_cov(T_wC, dmap.cov_world_place(cid))
        T_CQ, cov = se2.compose_cov(T_Cw, cov_Cw, T_wQ, cov_wQ)
        d2 = _gate_d2(T_CQ, cov, config.overlap_m)
        if d2 <= config.gate_chi2:
            out.append(Candidate(cid, d2, T_CQ, se2.symmetrise(cov)))
    return out


def _sorted(cands: list[Candidate]) -> list[Candidate]:
    return sorted(cands, key=lambda c: (c.d2, float(np.hypot(c.T_C_Q[0], c.T_C_Q[1]))))


def candidates(dmap: DiktiometricMap, new_id: int, config: LoopConfig) -> list[Candidate]:
    """Older places the new place ``new_id`` may close a loop with, best first."""
    cands = _sorted(_independent(dmap, new_id, config))
    if config.joint_marginals and cands:
        cands = cands[: config.max_joint]
        joint = []
        rel = dmap.network.relative(new_id, [c.place_id for c in cands])
        for c, (T_QC, cov_t) in zip(cands, rel, strict=True):
            T_CQ, cov = se2.inverse_cov(T_QC, se2.from_tangent(T_QC, cov_t))
            cov = se2.symmetrise(cov)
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


def close_loops(
    dmap: DiktiometricMap,
    new: Place,
    config: LoopConfig,
    match: MatchConfig,
    registration: ScanToMapConfig,
    cov_floor: np.ndarray,
) -> list[Arc]:
    """Try the candidates of the new place; the loop arcs found (``new`` → candidate), not yet
    added to the map."""
    if not config.enabled or config.max_closures == 0:
        return []
    found: list[Arc] = []
    for cand in candidates(dmap, new.id, config):
        place = dmap.places[cand.place_id]
        m = match_views(new.view, place.view, cand.T_C_Q, cand.cov, match)
        if m.matched:
            D, C, kind = m.T_place_view, se2.symmetrise(m.cov, cov_floor), "corners"
        else:
            sigma = float(np.sqrt(np.max(np.linalg.eigvalsh(cand.cov[:2, :2]))))
            if not config.icp or sigma > config.icp_max_sigma_m:
                continue
            # The new place's own view only: its cloud also holds seed points of its neighbours.
            reg = register_points(
                new.view.points_xy, place.cloud, cand.T_C_Q, registration, cov_floor
            )
            if reg is None:
                continue
            D, C, kind = reg[0], reg[1], "icp"
        d2 = prediction_d2(cand, D, C)
        log.debug("loop %d->%d %s: d² %.1f from the prediction", new.id, cand.place_id, kind, d2)
        if config.verify_chi2 is not None and d2 > config.verify_chi2:
            continue
        T_QC, cov_QC = se2.inverse_cov(D, C)
        found.append(Arc(new.id, cand.place_id, T_QC, se2.symmetrise(cov_QC), kind, loop=True))
        if len(found) >= config.max_closures:
            break
    return found
