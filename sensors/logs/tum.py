"""TUM trajectories (``t x y z qx qy qz qw``, one pose a line), as read by evo.

This project's trajectories are planar: a pose is ``[x, y, theta]`` (metres, radians), written
with ``z = 0`` and the quaternion of a rotation by ``theta`` about z. Reading keeps ``x``, ``y``
and the yaw of the quaternion; ``#`` comments and blank lines are skipped. Stamps must increase
strictly (a trajectory keyed by time cannot hold two poses at one time). Every value must be a
finite number and every quaternion of unit norm (within 1e-3, the rounding of a 6-digit file);
anything else raises :class:`LogFormatError` naming file and line.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from sensors.atomic import write_bytes
from sensors.errors import LogFormatError

_FIELDS = ["t", "x", "y", "z", "qx", "qy", "qz", "qw"]
_UNIT_TOLERANCE = 1e-3


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps_s (N,), poses (N, 3) as x, y, yaw)`` of a TUM trajectory file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(str(path), None, f"cannot read: {exc}") from exc
    rows: list[list[float]] = []
    previous = -math.inf
    for lineno, line in enumerate(text.splitlines(), start=1):
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        if len(tokens) != 8:
            raise LogFormatError(
                str(path),
                lineno,
                f"a TUM pose has 8 fields (t x y z qx qy qz qw), got {len(tokens)}",
            )
        values = []
        for name, tok in zip(_FIELDS, tokens, strict=True):
            try:
                v = float(tok)
            except ValueError:
                raise LogFormatError(
                    str(path), lineno, f"{name} is {tok!r}, not a number"
                ) from None
            if not math.isfinite(v):
                raise LogFormatError(str(path), lineno, f"{name} is {tok!r}, not finite")
            values.append(v)
        t, _x, _y, _z, qx, qy, qz, qw = values
        if t <= previous:
            raise LogFormatError(
                str(path),
                lineno,
                f"timestamp out of order: {t!r} s does not follow {previous!r} s",
            )
        norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if abs(norm - 1.0) > _UNIT_TOLERANCE:
            raise LogFormatError(str(path), lineno, f"quaternion norm is {norm:.6f}, not 1")
        previous = t
        rows.append(values)
    if not rows:
        return np.zeros(0), np.zeros((0, 3))
    a = np.array(rows)
    qx, qy, qz, qw = a[:, 4], a[:, 5], a[:, 6], a[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return a[:, 0].copy(), np.column_stack([a[:, 1], a[:, 2], yaw])


def write_tum(
    path: str | os.PathLike, stamps_s: np.ndarray, poses_xytheta: np.ndarray, comment: str = ""
) -> None:
    """Write a planar trajectory as TUM, atomically (a temp file, then ``os.replace``).

    Floats are written with ``repr`` so ``x``, ``y`` and ``t`` read back exactly and the yaw
    to within 1e-15 rad. ``comment`` becomes ``#`` lines at the top (evo skips them).
    """
    path = Path(path)
    stamps = np.asarray(stamps_s, dtype=float).reshape(-1)
    poses = np.asarray(poses_xytheta, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or poses.shape[0] != stamps.shape[0]:
        raise LogFormatError(
            str(path), None, f"need (N,) stamps and (N, 3) poses, got {stamps.shape}, {poses.shape}"
        )
    if not (np.all(np.isfinite(stamps)) and np.all(np.isfinite(poses))):
        raise LogFormatError(str(path), None, "stamps and poses must be finite")
    if np.any(np.diff(stamps) <= 0):
        k = int(np.flatnonzero(np.diff(stamps) <= 0)[0]) + 1
        raise LogFormatError(str(path), None, f"stamps must increase (pose {k} does not)")
    half = poses[:, 2] / 2.0
    qz, qw = np.sin(half), np.cos(half)
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append("# t x y z qx qy qz qw")
    for t, (x, y, _), z_, w_ in zip(
        stamps.tolist(), poses.tolist(), qz.tolist(), qw.tolist(), strict=True
    ):
        lines.append(f"{t!r} {x!r} {y!r} 0.0 0.0 0.0 {z_!r} {w_!r}")
    data = ("\n".join(lines) + "\n").encode("utf-8")
    write_bytes(path, data)


__all__ = ["read_tum", "write_tum"]
