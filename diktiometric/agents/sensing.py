"""LASER and SONAR (the multi-sensor system) and GUIEX (the user interface), section 4.1.

After every sensing MOVE writes ``sensed`` (the observation and what the cycle step made of
it). LASER and SONAR publish their device's reading of it as the blackboard's current
sensor readings (``laser``, ``sonar``); the representation agents subscribe to those. GUIEX
subscribes to the readings, the grid, the negotiation rounds and the activity, and hands them
to the visualisation sink (``diktiometric.sink``); it also shows every agent message.
"""

from __future__ import annotations

from diktiometric.agents.blackboard import Entry
from diktiometric.agents.scheduler import Agent
from diktiometric.sink import NullSink, Sink, log_local_view, log_observation, send_grid


class LaserAgent(Agent):
    name = "LASER"

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "sensed")

    def on_change(self, entry: Entry) -> None:
        obs = entry.value["obs"]
        if obs.scan is not None:
            self.write("laser", {"index": obs.index, "stamp_s": obs.stamp_s, "scan": obs.scan})


class SonarAgent(Agent):
    name = "SONAR"

    def attach(self, arch) -> None:
        super().attach(arch)
        self.board.subscribe(self.name, "sensed")

    def on_change(self, entry: Entry) -> None:
        obs = entry.value["obs"]
        if obs.sonar is not None:
            self.write("sonar", {"index": obs.index, "stamp_s": obs.stamp_s, "ring": obs.sonar})


class GuiexAgent(Agent):
    """GUIEX: the sink's side of the blackboard. ``grid_every``: send the grid every N
    sensings (it is the costliest thing to draw)."""

    name = "GUIEX"

    def __init__(self, sink: Sink | None, grid, grid_every: int = 10) -> None:
        super().__init__()
        self.sink = sink if sink is not None else NullSink()
        self.grid = grid
        self.grid_every = grid_every
        self._n = 0

    def attach(self, arch) -> None:
        super().attach(arch)
        for key in ("sensed", "grid", "activity", "negotiation"):
            self.board.subscribe(self.name, key)

    def on_change(self, entry: Entry) -> None:
        v = entry.value
        if entry.key == "sensed":
            log_observation(self.sink, v["obs"], cycle=v["cycle"])
            if v["view"] is not None:
                log_local_view(self.sink, v["view"])
        elif entry.key == "grid":
            self._n += 1
            if self._n % self.grid_every == 1 or self.grid_every == 1:
                send_grid(self.sink, self.grid)
        elif entry.key == "negotiation":
            self.sink.negotiation(v["round"], v["proposals"], v["chosen"], v["path_xy"])
        elif entry.key == "activity":
            self.sink.text("INFO", f"activity: {v}")

    def message(self, record: dict) -> None:
        """Every message of the architecture (the run-log hook), for the negotiation log (not
        formatted for the do-nothing sink)."""
        if record.get("kind") == "message" and type(self.sink) is not NullSink:
            body = record.get("body", {})
            text = ", ".join(f"{k}={body[k]}" for k in sorted(body) if k not in ("path_xy",))
            self.sink.agent_message(record["sender"], record["receiver"], record["msg"], text[:300])


__all__ = ["GuiexAgent", "LaserAgent", "SonarAgent"]
