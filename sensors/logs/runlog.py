"""The project's own run log: a versioned header, then one JSON record a line.

Layout (every line is one JSON object, UTF-8, ``\\n``-terminated; see ``docs/logs.md``)::

    {"format": "diktiometric-run", "version": 1, "created": ..., "world": ..., "seed": ...,
     "sensors": {...}, "extra": {...}}                                     # line 1: header
    {"kind": "laser_geometry", "id": 0, "angles_rad": [...], "max_range_m": ...,
     "range_sigma_m": ..., "angle_sigma_rad": ..., "T_robot_sensor": [x, y, theta]}
    {"kind": "sonar_geometry", "id": 0, "angles_rad": [...], "offsets_robot_xy": [[x, y], ...],
     "max_range_m": ..., "half_angle_rad": ..., "range_sigma_m": ...}
    {"kind": "obs", "index": 0, "stamp_s": ..., "odom": [x, y, theta],
     "laser": {"geometry": 0, "ranges_m": [r, null, ...]} | null,
     "sonar": {"geometry": 0, "ranges_m": [...]} | null, "true_pose": [x, y, theta] | null}
    ...
    {"kind": "message", "seq": 7, "sender": "EXPLORER", "receiver": "LASMAP",
     "msg": "call_for_proposals", "reply_to": null, "body": {...}}          # version 2 on
    {"kind": "blackboard", "seq": 9, "key": "activity", "version": 3, "writer": "EXPLORER",
     "value": ...}                                                          # version 2 on
    ...
    {"kind": "end", "observations": N, "events": M}                        # written by close()

Version 2 adds the *event* records: the messages the agents send and the blackboard writes
(``diktiometric.agents``), in the order they happened among the observations, so one log holds
everything a run did. Their bodies are plain JSON (the agents' data, not validated here beyond
its keys). A version-1 log has no events and its end record no ``events``.

Everything about a scan that does not change from scan to scan (beam angles, range limit,
sigmas, mounting) is written once as a *geometry* record, the first time it is used, and the
observations refer to it by id: the angles stay exact (they are the very floats of the first
scan) and a 360-beam record stays about 7 kB. Floats are written with ``repr`` (json's way), so
they read back bit for bit; a beam with no return (``inf``) is written ``null`` because JSON has
no infinity; NaN is refused on writing and on reading.

Every record is written with one ``write`` and flushed at once (gzip: ``Z_SYNC_FLUSH``), so a
crash loses at most the line being written and a reader can follow a log being written. A
reader treats a last line without its newline as the *partial tail* of a live or crashed log:
it is counted and reported, never an error. Any other bad line is an error naming file:line,
or with ``lenient=True`` is skipped, counted and reported.
"""

from __future__ import annotations

import gzip
import json
import logging
import math
import os
import time
import zlib
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, is_dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from sensors.errors import LogFormatError
from sensors.logs._source import FileTail, decode_line, read_file_lines
from sensors.types import LaserScan, Observation, SonarRing

log = logging.getLogger(__name__)

FORMAT_NAME = "diktiometric-run"
FORMAT_VERSION = 2

_HEADER_KEYS = {"format", "version", "created", "world", "seed", "sensors", "extra"}
_OBS_KEYS = {"kind", "index", "stamp_s", "odom", "laser", "sonar", "true_pose"}
_LASER_GEOMETRY_KEYS = {
    "kind",
    "id",
    "angles_rad",
    "max_range_m",
    "range_sigma_m",
    "angle_sigma_rad",
    "T_robot_sensor",
}
_SONAR_GEOMETRY_KEYS = {
    "kind",
    "id",
    "angles_rad",
    "offsets_robot_xy",
    "max_range_m",
    "half_angle_rad",
    "range_sigma_m",
}
_SENSOR_READING_KEYS = {"geometry", "ranges_m"}
_END_KEYS = {1: {"kind", "observations"}, 2: {"kind", "observations", "events"}}
# The agents' events (version 2 on): a message sent, a blackboard written.
EVENT_KEYS = {
    "message": {"kind", "seq", "sender", "receiver", "msg", "reply_to", "body"},
    "blackboard": {"kind", "seq", "key", "version", "writer", "value"},
}


@dataclass(frozen=True)
class RunLogHeader:
    """First line of a run log.

    ``sensors`` holds the sensor parameters (laser, sonar, odometry configurations as dicts,
    see :func:`sensor_params`); it and ``extra`` must be JSON-serialisable (numpy values are
    written as lists). ``created`` is an ISO-8601 UTC time, filled in by the writer if empty.
    """

    world: str | None
    seed: int | None
    sensors: dict
    created: str = ""
    version: int = FORMAT_VERSION
    extra: dict = field(default_factory=dict)


def sensor_params(**configs: Any) -> dict:
    """Sensor configurations (dataclasses such as ``LaserConfig``) as a header ``sensors`` dict.

    ``sensor_params(laser=LaserConfig(), sonar=SonarConfig(), odometry=OdometryConfig())``.
    """
    out: dict = {}
    for name, cfg in configs.items():
        out[name] = _jsonable(asdict(cfg) if is_dataclass(cfg) else cfg)
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    return value


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray | np.generic):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _floats(a: np.ndarray) -> list:
    """Finite floats as they are, ``inf`` as None; the caller has refused NaN and -inf."""
    values = np.asarray(a, dtype=float).tolist()
    if np.all(np.isfinite(a)):
        return values
    return [v if math.isfinite(v) else None for v in values]


class RunLogWriter:
    """Appends observations to a new run log, one flushed line each.

    A path ending in ``.gz`` is gzip-compressed; each record is followed by a ``Z_SYNC_FLUSH``
    so that the bytes on disk always decompress up to the last whole record. A new log refuses
    to replace an existing file unless ``overwrite=True`` (a run log is a record of what
    happened; silently losing one is worse than an error). Use it as a context manager;
    ``close()`` writes an ``end`` record, by which a reader knows the run finished.
    """

    def __init__(self, path: str | os.PathLike, header: RunLogHeader, overwrite: bool = False):
        self.path = Path(path)
        mode = "wb" if overwrite else "xb"
        try:
            raw = open(self.path, mode)  # noqa: SIM115 - owned by the writer until close()
        except FileExistsError as exc:
            raise LogFormatError(
                str(self.path), None, "run log exists already (pass overwrite=True to replace it)"
            ) from exc
        except OSError as exc:
            raise LogFormatError(str(self.path), None, f"cannot create: {exc.strerror}") from exc
        self._raw = raw
        self._gz: gzip.GzipFile | None = None
        if self.path.name.endswith(".gz"):
            self._gz = gzip.GzipFile(fileobj=raw, mode="wb", filename="", mtime=0)
        self._line = 0
        self._count = 0
        self._events = 0
        self._last_index: int | None = None
        self._last_stamp_s: float | None = None
        self._laser_ids: dict[tuple, int] = {}
        self._sonar_ids: dict[tuple, int] = {}
        self._closed = False
        created = header.created or datetime.now(UTC).isoformat(timespec="seconds")
        head = {
            "format": FORMAT_NAME,
            "version": int(header.version),
            "created": created,
            "world": header.world,
            "seed": header.seed,
            "sensors": header.sensors,
            "extra": header.extra,
        }
        try:
            self._write_obj(head)
        except BaseException:
            self._close_files()
            raise
        self.header = RunLogHeader(
            world=header.world,
            seed=header.seed,
            sensors=header.sensors,
            created=created,
            version=int(header.version),
            extra=header.extra,
        )

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def count(self) -> int:
        """Observations written so far."""
        return self._count

    @property
    def events(self) -> int:
        """Events (messages, blackboard writes) written so far."""
        return self._events

    def write_event(self, record: dict) -> None:
        """Append one event: an agent's message or a blackboard write (keys: ``EVENT_KEYS``).
        Usable as the agents' record callback (``diktiometric.agents.Architecture``)."""
        if self._closed:
            raise LogFormatError(str(self.path), None, "run log writer is closed")
        if self.header.version < 2:
            raise LogFormatError(
                str(self.path), self._line + 1, "a version-1 run log holds no events"
            )
        try:
            _event(record)
        except _BadRecord as exc:
            raise LogFormatError(
                str(self.path), self._line + 1, f"cannot write event: {exc}"
            ) from None
        self._write_obj(dict(record))
        self._events += 1

    def _write_obj(self, obj: dict) -> None:
        try:
            text = json.dumps(obj, allow_nan=False, separators=(",", ":"), default=_json_default)
        except (TypeError, ValueError) as exc:
            raise LogFormatError(
                str(self.path), self._line + 1, f"cannot write record: {exc}"
            ) from exc
        data = (text + "\n").encode("utf-8")
        if self._gz is not None:
            self._gz.write(data)
            self._gz.flush(zlib.Z_SYNC_FLUSH)
        else:
            self._raw.write(data)
            self._raw.flush()
        self._line += 1

    def _fail(self, obs: Observation, message: str) -> LogFormatError:
        return LogFormatError(
            str(self.path), self._line + 1, f"cannot write observation {obs.index}: {message}"
        )

    def write(self, obs: Observation) -> None:
        """Append one observation (and, first, any geometry it uses that is new)."""
        if self._closed:
            raise LogFormatError(str(self.path), None, "run log writer is closed")
        stamp = float(obs.stamp_s)
        if not math.isfinite(stamp):
            raise self._fail(obs, f"stamp_s is {stamp}")
        if self._last_stamp_s is not None and stamp < self._last_stamp_s:
            previous = self._last_stamp_s
            raise self._fail(obs, f"stamp_s {stamp!r} is before the previous {previous!r}")
        if self._last_index is not None and obs.index <= self._last_index:
            raise self._fail(obs, f"index does not increase (previous {self._last_index})")
        _check_pose(obs.odom_pose, "odom_pose", lambda m: self._fail(obs, m))
        if obs.true_pose is not None:
            _check_pose(obs.true_pose, "true_pose", lambda m: self._fail(obs, m))
        # Check everything before writing anything, so a refused observation leaves no trace.
        if obs.scan is not None:
            _check_ranges(obs.scan.ranges_m, "laser", lambda m: self._fail(obs, m))
            if not np.all(np.isfinite(obs.scan.angles_rad)):
                raise self._fail(obs, "laser angles are not all finite")
        if obs.sonar is not None:
            _check_ranges(obs.sonar.ranges_m, "sonar", lambda m: self._fail(obs, m))
        laser = None if obs.scan is None else self._laser_record(obs.scan)
        sonar = None if obs.sonar is None else self._sonar_record(obs.sonar)
        self._write_obj(
            {
                "kind": "obs",
                "index": int(obs.index),
                "stamp_s": stamp,
                "odom": _floats(obs.odom_pose),
                "laser": laser,
                "sonar": sonar,
                "true_pose": None if obs.true_pose is None else _floats(obs.true_pose),
            }
        )
        self._count += 1
        self._last_index = int(obs.index)
        self._last_stamp_s = stamp

    def _laser_record(self, scan: LaserScan) -> dict:
        key = (
            scan.angles_rad.tobytes(),
            float(scan.max_range_m),
            float(scan.range_sigma_m),
            float(scan.angle_sigma_rad),
            np.asarray(scan.T_robot_sensor, dtype=float).tobytes(),
        )
        gid = self._laser_ids.get(key)
        if gid is None:
            gid = len(self._laser_ids)
            self._write_obj(
                {
                    "kind": "laser_geometry",
                    "id": gid,
                    "angles_rad": _floats(scan.angles_rad),
                    "max_range_m": float(scan.max_range_m),
                    "range_sigma_m": float(scan.range_sigma_m),
                    "angle_sigma_rad": float(scan.angle_sigma_rad),
                    "T_robot_sensor": _floats(scan.T_robot_sensor),
                }
            )
            self._laser_ids[key] = gid
        return {"geometry": gid, "ranges_m": _floats(scan.ranges_m)}

    def _sonar_record(self, ring: SonarRing) -> dict:
        key = (
            ring.angles_rad.tobytes(),
            ring.offsets_robot_xy.tobytes(),
            float(ring.max_range_m),
            float(ring.half_angle_rad),
            float(ring.range_sigma_m),
        )
        gid = self._sonar_ids.get(key)
        if gid is None:
            gid = len(self._sonar_ids)
            self._write_obj(
                {
                    "kind": "sonar_geometry",
                    "id": gid,
                    "angles_rad": _floats(ring.angles_rad),
                    "offsets_robot_xy": np.asarray(ring.offsets_robot_xy, float).tolist(),
                    "max_range_m": float(ring.max_range_m),
                    "half_angle_rad": float(ring.half_angle_rad),
                    "range_sigma_m": float(ring.range_sigma_m),
                }
            )
            self._sonar_ids[key] = gid
        return {"geometry": gid, "ranges_m": _floats(ring.ranges_m)}

    def close(self) -> None:
        """Write the ``end`` record and close the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            end = {"kind": "end", "observations": self._count}
            if self.header.version >= 2:
                end["events"] = self._events
            self._write_obj(end)
        finally:
            self._close_files()

    def _close_files(self) -> None:
        if self._gz is not None:
            self._gz.close()
        self._raw.close()


def _check_pose(pose: np.ndarray, name: str, fail) -> None:
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise fail(f"{name} must be 3 finite numbers, got {p.tolist()}")


def _check_ranges(ranges: np.ndarray, name: str, fail) -> None:
    r = np.asarray(ranges, dtype=float)
    if np.any(np.isnan(r)):
        raise fail(f"{name} ranges hold NaN (a beam with no return must be inf)")
    if np.any(r < 0):
        raise fail(f"{name} ranges hold negative values")


# ----------------------------------------------------------------------------------- reading


@dataclass
class RunLog:
    """A run log read back: iterate it for its observations.

    ``events`` holds the agents' messages and blackboard writes (version 2 on) as the plain
    records they were written as, in order. ``skipped`` counts lines not used: bad lines
    skipped by a lenient read and the partial tail of a cut log; ``problems`` says why, one
    ``file:line: reason`` each. ``complete`` is True when the writer's ``end`` record was read
    (the run was closed properly).
    """

    path: Path
    header: RunLogHeader
    observations: list[Observation]
    events: list[dict] = field(default_factory=list)
    skipped: int = 0
    problems: list[str] = field(default_factory=list)
    complete: bool = False

    source = "run log"  # the format (``base.SensorLog``)

    @property
    def world(self) -> str | None:
        """The world of the run (a built-in name or a file), from the header."""
        return self.header.world

    @property
    def metadata(self) -> dict:
        """The header, as plain data."""
        return _jsonable(asdict(self.header))

    def __iter__(self) -> Iterator[Observation]:
        return iter(self.observations)

    def __len__(self) -> int:
        return len(self.observations)


class _BadRecord(Exception):
    """A record that is not well formed; the message says which field and why."""


def _reject_constant(name: str) -> Any:
    raise _BadRecord(f"{name} is not allowed (no-return beams are null)")


def _number(value: Any, what: str) -> float:
    if type(value) is float or type(value) is int:
        v = float(value)
        if math.isfinite(v):
            return v
    raise _BadRecord(f"{what} must be a finite number, got {value!r}")


def _vector(value: Any, n: int | None, what: str, none_is_inf: bool = False) -> np.ndarray:
    if not isinstance(value, list):
        raise _BadRecord(f"{what} must be a list, got {type(value).__name__}")
    if n is not None and len(value) != n:
        raise _BadRecord(f"{what} has {len(value)} values, expected {n}")
    for v in value:
        if not (type(v) is float or type(v) is int or (none_is_inf and v is None)):
            raise _BadRecord(f"{what} holds {v!r}, not a number")
    a = np.array(value, dtype=float)  # None -> nan here, the only way nan can arise
    if none_is_inf:
        a[np.isnan(a)] = np.inf
    elif not np.all(np.isfinite(a)):
        raise _BadRecord(f"{what} holds a value that is not finite")
    return a


def _keys(obj: dict, expected: set[str], what: str) -> None:
    missing = expected - obj.keys()
    unknown = obj.keys() - expected
    if missing:
        raise _BadRecord(f"{what} lacks field(s) {', '.join(sorted(missing))}")
    if unknown:
        raise _BadRecord(f"{what} has unknown field(s) {', '.join(sorted(unknown))}")


def _event(obj: dict) -> dict:
    """An event record checked for its kind, keys and the types the agents' log relies on."""
    kind = obj.get("kind")
    _keys(obj, EVENT_KEYS[kind], f"{kind} record")
    if type(obj["seq"]) is not int or obj["seq"] < 0:
        raise _BadRecord(f"{kind} record 'seq' must be a non-negative integer, got {obj['seq']!r}")
    names = ("sender", "receiver", "msg") if kind == "message" else ("key", "writer")
    for name in names:
        if not isinstance(obj[name], str):
            raise _BadRecord(f"{kind} record '{name}' must be a string, got {obj[name]!r}")
    if kind == "message" and not (obj["reply_to"] is None or type(obj["reply_to"]) is int):
        raise _BadRecord("message record 'reply_to' must be an integer or null")
    if kind == "blackboard" and (type(obj["version"]) is not int or obj["version"] < 1):
        raise _BadRecord("blackboard record 'version' must be a positive integer")
    return obj


def _parse_json(text: str) -> Any:
    try:
        return json.loads(text, parse_constant=_reject_constant)
    except json.JSONDecodeError as exc:
        raise _BadRecord(f"not JSON ({exc.msg} at column {exc.colno})") from None


def _parse_header(path: Path, text: str) -> RunLogHeader:
    try:
        try:
            obj = _parse_json(text)
        except _BadRecord as exc:
            raise _BadRecord(f"not a {FORMAT_NAME} log: its first line is {exc}") from None
        if not isinstance(obj, dict) or obj.get("format") != FORMAT_NAME:
            raise _BadRecord(f"not a {FORMAT_NAME} log (the first line is not its header)")
        version = obj.get("version")
        if type(version) is not int:
            raise _BadRecord(f"header field 'version' must be an integer, got {version!r}")
        if version > FORMAT_VERSION or version < 1:
            raise _BadRecord(
                f"format version {version} is not readable by this reader "
                f"(reads versions 1..{FORMAT_VERSION})"
            )
        _keys(obj, _HEADER_KEYS, "header")
        if obj["world"] is not None and not isinstance(obj["world"], str):
            raise _BadRecord("header field 'world' must be a string or null")
        seed = obj["seed"]
        if seed is not None and type(seed) is not int:
            raise _BadRecord("header field 'seed' must be an integer or null")
        for name in ("sensors", "extra"):
            if not isinstance(obj[name], dict):
                raise _BadRecord(f"header field '{name}' must be an object")
        if not isinstance(obj["created"], str):
            raise _BadRecord("header field 'created' must be a string")
    except _BadRecord as exc:
        raise LogFormatError(str(path), 1, str(exc)) from None
    return RunLogHeader(
        world=obj["world"],
        seed=seed,
        sensors=obj["sensors"],
        created=obj["created"],
        version=version,
        extra=obj["extra"],
    )


@dataclass
class _LaserGeometry:
    angles_rad: np.ndarray
    max_range_m: float
    range_sigma_m: float
    angle_sigma_rad: float
    T_robot_sensor: np.ndarray


@dataclass
class _SonarGeometry:
    angles_rad: np.ndarray
    offsets_robot_xy: np.ndarray
    max_range_m: float
    half_angle_rad: float
    range_sigma_m: float


class _RecordParser:
    """Turns record lines (after the header) into Observations, keeping the stream's state."""

    def __init__(self, version: int = FORMAT_VERSION) -> None:
        self.version = version
        self.events: list[dict] = []
        self.laser: dict[int, _LaserGeometry] = {}
        self.sonar: dict[int, _SonarGeometry] = {}
        self.last_index: int | None = None
        self.last_stamp_s: float | None = None
        self.ended = False
        self.declared_count: int | None = None
        self.declared_events: int | None = None

    def parse(self, text: str) -> Observation | None:
        """The observation of one line, or None for a geometry, event or end record (events
        are kept in ``events``)."""
        if self.ended:
            raise _BadRecord("record after the end record")
        obj = _parse_json(text)
        if not isinstance(obj, dict):
            raise _BadRecord("a record must be a JSON object")
        kind = obj.get("kind")
        if kind == "obs":
            return self._observation(obj)
        if kind == "laser_geometry":
            _keys(obj, _LASER_GEOMETRY_KEYS, "laser_geometry record")
            gid = self._new_id(obj, self.laser)
            angles = _vector(obj["angles_rad"], None, "laser_geometry angles_rad")
            self.laser[gid] = _LaserGeometry(
                angles_rad=angles,
                max_range_m=_positive(obj["max_range_m"], "laser_geometry max_range_m"),
                range_sigma_m=_nonneg(obj["range_sigma_m"], "laser_geometry range_sigma_m"),
                angle_sigma_rad=_nonneg(obj["angle_sigma_rad"], "laser_geometry angle_sigma_rad"),
                T_robot_sensor=_vector(obj["T_robot_sensor"], 3, "laser_geometry T_robot_sensor"),
            )
            return None
        if kind == "sonar_geometry":
            _keys(obj, _SONAR_GEOMETRY_KEYS, "sonar_geometry record")
            gid = self._new_id(obj, self.sonar)
            angles = _vector(obj["angles_rad"], None, "sonar_geometry angles_rad")
            offsets = obj["offsets_robot_xy"]
            if not isinstance(offsets, list) or len(offsets) != len(angles):
                raise _BadRecord(
                    f"sonar_geometry offsets_robot_xy must be a list of {len(angles)} [x, y]"
                )
            offsets_xy = np.array(
                [_vector(o, 2, "sonar_geometry offsets_robot_xy item") for o in offsets]
            ).reshape(-1, 2)
            self.sonar[gid] = _SonarGeometry(
                angles_rad=angles,
                offsets_robot_xy=offsets_xy,
                max_range_m=_positive(obj["max_range_m"], "sonar_geometry max_range_m"),
                half_angle_rad=_nonneg(obj["half_angle_rad"], "sonar_geometry half_angle_rad"),
                range_sigma_m=_nonneg(obj["range_sigma_m"], "sonar_geometry range_sigma_m"),
            )
            return None
        if kind in EVENT_KEYS:
            if self.version < 2:
                raise _BadRecord(f"record kind {kind!r} needs format version 2 (log is 1)")
            self.events.append(_event(obj))
            return None
        if kind == "end":
            _keys(obj, _END_KEYS[min(self.version, 2)], "end record")
            for name in ("observations", "events"):
                n = obj.get(name, 0)
                if type(n) is not int or n < 0:
                    raise _BadRecord(f"end record '{name}' must be a count, got {n!r}")
            self.ended = True
            self.declared_count = obj["observations"]
            self.declared_events = obj.get("events")
            return None
        raise _BadRecord(f"unknown record kind {kind!r}")

    @staticmethod
    def _new_id(obj: dict, table: dict) -> int:
        gid = obj["id"]
        if type(gid) is not int or gid < 0:
            raise _BadRecord(f"geometry id must be a non-negative integer, got {gid!r}")
        if gid in table:
            raise _BadRecord(f"geometry id {gid} defined twice")
        return gid

    def _reading(self, value: Any, table: dict, what: str) -> tuple[Any, np.ndarray] | None:
        if value is None:
            return None
        if not isinstance(value, dict):
            raise _BadRecord(f"{what} must be an object or null")
        _keys(value, _SENSOR_READING_KEYS, what)
        gid = value["geometry"]
        geometry = table.get(gid) if type(gid) is int else None
        if geometry is None:
            raise _BadRecord(f"{what} refers to geometry {gid!r}, which no earlier record defines")
        ranges = _vector(
            value["ranges_m"], len(geometry.angles_rad), f"{what} ranges_m", none_is_inf=True
        )
        if np.any(ranges < 0):
            raise _BadRecord(f"{what} ranges_m holds a negative range")
        return geometry, ranges

    def _observation(self, obj: dict) -> Observation:
        _keys(obj, _OBS_KEYS, "observation record")
        index = obj["index"]
        if type(index) is not int:
            raise _BadRecord(f"index must be an integer, got {index!r}")
        stamp = _number(obj["stamp_s"], "stamp_s")
        if self.last_index is not None and index <= self.last_index:
            raise _BadRecord(f"index {index} does not increase (previous {self.last_index})")
        if self.last_stamp_s is not None and stamp < self.last_stamp_s:
            raise _BadRecord(
                f"timestamp out of order: stamp_s {stamp!r} is before the previous "
                f"record's {self.last_stamp_s!r}"
            )
        odom = _vector(obj["odom"], 3, "odom")
        true_pose = None if obj["true_pose"] is None else _vector(obj["true_pose"], 3, "true_pose")
        scan = None
        laser = self._reading(obj["laser"], self.laser, "laser")
        if laser is not None:
            g, ranges = laser
            scan = LaserScan(
                angles_rad=g.angles_rad,
                ranges_m=ranges,
                max_range_m=g.max_range_m,
                range_sigma_m=g.range_sigma_m,
                angle_sigma_rad=g.angle_sigma_rad,
                T_robot_sensor=g.T_robot_sensor,
            )
        ring = None
        sonar = self._reading(obj["sonar"], self.sonar, "sonar")
        if sonar is not None:
            g, ranges = sonar
            ring = SonarRing(
                angles_rad=g.angles_rad,
                ranges_m=ranges,
                offsets_robot_xy=g.offsets_robot_xy,
                max_range_m=g.max_range_m,
                half_angle_rad=g.half_angle_rad,
                range_sigma_m=g.range_sigma_m,
            )
        self.last_index = index
        self.last_stamp_s = stamp
        return Observation(
            index=index, stamp_s=stamp, odom_pose=odom, scan=scan, sonar=ring, true_pose=true_pose
        )


def _positive(value: Any, what: str) -> float:
    v = _number(value, what)
    if v <= 0:
        raise _BadRecord(f"{what} must be positive, got {v!r}")
    return v


def _nonneg(value: Any, what: str) -> float:
    v = _number(value, what)
    if v < 0:
        raise _BadRecord(f"{what} must not be negative, got {v!r}")
    return v


def read_run_log(path: str | os.PathLike, lenient: bool = False) -> RunLog:
    """Every observation of a run log (plain or gzip, detected from the content).

    A last line without its newline (a log still being written, or cut by a crash; also a
    truncated .gz) is the partial tail: counted in ``skipped`` and reported in ``problems``,
    never an error. Any other bad record raises :class:`LogFormatError` naming file and line,
    unless ``lenient``, which skips it, counts it and reports it. A bad or missing header is
    always an error: without it nothing else can be trusted.
    """
    path = Path(path)
    fl = read_file_lines(path)
    if not fl.lines:
        what = "is empty" if not fl.tail else "ends before its header line is complete"
        raise LogFormatError(str(path), 1, f"run log {what}")
    lineno, first = fl.lines[0]
    header = _parse_header(path, decode_line(path, lineno, first))
    parser = _RecordParser(header.version)
    out = RunLog(path=path, header=header, observations=[], events=parser.events)

    def problem(line: int, message: str) -> None:
        out.skipped += 1
        out.problems.append(f"{path}:{line}: {message}")
        log.warning("%s:%d: %s", path, line, message)

    for lineno, raw in fl.lines[1:]:
        try:
            obs = parser.parse(decode_line(path, lineno, raw))
        except (_BadRecord, LogFormatError) as exc:
            message = exc.reason if isinstance(exc, LogFormatError) else str(exc)
            if not lenient:
                raise LogFormatError(str(path), lineno, message) from None
            problem(lineno, f"{message} (line skipped)")
            continue
        if obs is not None:
            out.observations.append(obs)
    if fl.tail:
        problem(fl.tail_lineno, "partial last record (log cut mid-line), ignored")
    elif fl.gzip_truncated:
        out.problems.append(f"{path}: gzip stream truncated after line {fl.tail_lineno - 1}")
    out.complete = parser.ended
    # The end record counts what the writer wrote; only a read that skipped nothing can check it.
    if parser.ended and out.skipped == 0:
        for what, declared, read in (
            ("observations", parser.declared_count, len(out.observations)),
            ("events", parser.declared_events, len(out.events)),
        ):
            if declared is not None and declared != read:
                raise LogFormatError(
                    str(path), None, f"end record says {declared} {what}, {read} were read"
                )
    return out


def follow_run_log(
    path: str | os.PathLike, poll_s: float = 0.2, timeout_s: float | None = None
) -> Iterator[Observation]:
    """Observations of a run log as they are written (``tail -f``), plain or gzip.

    Yields each whole record as soon as its line is complete; stops at the writer's ``end``
    record, or when nothing new has arrived for ``timeout_s`` seconds (None: wait for ever).
    The file may not exist yet when following starts. A bad record raises
    :class:`LogFormatError` naming file and line.
    """
    path = Path(path)
    tail = FileTail(path)
    parser = _RecordParser()
    header: RunLogHeader | None = None
    last_news = time.monotonic()
    try:
        while True:
            lines = tail.poll()
            if lines:
                last_news = time.monotonic()
            for lineno, raw in lines:
                text = decode_line(path, lineno, raw)
                if header is None:
                    header = _parse_header(path, text)
                    parser = _RecordParser(header.version)
                    continue
                try:
                    obs = parser.parse(text)
                except _BadRecord as exc:
                    raise LogFormatError(str(path), lineno, str(exc)) from None
                if obs is not None:
                    yield obs
                if parser.ended:
                    return
            if timeout_s is not None and time.monotonic() - last_news >= timeout_s:
                if tail.pending:
                    log.info("%s: stopped following with a partial last record", path)
                return
            if not lines:
                time.sleep(poll_s)
    finally:
        tail.close()


__all__ = [
    "EVENT_KEYS",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "RunLog",
    "RunLogHeader",
    "RunLogWriter",
    "follow_run_log",
    "read_run_log",
    "sensor_params",
]
