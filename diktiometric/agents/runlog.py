"""The agents' run log: every message and every blackboard write, one JSON object a line.

Beside the sensors' run log (``run.jsonl``, ``sensors.logs.runlog``), which holds the
observations, ``agents.jsonl`` holds what the agents said and wrote::

    {"format": "diktiometric-agents", "version": 1, "created": ..., "extra": {...}}
    {"kind": "message", "seq": 7, "sender": "EXPLORER", "receiver": "LASMAP",
     "msg": "call_for_proposals", "reply_to": null, "body": {...}}
    {"kind": "blackboard", "seq": 9, "key": "activity", "version": 3, "writer": "EXPLORER",
     "value": ...}
    ...
    {"kind": "end", "records": N}

Each line is written with one ``write`` and flushed, so a run stopped part-way (Ctrl-C, a
crash) leaves every line but the one being written; :func:`read_agent_log` reads such a log
and reports its partial tail instead of failing.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path

from sensors.errors import LogFormatError

FORMAT_NAME = "diktiometric-agents"
FORMAT_VERSION = 1


class AgentLogWriter:
    def __init__(self, path: str | Path, extra: dict | None = None) -> None:
        self.path = Path(path)
        self._file = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 (closed in close())
        self.records = 0
        self._write(
            {
                "format": FORMAT_NAME,
                "version": FORMAT_VERSION,
                "created": datetime.now(UTC).isoformat(timespec="seconds"),
                "extra": extra or {},
            }
        )

    def _write(self, obj: dict) -> None:
        self._file.write(json.dumps(obj, separators=(",", ":"), allow_nan=False) + "\n")
        self._file.flush()

    def __call__(self, record: dict) -> None:
        self._write(record)
        self.records += 1

    def close(self) -> None:
        if not self._file.closed:
            self._write({"kind": "end", "records": self.records})
            self._file.close()

    def __enter__(self) -> AgentLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_agent_log(path: str | Path) -> tuple[dict, list[dict], bool]:
    """``(header, records, complete)``: ``complete`` is False when the log has no end record
    (a run stopped part-way); a last line cut short is dropped. Any other bad line is a
    :class:`LogFormatError` naming file:line."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    tail_cut = not text.endswith("\n")
    if tail_cut:
        lines = lines[:-1]
    elif lines and lines[-1] == "":
        lines = lines[:-1]
    if not lines:
        raise LogFormatError(f"{path}: empty agent log")
    records = []
    header = None
    for k, line in enumerate(lines, start=1):
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise LogFormatError(f"{path}:{k}: not JSON ({exc.msg})") from None
        if k == 1:
            if obj.get("format") != FORMAT_NAME:
                raise LogFormatError(f"{path}:1: not a {FORMAT_NAME} log")
            header = obj
            continue
        records.append(obj)
    complete = bool(records) and records[-1].get("kind") == "end"
    if complete:
        records = records[:-1]
    return header, records, complete


__all__ = ["AgentLogWriter", "read_agent_log"]
