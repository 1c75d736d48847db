"""What every sensor log read back offers, whatever its format: ``SensorLog``.

A run log (``runlog.RunLog``) and a CARMEN log (``carmen.CarmenLog``) both satisfy it, so code
that replays a log asks it, not its class: ``source`` names the format, ``world`` the simulated
world it was recorded in (None for a real robot's log), ``metadata`` holds what the file says
about itself (the run log's header, CARMEN's PARAMs and the reader's choices).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Protocol, runtime_checkable

from sensors.types import Observation


@runtime_checkable
class SensorLog(Protocol):
    """A sensor log read back: its observations in file order and what it says of itself."""

    path: Path
    observations: list[Observation]
    skipped: int  # lines not used (bad lines of a lenient read, a partial tail)
    problems: list[str]  # why, one "file:line: reason" each

    @property
    def source(self) -> str:
        """The format, for people: ``"run log"`` or ``"CARMEN log"``."""
        ...

    @property
    def world(self) -> str | None:
        """The simulated world's name or file the log was recorded in; None for a real log."""
        ...

    @property
    def metadata(self) -> dict:
        """What the file says about itself, as plain JSON-able data."""
        ...

    def __iter__(self) -> Iterator[Observation]: ...

    def __len__(self) -> int: ...


__all__ = ["SensorLog"]
