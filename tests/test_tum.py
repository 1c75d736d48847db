"""TUM trajectories: exact round trip, evo's layout, atomic writes, bad lines named."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sensors.errors import LogFormatError
from sensors.geometry import wrap_angle
from sensors.logs import read_tum, write_tum


def _trajectory(n: int = 50, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    stamps = np.cumsum(rng.uniform(0.01, 0.5, n)) + 1e9 / 3.0  # large, unround stamps
    poses = np.column_stack(
        [rng.normal(0, 20, n), rng.normal(0, 20, n), rng.uniform(-np.pi, np.pi, n)]
    )
    return stamps, poses


def test_round_trip(tmp_path: Path) -> None:
    stamps, poses = _trajectory()
    write_tum(tmp_path / "t.tum", stamps, poses)
    s, p = read_tum(tmp_path / "t.tum")
    np.testing.assert_array_equal(s, stamps)  # repr: bit for bit
    np.testing.assert_array_equal(p[:, :2], poses[:, :2])
    np.testing.assert_allclose(wrap_angle(p[:, 2] - poses[:, 2]), 0.0, atol=1e-14)


def test_yaw_is_read_back_wrapped(tmp_path: Path) -> None:
    write_tum(tmp_path / "t.tum", [0.0, 1.0], [[0, 0, 3.5], [0, 0, -7.0]])
    _, p = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(p[:, 2], [3.5 - 2 * math.pi, -7.0 + 2 * math.pi], atol=1e-14)


def test_written_layout_is_tum(tmp_path: Path) -> None:
    """What evo reads: `t x y z qx qy qz qw`, space-separated, '#' comments."""
    write_tum(tmp_path / "t.tum", [1.5], [[2.0, -3.0, math.pi / 2]], comment="made by a test")
    lines = (tmp_path / "t.tum").read_text().splitlines()
    assert lines[0] == "# made by a test" and lines[1].startswith("#")
    values = [float(v) for v in lines[2].split()]
    assert len(values) == 8
    t, x, y, z, qx, qy, qz, qw = values
    assert (t, x, y, z, qx, qy) == (1.5, 2.0, -3.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose([qz, qw], [math.sqrt(0.5), math.sqrt(0.5)])


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path: Path) -> None:
    path = tmp_path / "t.tum"
    write_tum(path, [0.0, 1.0], [[0, 0, 0], [1, 0, 0]])
    before = path.read_bytes()
    with pytest.raises(LogFormatError, match="must increase"):
        write_tum(path, [1.0, 0.5], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(LogFormatError, match="finite"):
        write_tum(path, [0.0, 1.0], [[0, 0, np.nan], [1, 0, 0]])
    with pytest.raises(LogFormatError, match=r"\(N, 3\)"):
        write_tum(path, [0.0, 1.0], [[0, 0], [1, 0]])
    assert path.read_bytes() == before
    write_tum(path, [5.0], [[1, 2, 3]])  # replaces
    assert len(read_tum(path)[0]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.tum"]


def test_empty_trajectory(tmp_path: Path) -> None:
    write_tum(tmp_path / "e.tum", np.zeros(0), np.zeros((0, 3)))
    s, p = read_tum(tmp_path / "e.tum")
    assert s.shape == (0,) and p.shape == (0, 3)


GOOD = "1.0 0 0 0 0 0 0 1"


@pytest.mark.parametrize(
    "bad_line, message",
    [
        ("2.0 1 2 0 0 0 0", "8 fields"),
        ("2.0 1 two 0 0 0 0 1", "y is 'two', not a number"),
        ("2.0 1 2 0 0 0 nan 1", "qz is 'nan', not finite"),
        ("0.5 1 2 0 0 0 0 1", "timestamp out of order"),
        ("1.0 1 2 0 0 0 0 1", "timestamp out of order"),
        ("2.0 1 2 0 0 0 0.5 0.5", "quaternion norm"),
    ],
)
def test_bad_line_is_named(tmp_path: Path, bad_line: str, message: str) -> None:
    path = tmp_path / "bad.tum"
    path.write_text(f"# header\n{GOOD}\n\n{bad_line}\n")
    with pytest.raises(LogFormatError, match=message) as err:
        read_tum(path)
    assert err.value.line == 4 and "bad.tum:4:" in str(err.value)


@pytest.mark.realdata
def test_reads_the_intel_reference(shared_data: Path) -> None:
    stamps, poses = read_tum(shared_data / "intel-raw.reference.tum")
    assert stamps.shape == (174,) and poses.shape == (174, 3)
    assert stamps[0] == 8.0
    np.testing.assert_allclose(
        poses[0], [0.679250, -0.069866, 2 * math.atan2(-0.820919860, 0.571043416)], atol=1e-9
    )
    assert np.all(np.diff(stamps) > 0)
