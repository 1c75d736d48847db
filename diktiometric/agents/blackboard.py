"""The blackboard (DAAR, paper section 4.1): what is of global interest, read and written by
every agent — the current sensor readings, the activity state, the robot's place and pose.

Each key holds its latest :class:`Entry`; every write makes a new version of that key. An
agent that subscribes to a key is notified of every later write, in write order (the
architecture-wide event number ``seq``, shared with the message queues). A middleware could
carry the same interface (``write``, ``read``, ``subscribe``, ``next_seq``, ``take``) between
processes, with the notifications as its publications.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from diktiometric.agents.queues import plain


@dataclass(frozen=True)
class Entry:
    """One version of a key: its value, who wrote it, and when (``seq``)."""

    key: str
    value: Any
    version: int
    writer: str
    seq: int


class Blackboard:
    def __init__(
        self, next_event: Callable[[], int], record: Callable[[dict], None] | None = None
    ) -> None:
        self._next_event = next_event
        self._record = record
        self._entries: dict[str, Entry] = {}
        self._subscribers: dict[str, list[str]] = {}
        self._notes: dict[str, deque[Entry]] = {}
        self.writes = 0

    def write(self, key: str, value: Any, writer: str) -> Entry:
        old = self._entries.get(key)
        entry = Entry(key, value, 1 if old is None else old.version + 1, writer, self._next_event())
        self._entries[key] = entry
        self.writes += 1
        if self._record is not None:
            self._record(
                {
                    "kind": "blackboard",
                    "seq": entry.seq,
                    "key": key,
                    "version": entry.version,
                    "writer": writer,
                    "value": plain(value),
                }
            )
        for agent in self._subscribers.get(key, ()):
            if agent != writer:
                self._notes.setdefault(agent, deque()).append(entry)
        return entry

    def read(self, key: str) -> Entry | None:
        return self._entries.get(key)

    def value(self, key: str, default: Any = None) -> Any:
        entry = self._entries.get(key)
        return default if entry is None else entry.value

    def version(self, key: str) -> int:
        entry = self._entries.get(key)
        return 0 if entry is None else entry.version

    def subscribe(self, agent: str, key: str) -> None:
        subs = self._subscribers.setdefault(key, [])
        if agent not in subs:
            subs.append(agent)

    def next_seq(self, agent: str) -> int | None:
        """The ``seq`` of the oldest notification waiting for ``agent`` (None if none)."""
        notes = self._notes.get(agent)
        return notes[0].seq if notes else None

    def take(self, agent: str) -> Entry | None:
        notes = self._notes.get(agent)
        return notes.popleft() if notes else None


__all__ = ["Blackboard", "Entry"]
