"""Reader of CARMEN logs (``FLASER``, ``ROBOTLASER1``, ``ODOM``, ``PARAM``) into Observations.

What becomes what (see ``docs/logs.md`` for the reasons):

* ``FLASER n r1..rn x y theta odom_x odom_y odom_theta ipc_timestamp hostname logger_timestamp``
  gives one :class:`~sensors.types.Observation`: ``stamp_s`` = ipc_timestamp, ``odom_pose`` =
  the odometry fields, the scan's sensor frame at ``T_robot_sensor = [robot_frontlaser_offset,
  0, 0]`` (PARAM, default 0). With ``reference=True`` (the default for a file whose name says
  ``corrected``, the Radish convention for SLAM-corrected logs) the ``x y theta`` laser pose,
  moved back to the robot centre, also becomes ``true_pose``.
* Beam bearings follow CARMEN's own reader (``carmen_laser_guess_angle_increment``): the first
  beam at -90°, 1° apart for 180/181 beams, 0.5° for 360/361, 0.25° for 400/401, else a 180°
  field of view split into n - 1 steps. So 180 beams cover -90°..+89° (a SICK's 181st beam
  dropped), 361 beams -90°..+90°.
* ``ROBOTLASER1`` carries its own start angle, angular resolution, maximum range and accuracy;
  the laser pose relative to the robot pose gives ``T_robot_sensor``; the robot pose is the
  odometry (and the reference, as above).
* A reading at or over the maximum usable range is no return (``inf``): the real logs write
  no-echo beams as 30 m (intel-raw), 50 m (aces) or 81.83-81.91 m (SICK error codes). The
  threshold is, in order: the ``max_range_m`` argument; for ROBOTLASER1 its maximum-range field;
  a PARAM (:data:`MAX_RANGE_PARAMS`); else :data:`DEFAULT_MAX_RANGE_M` = 30 m, a SICK LMS's range
  on dark targets: a genuine echo farther than that becomes "nothing within 30 m", which is
  still true, while an unmarked no-echo code kept as a range would be a wall that is not there.
  A zero range is no return too; a negative one is bad input.
* ``ODOM x y theta tv rv accel timestamp host logger_timestamp`` lines make no observations;
  they are kept in file order in ``odom_stamps_s``, ``odom_poses``, ``odom_velocities``.
* Other message types (``NEFF``, ``SYNC``, ``RLASER``, ``TRUEPOS`` ...) are counted in
  ``ignored``; ``#`` comments and blank lines are skipped.

Time order: the real logs' clocks jitter (intel-corrected has FLASER stamps up to 0.86 s before
the previous scan's, and ODOM stamps that jump back, some to 0). Observations keep file order; a
scan whose stamp lies at most ``max_backstep_s`` (1 s) before the latest stamp so far is kept
and counted in ``out_of_order``; one further back is bad input. ODOM stamps are not checked
for order (counted in ``odom_out_of_order``).

Bad input — a line cut short, a beam count that disagrees with the fields, NaN or inf, a field
that is not a number, a timestamp too far back — raises :class:`LogFormatError` naming file and
line, or with ``lenient=True`` the line is skipped, counted and reported. A last line without
its newline that does not parse (a log cut mid-line, or a truncated .gz) is the partial tail:
counted and reported, not an error.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sensors.errors import LogFormatError
from sensors.geometry import between, compose, inverse
from sensors.logs._source import read_file_lines
from sensors.types import LaserScan, Observation

log = logging.getLogger(__name__)

DEFAULT_MAX_RANGE_M = 30.0
DEFAULT_RANGE_SIGMA_M = 0.01  # CARMEN's assumed accuracy of a FLASER reading
DEFAULT_MAX_BACKSTEP_S = 1.0
# PARAM names that give the front laser's maximum range, first found wins.
MAX_RANGE_PARAMS = (
    "robot_front_laser_max",
    "robot_frontlaser_max",
    "laser_front_laser_max_range",
    "laser_frontlaser_max_range",
)
FRONT_LASER_OFFSET_PARAMS = ("robot_frontlaser_offset", "robot_front_laser_offset")
_MESSAGE_NAME = re.compile(r"[A-Z][A-Z0-9_]*\Z")


def flaser_beam_angles_rad(n_beams: int) -> np.ndarray:
    """Bearings (n,) of a FLASER scan's beams in the laser frame, CARMEN's convention."""
    if n_beams in (180, 181):
        step = math.pi / 180.0
    elif n_beams in (360, 361):
        step = math.pi / 360.0
    elif n_beams in (400, 401):
        step = math.pi / 720.0
    elif n_beams > 1:
        step = math.pi / (n_beams - 1)
    else:
        step = 0.0
    return -math.pi / 2.0 + step * np.arange(n_beams)


@dataclass
class CarmenLog:
    """A CARMEN log read into Observations (file order), with its PARAMs and ODOM stream.

    ``line_numbers[i]`` is the file line of ``observations[i]``. ``skipped`` counts lines not
    used (bad lines skipped by a lenient read, the partial tail); ``problems`` says why, one
    ``file:line: reason`` each. ``max_range_m`` is the no-return threshold used for FLASER
    scans and ``max_range_source`` where it came from.
    """

    path: Path
    observations: list[Observation]
    params: dict[str, str]
    skipped: int = 0
    problems: list[str] = field(default_factory=list)
    line_numbers: list[int] = field(default_factory=list)
    odom_stamps_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    odom_poses: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    odom_velocities: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    out_of_order: int = 0
    out_of_order_lines: list[int] = field(default_factory=list)
    odom_out_of_order: int = 0
    ignored: dict[str, int] = field(default_factory=dict)
    reference: bool = False
    max_range_m: float = DEFAULT_MAX_RANGE_M
    max_range_source: str = "default"

    source = "CARMEN log"  # the format (``base.SensorLog``)
    world = None  # a real robot's log: no simulated world

    @property
    def metadata(self) -> dict:
        """The PARAMs and what the reader made of the file."""
        return {
            "params": dict(self.params),
            "reference": self.reference,
            "max_range_m": self.max_range_m,
            "max_range_source": self.max_range_source,
            "out_of_order": self.out_of_order,
            "ignored": dict(self.ignored),
        }

    def __iter__(self) -> Iterator[Observation]:
        return iter(self.observations)

    def __len__(self) -> int:
        return len(self.observations)


class _BadLine(Exception):
    pass


def _numbers(tokens: list[str], first_field: int, names: list[str] | None = None) -> np.ndarray:
    """Finite floats of ``tokens``; the error names the first bad field (1-based, whole line)."""
    try:
        values = np.array(list(map(float, tokens)))
    except ValueError:
        values = None
    if values is not None and np.all(np.isfinite(values)):
        return values
    for i, tok in enumerate(tokens):  # slow path, only to say which field is bad
        try:
            v = float(tok)
        except ValueError:
            v = None
        if v is None or not math.isfinite(v):
            what = names[i] if names is not None and i < len(names) else "value"
            kind = "not a number" if v is None else "not finite"
            raise _BadLine(f"field {first_field + i} ({what}) is {tok!r}, {kind}")
    raise AssertionError("unreachable")  # pragma: no cover


def _count(token: str, what: str) -> int:
    try:
        n = int(token)
    except ValueError:
        raise _BadLine(f"{what} {token!r} is not an integer") from None
    if n < 0:
        raise _BadLine(f"{what} {n} is negative")
    return n


def _ranges(values: np.ndarray, max_range_m: float, first_field: int) -> np.ndarray:
    r = values.copy()
    bad = np.flatnonzero(r < 0)
    if bad.size:
        raise _BadLine(f"field {first_field + bad[0]} (range) is negative: {r[bad[0]]!r}")
    r[(r >= max_range_m) | (r == 0)] = np.inf
    return r


_FLASER_TAIL = ["x", "y", "theta", "odom_x", "odom_y", "odom_theta", "ipc_timestamp"]


@dataclass
class _Settings:
    max_range_m: float
    max_range_from_argument: bool
    offset_m: float
    reference: bool


_Parsed = tuple[float, np.ndarray, LaserScan, np.ndarray | None]  # stamp, odom, scan, truth


def _parse_flaser(tokens: list[str], s: _Settings) -> _Parsed:
    if len(tokens) < 2:
        raise _BadLine("FLASER line has no beam count")
    n = _count(tokens[1], "FLASER beam count")
    if len(tokens) != n + 11:
        raise _BadLine(
            f"FLASER declares {n} beams, so {n + 11} fields, but the line has {len(tokens)} "
            "(wrong beam count or line cut short)"
        )
    values = _numbers(tokens[2 : n + 9], 3, ["range"] * n + _FLASER_TAIL)
    _numbers([tokens[n + 10]], n + 11, ["logger_timestamp"])
    ranges = _ranges(values[:n], s.max_range_m, 3)
    T_odom_laser = values[n : n + 3]
    odom = values[n + 3 : n + 6]
    stamp = float(values[n + 6])
    T_robot_sensor = np.array([s.offset_m, 0.0, 0.0])
    scan = LaserScan(
        angles_rad=flaser_beam_angles_rad(n),
        ranges_m=ranges,
        max_range_m=s.max_range_m,
        range_sigma_m=DEFAULT_RANGE_SIGMA_M,
        T_robot_sensor=T_robot_sensor,
    )
    true_pose = None
    if s.reference:
        # Composing with a zero offset would re-wrap theta: keep the logged floats as they are.
        true_pose = (
            T_odom_laser if s.offset_m == 0 else compose(T_odom_laser, inverse(T_robot_sensor))
        )
    return stamp, odom, scan, true_pose


_RL_HEAD = ["start_angle", "fov", "angular_resolution", "maximum_range", "accuracy"]
_RL_TAIL = ["laser_x", "laser_y", "laser_theta", "robot_x", "robot_y", "robot_theta"]
_RL_TAIL += ["tv", "rv", "forward_safety_dist", "side_safety_dist", "turn_axis", "timestamp"]


def _parse_robotlaser1(tokens: list[str], s: _Settings) -> _Parsed:
    if len(tokens) < 10:
        raise _BadLine(f"ROBOTLASER1 line has only {len(tokens)} fields (line cut short)")
    _count(tokens[1], "ROBOTLASER1 laser type")
    head = _numbers(tokens[2:7], 3, _RL_HEAD)
    _count(tokens[7], "ROBOTLASER1 remission mode")
    n = _count(tokens[8], "ROBOTLASER1 range count")
    if len(tokens) < n + 10:
        raise _BadLine(f"ROBOTLASER1 declares {n} ranges but the line ends before them")
    m = _count(tokens[9 + n], "ROBOTLASER1 remission count")
    if len(tokens) != n + m + 24:
        raise _BadLine(
            f"ROBOTLASER1 declares {n} ranges and {m} remissions, so {n + m + 24} fields, "
            f"but the line has {len(tokens)} (wrong count or line cut short)"
        )
    start, _fov, resolution, max_range, accuracy = head
    if max_range <= 0:
        raise _BadLine(f"field 6 (maximum_range) is {tokens[5]!r}, not positive")
    ranges_raw = _numbers(tokens[9 : 9 + n], 10, ["range"] * n)
    _numbers(tokens[10 + n : 10 + n + m], 11 + n, ["remission"] * m)
    tail_first = 10 + n + m
    tail = _numbers(tokens[tail_first : tail_first + 12], tail_first + 1, _RL_TAIL)
    _numbers([tokens[tail_first + 13]], tail_first + 14, ["logger_timestamp"])
    limit = s.max_range_m if s.max_range_from_argument else float(max_range)
    T_odom_laser, robot = tail[0:3], tail[3:6]
    stamp = float(tail[11])
    scan = LaserScan(
        angles_rad=start + resolution * np.arange(n),
        ranges_m=_ranges(ranges_raw, limit, 10),
        max_range_m=limit,
        range_sigma_m=float(accuracy) if accuracy > 0 else DEFAULT_RANGE_SIGMA_M,
        T_robot_sensor=between(robot, T_odom_laser),
    )
    true_pose = robot if s.reference else None
    return stamp, robot, scan, true_pose


_LASER_PARSERS = {"FLASER": _parse_flaser, "ROBOTLASER1": _parse_robotlaser1}
_ODOM_NAMES = ["x", "y", "theta", "tv", "rv", "acceleration", "timestamp"]


def read_carmen(
    path: str | os.PathLike,
    lenient: bool = False,
    *,
    max_range_m: float | None = None,
    reference: bool | None = None,
    max_backstep_s: float = DEFAULT_MAX_BACKSTEP_S,
) -> CarmenLog:
    """Read a CARMEN log (plain or gzip, detected from the content) into Observations.

    ``max_range_m`` overrides the no-return threshold; ``reference`` says whether the logged
    laser/robot pose is a reference (SLAM-corrected) pose to expose as ``true_pose`` (None:
    yes when the file name contains ``corrected``); ``max_backstep_s`` is how far (s) a scan's
    stamp may lie before the latest one so far. See the module docstring for every rule.
    """
    path = Path(path)
    if max_range_m is not None and not (max_range_m > 0 and math.isfinite(max_range_m)):
        raise LogFormatError(str(path), None, f"max_range_m must be positive, got {max_range_m}")
    fl = read_file_lines(path)
    lines = list(fl.lines)
    tail_is_partial = False
    if fl.tail:
        lines.append((fl.tail_lineno, fl.tail))
        tail_is_partial = True
    texts = [(n, raw.decode("utf-8", errors="replace")) for n, raw in lines]
    out = CarmenLog(path=path, observations=[], params={})

    def problem(lineno: int, message: str) -> None:
        out.skipped += 1
        out.problems.append(f"{path}:{lineno}: {message}")
        log.warning("%s:%d: %s", path, lineno, message)

    def bad(lineno: int, message: str) -> None:
        if tail_is_partial and lineno == fl.tail_lineno:
            problem(lineno, f"partial last line (log cut mid-line), ignored: {message}")
        elif lenient:
            problem(lineno, f"{message} (line skipped)")
        else:
            raise LogFormatError(str(path), lineno, message)

    param_lines: dict[str, int] = {}
    # PARAMs first: the range threshold and laser offset must be known before any scan.
    for lineno, text in texts:
        if text.startswith("PARAM"):
            tokens = text.split()
            if tokens[0] != "PARAM":
                continue
            if len(tokens) < 3:
                bad(lineno, "PARAM line needs a name and a value")
                continue
            out.params[tokens[1]] = tokens[2]
            param_lines[tokens[1]] = lineno
    settings = _settings(path, out, param_lines, max_range_m, reference)

    odom_rows: list[np.ndarray] = []
    latest_stamp = -math.inf
    latest_odom = -math.inf
    for lineno, text in texts:
        tokens = text.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        kind = tokens[0]
        try:
            if kind in _LASER_PARSERS:
                stamp, odom, scan, true_pose = _LASER_PARSERS[kind](tokens, settings)
                if stamp < latest_stamp - max_backstep_s:
                    raise _BadLine(
                        f"timestamp out of order: {kind} stamp {stamp!r} s is "
                        f"{latest_stamp - stamp:.3f} s before the latest so far "
                        f"({latest_stamp!r} s; at most {max_backstep_s} s is tolerated)"
                    )
                if stamp < latest_stamp:
                    out.out_of_order += 1
                    out.out_of_order_lines.append(lineno)
                latest_stamp = max(latest_stamp, stamp)
                index = len(out.observations)
                out.observations.append(Observation(index, stamp, odom, scan, None, true_pose))
                out.line_numbers.append(lineno)
            elif kind == "ODOM":
                if len(tokens) != 10:
                    raise _BadLine(f"ODOM needs 10 fields, the line has {len(tokens)}")
                row = _numbers(tokens[1:8], 2, _ODOM_NAMES)
                _numbers([tokens[9]], 10, ["logger_timestamp"])
                if row[6] < latest_odom:
                    out.odom_out_of_order += 1
                latest_odom = max(latest_odom, row[6])
                odom_rows.append(row)
            elif kind == "PARAM":
                continue
            elif _MESSAGE_NAME.match(kind):
                out.ignored[kind] = out.ignored.get(kind, 0) + 1
            else:
                raise _BadLine(f"{kind[:20]!r} is not a CARMEN message name")
        except _BadLine as exc:
            bad(lineno, str(exc))
    if fl.gzip_truncated and not fl.tail:
        out.problems.append(f"{path}: gzip stream truncated after line {fl.tail_lineno - 1}")
    if odom_rows:
        table = np.vstack(odom_rows)
        out.odom_stamps_s = table[:, 6].copy()
        out.odom_poses = table[:, 0:3].copy()
        out.odom_velocities = table[:, 3:5].copy()
    if out.out_of_order:
        log.info("%s: %d scans stamped before an earlier one (kept)", path, out.out_of_order)
    return out


def _settings(
    path: Path,
    out: CarmenLog,
    param_lines: dict[str, int],
    max_range_m: float | None,
    reference: bool | None,
) -> _Settings:
    source = "default"
    limit = DEFAULT_MAX_RANGE_M
    if max_range_m is not None:
        limit, source = float(max_range_m), "argument"
    else:
        for name in MAX_RANGE_PARAMS:
            if name in out.params:
                limit = _param_float(path, out.params, param_lines, name, True)
                source = f"PARAM {name}"
                break
    offset = 0.0
    for name in FRONT_LASER_OFFSET_PARAMS:
        if name in out.params:
            offset = _param_float(path, out.params, param_lines, name)
            break
    if reference is None:
        reference = "corrected" in path.name.lower()
    out.reference = reference
    out.max_range_m = limit
    out.max_range_source = source
    return _Settings(limit, max_range_m is not None, offset, reference)


def _param_float(
    path: Path, params: dict[str, str], lines: dict[str, int], name: str, positive: bool = False
) -> float:
    try:
        v = float(params[name])
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or (positive and v <= 0):
        raise LogFormatError(
            str(path), lines[name], f"PARAM {name} is {params[name]!r}, not a usable number"
        )
    return v


__all__ = [
    "DEFAULT_MAX_BACKSTEP_S",
    "DEFAULT_MAX_RANGE_M",
    "MAX_RANGE_PARAMS",
    "CarmenLog",
    "flaser_beam_angles_rad",
    "read_carmen",
]
