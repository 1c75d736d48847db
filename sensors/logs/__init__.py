"""Readers and writers of robot logs: the project's run log, CARMEN, TUM trajectories.

:func:`open_log` reads either kind of sensor log, deciding by content (not by file name), and
returns a :class:`SensorLog` (``base.py``), the interface both kinds satisfy:
a first line that is a JSON object is a run log, a first message line that starts with a CARMEN
message name (``FLASER``, ``ODOM``, ``PARAM`` ...) is a CARMEN log; gzip is undone first.
"""

from __future__ import annotations

import os
import re
import zlib
from pathlib import Path
from typing import Any

from sensors.errors import LogFormatError
from sensors.logs._source import GZIP_MAGIC
from sensors.logs.base import SensorLog
from sensors.logs.carmen import CarmenLog, read_carmen
from sensors.logs.runlog import (
    FORMAT_NAME,
    FORMAT_VERSION,
    RunLog,
    RunLogHeader,
    RunLogWriter,
    follow_run_log,
    read_run_log,
    sensor_params,
)
from sensors.logs.tum import read_tum, write_tum

_SNIFF_BYTES = 1 << 16
_CARMEN_WORD = re.compile(r"[A-Z][A-Z0-9_]*\Z")


def _head_text(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read(_SNIFF_BYTES)
    except OSError as exc:
        raise LogFormatError(str(path), None, f"cannot read: {exc.strerror or exc}") from exc
    if raw[:2] == GZIP_MAGIC:
        try:
            raw = zlib.decompressobj(wbits=31).decompress(raw, _SNIFF_BYTES)
        except zlib.error as exc:
            raise LogFormatError(str(path), None, f"corrupt gzip data: {exc}") from exc
    return raw.decode("utf-8", errors="replace")


def sniff_log(path: str | os.PathLike) -> str:
    """``"run"``, ``"carmen"`` or ``"tum"``: the kind of log file by its first lines."""
    path = Path(path)
    text = _head_text(path)
    if not text.strip():
        raise LogFormatError(str(path), None, "empty file: neither a run log nor a CARMEN log")
    if text.lstrip().startswith("{"):
        return "run"
    for line in text.splitlines():
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if _CARMEN_WORD.match(tokens[0]):
            return "carmen"
        if len(tokens) == 8:
            try:
                [float(t) for t in tokens]
                return "tum"
            except ValueError:
                pass
        break
    else:
        return "carmen"  # comments only: an empty CARMEN log
    raise LogFormatError(
        str(path), None, f"not a {FORMAT_NAME} run log nor a CARMEN log (first line: {line[:40]!r})"
    )


def open_log(path: str | os.PathLike, lenient: bool = False, **carmen_options: Any) -> SensorLog:
    """Read a run log or a CARMEN log, whichever ``path`` holds (both are ``SensorLog``s).

    ``carmen_options`` (``max_range_m``, ``reference``, ``max_backstep_s``) go to
    :func:`read_carmen` and are refused for a run log.
    """
    kind = sniff_log(path)
    if kind == "tum":
        raise LogFormatError(
            str(path), None, "a TUM trajectory, not a sensor log: read it with read_tum"
        )
    if kind == "run":
        if carmen_options:
            raise LogFormatError(
                str(path), None, f"options {sorted(carmen_options)} apply to CARMEN logs only"
            )
        return read_run_log(path, lenient=lenient)
    return read_carmen(path, lenient=lenient, **carmen_options)


__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "CarmenLog",
    "RunLog",
    "RunLogHeader",
    "RunLogWriter",
    "SensorLog",
    "follow_run_log",
    "open_log",
    "read_carmen",
    "read_run_log",
    "read_tum",
    "sensor_params",
    "sniff_log",
    "write_tum",
]
