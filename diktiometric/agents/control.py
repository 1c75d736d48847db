"""EXPLORER (the agents' coordination), PP (the path planner) and MOVE (the motion manager).

EXPLORER runs the Proposal Mechanism (``diktiometric.agents.negotiation``) as messages:

1. ``call_for_proposals`` to the architecture (every agent); representation agents answer
   ``proposals``, the others a refusal;
2. ``call_for_reviews`` with the new proposals, to every agent; representation agents
   answer ``reviews``;
3. ``counter_request`` to each proposer with vetoed proposals (up to ``max_counter_rounds``
   times): ``proposals`` (counters, reviewed as in 2) or a refusal;
4. the acceptable proposals best first: ``plan_request`` to PP until one has a path; then
   ``drive`` to MOVE, which answers ``drive_result``;
5. the round's ``outcome`` on the blackboard (what was tried, reached or not), and the next
   round — until no acceptable proposal is left or the budget runs out.

MOVE drives a path waypoint to waypoint, sensing after every step of at most ``step_m`` (the
cycle step runs there); after each step it asks PP whether the rest of the path is still
free in the grid, and for a new path when it is not. Before each step it looks at the current
sonar readings (a robot's local safety layer): an echo the body would come within
``echo_margin_m`` of on the step stops it; the echo goes on the blackboard as a ``contact``
(source ``sonar``: the maps hold it as an obstacle) and MOVE asks PP for a new path — the grid
may hold free what the sonar echoes now (glass its wide cones swept free at grazing
incidence).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from diktiometric.agents.knowledge import Knowledge, nearest_open
from diktiometric.agents.negotiation import Negotiation, NegotiationConfig, Proposal, Review
from diktiometric.agents.queues import BROADCAST, Message
from diktiometric.agents.scheduler import Agent
from diktiometric.planner import plan, reachable_mask
from sensors.geometry import wrap_angle

log = logging.getLogger(__name__)


@dataclass
class RoundStats:
    rounds: int = 0
    proposals: int = 0
    vetoes: int = 0
    counter_proposals: int = 0
    chosen: int = 0
    chosen_unreachable: int = 0
    pp_rejected: int = 0
    chosen_by: dict | None = None


class ExplorerAgent(Agent):
    """EXPLORER: cannot decide where to go, so it asks the architecture (section 4.1)."""

    name = "EXPLORER"

    def __init__(
        self,
        config: NegotiationConfig,
        budget: Callable[[], str | None],
        on_round: Callable[[Negotiation, int | None, np.ndarray], None] | None = None,
        max_failed_rounds: int = 5,
        travel: Callable[[np.ndarray], Callable[[tuple[float, float]], float]] | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.travel = travel  # robot xy -> a target's path length (nearness "path")
        self.budget = budget
        self.on_round = on_round
        self.max_failed_rounds = max_failed_rounds
        self.state = "idle"
        self.exit_reason: str | None = None
        self.exit_detail = ""
        self.stats = RoundStats(chosen_by={})
        self.neg: Negotiation | None = None
        self._waiting: set[int] = set()
        self._replies: list[Message] = []
        self._next_id = 0
        self._ranking: list[Proposal] = []
        self._chosen: Proposal | None = None
        self._failed_rounds = 0
        self._refusals: list[str] = []
        self.round_ms: list[float] = []  # wall time of each round's negotiation (to a choice)
        self.round_cpu_ms: list[float] = []  # the same in this process's CPU time
        self._t0 = self._c0 = 0.0

    # --- the round as a state machine --------------------------------------------------------
    def busy(self) -> bool:
        return self.state == "idle" and self.exit_reason is None

    def tick(self) -> None:
        reason = self.budget()
        if reason is not None:
            self.finish(reason, "budget")
            return
        self._t0, self._c0 = time.perf_counter(), time.process_time()
        self.stats.rounds += 1
        self.neg = Negotiation(self.stats.rounds, self.config)
        self.write("activity", {"state": "negotiating", "round": self.neg.round_id})
        self._refusals = []
        self._ask(BROADCAST, "call_for_proposals", {"round": self.neg.round_id}, "proposing")

    def finish(self, reason: str, detail: str = "") -> None:
        self.exit_reason = reason
        self.exit_detail = detail
        self.state = "done"
        self.write("activity", {"state": "done", "exit_reason": reason, "detail": detail})
        self.arch.stop()

    def _ask(self, receiver: str, kind: str, body: dict, state: str) -> None:
        sent = self.send(receiver, kind, body)
        self._waiting = {m.seq for m in sent}
        self._replies = []
        self.state = state

    def on_message(self, message: Message) -> None:
        if message.reply_to in self._waiting:
            self._waiting.discard(message.reply_to)
            self._replies.append(message)
            if not self._waiting:
                replies, self._replies = self._replies, []
                {
                    "proposing": self._got_proposals,
                    "reviewing": self._got_reviews,
                    "countering": self._got_counters,
                    "planning": self._got_plan,
                    "driving": self._got_drive,
                }[self.state](replies)
        elif message.reply_to is None:
            super().on_message(message)

    def _add_proposals(self, replies: list[Message], stage: int) -> list[Proposal]:
        new = []
        for m in replies:
            if m.kind == "refusal":
                if m.body.get("reason") != "not my capability":
                    self._refusals.append(f"{m.sender}: {m.body.get('reason', '')}")
                continue
            for body in m.body.get("proposals", ()):
                self._next_id += 1
                p = Proposal.from_body({**body, "id": self._next_id, "stage": stage})
                p = Proposal(
                    self._next_id,
                    m.sender,
                    p.target_xy,
                    p.preference,
                    p.key,
                    p.note,
                    p.counter_to,
                    stage,
                )
                self.neg.add_proposal(p)
                new.append(p)
        return new

    def _review(self, proposals: list[Proposal]) -> None:
        self._ask(
            BROADCAST,
            "call_for_reviews",
            {
                "round": self.neg.round_id,
                "stage": self.neg.stage,
                "proposals": [p.to_body() for p in proposals],
            },
            "reviewing",
        )

    def _got_proposals(self, replies: list[Message]) -> None:
        new = self._add_proposals(replies, 0)
        self.stats.proposals += len(new)
        if not new:
            self.finish("done", "no proposal: " + "; ".join(sorted(set(self._refusals))))
            return
        self._review(new)

    def _got_reviews(self, replies: list[Message]) -> None:
        for m in replies:
            for body in m.body.get("reviews", ()):
                self.neg.add_review(Review.from_body(body))
        vetoed = self.neg.to_counter()
        self.stats.vetoes += sum(
            1 for p in self.neg.stage_proposals(self.neg.stage) if self.neg.vetoes(p.proposal_id)
        )
        if not vetoed:
            self._choose()
            return
        by_proposer: dict[str, list[dict]] = {}
        for p in vetoed:
            by_proposer.setdefault(p.proposer, []).append(
                {
                    "proposal": p.to_body(),
                    "vetoes": [list(v) for v in self.neg.vetoes(p.proposal_id)],
                    "suggestions": [list(s) for s in self.neg.suggestions(p.proposal_id)],
                }
            )
        self.neg.stage += 1
        waiting: set[int] = set()
        for proposer in sorted(by_proposer):
            sent = self.send(
                proposer,
                "counter_request",
                {
                    "round": self.neg.round_id,
                    "stage": self.neg.stage,
                    "vetoed": by_proposer[proposer],
                },
            )
            waiting |= {m.seq for m in sent}
        self._waiting, self._replies, self.state = waiting, [], "countering"

    def _got_counters(self, replies: list[Message]) -> None:
        new = self._add_proposals(replies, self.neg.stage)
        self.stats.counter_proposals += len(new)
        if new:
            self._review(new)
        else:
            self._choose()

    def _choose(self) -> None:
        sensed = self.board.value("sensed")
        robot_xy = None if sensed is None else np.asarray(sensed["T_grid_robot"], float)[:2]
        distance_m = None
        if robot_xy is not None and self.travel is not None and self.config.nearness == "path":
            distance_m = self.travel(robot_xy)
        self._ranking = self.neg.ranking(robot_xy, distance_m)
        self._plan_next()

    def _plan_next(self) -> None:
        if not self._ranking:
            self._round_failed()
            return
        self._chosen = self._ranking.pop(0)
        self._ask("PP", "plan_request", {"target_xy": list(self._chosen.target_xy)}, "planning")

    def _got_plan(self, replies: list[Message]) -> None:
        (m,) = replies
        if m.kind != "plan" or not m.body["reachable"]:
            reason = m.body.get("reason", "refused") if m.kind == "plan" else "refused"
            self.neg.rejected[self._chosen.proposal_id] = f"no path: {reason}"
            self.stats.pp_rejected += 1
            self._plan_next()
            return
        self._timed()
        path = np.asarray(m.body["path_xy"], dtype=float)
        p = self._chosen
        self.stats.chosen += 1
        self.stats.chosen_by[p.proposer] = self.stats.chosen_by.get(p.proposer, 0) + 1
        self._failed_rounds = 0
        self._publish(p.proposal_id, path)
        self.write(
            "target",
            {
                "round": self.neg.round_id,
                "proposal": p.proposal_id,
                "proposer": p.proposer,
                "target_xy": list(p.target_xy),
                "consensus": self.neg.consensus(p.proposal_id),
            },
        )
        self.write("activity", {"state": "moving", "round": self.neg.round_id})
        self._ask("MOVE", "drive", {"target_xy": list(p.target_xy), "path_xy": path}, "driving")

    def _got_drive(self, replies: list[Message]) -> None:
        (m,) = replies
        reached = m.kind == "drive_result" and bool(m.body["arrived"])
        if not reached and m.body.get("reason") != "budget":
            self.stats.chosen_unreachable += 1
        self._outcome(self._chosen, reached, m.body.get("reason", ""))
        if m.body.get("reason") == "budget":
            self.finish(self.budget() or "budget", "budget")
            return
        self.state = "idle"

    def _round_failed(self) -> None:
        self._timed()
        self._publish(None, np.zeros((0, 2)))
        self._failed_rounds += 1
        self._outcome(None, False, "no acceptable proposal with a path")
        if self._failed_rounds >= self.max_failed_rounds:
            self.finish("done", "no acceptable proposal with a path")
        else:
            self.state = "idle"

    def _timed(self) -> None:
        self.round_ms.append((time.perf_counter() - self._t0) * 1e3)
        self.round_cpu_ms.append((time.process_time() - self._c0) * 1e3)

    def _publish(self, chosen: int | None, path: np.ndarray) -> None:
        """The round on the blackboard (``negotiation``: GUIEX draws it) and to the hook."""
        self.write(
            "negotiation",
            {
                "round": self.neg.round_id,
                "proposals": self.neg.drawings(),
                "chosen": chosen,
                "path_xy": path,
            },
        )
        if self.on_round is not None:
            self.on_round(self.neg, chosen, path)

    def _outcome(self, chosen: Proposal | None, reached: bool, reason: str) -> None:
        tried = [
            {
                "proposer": self.neg.proposals[pid].proposer,
                "key": self.neg.proposals[pid].key,
                "target_xy": list(self.neg.proposals[pid].target_xy),
                "reached": False,
            }
            for pid in sorted(self.neg.rejected)
        ]
        if chosen is not None:
            tried.append(
                {
                    "proposer": chosen.proposer,
                    "key": chosen.key,
                    "target_xy": list(chosen.target_xy),
                    "reached": reached,
                }
            )
        self.write(
            "outcome",
            {
                "round": self.neg.round_id,
                "chosen": None if chosen is None else chosen.proposal_id,
                "reached": reached,
                "reason": reason,
                "tried": tried,
            },
        )


class PlannerAgent(Agent):
    """PP: A* on the costmap of the representations taking part (``Knowledge.costmap``).

    The robot may stand where the costmap is blocked (a wall seen nearer than the inflation,
    sonar noise): PP then plans from the nearest open cell within ``escape_m`` (the path
    starts at the robot). A request may allow ``tolerance_m`` round its goal: a blocked goal
    is replaced by the nearest open cell within it (MOVE asks so when it replans)."""

    name = "PP"

    def __init__(self, knowledge: Knowledge, escape_m: float = 0.6) -> None:
        super().__init__()
        self.k = knowledge
        self.escape_m = escape_m

    def plan_to(self, goal_xy: np.ndarray, tolerance_m: float = 0.0) -> dict:
        cm = self.k.costmap()
        start = nearest_open(cm, self.k.robot_xy, self.escape_m)
        if start is None:
            return {"reachable": False, "reason": "start blocked", "path_xy": np.zeros((0, 2))}
        goal = np.asarray(goal_xy, dtype=float)[:2]
        if tolerance_m > 0:
            # The nearest open cell the robot can get to: an open island beside the goal (the
            # inside of a case whose pane the sonar has just heard) would only fail the plan.
            open_goal = nearest_open(cm, goal, tolerance_m, among=reachable_mask(cm, start))
            goal = goal if open_goal is None else open_goal
        res = plan(cm, start, goal)
        if not res.reachable:
            return {"reachable": False, "reason": res.reason, "path_xy": np.zeros((0, 2))}
        path = np.vstack([self.k.robot_xy[None, :], res.path_xy])
        return {
            "reachable": True,
            "reason": "ok",
            "path_xy": path,
            "goal_xy": list(goal),
            "length_m": res.length_m,
        }

    def on_message(self, message: Message) -> None:
        if message.kind == "plan_request":
            body = message.body
            self.reply(
                message,
                "plan",
                self.plan_to(np.asarray(body["target_xy"]), float(body.get("tolerance_m", 0))),
            )
        elif message.kind == "check_path":
            path = np.asarray(message.body["path_xy"], dtype=float).reshape(-1, 2)
            # The stretch within the escape distance of the robot is where it stands.
            far = np.hypot(*(path - self.k.robot_xy).T) > self.escape_m
            cm = self.k.costmap()
            rows, cols = cm.spec.cell_of(path[far])
            inside = cm.spec.inside(rows, cols)
            blocked = bool((~inside).any() or cm.blocked[rows[inside], cols[inside]].any())
            self.reply(message, "path_state", {"blocked": blocked})
        else:
            super().on_message(message)


@dataclass(frozen=True)
class MoveConfig:
    """``step_m``: the longest drive between two sensings; ``waypoint_m``: spacing of the
    waypoints taken from PP's path; ``arrive_m``: how near the target counts as arrived;
    ``goal_tolerance_m``: how far a replanned goal may move off a target the grid now holds
    blocked; ``echo_stop``: stop before a step that would bring the body within
    ``echo_margin_m`` of a current sonar echo (False: drive on the grid alone)."""

    step_m: float = 0.5
    waypoint_m: float = 0.5
    arrive_m: float = 0.1
    max_replans: int = 5
    goal_tolerance_m: float = 0.4
    echo_stop: bool = True  # the local safety check on the current sonar readings
    echo_margin_m: float = 0.05  # an echo the step would bring the body this near stops it


def waypoints_of(path_xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points along a path about ``spacing_m`` apart (by arc length), the last one kept."""
    path = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    if len(path) <= 1:
        return path.copy()
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    marks = np.arange(spacing_m, s[-1], spacing_m)
    idx = np.searchsorted(s, marks)
    pts = path[np.unique(np.clip(idx, 1, len(path) - 1))]
    return np.vstack([pts, path[-1]]) if not len(pts) or np.any(pts[-1] != path[-1]) else pts


class MoveAgent(Agent):
    """MOVE: drives the robot's body along PP's path; ``sense`` (the runner's) runs the
    cycle step after every motion and writes ``sensed`` on the blackboard."""

    name = "MOVE"

    def __init__(
        self,
        body,
        sense: Callable[[object], None],
        budget: Callable[[], str | None],
        config: MoveConfig = MoveConfig(),
    ) -> None:
        super().__init__()
        self.body = body
        self.sense = sense
        self.budget = budget
        self.config = config
        self.state = "idle"
        self._request: Message | None = None
        self._waypoints = np.zeros((0, 2))
        self._target = np.zeros(2)
        self._replans = 0
        self._pending: Message | None = None
        self.echo_stops = 0

    def on_message(self, message: Message) -> None:
        if message.kind == "drive":
            self._request = message
            self._target = np.asarray(message.body["target_xy"], dtype=float)
            self._waypoints = waypoints_of(message.body["path_xy"], self.config.waypoint_m)
            self._replans = 0
            self.state = "step"
        elif (
            message.reply_to is not None
            and self._pending is not None
            and (message.reply_to == self._pending.seq)
        ):
            self._pending = None
            if message.kind == "path_state":
                if message.body["blocked"]:
                    self._replan()
                else:
                    self.state = "step"
            elif message.kind == "plan":
                if message.body["reachable"]:
                    self._waypoints = waypoints_of(message.body["path_xy"], self.config.waypoint_m)
                    self._target = np.asarray(message.body["goal_xy"], dtype=float)
                    self.state = "step"
                else:
                    self._done(False, "blocked: " + message.body["reason"])
        else:
            super().on_message(message)

    def busy(self) -> bool:
        return self.state in ("step", "check")

    def _done(self, arrived: bool, reason: str) -> None:
        req, self._request = self._request, None
        self.state = "idle"
        self.reply(req, "drive_result", {"arrived": arrived, "reason": reason})

    def _replan(self) -> None:
        self._replans += 1
        if self._replans > self.config.max_replans:
            self._done(False, "blocked: too many replans")
            return
        (self._pending,) = self.send(
            "PP",
            "plan_request",
            {"target_xy": list(self._target), "tolerance_m": self.config.goal_tolerance_m},
        )
        self.state = "waiting"

    def tick(self) -> None:
        if self.state == "check":
            if self.budget() is not None:
                self._done(False, "budget")
                return
            (self._pending,) = self.send(
                "PP",
                "check_path",
                {"path_xy": np.vstack([self.body.true_pose[:2], self._waypoints])},
            )
            self.state = "waiting"
            return
        pose = self.body.true_pose
        if float(np.hypot(*(self._target - pose[:2]))) <= self.config.arrive_m:
            self._done(True, "arrived")
            return
        while (
            len(self._waypoints) > 1
            and float(np.hypot(*(self._waypoints[0] - pose[:2]))) <= self.config.arrive_m
        ):
            self._waypoints = self._waypoints[1:]
        goal = self._waypoints[0] if len(self._waypoints) else self._target
        d = goal - pose[:2]
        dist = float(np.hypot(*d))
        turn = float(wrap_angle(math.atan2(d[1], d[0]) - pose[2])) if dist > 1e-9 else 0.0
        step = min(self.config.step_m, dist)
        echo_xy = self._echo_ahead(pose, pose[2] + turn, step) if self.config.echo_stop else None
        if echo_xy is not None:
            self.echo_stops += 1
            self.write("contact", {"xy": echo_xy, "robot_xy": pose[:2].copy(), "source": "sonar"})
            self._replan()
            return
        move = self.body.execute(turn, step)
        self.sense(move)
        if move.collided:
            # The body touched something the maps did not hold: say where (a bumper's
            # reading), and give the drive up; the next round plans with it.
            pose = self.body.true_pose
            r = self.body.radius_m
            contact = pose[:2] + r * np.array([math.cos(pose[2]), math.sin(pose[2])])
            self.write("contact", {"xy": contact, "robot_xy": pose[:2].copy(), "source": "bumper"})
            self._done(False, "collision")
            return
        self.state = "check"

    def _echo_ahead(self, pose: np.ndarray, heading_rad: float, step_m: float) -> np.ndarray | None:
        """The nearest echo of the last sonar reading (taken at ``pose``) that the body would
        come within ``echo_margin_m`` of on a step of ``step_m`` along ``heading_rad``; None
        when there is none. An echo lies somewhere on its cone's arc at the range read: the
        arc is sampled at its axis and half way to its edges."""
        sensed = self.board.value("sensed")
        ring = None if sensed is None else sensed["obs"].sonar
        if ring is None:
            return None
        ranges = np.asarray(ring.ranges_m)
        echo = np.isfinite(ranges)
        if not echo.any():
            return None
        c, s = math.cos(pose[2]), math.sin(pose[2])
        offsets = np.asarray(ring.offsets_robot_xy)[echo]
        origins = pose[:2] + offsets @ np.array([[c, s], [-s, c]])
        spread = ring.half_angle_rad * np.array([-0.5, 0.0, 0.5])
        bearing = pose[2] + np.asarray(ring.angles_rad)[echo][:, None] + spread[None, :]
        rho = ranges[echo][:, None]
        points = np.stack(
            [origins[:, 0:1] + rho * np.cos(bearing), origins[:, 1:2] + rho * np.sin(bearing)],
            axis=-1,
        ).reshape(-1, 2)
        # Distance from each echo to the segment the body's centre sweeps.
        u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        rel = points - pose[:2]
        along = np.clip(rel @ u, 0.0, step_m)
        gap = np.hypot(*(rel - along[:, None] * u).T) - self.body.radius_m
        hit = gap < self.config.echo_margin_m
        if not hit.any():
            return None
        return points[np.flatnonzero(hit)[np.argmin(gap[hit])]]


__all__ = [
    "ExplorerAgent",
    "MoveAgent",
    "MoveConfig",
    "PlannerAgent",
    "RoundStats",
    "waypoints_of",
]
