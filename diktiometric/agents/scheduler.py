"""The architecture that holds the agents, and its deterministic scheduler (one process).

:class:`Architecture` owns the blackboard, the bus and the agents. Its scheduler delivers, one
at a time, the oldest pending event of any agent — a message or a blackboard notification,
both numbered by one counter — so the order of everything is fixed by the order of the
writes and sends: the same seed gives the same run, byte for byte. When no event is pending,
every agent with an activity under way (:meth:`Agent.busy`, e.g. MOVE driving) advances it
by one step, in registration order; when none is busy either, the architecture is quiescent.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable, Mapping
from typing import Any

from diktiometric.agents.blackboard import Blackboard, Entry
from diktiometric.agents.queues import Bus, InProcessTransport, Message, Transport
from sensors.errors import ConfigError

log = logging.getLogger(__name__)


class Agent:
    """An agent of the architecture. Subclasses react to messages (:meth:`on_message`) and to
    blackboard writes they subscribed to (:meth:`on_change`); an agent with an activity that
    spans many steps reports :meth:`busy` and advances it in :meth:`tick`.

    The default answer to a request an agent cannot help with is a refusal
    (:meth:`refuse`): DAAR's agents do not know in advance who can help."""

    name: str = "AGENT"

    def __init__(self) -> None:
        self.arch: Architecture | None = None

    # --- wiring -----------------------------------------------------------------------------
    def attach(self, arch: Architecture) -> None:
        self.arch = arch

    @property
    def board(self) -> Blackboard:
        return self.arch.blackboard

    def send(
        self, receiver: str, kind: str, body: Mapping[str, Any] | None = None, reply_to=None
    ) -> list[Message]:
        return self.arch.bus.send(self.name, receiver, kind, body, reply_to)

    def reply(self, to: Message, kind: str, body: Mapping[str, Any] | None = None) -> None:
        self.send(to.sender, kind, body, reply_to=to.seq)

    def refuse(self, to: Message, reason: str = "not my capability") -> None:
        self.reply(to, "refusal", {"request": to.kind, "reason": reason})

    def write(self, key: str, value: Any) -> Entry:
        return self.board.write(key, value, self.name)

    # --- behaviour --------------------------------------------------------------------------
    def on_message(self, message: Message) -> None:
        if message.reply_to is None:  # a request: refuse it; never answer an answer
            self.refuse(message)

    def on_change(self, entry: Entry) -> None:
        pass

    def busy(self) -> bool:
        return False

    def tick(self) -> None:
        pass


class Architecture:
    """Blackboard + bus + agents, and the scheduler that runs them."""

    def __init__(
        self,
        record: Callable[[dict], None] | None = None,
        transport: Transport | None = None,
    ) -> None:
        counter = itertools.count(1)
        self._next = lambda: next(counter)
        self.blackboard = Blackboard(self._next, record)
        self.bus = Bus(transport or InProcessTransport(), self._next, record)
        self.agents: list[Agent] = []
        self.events = 0
        self.stopped = False

    def add(self, agent: Agent) -> Agent:
        self.bus.register(agent.name)
        self.agents.append(agent)
        agent.attach(self)
        return agent

    def agent(self, name: str) -> Agent:
        for a in self.agents:
            if a.name == name:
                return a
        raise ConfigError(f"agents: no agent named {name!r}")

    def stop(self) -> None:
        """Ask the scheduler to return after the event being handled."""
        self.stopped = True

    def step(self) -> bool:
        """Deliver the oldest pending event; if none, advance busy agents one step each.
        Returns False when the architecture is quiescent (nothing pending, nobody busy)."""
        best: tuple[int, int, Agent] | None = None
        transport = self.bus.transport
        for agent in self.agents:
            for source, seq in (
                (0, transport.next_seq(agent.name)),
                (1, self.blackboard.next_seq(agent.name)),
            ):
                if seq is not None and (best is None or seq < best[0]):
                    best = (seq, source, agent)
        if best is not None:
            _, source, agent = best
            self.events += 1
            if source == 0:
                agent.on_message(transport.receive(agent.name))
            else:
                agent.on_change(self.blackboard.take(agent.name))
            return True
        ticked = False
        for agent in self.agents:
            if agent.busy():
                agent.tick()
                ticked = True
        return ticked

    def run(self, max_events: int | None = None) -> int:
        """Run until quiescent, stopped, or ``max_events`` steps; returns the steps taken."""
        self.stopped = False
        n = 0
        while not self.stopped and (max_events is None or n < max_events):
            if not self.step():
                break
            n += 1
        return n


__all__ = ["Agent", "Architecture"]
