"""Batching into rerun columns: the rows of many cycles, turned into ``send_columns`` columns
through rerun's own column builders (``rr.Points2D.columns(...).partition(lengths)`` and
the like), so that every column has exactly the Arrow datatype rerun's viewer draws.

Issue 11: columns built by hand as ``FixedSizeList(2 x nullable Float32)`` were recorded and
never drawn. The one place raw Arrow remains is a strip column of variable-length strips
(chains, paths): the builder given a list of (n_i, 2) arrays converts strip by strip (27 ms
for 2,560 small strips, measured), so the strips are handed to the same builder as one
``pa.ListArray`` of rerun's own ``LineStrip2D`` datatype (taken from rerun, not written
here; the builder takes such an array as it is).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache

import numpy as np
import pyarrow as pa
import rerun as rr

from viz.drawables import stack_xy

MAX_PATH_POINTS = 2000  # a longer path is thinned in its ``before`` rows


@dataclass
class Rows:
    """Rows of one entity (or of one group of entities) waiting to be sent in columns: one
    item a cycle (a second item in the same cycle replaces the first: latest wins)."""

    cycles: list[int] = field(default_factory=list)
    stamps_s: list[float] = field(default_factory=list)
    data: list = field(default_factory=list)

    def add(self, cycle: int, stamp_s: float, item) -> None:
        if self.cycles and self.cycles[-1] == cycle:
            self.data[-1] = item
            return
        self.cycles.append(cycle)
        self.stamps_s.append(stamp_s)
        self.data.append(item)

    def subset(self, keep: Sequence[int]) -> Rows:
        """The rows at positions ``keep``, in order."""
        return Rows(
            [self.cycles[k] for k in keep],
            [self.stamps_s[k] for k in keep],
            [self.data[k] for k in keep],
        )


class GrowingXY:
    """An append-only (n, 2) array; ``view()`` is the (n, 2) part filled so far."""

    def __init__(self, capacity: int = 256) -> None:
        self._xy = np.empty((capacity, 2))
        self._n = 0

    def extend(self, xy: np.ndarray) -> None:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        need = self._n + len(xy)
        if need > len(self._xy):
            grown = np.empty((max(need, 2 * len(self._xy)), 2))
            grown[: self._n] = self._xy[: self._n]
            self._xy = grown
        self._xy[self._n : need] = xy
        self._n = need

    def __len__(self) -> int:
        return self._n

    def view(self) -> np.ndarray:
        return self._xy[: self._n]


def time_columns(cycles: Sequence[int], stamps_s: Sequence[float]) -> list[rr.TimeColumn]:
    """The two timelines of a batch: ``cycle`` (sequence) and ``sim_time`` (duration, s)."""
    return [
        rr.TimeColumn("cycle", sequence=np.asarray(cycles, dtype=np.int64)),
        rr.TimeColumn("sim_time", duration=np.asarray(stamps_s, dtype=float)),
    ]


def rows_time_columns(rows: Rows) -> list[rr.TimeColumn]:
    return time_columns(rows.cycles, rows.stamps_s)


def pose_columns(poses: np.ndarray):
    """Transform3D columns (translation, rotation about z) of SE(2) poses (n, 3), one a row."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    n = len(poses)
    translation = np.zeros((n, 3), dtype=np.float32)
    translation[:, :2] = poses[:, :2]
    quaternion = np.zeros((n, 4), dtype=np.float32)  # xyzw
    quaternion[:, 2] = np.sin(0.5 * poses[:, 2])
    quaternion[:, 3] = np.cos(0.5 * poses[:, 2])
    return rr.Transform3D.columns(translation=translation, quaternion=quaternion)


def points_columns(
    positions_xy: np.ndarray,
    lengths: Sequence[int],
    class_ids: np.ndarray | None = None,
    **fields,
):
    """Points2D columns: all rows' points (N, 2) one row after another, ``lengths[k]`` points
    in row k; optional class ids (N,) and other per-point fields (colors, labels, radii)."""
    xy = np.ascontiguousarray(np.asarray(positions_xy).reshape(-1, 2), dtype=np.float32)
    if class_ids is not None:
        fields["class_ids"] = np.asarray(class_ids, dtype=np.uint16)
    return rr.Points2D.columns(positions=xy, **fields).partition(np.asarray(lengths, np.int32))


@cache
def _strip_datatype() -> pa.DataType:
    """rerun's own Arrow datatype of one LineStrip2D (asked of rerun, not written here)."""
    return rr.components.LineStrip2DBatch([[[0.0, 0.0], [1.0, 1.0]]]).as_arrow_array().type


def strips_array(vertices_xy: np.ndarray, strip_lengths: Sequence[int]) -> pa.Array:
    """Variable-length strips given as all their vertices (V, 2), strip after strip, and each
    strip's vertex count: one Arrow array of rerun's LineStrip2D datatype."""
    datatype = _strip_datatype()
    offsets = np.zeros(len(strip_lengths) + 1, dtype=np.int32)
    np.cumsum(np.asarray(strip_lengths, dtype=np.int32), out=offsets[1:])
    flat = np.ascontiguousarray(np.asarray(vertices_xy).reshape(-1), dtype=np.float32)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat), type=datatype.value_type)
    return pa.ListArray.from_arrays(pa.array(offsets), points, type=datatype)


def strips_columns(
    vertices_xy: np.ndarray,
    strip_lengths: Sequence[int],
    lengths: Sequence[int],
    **fields,
):
    """LineStrips2D columns of variable-length strips (see ``strips_array``), ``lengths[k]``
    strips in row k; optional per-strip fields (colors, labels, radii)."""
    strips = strips_array(vertices_xy, strip_lengths)
    return rr.LineStrips2D.columns(strips=strips, **fields).partition(np.asarray(lengths, np.int32))


def strip_list_columns(strips: Sequence[np.ndarray], lengths: Sequence[int], **fields):
    """LineStrips2D columns from a list of (n_i, 2) strips, ``lengths[k]`` strips in row k."""
    return strips_columns(stack_xy(strips), [len(s) for s in strips], lengths, **fields)


def fixed_strips_columns(strips: np.ndarray, lengths: Sequence[int]):
    """LineStrips2D columns from (S, K, 2) strips of K vertices each, ``lengths[k]`` strips in
    row k (the builder is fast on one 3-d array)."""
    strips = np.asarray(strips, dtype=np.float32)
    if not len(strips):
        return strips_columns(np.zeros((0, 2)), [], lengths)
    return rr.LineStrips2D.columns(strips=strips).partition(np.asarray(lengths, np.int32))


def scalar_columns(values: Sequence[float]):
    """Scalars columns, one value a row."""
    return rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64))


def image_buffer_columns(images: Sequence[np.ndarray], depth: bool = False):
    """The pixel buffers of u8 images of one format (logged before), one image a row, as an
    Image (or, with ``depth``, a DepthImage) buffer column."""
    archetype = rr.DepthImage if depth else rr.Image
    return archetype.columns(buffer=[np.ascontiguousarray(im).reshape(-1) for im in images])


def text_log_columns(texts: Sequence[str], levels: Sequence[str]):
    """TextLog columns, one line a row."""
    return rr.TextLog.columns(text=list(texts), level=list(levels))


def posed_points(poses: np.ndarray, points: Sequence[np.ndarray]) -> np.ndarray:
    """Each row's points (frame b) through its own pose T_a_b, float32 (N, 2)."""
    lengths = [len(p) for p in points]
    out = np.empty((sum(lengths), 2), dtype=np.float32)
    start = 0
    # one small matrix product per row beats repeating the pose for every point
    for (x, y, theta), p, n in zip(poses, points, lengths, strict=True):
        if n:
            c, s = np.cos(theta), np.sin(theta)
            out[start : start + n] = p @ np.array([[c, s], [-s, c]]) + (x, y)
            start += n
    return out


def posed_rows_xy(poses: np.ndarray, xy: np.ndarray, counts: Sequence[int]) -> np.ndarray:
    """Stacked points (N, 2), ``counts[k]`` of them in the frame of pose k (n, 3), to the
    poses' common frame, vectorised: (N, 2)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if not len(xy):
        return np.zeros((0, 2))
    T = np.repeat(np.asarray(poses, dtype=float).reshape(-1, 3), counts, axis=0)
    c, s = np.cos(T[:, 2]), np.sin(T[:, 2])
    return np.column_stack(
        [T[:, 0] + c * xy[:, 0] - s * xy[:, 1], T[:, 1] + s * xy[:, 0] + c * xy[:, 1]]
    )


def thinned(n: int) -> np.ndarray:
    """Indices of the first ``n`` path points, at most MAX_PATH_POINTS of them, last kept."""
    if n <= MAX_PATH_POINTS:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, MAX_PATH_POINTS).round().astype(int))


__all__ = [
    "GrowingXY",
    "MAX_PATH_POINTS",
    "Rows",
    "fixed_strips_columns",
    "image_buffer_columns",
    "points_columns",
    "pose_columns",
    "posed_points",
    "posed_rows_xy",
    "rows_time_columns",
    "scalar_columns",
    "strip_list_columns",
    "strips_array",
    "strips_columns",
    "text_log_columns",
    "thinned",
    "time_columns",
]
