"""The Proposal Mechanism (paper, section 4.2): the rules of one negotiation.

EXPLORER cannot decide where to bring the robot, so it calls the architecture for proposals;
each representation agent proposes targets (other agents refuse). Every representation agent
then reviews every proposal, its own included, from its own knowledge and strategy: a
consensus in [0, 1], or a veto with a reason (and, if it can, a suggestion where the proposer
might go instead). A vetoed proposer may relax its preference and counter-propose; the
counter-proposals are reviewed in turn, for at most ``max_counter_rounds`` rounds. Of the
acceptable proposals (no veto), the one with maximum consensus wins — the mean of the
reviewers' consensus, compared to ``consensus_step`` (the reviews say no more than that), ties
to the target nearer the robot and then to the earlier proposal — and EXPLORER asks PP for a
path to it; if PP finds none, the next one is tried.

This module holds the data and the rules; the messages that carry them are the agents'
(``diktiometric.agents.control``). A proposal travels as :meth:`Proposal.to_body`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from diktiometric.planner import Costmap, path_length_map
from diktiometric.sink import ProposalDrawing
from sensors.errors import ConfigError


def path_lengths(
    costmap: Costmap, robot_xy: np.ndarray, within_m: float = 0.3
) -> Callable[[tuple[float, float]], float]:
    """The length of the cheapest path from the robot to a target (:func:`path_length_map`:
    one Dijkstra over ``costmap``, read within ``within_m`` of the target); inf when there is
    none or the target lies outside the grid."""
    spec = costmap.spec
    cost = path_length_map(costmap, robot_xy, within_m)

    def distance_m(target_xy: tuple[float, float]) -> float:
        return float(spec.sample(cost, target_xy)[0])

    return distance_m


@dataclass(frozen=True)
class NegotiationConfig:
    """``max_counter_rounds``: how many rounds of counter-proposals follow the first
    proposals (0: none); ``max_proposals`` per agent and round; ``consensus_step``: the
    resolution at which consensus is compared — proposals whose consensus falls in the same
    step tie, and the tie goes to the target nearer the robot (0: exact comparison, ties to
    the earlier proposal only). ``nearness``: ``"straight"`` (the straight line) or
    ``"path"`` (the length of PP's cheapest path, :func:`path_lengths`)."""

    max_counter_rounds: int = 2
    max_proposals: int = 4
    consensus_step: float = 0.05
    nearness: str = "straight"

    def __post_init__(self) -> None:
        if self.max_counter_rounds < 0 or self.max_proposals < 1:
            raise ConfigError("negotiation: max_counter_rounds >= 0 and max_proposals >= 1")
        if not 0.0 <= self.consensus_step < 1.0:
            raise ConfigError("negotiation: consensus_step must lie in [0, 1)")
        if self.nearness not in ("straight", "path"):
            raise ConfigError(
                f"negotiation: nearness is 'straight' or 'path', got {self.nearness!r}"
            )


@dataclass(frozen=True)
class Proposal:
    """A target (grid frame = world frame in simulation, metres). ``preference`` in [0, 1] is
    the proposer's own; ``key`` is the proposer's handle on what the target is for (e.g.
    ``"ending 3:12"``); ``counter_to`` the vetoed proposal this one counters."""

    proposal_id: int
    proposer: str
    target_xy: tuple[float, float]
    preference: float
    key: str = ""
    note: str = ""
    counter_to: int | None = None
    stage: int = 0

    def to_body(self) -> dict:
        return {
            "id": self.proposal_id,
            "proposer": self.proposer,
            "target_xy": [float(self.target_xy[0]), float(self.target_xy[1])],
            "preference": float(self.preference),
            "key": self.key,
            "note": self.note,
            "counter_to": self.counter_to,
            "stage": self.stage,
        }

    @classmethod
    def from_body(cls, body: dict) -> Proposal:
        x, y = body["target_xy"]
        return cls(
            int(body["id"]),
            str(body["proposer"]),
            (float(x), float(y)),
            float(body["preference"]),
            str(body.get("key", "")),
            str(body.get("note", "")),
            body.get("counter_to"),
            int(body.get("stage", 0)),
        )


@dataclass(frozen=True)
class Review:
    """One reviewer's verdict on one proposal: ``veto`` is None (accepted, with
    ``consensus`` in [0, 1]) or the reason of a veto (``consensus`` 0); ``counter_xy`` is
    the reviewer's suggestion for a vetoed target."""

    proposal_id: int
    reviewer: str
    consensus: float
    veto: str | None = None
    counter_xy: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.consensus <= 1.0 or math.isnan(self.consensus):
            raise ConfigError(f"negotiation: consensus must lie in [0, 1], got {self.consensus}")

    def to_body(self) -> dict:
        return {
            "id": self.proposal_id,
            "reviewer": self.reviewer,
            "consensus": float(self.consensus),
            "veto": self.veto,
            "counter_xy": None if self.counter_xy is None else list(self.counter_xy),
        }

    @classmethod
    def from_body(cls, body: dict) -> Review:
        c = body.get("counter_xy")
        return cls(
            int(body["id"]),
            str(body["reviewer"]),
            float(body["consensus"]),
            body.get("veto"),
            None if c is None else (float(c[0]), float(c[1])),
        )


@dataclass
class Negotiation:
    """The state of one negotiation round (EXPLORER's bookkeeping)."""

    round_id: int
    config: NegotiationConfig = field(default_factory=NegotiationConfig)
    proposals: dict[int, Proposal] = field(default_factory=dict)
    reviews: dict[int, dict[str, Review]] = field(default_factory=dict)
    stage: int = 0
    rejected: dict[int, str] = field(default_factory=dict)  # id -> why (PP found no path)

    def add_proposal(self, proposal: Proposal) -> None:
        if proposal.proposal_id in self.proposals:
            raise ConfigError(f"negotiation: proposal {proposal.proposal_id} added twice")
        self.proposals[proposal.proposal_id] = proposal
        self.reviews.setdefault(proposal.proposal_id, {})

    def add_review(self, review: Review) -> None:
        if review.proposal_id not in self.proposals:
            raise ConfigError(f"negotiation: review of unknown proposal {review.proposal_id}")
        self.reviews[review.proposal_id][review.reviewer] = review

    def vetoes(self, proposal_id: int) -> tuple[tuple[str, str], ...]:
        return tuple(
            (r.reviewer, r.veto)
            for r in sorted(self.reviews[proposal_id].values(), key=lambda r: r.reviewer)
            if r.veto is not None
        )

    def consensus(self, proposal_id: int) -> float:
        """Mean consensus of the reviewers; ``nan`` when vetoed or not reviewed."""
        revs = self.reviews[proposal_id]
        if not revs or self.vetoes(proposal_id):
            return float("nan")
        return float(np.mean([revs[k].consensus for k in sorted(revs)]))

    def stage_proposals(self, stage: int) -> list[Proposal]:
        return [p for p in self.proposals.values() if p.stage == stage]

    def to_counter(self) -> list[Proposal]:
        """The vetoed proposals of the current stage whose proposers may still counter."""
        if self.stage >= self.config.max_counter_rounds:
            return []
        return [p for p in self.stage_proposals(self.stage) if self.vetoes(p.proposal_id)]

    def suggestions(self, proposal_id: int) -> list[tuple[float, float]]:
        revs = self.reviews[proposal_id]
        return [revs[k].counter_xy for k in sorted(revs) if revs[k].counter_xy is not None]

    def ranking(
        self,
        robot_xy: np.ndarray | None = None,
        distance_m: Callable[[tuple[float, float]], float] | None = None,
    ) -> list[Proposal]:
        """Acceptable proposals (no veto, not rejected by PP), best first: maximum consensus
        at ``consensus_step``, ties to the target nearer ``robot_xy`` (when given: in a
        straight line, or by ``distance_m`` of the target when given), then to the lower
        id."""
        ok = [
            p
            for p in self.proposals.values()
            if p.proposal_id not in self.rejected and not math.isnan(self.consensus(p.proposal_id))
        ]
        step = self.config.consensus_step

        def key(p: Proposal) -> tuple:
            c = self.consensus(p.proposal_id)
            level = -math.floor(c / step + 1e-9) if step > 0 else -c
            if robot_xy is None:
                return (level, p.proposal_id)
            if distance_m is not None:
                return (level, distance_m(p.target_xy), p.proposal_id)
            d = math.hypot(p.target_xy[0] - robot_xy[0], p.target_xy[1] - robot_xy[1])
            return (level, d, p.proposal_id)

        return sorted(ok, key=key)

    def n_vetoed(self) -> int:
        return sum(1 for pid in self.proposals if self.vetoes(pid))

    def drawings(self) -> list[ProposalDrawing]:
        return [
            ProposalDrawing(
                p.proposal_id,
                p.proposer,
                np.asarray(p.target_xy, dtype=float),
                self.consensus(p.proposal_id),
                self.vetoes(p.proposal_id)
                + (
                    (("PP", self.rejected[p.proposal_id]),)
                    if p.proposal_id in self.rejected
                    else ()
                ),
                p.counter_to,
            )
            for p in sorted(self.proposals.values(), key=lambda p: p.proposal_id)
        ]


__all__ = ["Negotiation", "NegotiationConfig", "Proposal", "Review"]
