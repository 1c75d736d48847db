"""The CARMEN reader: the real logs, tiny logs with known answers, corrupted copies."""

from __future__ import annotations

import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from sensors.errors import LogFormatError
from sensors.geometry import wrap_angle
from sensors.logs import open_log, read_carmen, read_tum
from sensors.logs.carmen import DEFAULT_MAX_RANGE_M, flaser_beam_angles_rad
from sensors.logs.runlog import RunLog, RunLogHeader, RunLogWriter

# Scan counts of the data README. aces-corrected holds 440 FLASER lines: the README's 441 is
# what `grep -c FLASER` prints, which also counts the header comment
# "# message formats defined: PARAM SYNC ODOM FLASER ...".
REAL_LOGS = [
    ("intel-raw.clf", 2726, 180, False),
    ("intel-corrected.log.gz", 910, 180, True),
    ("aces-corrected.log.gz", 440, 180, True),
    ("seattle-corrected.log.gz", 241, 361, True),
]


def _text(path: Path) -> str:
    raw = path.read_bytes()
    return (gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw).decode()


# ------------------------------------------------------------------------------ the real logs


@pytest.mark.realdata
@pytest.mark.parametrize("name, scans, beams, reference", REAL_LOGS)
def test_reads_every_real_log(shared_data: Path, name, scans, beams, reference) -> None:
    log = read_carmen(shared_data / name)
    assert len(log) == scans
    assert log.skipped == 0 and log.problems == []
    assert {o.scan.n_beams for o in log} == {beams}
    assert [o.index for o in log] == list(range(scans))
    assert log.reference is reference
    assert all((o.true_pose is not None) is reference for o in log)
    assert all(o.sonar is None for o in log)
    # No-return codes (30 m, 50 m, 81.83-81.91 m) are inf; no range at or over the limit is kept.
    ranges = np.concatenate([o.scan.ranges_m for o in log])
    finite = ranges[np.isfinite(ranges)]
    assert finite.max() < DEFAULT_MAX_RANGE_M and finite.min() > 0
    # Independently of the reader: the count of readings at or over the limit in the text.
    text = _text(shared_data / name)
    expected_inf = 0
    for line in text.splitlines():
        if line.startswith("FLASER "):
            tok = line.split()
            expected_inf += sum(float(v) >= DEFAULT_MAX_RANGE_M for v in tok[2 : 2 + int(tok[1])])
    assert int(np.isinf(ranges).sum()) == expected_inf > 0
    if reference:  # a corrected log's pose fields hold the corrected pose twice
        assert all(np.array_equal(o.true_pose, o.odom_pose) for o in log)
        assert len(log.odom_stamps_s) == ("\n" + text).count("\nODOM ") > 0
        assert log.ignored == {"NEFF": scans}


@pytest.mark.realdata
def test_intel_raw_stamps_and_odometry(shared_data: Path) -> None:
    log = read_carmen(shared_data / "intel-raw.clf")
    stamps = np.array([o.stamp_s for o in log])
    np.testing.assert_allclose(stamps, 0.2 * np.arange(len(log)), atol=1e-9)  # synthetic k*0.2 s
    assert log.out_of_order == 0 and log.max_range_source == "default"
    np.testing.assert_array_equal(log.observations[0].odom_pose, [0.0, 0.0, 0.0])
    first = log.observations[0].scan
    assert first.ranges_m[0] == 1.07 and math.isinf(first.ranges_m[87])  # "30.000" in the file


@pytest.mark.realdata
def test_out_of_order_real_stamps_are_kept_and_counted(shared_data: Path) -> None:
    log = read_carmen(shared_data / "intel-corrected.log.gz")
    assert log.out_of_order == 4
    assert log.out_of_order_lines == [5647, 10805, 11190, 12936]
    assert log.line_numbers[log.line_numbers.index(12936) - 1] == 12927
    assert log.odom_out_of_order > 0


@pytest.mark.realdata
def test_reference_trajectory_pairs_with_both_intel_logs(shared_data: Path) -> None:
    """The TUM reference (read by read_tum) equals the corrected log's true_pose of the scan
    whose ranges equal the raw scan at that stamp: reader, threshold and TUM agree."""
    raw = {o.stamp_s: o for o in read_carmen(shared_data / "intel-raw.clf")}
    corrected = {
        o.scan.ranges_m.tobytes(): o for o in read_carmen(shared_data / "intel-corrected.log.gz")
    }
    stamps, poses = read_tum(shared_data / "intel-raw.reference.tum")
    assert len(stamps) == 174
    for t, pose in zip(stamps, poses, strict=True):
        c = corrected[raw[t].scan.ranges_m.tobytes()]
        np.testing.assert_allclose(c.true_pose[:2], pose[:2], atol=1e-6)
        assert abs(float(wrap_angle(c.true_pose[2] - pose[2]))) < 1e-6


# ------------------------------------------------------------------- tiny logs, known answers


def test_flaser_beam_angles_follow_carmen() -> None:
    deg = np.rad2deg
    np.testing.assert_allclose(deg(flaser_beam_angles_rad(180))[[0, 1, -1]], [-90, -89, 89])
    np.testing.assert_allclose(deg(flaser_beam_angles_rad(181))[[0, -1]], [-90, 90])
    np.testing.assert_allclose(deg(flaser_beam_angles_rad(361))[[0, 1, -1]], [-90, -89.5, 90])
    np.testing.assert_allclose(deg(flaser_beam_angles_rad(3)), [-90, 0, 90])
    assert flaser_beam_angles_rad(0).shape == (0,)


def _flaser(ranges, laser=(1.0, 2.0, 0.5), odom=(0.1, 0.2, 0.3), stamp=10.0) -> str:
    values = " ".join(repr(float(r)) for r in ranges)
    poses = " ".join(repr(float(v)) for v in (*laser, *odom))
    return f"FLASER {len(ranges)} {values} {poses} {stamp!r} host {stamp + 0.001!r}"


def test_tiny_flaser_log(tmp_path: Path) -> None:
    path = tmp_path / "tiny.log"
    path.write_text(
        "# comment\n"
        "PARAM robot_front_laser_max 20.0 nohost 0\n"
        "PARAM robot_frontlaser_offset 0.25 nohost 0\n"
        "ODOM 0.1 0.2 0.3 0.5 0.05 0 9.5 host 9.5\n" + _flaser([1.5, 20.0, 0.0, 19.99]) + "\n"
        "NEFF 12\n"
        "\n" + _flaser([2.0, 3.0, 4.0, 5.0], stamp=10.5) + "\n"
    )
    log = read_carmen(path, reference=True)
    assert len(log) == 2 and log.line_numbers == [5, 8]
    assert log.max_range_m == 20.0 and log.max_range_source == "PARAM robot_front_laser_max"
    scan = log.observations[0].scan
    np.testing.assert_array_equal(scan.ranges_m, [1.5, np.inf, np.inf, 19.99])  # >= 20 and 0
    np.testing.assert_allclose(np.rad2deg(scan.angles_rad), [-90, -30, 30, 90])
    np.testing.assert_array_equal(scan.T_robot_sensor, [0.25, 0.0, 0.0])
    assert scan.max_range_m == 20.0 and scan.range_sigma_m == 0.01
    obs = log.observations[0]
    assert obs.stamp_s == 10.0
    np.testing.assert_array_equal(obs.odom_pose, [0.1, 0.2, 0.3])
    # The laser pose (1, 2, 0.5) moved back 0.25 m along its heading to the robot centre.
    np.testing.assert_allclose(
        obs.true_pose, [1.0 - 0.25 * math.cos(0.5), 2.0 - 0.25 * math.sin(0.5), 0.5]
    )
    np.testing.assert_array_equal(log.odom_stamps_s, [9.5])
    np.testing.assert_array_equal(log.odom_poses, [[0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(log.odom_velocities, [[0.5, 0.05]])
    assert log.ignored == {"NEFF": 1} and log.params["robot_frontlaser_offset"] == "0.25"
    # The argument overrides PARAM; the name decides reference only when not told.
    assert read_carmen(path, max_range_m=1.0).observations[1].scan.valid.sum() == 0
    assert read_carmen(path).observations[0].true_pose is None
    corrected = tmp_path / "tiny-corrected.log"
    corrected.write_bytes(path.read_bytes())
    assert read_carmen(corrected).observations[0].true_pose is not None


def test_robotlaser1_uses_its_own_configuration(tmp_path: Path) -> None:
    start, res, max_range = -1.0, 0.5, 4.0
    ranges = [1.0, 4.0, 2.5, 3.9, 7.0]
    laser_pose = (1.2, 0.0, 0.1)
    robot_pose = (1.0, 0.0, 0.0)
    line = (
        f"ROBOTLASER1 0 {start} 2.0 {res} {max_range} 0.02 0 {len(ranges)} "
        + " ".join(map(str, ranges))
        + " 2 0.5 0.6 "
        + " ".join(map(str, (*laser_pose, *robot_pose)))
        + " 0.3 0.01 0.5 0.2 0.1 42.25 host 42.3"
    )
    path = tmp_path / "rl.log"
    path.write_text(line + "\n")
    (obs,) = read_carmen(path).observations
    np.testing.assert_allclose(obs.scan.angles_rad, start + res * np.arange(5))
    np.testing.assert_array_equal(obs.scan.ranges_m, [1.0, np.inf, 2.5, 3.9, np.inf])
    assert obs.scan.max_range_m == 4.0 and obs.scan.range_sigma_m == 0.02
    np.testing.assert_allclose(obs.scan.T_robot_sensor, [0.2, 0.0, 0.1])
    np.testing.assert_array_equal(obs.odom_pose, robot_pose)
    assert obs.stamp_s == 42.25
    bad = tmp_path / "rl-bad.log"
    bad.write_text(line.replace(" 2 0.5 0.6 ", " 3 0.5 0.6 ") + "\n")
    with pytest.raises(LogFormatError, match="5 ranges and 3 remissions") as err:
        read_carmen(bad)
    assert err.value.line == 1


@pytest.mark.parametrize("content", ["", "# only a comment\n", "\n\n"])
def test_empty_log_is_empty_not_an_error(tmp_path: Path, content: str) -> None:
    path = tmp_path / "empty.log"
    path.write_text(content)
    log = read_carmen(path)
    assert len(log) == 0 and log.odom_poses.shape == (0, 3) and log.skipped == 0


# --------------------------------------------------------------------------- corrupted copies


def _sample(shared_data: Path, tmp_path: Path, name: str, n_lines: int) -> tuple[Path, list[str]]:
    """The first lines of a real log, written to tmp_path (plain)."""
    lines = _text(shared_data / name).splitlines()[:n_lines]
    path = tmp_path / "sample.log"
    path.write_text("\n".join(lines) + "\n")
    return path, lines


def _fields(line: str, edit) -> str:
    tok = line.split()
    edit(tok)
    return " ".join(tok)


def _set_field(i: int, value: str):
    def edit(tok: list[str]) -> None:
        tok[i] = value

    return edit


def _earlier_stamp(tok: list[str]) -> None:
    n = int(tok[1])
    tok[n + 8] = repr(float(tok[n + 8]) - 100.0)
    tok[n + 10] = tok[n + 8]


FLASER_CORRUPTIONS = [
    (lambda line: line[: len(line) // 2], "line cut short"),
    (lambda line: _fields(line, _set_field(1, "181")), "declares 181 beams"),
    (lambda line: _fields(line, lambda t: t.pop(5)), "wrong beam count"),
    (lambda line: _fields(line, _set_field(10, "nan")), r"field 11 \(range\) is 'nan', not finite"),
    (lambda line: _fields(line, _set_field(10, "-1.5")), "negative"),
    (lambda line: _fields(line, _set_field(-4, "inf")), r"\(odom_theta\) is 'inf', not finite"),
    (lambda line: _fields(line, _set_field(20, "1.2.3")), r"field 21 \(range\) is '1.2.3'"),
    (lambda line: _fields(line, _set_field(1, "x")), "beam count 'x' is not an integer"),
    (lambda line: _fields(line, _earlier_stamp), "timestamp out of order"),
    (lambda line: "hello world", "not a CARMEN message name"),
]


@pytest.mark.realdata
@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("edit, message", FLASER_CORRUPTIONS)
def test_corrupted_flaser_line_is_named(
    shared_data: Path, tmp_path: Path, edit, message: str, gz: bool
) -> None:
    path, lines = _sample(shared_data, tmp_path, "intel-raw.clf", 40)
    flaser = [i for i, line in enumerate(lines) if line.startswith("FLASER")]
    target = flaser[20]
    lines[target] = edit(lines[target])
    data = ("\n".join(lines) + "\n").encode()
    if gz:
        path = tmp_path / "sample.clf.gz"
        path.write_bytes(gzip.compress(data))
    else:
        path.write_bytes(data)
    with pytest.raises(LogFormatError, match=message) as err:
        read_carmen(path)
    assert err.value.line == target + 1 and err.value.path == str(path)
    assert f"{path}:{target + 1}:" in str(err.value)
    log = read_carmen(path, lenient=True)
    assert len(log) == len(flaser) - 1 and log.skipped == 1
    assert f":{target + 1}:" in log.problems[0] and "skipped" in log.problems[0]
    assert target + 1 not in log.line_numbers


@pytest.mark.realdata
@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda line: line.rsplit(" ", 1)[0], "ODOM needs 10 fields"),
        (lambda line: _fields(line, _set_field(2, "NaN")), r"field 3 \(y\) is 'NaN'"),
        (lambda line: _fields(line, _set_field(7, "t")), r"\(timestamp\) is 't', not a number"),
    ],
)
def test_corrupted_odom_line_is_named(shared_data: Path, tmp_path: Path, edit, message) -> None:
    path, lines = _sample(shared_data, tmp_path, "intel-corrected.log.gz", 120)
    odom = [i for i, line in enumerate(lines) if line.startswith("ODOM")]
    target = odom[30]
    lines[target] = edit(lines[target])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match=message) as err:
        read_carmen(path)
    assert err.value.line == target + 1
    log = read_carmen(path, lenient=True)
    assert len(log.odom_stamps_s) == len(odom) - 1 and log.skipped == 1


@pytest.mark.realdata
def test_bad_param_value_is_named(shared_data: Path, tmp_path: Path) -> None:
    path, lines = _sample(shared_data, tmp_path, "aces-corrected.log.gz", 40)
    lines.insert(2, "PARAM robot_front_laser_max fifty nohost 0")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogFormatError, match="robot_front_laser_max is 'fifty'") as err:
        read_carmen(path)
    assert err.value.line == 3


@pytest.mark.realdata
def test_log_cut_mid_line_reads_its_whole_lines(shared_data: Path, tmp_path: Path) -> None:
    data = (shared_data / "intel-raw.clf").read_bytes()[:200_000]  # ends inside a FLASER line
    assert not data.endswith(b"\n")
    path = tmp_path / "cut.clf"
    path.write_bytes(data)
    whole = data[: data.rindex(b"\n") + 1].decode().count("FLASER ")
    log = read_carmen(path)  # strict, yet no error
    assert len(log) == whole and log.skipped == 1 and "partial" in log.problems[0]
    full = read_carmen(shared_data / "intel-raw.clf")
    for a, b in zip(log, full.observations[:whole], strict=True):
        np.testing.assert_array_equal(a.scan.ranges_m, b.scan.ranges_m)


@pytest.mark.realdata
def test_truncated_gzip_reads_every_whole_line(shared_data: Path, tmp_path: Path) -> None:
    data = (shared_data / "seattle-corrected.log.gz").read_bytes()
    path = tmp_path / "cut.log.gz"
    path.write_bytes(data[: len(data) // 2])
    log = read_carmen(path, reference=True)
    assert 0 < len(log) < 241
    full = read_carmen(shared_data / "seattle-corrected.log.gz")
    for a, b in zip(log, full.observations, strict=False):
        np.testing.assert_array_equal(a.scan.ranges_m, b.scan.ranges_m)
        np.testing.assert_array_equal(a.true_pose, b.true_pose)


def test_small_stamp_jitter_is_kept_but_a_big_jump_back_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "order.log"
    stamps = [1.0, 2.0, 1.5, 3.0]  # 1.5 is 0.5 s back: jitter
    path.write_text("".join(_flaser([1.0, 2.0, 3.0], stamp=t) + "\n" for t in stamps))
    log = read_carmen(path)
    assert [o.stamp_s for o in log] == stamps and log.out_of_order == 1
    assert log.out_of_order_lines == [3]
    with pytest.raises(LogFormatError, match="timestamp out of order") as err:
        read_carmen(path, max_backstep_s=0.1)
    assert err.value.line == 3


# -------------------------------------------------------------------------------- open_log


def test_open_log_sniffs_content_not_names(tmp_path: Path) -> None:
    carmen = tmp_path / "looks-like.jsonl"
    carmen.write_bytes(gzip.compress((_flaser([1.0, 2.0]) + "\n").encode()))
    assert len(open_log(carmen, max_range_m=5.0)) == 1
    run = tmp_path / "run.log"
    RunLogWriter(run, RunLogHeader(world=None, seed=None, sensors={})).close()
    assert isinstance(open_log(run), RunLog)
    with pytest.raises(LogFormatError, match="CARMEN logs only"):
        open_log(run, max_range_m=5.0)
    tum = tmp_path / "traj.txt"
    tum.write_text("# t x y z qx qy qz qw\n1.0 0 0 0 0 0 0 1\n")
    with pytest.raises(LogFormatError, match="read_tum"):
        open_log(tum)
    junk = tmp_path / "junk.bin"
    junk.write_text("1 2 3\n")
    with pytest.raises(LogFormatError, match="nor a CARMEN log"):
        open_log(junk)
    (tmp_path / "empty").write_text("")
    with pytest.raises(LogFormatError, match="empty file"):
        open_log(tmp_path / "empty")


def test_run_logs_and_carmen_logs_share_one_interface(tmp_path: Path) -> None:
    import json

    from sensors.logs import SensorLog

    carmen = tmp_path / "robot.log"
    carmen.write_text("PARAM robot_front_laser_max 5.0\n" + _flaser([1.0, 2.0]) + "\n")
    run = tmp_path / "run.jsonl"
    RunLogWriter(run, RunLogHeader(world="fig3", seed=3, sensors={"laser": {"n": 2}})).close()
    clf, rl = open_log(carmen), open_log(run)
    for log in (clf, rl):
        assert isinstance(log, SensorLog)
        json.dumps(log.metadata)  # plain data
        assert list(log) == log.observations and log.path.exists()
    assert (clf.source, clf.world) == ("CARMEN log", None)
    assert clf.metadata["params"] == {"robot_front_laser_max": "5.0"}
    assert (rl.source, rl.world) == ("run log", "fig3")
    assert rl.metadata["seed"] == 3 and rl.metadata["sensors"] == {"laser": {"n": 2}}
