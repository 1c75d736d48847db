"""One-to-one message queues between agents (DAAR, paper section 4.1).

Agents never hold references to each other: they address messages by name through a
:class:`Bus`, which numbers every message and hands it to a :class:`Transport`. The transport
is the only part that knows where queues live. :class:`InProcessTransport` keeps them in this
process, one FIFO per (sender, receiver) pair; a transport over a middleware (Zenoh, which
ROS 2 also uses) would implement the same three methods with one key expression per pair
(``daar/{receiver}/{sender}``) and carry :meth:`Message.to_record` as its payload, without
touching the agents.

A message's ``body`` is plain data (numbers, strings, lists, dicts, numpy arrays and the
frozen dataclasses of ``sensors.types``), never an object with behaviour.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sensors.errors import ConfigError

BROADCAST = "*"


@dataclass(frozen=True)
class Message:
    """One message. ``seq`` is the architecture-wide event number (orders delivery);
    ``reply_to`` is the ``seq`` of the message this one answers (None if none)."""

    seq: int
    sender: str
    receiver: str
    kind: str
    body: Mapping[str, Any] = field(default_factory=dict)
    reply_to: int | None = None

    def to_record(self, plain_body: Any = None) -> dict:
        """The message as JSON-able plain data (for the run log and for a wire transport);
        ``plain_body``: ``plain(self.body)`` made before (a broadcast's messages share it)."""
        return {
            "seq": self.seq,
            "sender": self.sender,
            "receiver": self.receiver,
            "msg": self.kind,
            "reply_to": self.reply_to,
            "body": plain(self.body) if plain_body is None else plain_body,
        }


def plain(value: Any, max_items: int = 64) -> Any:
    """``value`` as JSON-able data: arrays as lists (long ones summarised by shape), floats
    that JSON cannot hold (NaN, inf) as strings, dataclasses by type and index."""
    if value is None or isinstance(value, bool | int | str):
        return value
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if np.isfinite(v) else str(v)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        if value.size > max_items:
            return {"array": list(value.shape)}
        return plain(value.tolist(), max_items)
    if isinstance(value, Mapping):
        return {str(k): plain(v, max_items) for k, v in value.items()}
    if isinstance(value, list | tuple):
        if len(value) > max_items:
            return {"items": len(value)}
        return [plain(v, max_items) for v in value]
    index = getattr(value, "index", None)
    out = {"type": type(value).__name__}
    if isinstance(index, int | np.integer):
        out["index"] = int(index)
    return out


class Transport(Protocol):
    """Where queued messages live. One FIFO per (sender, receiver) pair; ``receive`` takes
    the oldest message (lowest ``seq``) across the receiver's queues."""

    def send(self, message: Message) -> None: ...

    def next_seq(self, receiver: str) -> int | None:
        """The ``seq`` of the oldest message waiting for ``receiver`` (None if none)."""

    def receive(self, receiver: str) -> Message | None: ...


class InProcessTransport:
    """Queues in this process (deterministic: delivery in ``seq`` order)."""

    def __init__(self) -> None:
        self._queues: dict[str, dict[str, deque[Message]]] = {}

    def send(self, message: Message) -> None:
        self._queues.setdefault(message.receiver, {}).setdefault(message.sender, deque()).append(
            message
        )

    def next_seq(self, receiver: str) -> int | None:
        heads = [q[0].seq for q in self._queues.get(receiver, {}).values() if q]
        return min(heads) if heads else None

    def receive(self, receiver: str) -> Message | None:
        queues = [q for q in self._queues.get(receiver, {}).values() if q]
        if not queues:
            return None
        return min(queues, key=lambda q: q[0].seq).popleft()

    def pending(self) -> int:
        return sum(len(q) for by_sender in self._queues.values() for q in by_sender.values())


class Bus:
    """What agents send through: names, numbers and records every message.

    ``members`` are the agents registered with the architecture; a message to
    :data:`BROADCAST` is sent as one message to each member but the sender (a call to the
    architecture for collaboration: the sender does not know who will answer).
    """

    def __init__(
        self,
        transport: Transport,
        next_event: Callable[[], int],
        record: Callable[[dict], None] | None = None,
    ) -> None:
        self.transport = transport
        self._next_event = next_event
        self._record = record
        self.members: list[str] = []
        self.sent = 0

    def register(self, name: str) -> None:
        if not name or name == BROADCAST or name in self.members:
            raise ConfigError(f"agents: bad or duplicate agent name {name!r}")
        self.members.append(name)

    def send(
        self,
        sender: str,
        receiver: str,
        kind: str,
        body: Mapping[str, Any] | None = None,
        reply_to: int | None = None,
    ) -> list[Message]:
        """Queue a message (or one per member for :data:`BROADCAST`); returns what was sent."""
        if receiver == BROADCAST:
            receivers = [m for m in self.members if m != sender]
        elif receiver in self.members:
            receivers = [receiver]
        else:
            raise ConfigError(f"agents: {sender} sent {kind!r} to unknown agent {receiver!r}")
        out = []
        recorded = None  # the body as plain data, made once for all receivers
        for r in receivers:
            msg = Message(self._next_event(), sender, r, kind, dict(body or {}), reply_to)
            self.transport.send(msg)
            if self._record is not None:
                if recorded is None:
                    recorded = plain(msg.body)
                self._record({"kind": "message", **msg.to_record(recorded)})
            self.sent += 1
            out.append(msg)
        return out


__all__ = ["BROADCAST", "Bus", "InProcessTransport", "Message", "Transport", "plain"]
