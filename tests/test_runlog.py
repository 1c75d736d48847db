"""The run log: exact round trips, cut and live logs, bad lines named by file and line."""

from __future__ import annotations

import gzip
import itertools
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sensors.errors import LogFormatError
from sensors.laser import LaserConfig
from sensors.logs.runlog import (
    FORMAT_NAME,
    FORMAT_VERSION,
    RunLogHeader,
    RunLogWriter,
    follow_run_log,
    read_run_log,
    sensor_params,
)
from sensors.odometry import OdometryConfig
from sensors.robot import SimRobot, drive_route
from sensors.sonar import SonarConfig
from sensors.types import LaserScan, Observation, SonarRing
from sensors.world import resolve_world

HEADER = RunLogHeader(world="fig3", seed=7, sensors={"laser": {"n_beams": 5}}, extra={"k": [1, 2]})


def _scan(rng: np.random.Generator, n: int = 5, max_range_m: float = 8.0) -> LaserScan:
    ranges = rng.uniform(0.1, max_range_m, n)
    ranges[1] = np.inf  # a beam with no return
    return LaserScan(
        angles_rad=np.linspace(-np.pi, np.pi, n, endpoint=False) + 1e-3 / 3.0,
        ranges_m=ranges,
        max_range_m=max_range_m,
        range_sigma_m=0.01,
        angle_sigma_rad=1.234e-4,
        T_robot_sensor=np.array([0.1, -0.02, np.pi / 7]),
    )


def _ring(rng: np.random.Generator) -> SonarRing:
    angles = np.array([0.0, 2.0, 4.0]) / 3.0 * np.pi
    return SonarRing(
        angles_rad=angles,
        ranges_m=np.array([rng.uniform(0.2, 5.0), np.inf, rng.uniform(0.2, 5.0)]),
        offsets_robot_xy=0.25 * np.column_stack([np.cos(angles), np.sin(angles)]),
        max_range_m=6.0,
        half_angle_rad=np.deg2rad(12.5),
        range_sigma_m=0.02,
    )


def _observations(n: int = 6, seed: int = 3) -> list[Observation]:
    """Hand-made observations exercising every optional part and two laser geometries."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        out.append(
            Observation(
                index=k,
                stamp_s=0.1 * k + 1.0 / 3.0,
                odom_pose=rng.normal(size=3),
                scan=None if k == 2 else _scan(rng, max_range_m=8.0 if k < 4 else 30.0),
                sonar=None if k == 3 else _ring(rng),
                true_pose=None if k == 1 else rng.normal(size=3),
            )
        )
    return out


def _same_array(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b)


def assert_same_observation(a: Observation, b: Observation) -> None:
    assert a.index == b.index and a.stamp_s == b.stamp_s
    assert _same_array(a.odom_pose, b.odom_pose)
    assert _same_array(a.true_pose, b.true_pose)
    assert (a.scan is None) == (b.scan is None)
    if a.scan is not None:
        for name in ("angles_rad", "ranges_m", "T_robot_sensor"):
            assert _same_array(getattr(a.scan, name), getattr(b.scan, name)), name
        for name in ("max_range_m", "range_sigma_m", "angle_sigma_rad"):
            assert getattr(a.scan, name) == getattr(b.scan, name), name
    assert (a.sonar is None) == (b.sonar is None)
    if a.sonar is not None:
        for name in ("angles_rad", "ranges_m", "offsets_robot_xy"):
            assert _same_array(getattr(a.sonar, name), getattr(b.sonar, name)), name
        for name in ("max_range_m", "half_angle_rad", "range_sigma_m"):
            assert getattr(a.sonar, name) == getattr(b.sonar, name), name


def _write(path: Path, observations: list[Observation], close: bool = True) -> RunLogWriter:
    w = RunLogWriter(path, HEADER)
    for obs in observations:
        w.write(obs)
    if close:
        w.close()
    return w


@pytest.mark.parametrize("name", ["run.jsonl", "run.jsonl.gz"])
def test_round_trip_is_exact(tmp_path: Path, name: str) -> None:
    observations = _observations()
    _write(tmp_path / name, observations)
    log = read_run_log(tmp_path / name)
    assert log.complete and log.skipped == 0 and log.problems == []
    assert len(log) == len(observations)
    for a, b in zip(observations, log, strict=True):
        assert_same_observation(a, b)
    assert log.observations[0].scan.valid.tolist() == [True, False, True, True, True]
    h = log.header
    assert (h.world, h.seed, h.sensors, h.extra, h.version) == (
        "fig3",
        7,
        HEADER.sensors,
        HEADER.extra,
        FORMAT_VERSION,
    )
    assert h.created  # filled in by the writer
    if name.endswith(".gz"):
        assert (tmp_path / name).read_bytes()[:2] == b"\x1f\x8b"


def test_round_trip_of_a_simulated_run(tmp_path: Path) -> None:
    world = resolve_world("fig3")
    robot = SimRobot(world, np.random.default_rng(1))
    observations = [o for o, _ in itertools.islice(drive_route(robot, world.route_xy), 4)]
    header = RunLogHeader(
        world="fig3",
        seed=1,
        sensors=sensor_params(laser=LaserConfig(), sonar=SonarConfig(), odometry=OdometryConfig()),
    )
    with RunLogWriter(tmp_path / "sim.jsonl", header) as w:
        for obs in observations:
            w.write(obs)
    log = read_run_log(tmp_path / "sim.jsonl")
    for a, b in zip(observations, log, strict=True):
        assert_same_observation(a, b)
    assert log.header.sensors["laser"]["n_beams"] == 360
    # The shared beam angles are stored once, not in every record.
    lines = (tmp_path / "sim.jsonl").read_text().splitlines()
    assert sum('"kind":"laser_geometry"' in line for line in lines) == 1


def test_header_only_log_is_empty_not_an_error(tmp_path: Path) -> None:
    _write(tmp_path / "empty.jsonl", [])
    log = read_run_log(tmp_path / "empty.jsonl")
    assert len(log) == 0 and log.complete


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    _write(path, _observations(2))
    with pytest.raises(LogFormatError, match="exists already"):
        RunLogWriter(path, HEADER)
    assert len(read_run_log(path)) == 2  # untouched
    RunLogWriter(path, HEADER, overwrite=True).close()
    assert len(read_run_log(path)) == 0


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda o: Observation(o.index, o.stamp_s, o.odom_pose, _nan_scan(o.scan)), "NaN"),
        (lambda o: Observation(o.index, -1.0, o.odom_pose), "before the previous"),
        (lambda o: Observation(0, o.stamp_s + 1, o.odom_pose), "index does not increase"),
        (lambda o: Observation(o.index, o.stamp_s, [0.0, np.nan, 0.0]), "odom_pose"),
    ],
)
def test_writer_refuses_bad_observations(tmp_path: Path, change, message: str) -> None:
    first, second = _observations(2)
    with RunLogWriter(tmp_path / "run.jsonl", HEADER) as w:
        w.write(first)
        with pytest.raises(LogFormatError, match=message):
            w.write(change(second))
    assert len(read_run_log(tmp_path / "run.jsonl")) == 1


def _nan_scan(scan: LaserScan) -> LaserScan:
    r = scan.ranges_m.copy()
    r[0] = np.nan
    return LaserScan(scan.angles_rad, r, scan.max_range_m)


def _obs_lines(path: Path) -> list[int]:
    """1-based numbers of the observation lines of a plain run log."""
    lines = path.read_text().splitlines()
    return [i + 1 for i, line in enumerate(lines) if '"kind":"obs"' in line]


@pytest.mark.parametrize("which", [-1, 2])
def test_log_cut_mid_line_reads_up_to_its_last_whole_record(tmp_path: Path, which: int) -> None:
    observations = _observations()
    path = tmp_path / "run.jsonl"
    _write(path, observations, close=False)
    data = path.read_bytes()
    line = _obs_lines(path)[which]
    starts = [0] + [i + 1 for i, b in enumerate(data) if b == ord("\n")]
    cut = starts[line - 1] + (starts[line] - starts[line - 1]) // 2  # middle of that line
    path.write_bytes(data[:cut])
    log = read_run_log(path)  # strict, yet no error
    kept = observations.index(observations[which])
    assert len(log) == kept
    for a, b in zip(observations[:kept], log, strict=True):
        assert_same_observation(a, b)
    assert log.skipped == 1 and not log.complete
    assert f"run.jsonl:{line}:" in log.problems[0] and "partial" in log.problems[0]


def test_truncated_gzip_reads_every_whole_record_before_the_cut(tmp_path: Path) -> None:
    observations = _observations(20)
    path = tmp_path / "run.jsonl.gz"
    _write(path, observations)
    data = path.read_bytes()
    seen = []
    for fraction in (0.3, 0.6, 0.9):
        cut_path = tmp_path / f"cut{fraction}.jsonl.gz"
        cut_path.write_bytes(data[: int(len(data) * fraction)])
        log = read_run_log(cut_path)
        assert 0 < len(log) < len(observations) and not log.complete
        for a, b in zip(observations, log, strict=False):
            assert_same_observation(a, b)
        seen.append(len(log))
    assert seen == sorted(seen) and len(set(seen)) == 3


@pytest.mark.parametrize("name", ["live.jsonl", "live.jsonl.gz"])
def test_log_still_being_written_is_readable_record_by_record(tmp_path: Path, name: str) -> None:
    observations = _observations(5)
    path = tmp_path / name
    w = RunLogWriter(path, HEADER)
    try:
        for k, obs in enumerate(observations):
            w.write(obs)
            log = read_run_log(path)  # the writer has not closed: every record must be on disk
            assert len(log) == k + 1 and not log.complete
            assert_same_observation(obs, log.observations[-1])
    finally:
        w.close()


def _corrupt(path: Path, line: int, edit) -> None:
    lines = path.read_text().split("\n")
    lines[line - 1] = edit(lines[line - 1])
    path.write_text("\n".join(lines))


def _set(field_path: list, value):
    def edit(text: str) -> str:
        obj = json.loads(text)
        target = obj
        for key in field_path[:-1]:
            target = target[key]
        target[field_path[-1]] = value
        return json.dumps(obj)

    return edit


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: t.replace('"ranges_m":[', '"ranges_m":[NaN,', 1), "NaN is not allowed"),
        (_set(["odom"], [0.0, "1.5", 0.0]), "not a number"),
        (_set(["odom"], [0.0, 1.5]), "odom has 2 values, expected 3"),
        (_set(["stamp_s"], -5.0), "timestamp out of order"),
        (_set(["index"], 0), "does not increase"),
        (_set(["laser", "geometry"], 9), "no earlier record defines"),
        (_set(["extra_field"], 1), "unknown field"),
        (lambda t: t[: len(t) // 2], "not JSON"),
        (lambda t: t.replace('"stamp_s":', '"stamp_s":Infinity,"x":', 1), "Infinity"),
    ],
)
def test_bad_record_names_file_and_line(tmp_path: Path, edit, message: str) -> None:
    observations = _observations()
    path = tmp_path / "run.jsonl"
    _write(path, observations)
    line = _obs_lines(path)[1]
    _corrupt(path, line, edit)
    with pytest.raises(LogFormatError, match=message) as err:
        read_run_log(path)
    assert err.value.line == line and err.value.path == str(path)
    assert f"run.jsonl:{line}:" in str(err.value)
    log = read_run_log(path, lenient=True)
    assert log.skipped == 1 and f":{line}:" in log.problems[0]
    assert [o.index for o in log] == [o.index for o in observations if o.index != 1]


def test_wrong_beam_count_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "run.jsonl"
    _write(path, _observations())
    line = _obs_lines(path)[3]

    def drop_beam(text: str) -> str:
        obj = json.loads(text)
        obj["laser"]["ranges_m"].pop()
        return json.dumps(obj)

    _corrupt(path, line, drop_beam)
    with pytest.raises(LogFormatError, match="laser ranges_m has 4 values, expected 5") as err:
        read_run_log(path)
    assert err.value.line == line


@pytest.mark.parametrize(
    "first_line, message",
    [
        ('{"format": "something-else"}', "not a diktiometric-run log"),
        ("FLASER 3 1 2 3", "not JSON"),
        (
            json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION + 1}),
            f"version {FORMAT_VERSION + 1}",
        ),
        (
            json.dumps(
                {"format": FORMAT_NAME, "version": 1, "world": None, "seed": None, "sensors": {}}
            ),
            "lacks field",
        ),
    ],
)
def test_bad_header_is_an_error_even_when_lenient(
    tmp_path: Path, first_line: str, message: str
) -> None:
    path = tmp_path / "run.jsonl"
    path.write_text(first_line + "\n")
    with pytest.raises(LogFormatError, match=message) as err:
        read_run_log(path, lenient=True)
    assert err.value.line == 1


def test_empty_and_headless_files_are_errors(tmp_path: Path) -> None:
    (tmp_path / "empty.jsonl").write_bytes(b"")
    with pytest.raises(LogFormatError, match="empty"):
        read_run_log(tmp_path / "empty.jsonl")
    (tmp_path / "cut.jsonl").write_bytes(b'{"format": "diktio')
    with pytest.raises(LogFormatError, match="before its header line is complete"):
        read_run_log(tmp_path / "cut.jsonl")


@pytest.mark.parametrize("name", ["follow.jsonl", "follow.jsonl.gz"])
def test_follow_yields_records_while_they_are_written(tmp_path: Path, name: str) -> None:
    observations = _observations(8)
    path = tmp_path / name
    # Indices are noted before each write: the follower may see a record as soon as the
    # writer flushes it, before the write call returns.
    begun: list[int] = []

    def writer() -> None:
        time.sleep(0.05)  # the follower starts before the file exists
        with RunLogWriter(path, HEADER) as w:
            for obs in observations:
                begun.append(obs.index)
                w.write(obs)
                time.sleep(0.01)

    thread = threading.Thread(target=writer)
    thread.start()
    got = []
    for obs in follow_run_log(path, poll_s=0.005, timeout_s=10.0):
        # A record is yielded only once its write has begun, never ahead of the writer.
        assert obs.index in begun
        got.append(obs)
    thread.join()
    assert len(got) == len(observations)  # stopped at the end record, not by the timeout
    for a, b in zip(observations, got, strict=True):
        assert_same_observation(a, b)


def test_follow_stops_after_timeout_on_an_unfinished_log(tmp_path: Path) -> None:
    path = tmp_path / "stalled.jsonl"
    w = _write(path, _observations(3), close=False)
    with open(path, "ab") as fh:  # a crash in the middle of a record
        fh.write(b'{"kind":"obs","ind')
    t0 = time.monotonic()
    got = list(follow_run_log(path, poll_s=0.01, timeout_s=0.2))
    assert len(got) == 3 and time.monotonic() - t0 >= 0.2
    w._close_files()


def test_follow_names_a_bad_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.jsonl"
    _write(path, _observations(3))
    line = _obs_lines(path)[1]
    _corrupt(path, line, _set(["odom"], [1.0]))
    with pytest.raises(LogFormatError) as err:
        list(follow_run_log(path, poll_s=0.01, timeout_s=1.0))
    assert err.value.line == line


def test_gzip_record_is_flushed_not_buffered(tmp_path: Path) -> None:
    """Z_SYNC_FLUSH: the bytes on disk decompress to every record written so far."""
    path = tmp_path / "run.jsonl.gz"
    w = _write(path, _observations(2), close=False)
    d = gzip.zlib.decompressobj(wbits=31)
    text = d.decompress(path.read_bytes()).decode()
    assert text.count('"kind":"obs"') == 2 and text.endswith("\n")
    w.close()


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    data=st.lists(
        st.tuples(
            st.floats(0.0, 1e3, allow_nan=False),  # stamp increment
            st.lists(st.one_of(st.floats(0.0, 1e6), st.just(math.inf)), min_size=0, max_size=12),
            st.lists(st.floats(-1e9, 1e9), min_size=3, max_size=3),
            st.booleans(),
        ),
        max_size=6,
    ),
    gz=st.booleans(),
)
def test_round_trip_property(tmp_path_factory, data, gz: bool) -> None:
    """Any finite/inf ranges, any beam count (0 too), any poses: read back bit for bit."""
    path = tmp_path_factory.mktemp("prop") / ("p.jsonl.gz" if gz else "p.jsonl")
    observations, stamp = [], 0.0
    for k, (dt, ranges, pose, with_truth) in enumerate(data):
        stamp += dt
        n = len(ranges)
        scan = LaserScan(np.linspace(-1.0, 1.0, n) / 7.0, ranges, max_range_m=1e6 + 1)
        observations.append(
            Observation(k, stamp, pose, scan=scan, true_pose=pose if with_truth else None)
        )
    _write(path, observations)
    log = read_run_log(path)
    assert log.complete and len(log) == len(observations)
    for a, b in zip(observations, log, strict=True):
        assert_same_observation(a, b)


# -- the agents' events (version 2) ------------------------------------------------------------

_MESSAGE = {
    "kind": "message",
    "seq": 4,
    "sender": "EXPLORER",
    "receiver": "LASMAP",
    "msg": "call_for_proposals",
    "reply_to": None,
    "body": {"round": 1, "targets": [[1.5, 2.0]]},
}
_WRITE = {
    "kind": "blackboard",
    "seq": 5,
    "key": "activity",
    "version": 2,
    "writer": "EXPLORER",
    "value": "negotiating",
}


@pytest.mark.parametrize("name", ["events.jsonl", "events.jsonl.gz"])
def test_events_are_kept_in_order_between_observations(tmp_path: Path, name: str) -> None:
    observations = _observations(3)
    with RunLogWriter(tmp_path / name, HEADER) as w:
        w.write(observations[0])
        w.write_event(_MESSAGE)
        w.write(observations[1])
        w.write_event(_WRITE)
        w.write(observations[2])
    lines = [json.loads(x)["kind"] for x in _text(tmp_path / name).splitlines()[1:]]
    assert [k for k in lines if k in ("obs", "message", "blackboard")] == [
        "obs",
        "message",
        "obs",
        "blackboard",
        "obs",
    ]
    log = read_run_log(tmp_path / name)
    assert log.complete and len(log) == 3
    assert log.events == [_MESSAGE, _WRITE]
    assert [o.index for o in follow_run_log(tmp_path / name, timeout_s=1.0)] == [0, 1, 2]


def _text(path: Path) -> str:
    data = path.read_bytes()
    return (gzip.decompress(data) if data[:2] == b"\x1f\x8b" else data).decode()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"seq": -1}, "'seq' must be a non-negative integer"),
        ({"sender": 3}, "'sender' must be a string"),
        ({"reply_to": "x"}, "'reply_to' must be an integer or null"),
        ({"extra": 1}, "unknown field(s) extra"),
    ],
)
def test_a_bad_event_is_refused_on_writing_and_named_on_reading(
    tmp_path: Path, change: dict, message: str
) -> None:
    bad = {**_MESSAGE, **change}
    with RunLogWriter(tmp_path / "w.jsonl", HEADER) as w, pytest.raises(LogFormatError) as err:
        w.write_event(bad)
    assert message in str(err.value)
    path = tmp_path / "r.jsonl"
    _write(path, _observations(2))
    lines = path.read_text().splitlines()
    lines.insert(2, json.dumps(bad))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError) as err:
        read_run_log(path)
    assert err.value.line == 3 and message in err.value.reason


def test_a_version_1_log_holds_no_events(tmp_path: Path) -> None:
    v1 = RunLogHeader(world=None, seed=None, sensors={}, version=1)
    path = tmp_path / "v1.jsonl"
    with RunLogWriter(path, v1) as w:
        w.write(_observations(1)[0])
        with pytest.raises(LogFormatError, match="version-1 run log holds no events"):
            w.write_event(_MESSAGE)
    assert read_run_log(path).complete  # its end record has no 'events'
    lines = path.read_text().splitlines()
    lines.insert(2, json.dumps(_MESSAGE))
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match="needs format version 2"):
        read_run_log(path)


def test_the_end_record_counts_the_events(tmp_path: Path) -> None:
    path = tmp_path / "n.jsonl"
    with RunLogWriter(path, HEADER) as w:
        w.write_event(_MESSAGE)
        w.write_event(_WRITE)
    lines = path.read_text().splitlines()
    assert json.loads(lines[-1]) == {"kind": "end", "observations": 0, "events": 2}
    del lines[1]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match="end record says 2 events, 1 were read"):
        read_run_log(path)
