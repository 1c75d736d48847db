"""The DAAR architecture and the Proposal Mechanism: blackboard, queues, scheduler, rules."""

from __future__ import annotations

import json

import numpy as np
import pytest

from diktiometric.agents.blackboard import Blackboard
from diktiometric.agents.control import ExplorerAgent, waypoints_of
from diktiometric.agents.negotiation import Negotiation, NegotiationConfig, Proposal, Review
from diktiometric.agents.queues import BROADCAST, Bus, InProcessTransport, plain
from diktiometric.agents.scheduler import Agent, Architecture
from sensors.errors import ConfigError
from sensors.logs.runlog import RunLogHeader, RunLogWriter, read_run_log

# --- blackboard ---------------------------------------------------------------------------------


def _counter():
    n = iter(range(1, 10_000))
    return lambda: next(n)


def test_blackboard_versions_and_subscriptions():
    records = []
    board = Blackboard(_counter(), records.append)
    board.subscribe("B", "pose")
    board.subscribe("C", "pose")
    e1 = board.write("pose", [0.0, 0.0], "A")
    e2 = board.write("pose", [1.0, 0.0], "A")
    board.write("other", 5, "A")
    assert (e1.version, e2.version) == (1, 2)
    assert board.value("pose") == [1.0, 0.0] and board.version("pose") == 2
    assert board.version("missing") == 0 and board.value("missing", "x") == "x"
    # each subscriber gets every write of its key, in order; none of the unsubscribed key
    assert [board.take("B").version for _ in range(2)] == [1, 2]
    assert board.take("B") is None
    assert board.next_seq("C") == e1.seq
    # a writer is not notified of its own write
    board.subscribe("A", "pose")
    board.write("pose", [2.0, 0.0], "A")
    assert board.next_seq("A") is None
    assert [r["key"] for r in records] == ["pose", "pose", "other", "pose"]
    assert records[1]["value"] == [1.0, 0.0] and records[1]["writer"] == "A"


# --- queues -------------------------------------------------------------------------------------


def test_queues_one_to_one_in_order_and_broadcast():
    records = []
    bus = Bus(InProcessTransport(), _counter(), records.append)
    for name in ("A", "B", "C"):
        bus.register(name)
    bus.send("A", "C", "first")
    bus.send("B", "C", "second")
    bus.send("A", "C", "third")
    sent = bus.send("C", BROADCAST, "call")
    assert sorted(m.receiver for m in sent) == ["A", "B"]  # everyone but the sender
    t = bus.transport
    assert [t.receive("C").kind for _ in range(3)] == ["first", "second", "third"]
    assert t.receive("C") is None
    assert t.receive("A").kind == "call" and t.receive("B").kind == "call"
    assert [r["msg"] for r in records] == ["first", "second", "third", "call", "call"]
    with pytest.raises(ConfigError, match="unknown agent"):
        bus.send("A", "Z", "hello")
    with pytest.raises(ConfigError, match="duplicate"):
        bus.register("A")


def test_message_bodies_become_plain_json():
    body = {"xy": np.array([1.0, 2.0]), "big": np.zeros(1000), "n": np.int64(3), "v": np.nan}
    out = plain(body)
    assert out == {"xy": [1.0, 2.0], "big": {"array": [1000]}, "n": 3, "v": "nan"}
    json.dumps(out, allow_nan=False)


# --- scheduler ----------------------------------------------------------------------------------


class _Pinger(Agent):
    """Sends ``n`` pings to PONG, writes a counter on the blackboard each reply."""

    name = "PING"

    def __init__(self, n: int) -> None:
        super().__init__()
        self.left = n

    def busy(self) -> bool:
        return self.left > 0 and not getattr(self, "_waiting", False)

    def tick(self) -> None:
        self.left -= 1
        self._waiting = True
        self.send("PONG", "ping", {"left": self.left})

    def on_message(self, message) -> None:
        if message.kind == "pong":
            self._waiting = False
            self.write("pongs", message.body["count"])
        else:
            super().on_message(message)


class _Ponger(Agent):
    name = "PONG"

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def on_message(self, message) -> None:
        if message.kind == "ping":
            self.count += 1
            self.reply(message, "pong", {"count": self.count})
        else:
            super().on_message(message)


class _Watcher(Agent):
    name = "WATCH"

    def __init__(self) -> None:
        super().__init__()
        self.seen = []

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "pongs")

    def on_change(self, entry) -> None:
        self.seen.append((entry.version, entry.value))


def _run_ping(tmp_path, name: str) -> bytes:
    path = tmp_path / name
    with RunLogWriter(path, RunLogHeader(world=None, seed=None, sensors={})) as log:
        arch = Architecture(log.write_event)
        watcher = _Watcher()
        for a in (_Pinger(5), _Ponger(), watcher):
            arch.add(a)
        arch.run()
    assert watcher.seen == [(k, k) for k in range(1, 6)]
    text = path.read_bytes()
    # the creation time aside (first line), the log is the same byte for byte
    return text.split(b"\n", 1)[1]


def test_scheduler_is_deterministic_and_quiesces(tmp_path):
    a = _run_ping(tmp_path, "a.jsonl")
    b = _run_ping(tmp_path, "b.jsonl")
    assert a == b
    log = read_run_log(tmp_path / "a.jsonl")
    assert log.complete and len(log) == 0
    kinds = [(r["kind"], r.get("msg") or r.get("key")) for r in log.events]
    assert kinds.count(("message", "ping")) == 5 and kinds.count(("blackboard", "pongs")) == 5


def test_agents_events_cut_short_stay_readable(tmp_path):
    path = tmp_path / "cut.jsonl"
    with RunLogWriter(path, RunLogHeader(world=None, seed=None, sensors={})) as w:
        arch = Architecture(w.write_event)
        for a in (_Pinger(3), _Ponger()):
            arch.add(a)
        arch.run()
    whole = read_run_log(path).events
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    # a run stopped part-way: no end record, and the line being written cut short
    path.write_text("".join(lines[:-1]) + '{"kind": "mess', encoding="utf-8")
    log = read_run_log(path)
    assert not log.complete and log.skipped == 1 and log.events == whole and whole


def test_non_representation_agents_refuse_a_call_for_proposals():
    arch = Architecture()
    replies = []

    class Caller(Agent):
        name = "EXPLORER"

        def on_message(self, message):
            replies.append((message.sender, message.kind, message.body.get("request")))

    class Quiet(Agent):
        pass

    caller = arch.add(Caller())
    for name in ("LASER", "PP", "MOVE"):
        q = Quiet()
        q.name = name
        arch.add(q)
    caller.send(BROADCAST, "call_for_proposals", {"round": 1})
    arch.run()
    assert sorted(replies) == [
        (n, "refusal", "call_for_proposals") for n in ("LASER", "MOVE", "PP")
    ]


# --- the rules of a negotiation -----------------------------------------------------------------


def _p(pid, proposer="LASMAP", stage=0, counter_to=None, pref=0.5):
    return Proposal(pid, proposer, (float(pid), 0.0), pref, f"k{pid}", "", counter_to, stage)


def test_negotiation_veto_and_maximum_consensus():
    neg = Negotiation(1, NegotiationConfig(max_counter_rounds=1))
    for pid in (1, 2, 3):
        neg.add_proposal(_p(pid))
    for pid, (a, b) in {1: (0.9, 0.9), 2: (0.6, 0.7), 3: (1.0, 1.0)}.items():
        neg.add_review(Review(pid, "LASMAP", a))
        neg.add_review(Review(pid, "SONMAP", b))
    neg.add_review(Review(3, "SONMAP", 0.0, "occupied in the occupancy grid", (1.0, 1.0)))
    assert neg.vetoes(3) == (("SONMAP", "occupied in the occupancy grid"),)
    assert np.isnan(neg.consensus(3))
    assert neg.consensus(2) == pytest.approx(0.65)
    assert [p.proposal_id for p in neg.ranking()] == [1, 2]
    assert [p.proposal_id for p in neg.to_counter()] == [3]
    assert neg.suggestions(3) == [(1.0, 1.0)]
    # PP found no path to the best: it is out of the ranking, and drawn with PP's reason
    neg.rejected[1] = "no path: goal unreachable"
    assert [p.proposal_id for p in neg.ranking()] == [2]
    drawn = {d.proposal_id: d for d in neg.drawings()}
    assert drawn[1].vetoes == (("PP", "no path: goal unreachable"),)
    assert drawn[3].vetoes[0][0] == "SONMAP"


def test_negotiation_ties_go_to_the_earlier_proposal_and_counters_are_bounded():
    neg = Negotiation(1, NegotiationConfig(max_counter_rounds=1))
    neg.add_proposal(_p(2))
    neg.add_proposal(_p(1))
    for pid in (1, 2):
        neg.add_review(Review(pid, "A", 0.5))
    assert [p.proposal_id for p in neg.ranking()] == [1, 2]
    neg.add_proposal(_p(3))
    neg.add_review(Review(3, "A", 0.0, "no"))
    assert len(neg.to_counter()) == 1
    neg.stage = 1
    neg.add_proposal(_p(4, stage=1, counter_to=3))
    neg.add_review(Review(4, "A", 0.0, "no again"))
    assert neg.to_counter() == []  # the bound: one round of counters only
    with pytest.raises(ConfigError):
        Review(1, "A", 1.5)
    with pytest.raises(ConfigError):
        neg.add_proposal(_p(1))


class _Proposer(Agent):
    """A representation agent with a fixed list of targets; it vetoes targets with x < 0
    and counters a vetoed target by moving it to x + 10."""

    def __init__(self, name, targets, relax=True):
        super().__init__()
        self.name = name
        self.targets = targets
        self.relax = relax

    def on_message(self, message):
        b = message.body
        if message.kind == "call_for_proposals":
            if not self.targets:
                self.refuse(message, "nothing")
                return
            props = [
                {
                    "id": -1,
                    "proposer": self.name,
                    "target_xy": [x, 0.0],
                    "preference": pref,
                    "key": f"{self.name}{x}",
                    "note": "",
                    "counter_to": None,
                    "stage": 0,
                }
                for x, pref in self.targets
            ]
            self.reply(message, "proposals", {"round": b["round"], "proposals": props})
        elif message.kind == "call_for_reviews":
            revs = []
            for p in b["proposals"]:
                x = p["target_xy"][0]
                if x < 0:
                    revs.append(Review(p["id"], self.name, 0.0, "x < 0", (x + 10, 0.0)))
                else:
                    revs.append(Review(p["id"], self.name, p["preference"]))
            self.reply(
                message, "reviews", {"round": b["round"], "reviews": [r.to_body() for r in revs]}
            )
        elif message.kind == "counter_request" and self.relax:
            props = []
            for item in b["vetoed"]:
                p = item["proposal"]
                sx, sy = item["suggestions"][0]
                props.append(
                    {
                        **p,
                        "target_xy": [sx, sy],
                        "counter_to": p["id"],
                        "preference": p["preference"] * 0.5,
                    }
                )
            self.reply(message, "proposals", {"round": b["round"], "proposals": props})
        else:
            super().on_message(message)


class _FakePP(Agent):
    name = "PP"

    def on_message(self, message):
        if message.kind == "plan_request":
            x, y = message.body["target_xy"]
            ok = x < 50
            self.reply(
                message,
                "plan",
                {
                    "reachable": ok,
                    "reason": "ok" if ok else "far",
                    "path_xy": np.array([[0.0, 0.0], [x, y]]),
                },
            )
        else:
            super().on_message(message)


class _FakeMove(Agent):
    name = "MOVE"

    def __init__(self):
        super().__init__()
        self.driven = []

    def on_message(self, message):
        if message.kind == "drive":
            self.driven.append(tuple(message.body["target_xy"]))
            self.reply(message, "drive_result", {"arrived": True, "reason": "arrived"})
        else:
            super().on_message(message)


def _negotiate(proposers, max_counter_rounds=2, rounds=1):
    arch = Architecture()
    budget_left = [rounds]

    def budget():
        if budget_left[0] <= 0:
            return "max_cycles"
        budget_left[0] -= 1
        return None

    seen = []
    explorer = ExplorerAgent(
        NegotiationConfig(max_counter_rounds=max_counter_rounds),
        budget,
        on_round=lambda neg, chosen, path: seen.append((neg, chosen)),
    )
    move = _FakeMove()
    for a in (*proposers, explorer, _FakePP(), move):
        arch.add(a)
    arch.run()
    return explorer, move, seen


def test_proposal_mechanism_through_messages():
    # A's best target is vetoed by B (x < 0); A counters at x + 10 = 7, which wins (0.45 vs
    # the mean of B's own 0.4 and A's 0.4)
    a = _Proposer("A", [(-3.0, 0.9), (1.0, 0.2)])
    b = _Proposer("B", [(2.0, 0.4)])
    explorer, move, seen = _negotiate([a, b])
    ((neg, chosen),) = seen
    assert explorer.stats.proposals == 3 and explorer.stats.counter_proposals == 1
    assert explorer.stats.vetoes == 1
    counter = neg.proposals[chosen]
    assert counter.counter_to == 1 and counter.target_xy == (7.0, 0.0)
    assert move.driven == [(7.0, 0.0)]
    assert explorer.exit_reason == "max_cycles"


def test_unplannable_winner_falls_to_the_next_and_nothing_left_stops():
    a = _Proposer("A", [(60.0, 1.0), (3.0, 0.5)])
    explorer, move, _ = _negotiate([a])
    assert move.driven == [(3.0, 0.0)] and explorer.stats.pp_rejected == 1
    quiet = _Proposer("A", [])
    explorer, move, _ = _negotiate([quiet])
    assert explorer.exit_reason == "done" and "A: nothing" in explorer.exit_detail
    assert move.driven == []


def test_counter_rounds_bounded_and_no_relaxing_means_no_counter():
    # B vetoes every x < 0; A's counters at x + 10 = -5 are vetoed again: with one round of
    # counters allowed, A is asked once; the round ends with nothing acceptable
    a = _Proposer("A", [(-15.0, 0.9)])
    b = _Proposer("B", [], relax=False)
    explorer, move, seen = _negotiate([a, b], max_counter_rounds=1)
    assert explorer.stats.counter_proposals == 1 and move.driven == []
    a = _Proposer("A", [(-15.0, 0.9)], relax=False)
    explorer, _, _ = _negotiate([a, _Proposer("B", [], relax=False)])
    assert explorer.stats.counter_proposals == 0


def test_waypoints_along_a_path():
    path = np.column_stack([np.linspace(0, 2, 41), np.zeros(41)])
    w = waypoints_of(path, 0.5)
    assert np.allclose(w[:, 0], [0.5, 1.0, 1.5, 2.0])
    assert np.allclose(waypoints_of(path[:1], 0.5), path[:1])


def test_consensus_compared_at_its_step_ties_to_the_nearer_target():
    def negotiation(step):
        neg = Negotiation(1, NegotiationConfig(consensus_step=step))
        for pid, xy, c in ((1, (5.0, 0.0), 0.62), (2, (1.0, 0.0), 0.61), (3, (0.5, 0.0), 0.5)):
            neg.add_proposal(Proposal(pid, "A", xy, c))
            neg.add_review(Review(pid, "A", c))
        return neg

    robot = np.zeros(2)
    # 0.62 and 0.61 lie in the same step of 0.05: the nearer target wins; 0.5 stays behind
    assert [p.proposal_id for p in negotiation(0.05).ranking(robot)] == [2, 1, 3]
    assert [p.proposal_id for p in negotiation(0.05).ranking()] == [1, 2, 3]  # no robot: by id
    assert [p.proposal_id for p in negotiation(0.0).ranking(robot)] == [1, 2, 3]  # exact
    with pytest.raises(ConfigError):
        NegotiationConfig(consensus_step=1.0)


def test_nearness_by_path_length_ties_to_the_target_nearer_by_path():
    """Two targets of equal consensus: one 2 m away in a straight line but behind a wall
    (a 9 m drive round its end), one 3 m away in the open. The straight line ties to the
    first, PP's path lengths (``path_lengths``) to the second."""
    from diktiometric.agents.negotiation import path_lengths
    from diktiometric.planner import PlannerConfig, build_costmap
    from diktiometric.sonmap.occupancy import GridSpec

    spec = GridSpec((0.0, 0.0), 0.05, (120, 120))  # 6 m x 6 m
    xs, ys = spec.centres_xy()
    p = np.full(spec.shape, 0.1)
    p[(ys[:, None] < 4.5) & (np.abs(xs[None, :] - 3.0) < 0.1)] = 0.9  # a wall at x = 3
    costmap = build_costmap(p, spec, PlannerConfig(robot_radius_m=0.3, near_cost=0.0))
    robot = np.array([2.0, 1.0])
    neg = Negotiation(1, NegotiationConfig(nearness="path"))
    for pid, xy in ((1, (4.0, 1.0)), (2, (2.0, 4.0))):
        neg.add_proposal(Proposal(pid, "A", xy, 0.6))
        neg.add_review(Review(pid, "A", 0.6))
    assert [q.proposal_id for q in neg.ranking(robot)] == [1, 2]
    distance_m = path_lengths(costmap, robot)
    assert distance_m((4.0, 1.0)) > 8.0 and 2.6 < distance_m((2.0, 4.0)) < 3.1
    assert [q.proposal_id for q in neg.ranking(robot, distance_m)] == [2, 1]
    with pytest.raises(ConfigError):
        NegotiationConfig(nearness="taxicab")


class _Body:
    """A robot body at the origin heading along x that records the motions asked of it."""

    radius_m = 0.25

    def __init__(self):
        self.true_pose = np.zeros(3)
        self.moves = []

    def execute(self, turn, step):
        from sensors.robot import MoveResult

        self.moves.append((turn, step))
        self.true_pose = self.true_pose + np.array([step, 0.0, 0.0])
        return MoveResult(step, step, False)


class _PlanRecorder(Agent):
    name = "PP"

    def __init__(self):
        super().__init__()
        self.requests = []

    def on_message(self, message):
        self.requests.append(message.kind)


def _drive_with_echo_ahead(echo_m, transducer=0, target=(2.0, 0.0)):
    from types import SimpleNamespace

    from diktiometric.agents.control import MoveAgent
    from sensors.types import SonarRing

    angles = np.arange(24) * (2 * np.pi / 24)
    ranges = np.full(24, np.inf)
    ranges[6] = 0.2  # the one looking left (+y): 0.2 m beyond the body edge
    ranges[transducer] = echo_m
    ring = SonarRing(
        angles,
        ranges,
        0.25 * np.column_stack([np.cos(angles), np.sin(angles)]),
        6.0,
        np.deg2rad(12.5),
        0.02,
    )
    arch = Architecture()
    body, pp = _Body(), _PlanRecorder()
    move = MoveAgent(body, lambda m: None, lambda: None)
    for a in (move, pp):
        arch.add(a)
    arch.blackboard.write("sensed", {"obs": SimpleNamespace(sonar=ring)}, "MOVE")
    arch.bus.send(
        "EXPLORER",
        "MOVE",
        "drive",
        {"target_xy": list(target), "path_xy": np.array([[0.0, 0.0], target])},
    )
    arch.run(max_events=6)
    return body, pp, move, arch.blackboard.value("contact")


def test_move_stops_before_a_sonar_echo_ahead_and_asks_for_a_new_path():
    body, pp, move, contact = _drive_with_echo_ahead(0.3)  # nearer than the 0.5 m step
    assert body.moves == [] and move.echo_stops == 1
    assert pp.requests == ["plan_request"]
    assert contact["source"] == "sonar"
    assert np.allclose(contact["xy"], [0.25 + 0.3, 0.0])
    body, pp, move, contact = _drive_with_echo_ahead(2.0)  # beyond the step: it drives
    assert body.moves and body.moves[0][1] == pytest.approx(0.5)
    assert move.echo_stops == 0 and contact is None and pp.requests == ["check_path"]
    # Driving diagonally towards what the left transducer echoes (at 0.15 m): glass met at an
    # angle, which the transducers looking along the motion do not echo; it stops.
    body, pp, move, contact = _drive_with_echo_ahead(0.15, transducer=6, target=(2.0, 2.0))
    assert body.moves == [] and move.echo_stops == 1
    assert np.allclose(contact["xy"], [0.0, 0.4], atol=0.05)


def test_sonmap_weighs_the_gain_by_the_travel_to_it():
    """Two equal unknown pockets at the ends of a free hall, the robot near the west one:
    weighed by the travel (SonmapConfig.travel_scale_m) the near pocket comes first and the far
    one's preference falls by the ratio of the discounts; by gain alone (the paper's maxima)
    the two are worth the same."""
    from diktiometric.agents.knowledge import Knowledge
    from diktiometric.agents.negotiation import NegotiationConfig
    from diktiometric.agents.representation import SonmapAgent
    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from diktiometric.sonmap.strategy import SonmapConfig

    spec = GridSpec((0.0, 0.0), 0.05, (80, 240))  # 12 m x 4 m
    grid = OccupancyGrid(spec)
    xs, _ = spec.centres_xy()
    grid.logodds[:, (xs > 1.5) & (xs < 10.5)] = -3.0  # free between two unknown ends
    planner = PlannerConfig(robot_radius_m=0.3, free_thresh=0.46)
    prefs = {}
    for scale in (5.0, None):
        k = Knowledge.create(spec, grid, planner, frozenset({"SONMAP"}))
        k.robot_xy = np.array([3.0, 2.0])
        k.T_world_robot = np.array([3.0, 2.0, 0.0])
        agent = SonmapAgent(k, NegotiationConfig(), SonmapConfig(travel_scale_m=scale))
        props = agent.propose()
        ends = [p for p in props if abs(p["target_xy"][1] - 2.0) < 0.6]
        west = max((p for p in ends if p["target_xy"][0] < 6.0), key=lambda p: p["preference"])
        east = max((p for p in ends if p["target_xy"][0] > 6.0), key=lambda p: p["preference"])
        prefs[scale] = (west, east, props[0])
    west, east, first = prefs[5.0]
    assert first is west and west["preference"] == 1.0
    d_w, d_e = (abs(p["target_xy"][0] - 3.0) for p in (west, east))
    assert east["preference"] == pytest.approx((1 + d_w / 5.0) / (1 + d_e / 5.0), rel=0.05)
    west, east, _ = prefs[None]
    assert west["preference"] == pytest.approx(east["preference"], rel=0.05)


def _free_room():
    """A 6 m x 4 m grid the robot (at 1.5, 2.0) has seen free everywhere (log-odds -4)."""
    from diktiometric.agents.knowledge import Knowledge
    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid

    spec = GridSpec((0.0, 0.0), 0.05, (80, 120))
    grid = OccupancyGrid(spec)
    grid.logodds[:, :] = -4.0
    k = Knowledge.create(
        spec, grid, PlannerConfig(robot_radius_m=0.3, free_thresh=0.46), frozenset({"SONMAP"})
    )
    k.robot_xy = np.array([1.5, 2.0])
    k.T_world_robot = np.array([1.5, 2.0, 0.0])
    return k


def test_sonmap_suggests_a_cell_away_from_the_targets_it_tried():
    """A target behind a band the grid does not know (SONMAP cannot vouch for the way there):
    SONMAP vetoes it and suggests the nearest cell it can vouch for; once a target was tried
    there, the suggestion keeps 0.4 m away from it (a suggestion next to a tried target
    would only be given up again)."""
    from diktiometric.agents.representation import TABOO_M, SonmapAgent

    k = _free_room()
    xs, ys = k.spec.centres_xy()
    k.grid.logodds[:, (xs > 3.9) & (xs < 4.1)] = 0.0  # unknown round x = 4 m
    agent = SonmapAgent(k, NegotiationConfig())
    beyond = Proposal(1, "LASMAP", (5.0, 2.0), 0.9)
    first = agent.review(beyond)
    assert first.veto == "not reachable through cells the occupancy grid knows free"
    agent.tried.append(np.asarray(first.counter_xy))
    second = agent.review(beyond)
    assert second.veto == first.veto
    assert np.hypot(*(np.subtract(second.counter_xy, first.counter_xy))) >= TABOO_M - 0.05
    assert second.counter_xy[0] < 3.9


def test_a_contact_stays_an_obstacle_for_pp_when_the_sonar_clears_its_cells_again():
    """MOVE stopped for an echo the grid held free: the contact stays blocked on PP's
    costmap after later free cones (here: the cells set free again) clear the grid there."""
    from diktiometric.agents.representation import SonmapAgent

    k = _free_room()
    SonmapAgent(k, NegotiationConfig()).on_contact(np.array([3.0, 2.0]))
    (r,), (c,) = k.spec.cell_of(np.array([3.0, 2.0]))
    assert k.grid.logodds[r, c] > 0
    k.grid.logodds[:, :] = -4.0
    k.version += 1
    assert k.costmap().blocked[r, c]
    assert not k.costmap().blocked[k.spec.cell_of(np.array([1.5, 2.0]))].any()


def test_sonmap_proposes_only_entropy_a_visit_can_reduce():
    """A free room walled on every side, unknown beyond its walls: the unknown behind a wall
    is no target, and SONMAP has nothing to propose — until a door opens onto it. Cells the
    sonar has had ``settle_readings`` sensings of without observing them are no target either."""
    from diktiometric.agents.knowledge import Knowledge
    from diktiometric.agents.representation import SonmapAgent
    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from diktiometric.sonmap.strategy import SonmapConfig, entropy_targets

    spec = GridSpec((0.0, 0.0), 0.05, (80, 160))  # 8 m x 4 m
    xs, ys = spec.centres_xy()
    room = (xs[None, :] > 0.5) & (xs[None, :] < 5.0) & (ys[:, None] > 0.5) & (ys[:, None] < 3.5)
    wall = (xs[None, :] > 0.3) & (xs[None, :] < 5.2) & (ys[:, None] > 0.3) & (ys[:, None] < 3.7)
    wall &= ~room
    planner = PlannerConfig(robot_radius_m=0.3, free_thresh=0.46)
    T = np.array([2.0, 2.0, 0.0])

    def agent_on(grid: OccupancyGrid) -> SonmapAgent:
        k = Knowledge.create(spec, grid, planner, frozenset({"SONMAP"}))
        k.robot_xy, k.T_world_robot = T[:2].copy(), T.copy()
        return SonmapAgent(k, NegotiationConfig())

    walled = OccupancyGrid(spec)  # unknown (0 log-odds) outside the walls
    walled.logodds[room] = -3.0
    walled.logodds[wall] = 3.0
    assert entropy_targets(walled, T, planner=planner) == []
    agent = agent_on(walled)
    assert agent.propose() == []
    assert agent.nothing_to_propose() == "reachable entropy low"

    door = walled.logodds.copy()
    doorway = (xs[None, :] > 4.9) & (xs[None, :] < 5.3) & (ys[:, None] > 1.4) & (ys[:, None] < 2.6)
    door[doorway] = -3.0
    opened = OccupancyGrid(spec)
    opened.logodds = door
    targets = entropy_targets(opened, T, planner=planner)
    assert targets and all(t.xy[0] < 5.3 for t in targets)  # a known-free place to stand
    assert max(t.xy[0] for t in targets) > 4.0  # at the door, towards the unknown
    agent = agent_on(opened)
    assert agent.propose()
    # The unknown beyond the door sensed settle_readings times without being observed: the
    # sonar cannot settle it, and it is no reason to go there.
    agent.readings[~opened.observed()] = SonmapConfig().settle_readings
    assert agent.propose() == []


def test_sonmap_stands_clear_of_a_gap_nobody_has_sensed_closed():
    """A 0.7 m gap under a 1 m box whose face nobody has sensed (unknown cells), its floor the
    fading far end of a cone (log-odds -0.2: free for the planner, not observed). The paper's
    maximum lies in the gap, where the robot's 0.3 m disk fits only until the face is heard;
    SONMAP's target is a stand point clear of it — the disk grown by 0.1 m clear of what
    nobody has sensed — within 1.5 m of the maximum and in sight of it. Maxima in the open
    (the room's edge towards the unknown) are stood on themselves, as is the gap's where the
    laser has seen its floor free. A stand tried is tried for its maximum."""
    from diktiometric.agents.knowledge import Knowledge
    from diktiometric.agents.representation import SonmapAgent
    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from diktiometric.sonmap.strategy import Seen, SonmapConfig, clear_stands, entropy_targets

    spec = GridSpec((0.0, 0.0), 0.05, (80, 160))  # 8 m x 4 m
    xs, ys = spec.centres_xy()
    X, Y = xs[None, :], ys[:, None]
    planner = PlannerConfig(robot_radius_m=0.3, free_thresh=0.46)
    g = OccupancyGrid(spec)  # unknown beyond x = 3 (the box and what lies past it)
    g.logodds[:, xs < 3.0] = -2.0
    gap = (X >= 3.0) & (X < 4.0) & (Y > 0.1) & (Y < 0.8)  # 1 m long
    g.logodds[gap] = -0.2
    g.logodds[np.broadcast_to(Y < 0.1, spec.shape)] = 3.0  # the floor's wall, heard
    T = np.array([1.0, 2.0, 0.0])

    def in_gap(xy) -> bool:
        return xy[0] > 3.0 and xy[1] < 0.8

    paper = entropy_targets(g, T, SonmapConfig(clear_margin_m=None), planner)
    assert any(in_gap(t.xy) for t in paper)  # the maximum itself, in the gap
    targets = entropy_targets(g, T, SonmapConfig(), planner)
    assert targets and not any(in_gap(t.xy) for t in targets)
    clear, open_ = clear_stands(g, 0.1, planner)
    for t in targets:
        (r,), (c,) = spec.cell_of(np.asarray(t.xy))
        (pr,), (pc,) = spec.cell_of(np.asarray(t.peak_xy))
        if open_[pr, pc]:
            assert t.xy == t.peak_xy  # the room's edge, in the open: the maximum itself
        else:
            assert clear[r, c]  # the disk and its margin clear of what nobody has sensed
            assert np.hypot(*np.subtract(t.xy, t.peak_xy)) <= 1.5
    served = [t for t in targets if in_gap(t.peak_xy)]
    assert served and all(t.xy[0] < 3.0 for t in served)  # sensed from before the gap
    assert any(t.xy == t.peak_xy for t in targets)
    # Had the laser seen the floor under the box free (no box), the gap's maximum would be
    # stood on itself.
    floor = np.broadcast_to((X >= 3.0) & (X < 5.0) & (Y > 0.1) & (Y < 2.0), spec.shape)
    seen = Seen(floor.copy(), np.zeros(spec.shape, dtype=bool))
    lasered = entropy_targets(g, T, SonmapConfig(), planner, seen=seen)
    assert any(in_gap(t.xy) and t.xy == t.peak_xy for t in lasered)
    with pytest.raises(ConfigError):
        SonmapConfig(clear_margin_m=-0.1)

    k = Knowledge.create(spec, g, planner, frozenset({"SONMAP"}))
    k.robot_xy, k.T_world_robot = T[:2].copy(), T.copy()
    agent = SonmapAgent(k, NegotiationConfig())
    first = agent.propose()[0]
    peak = next(t.peak_xy for t in targets if t.xy == tuple(first["target_xy"]))
    item = {"proposer": "SONMAP", "key": first["key"], "target_xy": first["target_xy"]}
    agent.learn({"tried": [dict(item, reached=True)]})
    assert any(np.allclose(p, peak) for p in agent.tried)
    again = entropy_targets(g, T, SonmapConfig(), planner, np.array(agent.tried), 0.4)
    assert all(np.hypot(*np.subtract(t.peak_xy, peak)) > 0.4 for t in again)


def test_pp_moves_a_blocked_goal_to_an_open_cell_it_can_reach():
    """A goal on the face of a closed case: the nearest open cell is inside the case, an island
    PP cannot plan into; PP takes the nearest open cell the robot can reach instead."""
    from diktiometric.agents.control import PlannerAgent

    k = _free_room()
    xs, ys = k.spec.centres_xy()
    X, Y = xs[None, :], ys[:, None]
    outer = (np.abs(X - 4.0) < 0.55) & (np.abs(Y - 2.0) < 0.55)
    inner = (np.abs(X - 4.0) < 0.45) & (np.abs(Y - 2.0) < 0.45)
    k.grid.logodds[outer & ~inner] = 4.0  # the case's faces, 0.1 m thick
    pp = PlannerAgent(k)
    goal = np.array([4.0, 2.4])  # on the case's upper face, inside its inflation
    assert pp.plan_to(goal)["reachable"] is False
    got = pp.plan_to(goal, tolerance_m=0.6)
    assert got["reachable"]
    assert got["goal_xy"][1] > 2.55  # above the case, not on the island inside it


def test_stand_points_read_the_whole_grid_masks_from_windows():
    """``stand_points`` asks ``clear_stands``' masks only at the maxima and at the cells round
    them, from windows of the grid: on random grids (sonar cells unsensed, free and occupied,
    the laser's free cells and obstacles, three resolutions and radii) every answer is the
    whole-grid masks', and each stand is the nearest clear cell in sight of its maximum (by
    squared distance, row, column) found from those masks cell by cell."""
    from scipy import ndimage

    from diktiometric.planner import PlannerConfig
    from diktiometric.sonmap.occupancy import GridSpec, OccupancyGrid
    from diktiometric.sonmap.strategy import (
        Seen,
        SonmapConfig,
        _Room,
        clear_stands,
        stand_points,
    )

    rng = np.random.default_rng(7)
    for trial in range(24):
        res, radius, margin, standoff = [
            (0.05, 0.25, 0.1, 1.5),
            (0.1, 0.3, 0.0, 1.0),
            (0.03, 0.1, 0.05, 0.5),
        ][trial % 3]
        shape = tuple(int(n) for n in rng.integers(30, 90, 2))
        g = OccupancyGrid(GridSpec((0.0, 0.0), res, shape))
        blobs = ndimage.gaussian_filter(rng.random(shape), rng.uniform(0.7, 3.0))
        q = np.quantile(blobs, rng.uniform(0.2, 0.7))
        g.logodds[:] = np.where(blobs > q + 0.02, 3.0, np.where(blobs < q, -3.0, 0.0))
        seen = None
        if trial % 2:
            obstacles = rng.random(shape) < (0.01 if trial % 4 == 1 else 0.0)
            seen = Seen(rng.random(shape) < rng.uniform(0.0, 0.5), obstacles)
        planner = PlannerConfig(robot_radius_m=radius)
        config = SonmapConfig(clear_margin_m=margin, standoff_m=standoff)
        clear, open_ = clear_stands(g, margin, planner, seen)
        room = _Room(g, margin, planner, seen)
        rr, cc = np.nonzero(np.ones(shape, dtype=bool))
        assert np.array_equal(room.clear_at(rr, cc), clear[rr, cc])
        assert all(room.open_at(r, c) == open_[r, c] for r, c in zip(rr[::7], cc[::7], strict=True))
        assert room.full is None  # answered from the windows throughout

        reach = rng.random(shape) < 0.8
        rows, cols = np.nonzero(rng.random(shape) < 0.01)
        through = g.probability() < planner.occupied_thresh
        k = int(np.ceil(standoff / res))
        expected = []
        for r, c in zip(rows, cols, strict=True):
            if open_[r, c]:
                expected.append((r, c))
                continue
            best = None
            for cr, cc_ in zip(*np.nonzero(clear & reach), strict=True):
                d2 = (cr - r) ** 2 + (cc_ - c) ** 2
                if d2 > k * k or (best is not None and (d2, cr, cc_) >= best):
                    continue
                t = np.linspace(0.0, 1.0, 2 * k + 2)
                lr = np.rint(cr + (r - cr) * t).astype(int)
                lc = np.rint(cc_ + (c - cc_) * t).astype(int)
                if through[lr, lc].all():
                    best = (d2, cr, cc_)
            expected.append(None if best is None else best[1:])
        assert stand_points(g, reach, rows, cols, config, planner, seen) == expected


def test_lasmap_clearance_from_windows_is_the_clearance_maps():
    """``clearance_at_least`` decides from the laser obstacles within a few cells of the
    points what the laser layer's clearance (and obstacle distance) compared with the bound
    would: on random laser layers (obstacles, free and unknown cells, none at all) at points
    inside and outside the grid, for bounds on and between cell distances, without reading
    the layer's whole-grid maps."""
    from diktiometric.agents.laser_layer import LaserLayer
    from diktiometric.lasmap.strategy import clearance_at_least
    from diktiometric.sonmap.occupancy import GridSpec

    class Counted(LaserLayer):
        reads = 0

        def clearance_m(self, points_xy):
            Counted.reads += 1
            return super().clearance_m(points_xy)

        def obstacle_clearance_m(self, points_xy):
            Counted.reads += 1
            return super().obstacle_clearance_m(points_xy)

    rng = np.random.default_rng(3)
    for trial in range(20):
        spec = GridSpec((-1.0, 0.5), 0.05, tuple(int(n) for n in rng.integers(20, 80, 2)))
        layer = Counted(spec)
        density = 0.0 if trial % 5 == 0 else rng.uniform(0.002, 0.05)
        occupied = rng.random(spec.shape) < density
        layer.logodds[:] = np.where(occupied, 3.0, np.where(rng.random(spec.shape) < 0.7, -2, 0))
        lo, hi = (
            np.array(spec.origin_xy) - 0.3,
            np.array(spec.origin_xy) + spec.resolution_m * (np.array(spec.shape[::-1]) + 6),
        )
        points = rng.uniform(lo, hi, (200, 2))
        for min_m in (0.3, 0.25, 0.125, 0.2 * np.sqrt(2) - 0.025, 0.0):
            for known_free in (True, False):
                got = clearance_at_least(layer, points, min_m, known_free)
                if known_free:
                    expected = LaserLayer.clearance_m(layer, points) >= min_m
                else:
                    expected = LaserLayer.obstacle_clearance_m(layer, points) >= min_m
                assert np.array_equal(got, expected)
    assert Counted.reads == 0
