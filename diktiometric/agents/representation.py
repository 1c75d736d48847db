"""The representation agents: LASMAP, SONMAP (paper, sections 2–4) and the FRONTIER baseline.

Each answers EXPLORER's calls of the Proposal Mechanism (``diktiometric.agents.negotiation``):

* ``call_for_proposals`` → ``proposals`` (targets from its own strategy) or a refusal;
* ``call_for_reviews`` → ``reviews`` (a consensus or a veto with a reason for every proposal);
* ``counter_request`` (its proposals vetoed) → ``proposals`` (relaxed counters) or a refusal.

and learns from the ``outcome`` EXPLORER writes on the blackboard after each round (a target
reached, a target PP could not plan to): a target tried is not proposed again, an ending
corner looked at ``max_attempts`` times is given up. Proposals travel as
:meth:`Proposal.to_body` dicts without an id (EXPLORER numbers them).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from diktiometric.agents.blackboard import Entry
from diktiometric.agents.frontier import FrontierConfig, frontier_targets
from diktiometric.agents.knowledge import CONTACT_M, Knowledge
from diktiometric.agents.negotiation import NegotiationConfig, Proposal, Review
from diktiometric.agents.queues import Message
from diktiometric.agents.scheduler import Agent
from diktiometric.lasmap.strategy import clearance_at_least, nearness, viewpoints
from diktiometric.planner import PATH_START_M, PATH_WITHIN_M, build_costmap, path_length_map
from diktiometric.sonmap.strategy import Seen, SonmapConfig, SonmapReviewer, choose_stand
from sensors.errors import ConfigError

log = logging.getLogger(__name__)

TABOO_M = 0.4  # a target within this of one tried before is not proposed again


def _mark_disk(logodds: np.ndarray, spec, xy: np.ndarray, value: float) -> None:
    xs, ys = spec.centres_xy()
    cols = np.flatnonzero(np.abs(xs - xy[0]) <= CONTACT_M)
    rows = np.flatnonzero(np.abs(ys - xy[1]) <= CONTACT_M)
    if cols.size and rows.size:
        d2 = (ys[rows][:, None] - xy[1]) ** 2 + (xs[cols][None, :] - xy[0]) ** 2
        block = logodds[np.ix_(rows, cols)]
        logodds[np.ix_(rows, cols)] = np.where(d2 <= CONTACT_M**2, value, block)


def _near_any(xy: np.ndarray, points: list[np.ndarray], radius_m: float) -> bool:
    return bool(_near_mask(np.asarray(xy, dtype=float)[None, :], points, radius_m)[0])


def _near_mask(xys: np.ndarray, points: list[np.ndarray], radius_m: float) -> np.ndarray:
    """(N,) True where a point of ``xys`` (N, 2) lies within ``radius_m`` of any of
    ``points``."""
    xys = np.asarray(xys, dtype=float).reshape(-1, 2)
    if not len(points):
        return np.zeros(len(xys), dtype=bool)
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    d = np.hypot(xys[:, None, 0] - p[None, :, 0], xys[:, None, 1] - p[None, :, 1])
    return (d <= radius_m).any(axis=1)


def _proposal_body(proposer: str, xy, preference: float, key: str, note: str, counter_to=None):
    return {
        "id": -1,
        "proposer": proposer,
        "target_xy": [float(xy[0]), float(xy[1])],
        "preference": float(np.clip(preference, 0.0, 1.0)),
        "key": key,
        "note": note,
        "counter_to": counter_to,
        "stage": 0,
    }


class RepresentationAgent(Agent):
    """What the three share: the message protocol and the memory of tried targets."""

    def __init__(self, knowledge: Knowledge, negotiation: NegotiationConfig) -> None:
        super().__init__()
        self.k = knowledge
        self.negotiation = negotiation
        self.tried: list[np.ndarray] = []
        self.proposed = 0

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "outcome")
        self.board.subscribe(self.name, "contact")

    def on_message(self, message: Message) -> None:
        body = message.body
        if message.kind == "call_for_proposals":
            props = self.propose()[: self.negotiation.max_proposals]
            self.proposed += len(props)
            if props:
                self.reply(message, "proposals", {"round": body["round"], "proposals": props})
            else:
                self.refuse(message, self.nothing_to_propose())
        elif message.kind == "call_for_reviews":
            reviews = [self.review(Proposal.from_body(p)).to_body() for p in body["proposals"]]
            self.reply(message, "reviews", {"round": body["round"], "reviews": reviews})
        elif message.kind == "counter_request":
            counters = []
            for item in body["vetoed"]:
                c = self.counter(Proposal.from_body(item["proposal"]), item["suggestions"])
                if c is not None:
                    counters.append(c)
            if counters:
                self.reply(message, "proposals", {"round": body["round"], "proposals": counters})
            else:
                self.refuse(message, "nothing left to relax")
        else:
            super().on_message(message)

    def on_change(self, entry: Entry) -> None:
        if entry.key == "outcome":
            self.learn(entry.value)
        elif entry.key == "contact":
            self.on_contact(np.asarray(entry.value["xy"], dtype=float))

    def on_contact(self, xy: np.ndarray) -> None:
        """The robot touched an obstacle at ``xy``: the grid holds it occupied (a disk of
        ``CONTACT_M``) and PP's grid keeps it so — what SONMAP and FRONTIER do; LASMAP marks
        its laser layer."""
        _mark_disk(self.k.grid.logodds, self.k.spec, xy, self.k.grid.model.clamp_logodds)
        self.k.contacts_xy.append(np.asarray(xy, dtype=float)[:2].copy())
        self.k.version += 1  # PP's costmap is rebuilt

    # --- the strategy (subclasses) ---------------------------------------------------------
    def propose(self) -> list[dict]:
        return []

    def nothing_to_propose(self) -> str:
        return "no target"

    def review(self, proposal: Proposal) -> Review:
        return Review(proposal.proposal_id, self.name, float(proposal.preference))

    def counter(self, vetoed: Proposal, suggestions: list) -> dict | None:
        return None

    def learn(self, outcome: dict) -> None:
        for item in outcome.get("tried", ()):
            if item["proposer"] == self.name:
                self.tried.append(np.asarray(item["target_xy"], dtype=float))


@dataclass(frozen=True)
class LasmapAgentConfig:
    """``sight_m``: how far LASMAP counts an ending as in sight of a target (under the laser's
    range); ``relax_factor``: how much a counter-proposal gives up of the preference;
    ``nearness``: how LASMAP measures a target's nearness to the robot, in its viewpoints'
    preference, the order of its endings and its reviews — ``"straight"`` (the straight
    line), ``"path"`` (the cheapest path through the cells the laser has seen free, clear of
    its obstacles by PP's inflation: a viewpoint beyond a wall is as far as the way round it)
    or ``"planner"`` (the cheapest path on PP's costmap: the way the robot will drive, round
    what the sonar has not yet vouched for too)."""

    sight_m: float = 5.0
    relax_factor: float = 0.8
    nearness: str = "straight"

    def __post_init__(self) -> None:
        if self.nearness not in ("straight", "path", "planner"):
            raise ConfigError(
                f"lasmap: nearness is 'straight', 'path' or 'planner', got {self.nearness!r}"
            )


class LasmapAgent(RepresentationAgent):
    """LASMAP: proposes positions from which open chains can be closed (2.C); reviews
    targets by how many open endings they bring in sight and how near the robot they are
    (``nearness``, as its viewpoints); vetoes a target within the robot's
    radius of a boundary the laser has seen."""

    name = "LASMAP"

    def __init__(self, knowledge, negotiation, config: LasmapAgentConfig = LasmapAgentConfig()):
        super().__init__(knowledge, negotiation)
        self.config = config
        self.failed: dict[str, int] = {}
        self._travel: tuple[int, np.ndarray] | None = None  # (knowledge version, metres)

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "laser")

    def on_change(self, entry: Entry) -> None:
        if entry.key == "laser":
            # The cycle step has modelled and located the view; LASMAP adds it to its chains
            # and its free space, both on the grid at the grid's pose (the true pose in
            # simulation, as the cycle fuses the sonar: see the runner's note on frames).
            sensed = self.board.value("sensed")
            obs, view = sensed["obs"], sensed["view"]
            T_grid = sensed["T_grid_robot"]
            self.k.laser.update(T_grid, obs.scan)
            if view is not None:
                self.k.chains.add_view(view, T_grid)
            self.write(
                "place",
                {
                    "index": sensed["index"],
                    "place_id": sensed["place_id"],
                    "T_place_robot": sensed["T_place_robot"],
                    "open_endings": len(self.k.chains.pending()),
                },
            )
        else:
            super().on_change(entry)

    def on_contact(self, xy: np.ndarray) -> None:
        _mark_disk(self.k.laser.logodds, self.k.spec, xy, self.k.laser.config.clamp)
        self.k.laser.invalidate()
        self.k.version += 1

    def _travel_m(self, xys: np.ndarray) -> np.ndarray:
        """The robot's travel [m] to each of ``xys`` (N, 2): the straight line, or the
        cheapest path through what the laser has seen free (nearness ``"path"``) or on PP's
        costmap (``"planner"``) — one Dijkstra from the robot per state of the knowledge; inf
        where there is no way."""
        xys = np.asarray(xys, dtype=float).reshape(-1, 2)
        if self.config.nearness == "straight":
            return np.hypot(*(xys - self.k.robot_xy).T)
        k = self.k
        if self._travel is None or self._travel[0] != k.version:
            if self.config.nearness == "planner":
                costmap = k.costmap()
            else:
                laser = k.laser
                p = np.where(laser.occupied(), 1.0, 0.5)
                # What the laser saw free, its beams' gaps closed as PP closes them (none
                # when PP does not use the laser: laser_gap_cells None).
                p = np.where(laser.seen_free(k.laser_gap_cells or 0) & ~laser.occupied(), 0.0, p)
                costmap = build_costmap(p, k.spec, k.planner)
            self._travel = (k.version, path_length_map(costmap, k.robot_xy))
        return k.spec.sample(self._travel[1], xys)

    def _candidates(self, ending):
        travel = None if self.config.nearness == "straight" else self._travel_m
        cands = viewpoints(ending, self.k.laser, self.k.robot_xy, self.k.chains.config, travel)
        if not cands:
            return []
        taboo = _near_mask(np.array([xy for xy, _ in cands]), self.tried, TABOO_M)
        return [c for c, t in zip(cands, taboo, strict=True) if not t]

    def propose(self) -> list[dict]:
        """The best viewpoint of each of the ``max_proposals`` open endings nearest the
        robot: in a straight line, or (nearness by path) by the travel to that viewpoint."""
        robot = self.k.robot_xy
        pending = sorted(
            self.k.chains.pending(),
            key=lambda e: (float(np.hypot(*(e.xy - robot))), e.view, e.corner_id),
        )
        n = self.negotiation.max_proposals
        by_path = self.config.nearness != "straight"
        # A viewpoint lies within the outer ring of its ending, and a path's length is no
        # shorter than the straight line less its slack (path_length_map reads it within
        # PATH_WITHIN_M of the target, from an open cell within PATH_START_M of the robot):
        # past this the endings cannot be nearer by path.
        slack_m = PATH_WITHIN_M * math.sqrt(2) + PATH_START_M + self.k.spec.resolution_m
        ring_m = max(self.k.chains.config.view_distances_m) + slack_m
        found = []  # (travel, order, body)
        for i, e in enumerate(pending):
            if len(found) >= n and (
                not by_path or float(np.hypot(*(e.xy - robot))) - ring_m > found[n - 1][0]
            ):
                break
            cands = self._candidates(e)
            if not cands:
                continue
            xy, score = cands[0]
            body = _proposal_body(self.name, xy, score, e.key, f"{e.reason} ending")
            found.append((float(self._travel_m(xy)[0]) if by_path else 0.0, i, body))
            found.sort(key=lambda f: f[:2])
        return [body for _, _, body in found[:n]]

    def nothing_to_propose(self) -> str:
        if self.k.chains.n_corners_seen == 0:
            return "no corners seen"
        return "every reachable chain closed"

    def review(self, proposal: Proposal) -> Review:
        xy = np.asarray(proposal.target_xy)
        radius = self.k.planner.robot_radius_m
        if not clearance_at_least(self.k.laser, xy[None, :], radius, known_free=False)[0]:
            return Review(
                proposal.proposal_id,
                self.name,
                0.0,
                "within the robot's radius of a boundary the laser has seen",
                self._clear_near(xy),
            )
        if proposal.proposer == self.name:
            return Review(proposal.proposal_id, self.name, float(proposal.preference))
        pending = self.k.chains.pending()
        near = [e for e in pending if float(np.hypot(*(e.xy - xy))) <= self.config.sight_m]
        seen = 0  # endings in sight, up to three (the score's cap)
        for e in near:
            seen += bool(self.k.laser.in_sight(xy[None, :], e.xy, 0.15)[0])
            if seen == 3:
                break
        # As for its own viewpoints, LASMAP prefers what lies near the robot.
        near_robot = nearness(float(self._travel_m(xy)[0]))
        return Review(
            proposal.proposal_id, self.name, (0.2 + 0.8 * min(1.0, seen / 3.0)) * near_robot
        )

    def _clear_near(self, xy: np.ndarray) -> tuple[float, float] | None:
        for r in (0.3, 0.5, 0.8):
            phi = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
            ring = xy + r * np.column_stack([np.cos(phi), np.sin(phi)])
            ok = clearance_at_least(self.k.laser, ring, self.k.chains.config.clearance_m)
            if ok.any():
                p = ring[int(np.flatnonzero(ok)[0])]
                return (float(p[0]), float(p[1]))
        return None

    def counter(self, vetoed: Proposal, suggestions: list) -> dict | None:
        """Relax: go where a reviewer suggests if the ending is in sight from there, else to
        the next viewpoint of the same ending; at ``relax_factor`` of the preference."""
        e = self.k.chains.find(vetoed.key)
        if e is None:
            return None
        self.tried.append(np.asarray(vetoed.target_xy))
        pref = vetoed.preference * self.config.relax_factor
        for s in suggestions:
            s = np.asarray(s, dtype=float)
            close = float(np.hypot(*(s - e.xy))) <= self.config.sight_m
            if (
                close
                and not _near_any(s, self.tried, TABOO_M)
                and self.k.laser.in_sight(s[None, :], e.xy, 0.15)[0]
            ):
                return _proposal_body(
                    self.name, s, pref, e.key, "counter: reviewer's suggestion", vetoed.proposal_id
                )
        for xy, _ in self._candidates(e):
            return _proposal_body(
                self.name, xy, pref, e.key, "counter: next viewpoint", vetoed.proposal_id
            )
        return None

    def learn(self, outcome: dict) -> None:
        super().learn(outcome)
        for item in outcome.get("tried", ()):
            if item["proposer"] != self.name:
                continue
            e = self.k.chains.find(item["key"])
            if e is None:
                continue
            if item.get("reached"):
                self.k.chains.record_attempt(e)
            else:
                self.failed[item["key"]] = self.failed.get(item["key"], 0) + 1
                if self.failed[item["key"]] >= 3:
                    self.k.chains.record_attempt(e)
                    self.failed[item["key"]] = 0


class SonmapAgent(RepresentationAgent):
    """SONMAP: proposes the maxima of the cell entropy a visit can reduce (section 3, wrapping
    ``diktiometric.sonmap.strategy.entropy_targets``); reviews with
    ``review_proposal`` (veto: occupied, too near an obstacle, cut off), its consensus
    weighted by the information gain at the target. A target is where the robot stands to
    sense a maximum (``stand_points``: the laser's free cells and obstacles count beside the
    sonar's), and a stand tried counts its maximum as tried.

    It counts, per cell, the sensings that brought the cell evidence (its log-odds moved);
    a cell still unobserved after ``settle_readings`` of them is one the sonar cannot settle,
    and is no reason to go anywhere."""

    name = "SONMAP"

    def __init__(self, knowledge, negotiation, config: SonmapConfig = SonmapConfig()):
        super().__init__(knowledge, negotiation)
        self.config = config
        self._reach = None
        self._stood = None
        self._review = None
        self._grid_costmap = None
        self._travel: tuple[int, np.ndarray] | None = None  # (knowledge version, metres)
        self._peaks: dict[str, np.ndarray] = {}  # proposal key -> the maximum it serves
        self.readings = np.zeros(knowledge.spec.shape, dtype=np.int32)
        self._last_logodds = knowledge.grid.logodds.copy()

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "sonar")

    def on_change(self, entry: Entry) -> None:
        if entry.key == "sonar":
            grid = self.k.grid
            self.readings += grid.logodds != self._last_logodds
            self._last_logodds = grid.logodds.copy()
            self.write(
                "grid",
                {
                    "index": entry.value["index"],
                    "updates": grid.n_updates,
                    "observed": int(grid.observed().sum()),
                },
            )
        else:
            super().on_change(entry)

    def _T_standing(self) -> np.ndarray:
        """The robot's pose for the grid's reachability: moved to the nearest open cell when
        the grid's costmap holds its own cell blocked (else nothing would be reachable). The
        costmap is built once per state of the knowledge, unpriced: only its blocked cells
        are read here (SONMAP's travel by path prices it, once per state, for its Dijkstra)."""
        k = self.k
        if self._grid_costmap is None or self._grid_costmap[0] != k.version:
            cm = build_costmap(k.grid.probability(), k.spec, k.planner, priced=False)
            self._grid_costmap = (k.version, cm)
        xy = k.standing(self._grid_costmap[1])
        return np.array([xy[0], xy[1], k.T_world_robot[2]])

    def _gain_map(self) -> tuple[np.ndarray, float]:
        """The information gain of every cell: the entropy a visit can reduce within
        ``gain_radius_m`` (as SONMAP's own targets are scored, from the same cells), and its
        maximum."""
        self._stand()
        return self._stood[1].gain, self._stood[2]

    def unsettled(self) -> np.ndarray:
        """The cells the sonar has had ``settle_readings`` sensings of that it has still not
        observed (evidence within ±0.5 log-odds): a visit will not settle them."""
        return ~self.k.grid.observed() & (self.readings >= self.config.settle_readings)

    def _stand(self, fresh: bool = False) -> tuple[np.ndarray, list]:
        """Where SONMAP stands and its entropy targets there (``choose_stand``: the cells it
        has observed free, else the planner's free cells), once per state of the knowledge
        and of the targets tried (``fresh``: computed anew, as every call for proposals)."""
        key = (self.k.version, len(self.tried))
        if fresh or self._stood is None or self._stood[0] != key:
            stand = choose_stand(
                self.k.grid,
                self._T_standing(),
                self.config,
                self.k.planner,
                avoid_xy=np.array(self.tried).reshape(-1, 2),
                avoid_m=TABOO_M,
                unsettled=self.unsettled(),
                seen=self._laser_seen(),
            )
            self._stood = (key, stand, float(max(stand.gain.max(), 1e-9)))
            self._reach = None
        return self._stood[1].reach, self._stood[1].targets

    def _laser_seen(self) -> Seen | None:
        """The laser's free cells and obstacles, where the robot may stand beside the sonar's
        free cells (None without LASMAP: the sonar alone)."""
        if "LASMAP" not in self.k.members:
            return None
        return Seen(self.k.laser.known_free(), self.k.laser.occupied())

    def propose(self) -> list[dict]:
        targets = self._stand(fresh=True)[1]
        if not targets:
            return []
        worth = [t.gain_bits * self._travel_discount(np.asarray(t.xy)) for t in targets]
        best = max(worth) or 1.0  # 0: no known way to any (travel "path")
        order = sorted(range(len(targets)), key=lambda i: -worth[i])  # stable: ties by gain
        bodies, self._peaks = [], {}
        for i in order:
            t = targets[i]
            key = f"entropy {t.xy[0]:.2f},{t.xy[1]:.2f}"
            note = f"entropy {t.entropy_bits:.2f} bit, gain {t.gain_bits:.0f} bit"
            if t.peak_xy is not None and t.peak_xy != t.xy:
                self._peaks[key] = np.asarray(t.peak_xy, dtype=float)
                note += f", maximum at {t.peak_xy[0]:.2f},{t.peak_xy[1]:.2f}"
            bodies.append(_proposal_body(self.name, t.xy, worth[i] / best, key, note))
        return bodies

    def learn(self, outcome: dict) -> None:
        # A stand point tried is tried for the maximum it served as well: the next one beside
        # that maximum is sought, not the same maximum from another stand.
        super().learn(outcome)
        for item in outcome.get("tried", ()):
            if item["proposer"] == self.name and item["key"] in self._peaks:
                self.tried.append(self._peaks[item["key"]])

    def _travel_discount(self, xy: np.ndarray) -> float:
        """1 / (1 + d / travel_scale_m), d the robot's travel to ``xy``: the straight line,
        or (``travel`` "path") the cheapest path through the cells the grid holds free (one
        Dijkstra from the robot per state of the knowledge); 1 without a scale: the paper's
        maxima, by gain alone."""
        scale = self.config.travel_scale_m
        if scale is None:
            return 1.0
        if self.config.travel == "straight":
            return 1.0 / (1.0 + float(np.hypot(*(xy - self.k.robot_xy))) / scale)
        k = self.k
        if self._travel is None or self._travel[0] != k.version:
            self._T_standing()  # the grid's costmap of this state
            self._travel = (k.version, path_length_map(self._grid_costmap[1], k.robot_xy))
        (d,) = k.spec.sample(self._travel[1], xy)
        return 1.0 / (1.0 + float(d) / scale)

    def nothing_to_propose(self) -> str:
        return "reachable entropy low"

    def _known_reach(self) -> np.ndarray:
        """The cells SONMAP stands on (``_stand``: what its own targets are drawn from)."""
        return self._stand()[0]

    def _suggestion(self, r: int, c: int) -> tuple[float, float] | None:
        """The cell SONMAP stands on nearest to cell (r, c), at least ``TABOO_M`` from the
        targets tried before (its suggestion for a target it cannot vouch for; a tried one
        would only be given up again); None when it stands nowhere. The distance transform
        behind it is built once per state of the knowledge and of the targets tried, when a
        review first needs it."""
        reach = self._known_reach()
        if not reach.any():
            return None
        key = (self.k.version, len(self.tried))
        if self._reach is None or self._reach[0] != key:
            from scipy import ndimage

            offer = reach
            if self.tried:
                offer = reach & ~self.k.spec.cells_near(np.array(self.tried), TABOO_M)
                offer = offer if offer.any() else reach
            _, (ri, ci) = ndimage.distance_transform_edt(~offer, return_indices=True)
            self._reach = (key, ri, ci)
        _, ri, ci = self._reach
        x, y = self.k.spec.centre_of(np.array([ri[r, c]]), np.array([ci[r, c]]))[0]
        return (float(x), float(y))

    def _reviewer(self) -> SonmapReviewer:
        """The grid's reviewer, built once per state of the knowledge (every proposal of a
        round is reviewed against the same grid and standing pose)."""
        if self._review is None or self._review[0] != self.k.version:
            reviewer = SonmapReviewer(
                self.k.grid,
                self._T_standing(),
                self.k.planner,
                clear_of_known=self.config.review_clear_of_known,
            )
            self._review = (self.k.version, reviewer)
        return self._review[1]

    def review(self, proposal: Proposal) -> Review:
        target = np.asarray(proposal.target_xy)
        rev = self._reviewer().review(target)
        if not rev.accept:
            return Review(proposal.proposal_id, self.name, 0.0, rev.reason, rev.counter_xy)
        # review_proposal lets unknown cells pass (SONMAP objects to what it knows is in the
        # way); SONMAP also vetoes a target it cannot vouch for — not reachable through cells
        # it knows free — and suggests the nearest one it can.
        reach = self._known_reach()
        (r,), (c,) = self.k.spec.cell_of(target)
        if not reach[r, c]:
            return Review(
                proposal.proposal_id,
                self.name,
                0.0,
                "not reachable through cells the occupancy grid knows free",
                self._suggestion(r, c),
            )
        gain, best = self._gain_map()
        (r,), (c,) = self.k.spec.cell_of(np.asarray(proposal.target_xy))
        g = float(gain[r, c]) / best * self._travel_discount(np.asarray(proposal.target_xy))
        return Review(
            proposal.proposal_id, self.name, float(np.clip(rev.consensus * (0.5 + 0.5 * g), 0, 1))
        )

    def counter(self, vetoed: Proposal, suggestions: list) -> dict | None:
        self.tried.append(np.asarray(vetoed.target_xy))
        for s in suggestions:
            s = np.asarray(s, dtype=float)
            rev = self._reviewer().review(s)
            reach = self._known_reach()
            (r,), (c,) = self.k.spec.cell_of(s)
            if rev.accept and reach[r, c] and not _near_any(s, self.tried, TABOO_M):
                return _proposal_body(
                    self.name,
                    s,
                    vetoed.preference * 0.8,
                    vetoed.key,
                    "counter: reviewer's suggestion",
                    vetoed.proposal_id,
                )
        return None


class FrontierAgent(RepresentationAgent):
    """The nearest-frontier baseline (Yamauchi 1997) as a proposer: frontier targets on PP's
    costmap, nearest first; it reviews only by its own preference (nearness)."""

    name = "FRONTIER"

    def __init__(self, knowledge, negotiation, config: FrontierConfig = FrontierConfig()):
        super().__init__(knowledge, negotiation)
        self.config = config

    def propose(self) -> list[dict]:
        cm = self.k.costmap()
        targets = frontier_targets(
            self.k.grid.logodds,
            cm,
            self.k.standing(cm),
            self.config,
            avoid_xy=np.array(self.tried).reshape(-1, 2),
            avoid_m=TABOO_M,
        )
        out = []
        for t in targets:
            if _near_any(np.asarray(t.xy), self.tried, TABOO_M):
                continue
            out.append(
                _proposal_body(
                    self.name,
                    t.xy,
                    1.0 / (1.0 + t.path_m / 5.0),
                    f"frontier {t.xy[0]:.2f},{t.xy[1]:.2f}",
                    f"{t.cells} frontier cells",
                )
            )
        return out

    def nothing_to_propose(self) -> str:
        return "no frontier left"


__all__ = ["FrontierAgent", "LasmapAgent", "LasmapAgentConfig", "SonmapAgent"]
