"""GUIEX live views: a ``diktiometric.sink.Sink`` that logs to rerun (viewer, web, .rrd, memory).

Entity-path tree (one tree; the map and negotiation issues extend it under ``map/`` and
``negotiation/``). All 2D content is in metres in the world frame unless it says otherwise.

```
/                                 AnnotationContext: corner kinds (class ids 1 convex,
                                  2 concave, 3 ending) and ending reasons (10 occluded,
                                  11 no_echo, 12 field_of_view, 13 depth_jump) — static
world                             y-up mirror (rerun's 2D views draw y down) — static
world/obstacles/{material}        LineStrips2D of the obstacle segments (wall, glass,
                                  absorber) — static, simulation only
world/laser                       Transform3D T_world_sensor + Points2D: the current scan's
                                  hits, in the sensor frame
world/laser_map                   Points2D: the 5 cm cells hit by the laser so far (of
                                  every 4th cycle), at their centres, updated once per batch
world/sonar                       Transform3D T_world_robot of the ring's reading
world/sonar/cones                 LineStrips2D: the beam cone of each echoing transducer,
                                  out to its echo (robot frame)
world/sonar/echoes                Points2D: the echo points on the cone axes (robot frame)
world/local_view                  Transform3D T_world_view: the robot's (true, else
                                  odometric) pose at the scan
world/local_view/corners          Points2D: the current local view's corners by kind (view
                                  frame)
robot                             y-up mirror — static
robot/true                        Transform3D T_world_robot (simulation only)
robot/true/body                   LineStrips2D: disk and heading (robot frame) — static
robot/odometry                    Transform3D T_odom_robot
robot/odometry/body               LineStrips2D — static
robot/paths/true                  LineStrip2D: the true path of the last (up to 32) cycles
robot/paths/true/before           LineStrip2D: the true path before that (the two join up)
robot/paths/odometry              LineStrip2D: the odometric path, likewise
robot/paths/odometry/before
local_view                        y-up mirror — static. Everything below: the view frame
                                  (the robot frame at the scan)
local_view/robot                  LineStrips2D: the robot's disk — static
local_view/scan                   Points2D: the scan points the view was built from
local_view/edges                  LineStrips2D: one strip per chain through its corners
local_view/corners                Points2D by kind (class ids), every corner
local_view/ending                 Points2D: ending corners, larger; class id = the reason,
                                  shown as its label
local_view/covariances            LineStrips2D: 2-sigma ellipses of the corners
grid                              y-up mirror — static
grid/occupancy                    Transform3D: origin of cell (0, 0), scale = cell size
grid/occupancy/image              Image (L8): occupied black, free white, unknown grey;
                                  row iy = cells along y
grid/entropy                      Transform3D, likewise
grid/entropy/image                DepthImage (u8, meter 255: value/255 = bits) of the
                                  cells' entropy, 0..1 bit, viridis
stats/{name}                      Scalars per cycle (laser/points, sonar/echoes, ...)
log                               TextLog
map/places/{id}/...               (reserved for the diktiometric map)
negotiation/...                   (reserved for the proposal mechanism)
```

Timelines: ``cycle`` (sequence) and ``sim_time`` (duration, the observation's stamp).

Speed: per-cycle data is buffered and sent in columns (``send_columns``) every
``flush_every`` cycles or ``max_latency_s`` of wall time, whichever comes first; one columnar
call costs about as much as one ``log`` call, so batching is what keeps the sink cheap. A live
viewer lags by at most that latency (or one cycle, if a cycle takes longer). Local views are
kept as they are and turned into arrays for a whole batch at once; an occupancy grid after the
first (same frame and format) sends its pixels only, in the batch. Measured figures:
``docs/viz.md`` (``diktiometric bench viz``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr

from diktiometric.lasmap.views import CornerKind, LocalView
from sensors.errors import ConfigError
from sensors.geometry import transform_points
from viz.blueprint import build_blueprint
from viz.drawables import (
    CORNER_CLASS_IDS,
    ENDING_CLASS_IDS,
    UNKNOWN_ENDING_CLASS_ID,
    covariance_ellipses,
    local_view_arrays,
)
from viz.style import (
    CORNER_COLOURS,
    EDGE_COLOUR,
    LASER_COLOUR,
    MATERIAL_COLOURS,
    ROBOT_COLOURS,
    SONAR_COLOUR,
    rgb,
)

log = logging.getLogger(__name__)

APP_ID = "diktiometric"
MAX_PATH_POINTS = 2000  # a longer path is thinned in its ``before`` rows
PATH_WINDOW = 32  # cycles: a path row holds at most this many new points
CONE_ARC_POINTS = 7
LASER_MAP_CELL_M = 0.05
LASER_MAP_EVERY = 4  # cycles: the laser map is an overview, one scan in four feeds it
ROOTS_2D = ("world", "robot", "local_view", "grid", "map")
_Y_UP = rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0]))


@dataclass
class _Rows:
    """Rows of one entity (or of one group of entities) waiting to be sent in columns."""

    cycles: list[int] = field(default_factory=list)
    stamps_s: list[float] = field(default_factory=list)
    data: list = field(default_factory=list)

    def add(self, cycle: int, stamp_s: float, item) -> None:
        if self.cycles and self.cycles[-1] == cycle:
            # a second value in the same cycle replaces the first (latest wins)
            self.data[-1] = item
            return
        self.cycles.append(cycle)
        self.stamps_s.append(stamp_s)
        self.data.append(item)

    def clear(self) -> None:
        self.cycles.clear()
        self.stamps_s.clear()
        self.data.clear()


class _GrowingXY:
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


class _Arrow:
    """A ready pyarrow array posing as a component batch (for variable-length strips)."""

    def __init__(self, array: pa.Array) -> None:
        self._array = array

    def as_arrow_array(self) -> pa.Array:
        return self._array


def _strips_batch(strips: list[np.ndarray]) -> _Arrow:
    inner = np.vstack(strips).astype(np.float32) if strips else np.zeros((0, 2), np.float32)
    offsets = np.zeros(len(strips) + 1, dtype=np.int32)
    offsets[1:] = np.cumsum([len(s) for s in strips])
    points = pa.FixedSizeListArray.from_arrays(pa.array(inner.reshape(-1)), 2)
    return _Arrow(pa.ListArray.from_arrays(pa.array(offsets), points))


def _flat_strips_batch(vertices_xy: np.ndarray, lengths: np.ndarray) -> _Arrow:
    """Strips given as all their vertices (N, 2) one strip after another, and their lengths."""
    offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    flat = np.ascontiguousarray(vertices_xy, dtype=np.float32).reshape(-1)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat), 2)
    return _Arrow(pa.ListArray.from_arrays(pa.array(offsets), points))


def disk_outline(radius_m: float, n: int = 33) -> np.ndarray:
    """(n, 2) closed circle of the robot's disk, robot frame."""
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return radius_m * np.column_stack([np.cos(t), np.sin(t)])


def sonar_cones_world_xy(
    T_world_robot: np.ndarray,
    ranges_m: np.ndarray,
    angles_rad: np.ndarray,
    offsets_robot_xy: np.ndarray,
    half_angle_rad: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed cone outlines ``(K, CONE_ARC_POINTS + 2, 2)`` of the K echoing transducers,
    and their echo points ``(K, 2)``, in the world frame."""
    ok = np.isfinite(ranges_m)
    r = ranges_m[ok][:, None]
    a = angles_rad[ok]
    spread = np.linspace(-half_angle_rad, half_angle_rad, CONE_ARC_POINTS)
    arc_a = a[:, None] + spread[None, :]
    apex = offsets_robot_xy[ok]
    arc = apex[:, None, :] + np.stack([r * np.cos(arc_a), r * np.sin(arc_a)], axis=-1)
    cones = np.concatenate([apex[:, None, :], arc, apex[:, None, :]], axis=1)
    echoes = apex + np.column_stack([r[:, 0] * np.cos(a), r[:, 0] * np.sin(a)])
    shape = cones.shape
    cones_w = transform_points(T_world_robot, cones.reshape(-1, 2)).reshape(shape)
    return cones_w, transform_points(T_world_robot, echoes)


class RerunSink:
    """Logs everything handed to it to one ``rr.RecordingStream`` (see the module docstring)."""

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        flush_every: int = 256,
        max_latency_s: float = 0.5,
        background: bool = False,
    ) -> None:
        if flush_every < 1:
            raise ValueError("flush_every must be >= 1")
        self.rec = recording
        self.flush_every = flush_every
        self.max_latency_s = max_latency_s
        self._cycle = 0
        self._stamp_s = 0.0
        self._rows: dict[tuple[str, str], _Rows] = {}
        self._cycles_buffered = 0
        self._last_flush = time.perf_counter()
        self._radius_m = 0.3
        self._true_body_logged = False
        self._T_world_robot: np.ndarray | None = None
        self._paths = {"true": _GrowingXY(), "odometry": _GrowingXY()}
        self._closed = False
        # background=True: batches are encoded and sent by a worker thread. Measured on 2
        # cores it is slower than sending in the robot's thread (the GIL), hence off by default
        self._queue: queue.Queue | None = None
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None
        if background:
            self._queue = queue.Queue(maxsize=2)
            self._worker = threading.Thread(target=self._work, name="rerun-sink", daemon=True)
            self._worker.start()
        self._rec_time_set = False
        self._grid_placement: tuple | None = None
        self._laser_map: list[np.ndarray] = []
        self._laser_map_keys = np.zeros(0, dtype=np.int64)
        self._log_static_frame()

    # --- the Sink protocol -------------------------------------------------------------

    def world(
        self,
        segments_by_material: Mapping[str, np.ndarray],
        start_pose: np.ndarray,
        radius_m: float,
    ) -> None:
        rec = self.rec
        self._radius_m = float(radius_m)
        for material, segs in segments_by_material.items():
            segs = np.asarray(segs, dtype=float).reshape(-1, 2, 2)
            rec.log(
                f"world/obstacles/{material}",
                rr.LineStrips2D(
                    segs,
                    colors=rgb(MATERIAL_COLOURS.get(material, "#888888")),
                    radii=0.03 if material == "wall" else 0.025,
                    labels=None,
                ),
                static=True,
            )
        body = self._body_strips(self._radius_m)
        rec.log(
            "robot/odometry/body",
            rr.LineStrips2D(body, colors=rgb(ROBOT_COLOURS["odometry"]), radii=0.015),
            static=True,
        )
        rec.log(
            "local_view/robot",
            rr.LineStrips2D(body, colors=(120, 120, 120), radii=0.015),
            static=True,
        )
        rec.log(
            "log",
            rr.TextLog(
                f"world: {sum(len(s) for s in segments_by_material.values())} segments, "
                f"start {np.round(np.asarray(start_pose, float), 3).tolist()}, "
                f"robot radius {radius_m:.3f} m",
                level="INFO",
            ),
            static=True,
        )

    def set_time(self, cycle: int, stamp_s: float) -> None:
        if int(cycle) != self._cycle:
            self._cycles_buffered += 1
            if (
                self._cycles_buffered >= self.flush_every
                or time.perf_counter() - self._last_flush >= self.max_latency_s
            ):
                self.flush(wait=False)
        self._cycle = int(cycle)
        self._stamp_s = float(stamp_s)
        self._rec_time_set = False

    def robot(self, T_odom_robot: np.ndarray, T_world_robot_true: np.ndarray | None) -> None:
        # the paths are grown from these poses when the batch is sent
        self._add("robot/odometry", "transform", np.asarray(T_odom_robot, dtype=float))
        if T_world_robot_true is not None:
            if not self._true_body_logged:
                self.rec.log(
                    "robot/true/body",
                    rr.LineStrips2D(
                        self._body_strips(self._radius_m),
                        colors=rgb(ROBOT_COLOURS["true"]),
                        radii=0.02,
                    ),
                    static=True,
                )
                self._true_body_logged = True
            self._add("robot/true", "transform", np.asarray(T_world_robot_true, dtype=float))
            self._T_world_robot = np.asarray(T_world_robot_true, dtype=float)
        else:
            self._T_world_robot = np.asarray(T_odom_robot, dtype=float)

    def laser(self, T_world_sensor: np.ndarray, points_sensor_xy: np.ndarray) -> None:
        # geometry is deferred to the flush, where it runs once for many cycles
        T_world_sensor = np.asarray(T_world_sensor, dtype=float)
        pts = np.asarray(points_sensor_xy, dtype=float).reshape(-1, 2)
        self._add("world/laser", "posed_points", (T_world_sensor, pts))

    def sonar(
        self,
        T_world_robot: np.ndarray,
        ranges_m: np.ndarray,
        angles_rad: np.ndarray,
        offsets_robot_xy: np.ndarray,
        half_angle_rad: float,
    ) -> None:
        row = (
            np.asarray(T_world_robot, dtype=float),
            np.asarray(ranges_m, dtype=float),
            np.asarray(angles_rad, dtype=float),
            np.asarray(offsets_robot_xy, dtype=float).reshape(-1, 2),
            float(half_angle_rad),
        )
        self._add("world/sonar", "sonar", row)

    def local_view(self, view: LocalView) -> None:
        # kept as it is: its arrays are built at the flush, for all the batch's views at once
        # (per view, the small numpy calls cost more than the numbers they move)
        self._add("local_view", "local_view", (view, self._T_world_robot))

    def occupancy(
        self,
        prob_grid: np.ndarray,
        entropy_grid: np.ndarray,
        origin_xy: np.ndarray,
        resolution_m: float,
    ) -> None:
        prob = np.asarray(prob_grid, dtype=float)
        ent = np.asarray(entropy_grid, dtype=float)
        if prob.ndim != 2 or ent.shape != prob.shape:
            raise ValueError(f"occupancy: grids of shapes {prob.shape} and {ent.shape}")
        placement = (float(origin_xy[0]), float(origin_xy[1]), float(resolution_m))
        # x + 0.5 truncated = x rounded, for x >= 0; in place, one buffer
        grey = np.multiply(prob, -255.0)
        grey += 255.5
        np.clip(grey, 0.0, 255.0, out=grey)
        grey = grey.astype(np.uint8)
        # entropy in 1/255 bit steps: a quarter of the bytes of float32, and plenty to see
        ent_u8 = np.multiply(ent, 255.0)
        ent_u8 += 0.5
        np.clip(ent_u8, 0.0, 255.0, out=ent_u8)
        ent_u8 = ent_u8.astype(np.uint8)
        if (placement, prob.shape) != self._grid_placement:
            # the grid's frame and the images' format, logged when they change (at the first
            # grid, in practice only then), each with the full image of this cycle
            self._set_recording_time()
            place = rr.Transform3D(
                translation=[placement[0], placement[1], 0.0],
                scale=[placement[2], placement[2], 1.0],
            )
            self.rec.log("grid/occupancy", place)
            self.rec.log("grid/entropy", place)
            self.rec.log("grid/occupancy/image", rr.Image(grey, color_model="L"))
            self.rec.log("grid/entropy/image", rr.DepthImage(ent_u8))
            self._grid_placement = (placement, prob.shape)
            return
        # later grids of the same format: their pixels only, sent in one column a batch (one
        # log call per image cost ~1 ms, most of it the SDK's per-call work)
        self._add("grid/occupancy/image", "image_buffer", grey)
        self._add("grid/entropy/image", "depth_buffer", ent_u8)

    # The map of places and the negotiation are drawn under ``map/`` and ``negotiation/``
    # (their paths are reserved above); until they are, the sink accepts and drops them.
    def map(self, places, arcs, current_place_id) -> None:
        pass

    def negotiation(self, round_id, proposals, chosen_id, path_world_xy) -> None:
        pass

    def agent_message(self, sender, receiver, kind, text) -> None:
        pass

    def scalar(self, name: str, value: float) -> None:
        self._add(f"stats/{name}", "scalar", float(value))

    def text(self, level: str, message: str) -> None:
        self._set_recording_time()
        self.rec.log("log", rr.TextLog(message, level=level))

    def flush(self, wait: bool = True) -> None:
        """Send the buffered cycles; ``wait=False`` leaves the sending to the worker."""
        self._raise_worker_error()
        batch = [(path, kind, rows) for (path, kind), rows in self._rows.items() if rows.cycles]
        self._rows = {}
        self._cycles_buffered = 0
        self._last_flush = time.perf_counter()
        if batch:
            if self._queue is None:
                self._send_batch(batch)
            else:
                self._queue.put(batch)
        if wait and self._queue is not None:
            self._queue.join()
            self._raise_worker_error()

    def close(self) -> None:
        if self._closed:
            return
        self.flush()
        if self._worker is not None:
            self._queue.put(None)
            self._worker.join()
            self._worker = None
        # bounded: a viewer that went away must not hold the robot's process forever
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self._closed = True

    # --- internals ---------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is None:
                    return
                if self._worker_error is None:
                    self._send_batch(item)
            except BaseException as exc:  # handed to the caller at its next flush
                self._worker_error = exc
            finally:
                self._queue.task_done()

    def _raise_worker_error(self) -> None:
        if self._worker_error is not None:
            exc, self._worker_error = self._worker_error, None
            raise RuntimeError("rerun sink: sending a batch failed") from exc

    def _send_batch(self, batch: list) -> None:
        for path, kind, rows in batch:
            self._send(path, kind, rows)

    def _set_recording_time(self) -> None:
        if not self._rec_time_set:
            self.rec.set_time("cycle", sequence=self._cycle)
            self.rec.set_time("sim_time", duration=self._stamp_s)
            self._rec_time_set = True

    def _log_static_frame(self) -> None:
        rec = self.rec
        rec.log(
            "/",
            rr.AnnotationContext(
                [
                    (CORNER_CLASS_IDS[k], str(k), rgb(CORNER_COLOURS[str(k)]))
                    for k in (CornerKind.CONVEX, CornerKind.CONCAVE, CornerKind.ENDING)
                ]
                + [
                    (cid, str(reason), rgb(CORNER_COLOURS["ending"]))
                    for reason, cid in ENDING_CLASS_IDS.items()
                ]
                + [(UNKNOWN_ENDING_CLASS_ID, "ending", rgb(CORNER_COLOURS["ending"]))]
            ),
            static=True,
        )
        for root in ROOTS_2D:
            rec.log(root, _Y_UP, static=True)
        # the look of the per-cycle entities, logged once: static components join the
        # positions logged every cycle, and a single colour or radius applies to them all
        looks = {
            "world/laser": rr.Points2D.from_fields(colors=[rgb(LASER_COLOUR)], radii=[0.025]),
            "world/laser_map": rr.Points2D.from_fields(colors=[(150, 150, 150)], radii=[0.02]),
            "world/sonar/echoes": rr.Points2D.from_fields(colors=[rgb(SONAR_COLOUR)], radii=[0.05]),
            "world/sonar/cones": rr.LineStrips2D.from_fields(
                colors=[rgb(SONAR_COLOUR)], radii=[0.008]
            ),
            "world/local_view/corners": rr.Points2D.from_fields(radii=[0.09]),
            "robot/paths/true": rr.LineStrips2D.from_fields(
                colors=[rgb(ROBOT_COLOURS["true"])], radii=[0.02]
            ),
            "robot/paths/odometry": rr.LineStrips2D.from_fields(
                colors=[rgb(ROBOT_COLOURS["odometry"])], radii=[0.015]
            ),
            "robot/paths/true/before": rr.LineStrips2D.from_fields(
                colors=[rgb(ROBOT_COLOURS["true"])], radii=[0.02]
            ),
            "robot/paths/odometry/before": rr.LineStrips2D.from_fields(
                colors=[rgb(ROBOT_COLOURS["odometry"])], radii=[0.015]
            ),
            "local_view/scan": rr.Points2D.from_fields(colors=[rgb(LASER_COLOUR)], radii=[0.02]),
            "local_view/edges": rr.LineStrips2D.from_fields(
                colors=[rgb(EDGE_COLOUR)], radii=[0.02]
            ),
            "local_view/corners": rr.Points2D.from_fields(radii=[0.06]),
            "local_view/ending": rr.Points2D.from_fields(radii=[0.12], show_labels=True),
            "local_view/covariances": rr.LineStrips2D.from_fields(
                colors=[(90, 90, 90)], radii=[0.006]
            ),
            # entropy in 1/255 bit steps, 0..1 bit
            "grid/entropy/image": rr.DepthImage.from_fields(
                meter=255.0, colormap="viridis", depth_range=(0.0, 255.0)
            ),
        }
        for path, look in looks.items():
            rec.log(path, look, static=True)

    @staticmethod
    def _body_strips(radius_m: float) -> list[np.ndarray]:
        return [disk_outline(radius_m), np.array([[0.0, 0.0], [radius_m, 0.0]])]

    def _grow_laser_map(self, points_world_xy: np.ndarray, cycle: int, stamp_s: float) -> None:
        """The LASER_MAP_CELL_M cells hit so far, one point (the cell's centre) a cell, sent once
        per flush: on a real log (no true world) it draws the building; in simulation, what
        the laser saw. Cells are int64 keys kept sorted: a plain sort and a binary search
        cost a tenth of ``np.unique(..., return_index=True)``."""
        if not len(points_world_xy):
            return
        cells = np.floor(np.asarray(points_world_xy) / LASER_MAP_CELL_M).astype(np.int64)
        keys = np.sort((cells[:, 0] << 32) | (cells[:, 1] & 0xFFFFFFFF))
        keys = keys[np.concatenate([[True], keys[1:] != keys[:-1]])]
        known = self._laser_map_keys
        if len(known):
            at = np.minimum(np.searchsorted(known, keys), len(known) - 1)
            keys = keys[known[at] != keys]
        if not len(keys):
            return
        self._laser_map_keys = np.sort(np.concatenate([known, keys]))
        cx = keys >> 32  # arithmetic shift: negative cells come back negative
        cy = (keys & 0xFFFFFFFF).astype(np.uint32).view(np.int32)
        centres = (np.column_stack([cx, cy]) + 0.5) * LASER_MAP_CELL_M
        self._laser_map.append(centres.astype(np.float32))
        self.rec.send_columns(
            "world/laser_map",
            indexes=[
                rr.TimeColumn("cycle", sequence=[cycle]),
                rr.TimeColumn("sim_time", duration=[stamp_s]),
            ],
            columns=_points_column(
                np.vstack(self._laser_map), [sum(len(m) for m in self._laser_map)]
            ),
        )

    def _send_path(self, which: str, rows: _Rows, poses: np.ndarray) -> None:
        """Grow the ``which`` path by a batch's poses and send its rows.

        A row holding the whole path would make a long run quadratic. The batch is cut into
        windows of PATH_WINDOW cycles: each row holds the path since its window began, and
        ``robot/paths/{which}/before`` holds the path up to there, one row per window:
        latest-at, the two always join into the whole path.
        """
        path = self._paths[which]
        n0 = len(path)
        path.extend(poses[:, :2])
        full = path.view()
        k_all = np.arange(len(poses))
        window_first = (k_all // PATH_WINDOW) * PATH_WINDOW  # row index of each window start
        starts = np.maximum(n0 + window_first - 1, 0)  # first path index each row holds
        entity = f"robot/paths/{which}"
        firsts = [k for k in range(0, len(poses), PATH_WINDOW) if starts[k] > 0]
        if firsts:
            self.rec.send_columns(
                f"{entity}/before",
                indexes=[
                    rr.TimeColumn("cycle", sequence=[rows.cycles[k] for k in firsts]),
                    rr.TimeColumn("sim_time", duration=[rows.stamps_s[k] for k in firsts]),
                ],
                columns=[
                    rr.ComponentColumn(
                        rr.LineStrips2D.descriptor_strips(),
                        _strips_batch([full[_thinned(starts[k] + 1)] for k in firsts]),
                        lengths=np.ones(len(firsts), dtype=np.int32),
                    )
                ],
            )
        # row k holds full[starts[k] : n0 + k + 1]: all rows' vertices in one gather
        lengths = n0 + k_all + 1 - starts
        ends = np.cumsum(lengths)
        index = np.arange(ends[-1]) + np.repeat(starts - (ends - lengths), lengths)
        self.rec.send_columns(
            entity,
            indexes=_time_columns(rows),
            columns=[
                rr.ComponentColumn(
                    rr.LineStrips2D.descriptor_strips(),
                    _flat_strips_batch(full[index], lengths),
                    lengths=np.ones(len(lengths), dtype=np.int32),
                )
            ],
        )

    def _add(self, path: str, kind: str, item) -> None:
        rows = self._rows.get((path, kind))
        if rows is None:
            rows = self._rows[(path, kind)] = _Rows()
        rows.add(self._cycle, self._stamp_s, item)

    def _send_local_views(self, rows: _Rows) -> None:
        """The batch's local views: their scan points, corners, chain edges, ending corners and
        ellipses (view frame), and the corners placed at the robot's pose in the world view."""
        parts = batch_local_view_arrays([view for view, _ in rows.data])
        indexes = _time_columns(rows)
        n_corners = parts["corner_counts"]
        send = self.rec.send_columns
        send("local_view/scan", indexes=indexes, columns=_points_column(*parts["points"]))
        corners = [
            _column(rr.Points2D.descriptor_positions(), parts["corners_xy"], n_corners),
            _class_id_column([parts["class_ids"]], n_corners),
        ]
        send("local_view/corners", indexes=indexes, columns=corners)
        vertices, strip_lengths, n_edges = parts["edges"]
        strips = rr.ComponentColumn(
            rr.LineStrips2D.descriptor_strips(),
            _flat_strips_batch(vertices, strip_lengths),
            lengths=n_edges,
        )
        send("local_view/edges", indexes=indexes, columns=[strips])
        ending_xy, ending_ids, n_ending = parts["ending"]
        ending = [
            _column(rr.Points2D.descriptor_positions(), ending_xy, n_ending),
            _class_id_column([ending_ids], n_ending),
        ]
        send("local_view/ending", indexes=indexes, columns=ending)
        ellipses = covariance_ellipses(parts["corners_xy"], parts["covs"])
        send(
            "local_view/covariances",
            indexes=indexes,
            columns=_fixed_strips_column(ellipses, n_corners),
        )
        placed = [k for k, (_, T) in enumerate(rows.data) if T is not None]
        if not placed:
            return
        if len(placed) < len(rows.data):  # views before the robot's first pose: not placed
            sub = _Rows([rows.cycles[k] for k in placed], [rows.stamps_s[k] for k in placed])
            first = np.concatenate([[0], np.cumsum(n_corners)])
            keep = np.concatenate([np.arange(first[k], first[k + 1]) for k in placed])
            corners = [
                _column(
                    rr.Points2D.descriptor_positions(),
                    parts["corners_xy"][keep],
                    [n_corners[k] for k in placed],
                ),
                _class_id_column([parts["class_ids"][keep]], [n_corners[k] for k in placed]),
            ]
            indexes = _time_columns(sub)
        poses = np.vstack([rows.data[k][1] for k in placed])
        send("world/local_view", indexes=indexes, columns=_pose_columns(poses))
        send("world/local_view/corners", indexes=indexes, columns=corners)

    def _send(self, path: str, kind: str, rows: _Rows) -> None:
        if kind == "local_view":
            self._send_local_views(rows)
            return
        indexes = _time_columns(rows)
        data = rows.data
        if kind == "transform":
            poses = np.vstack(data)
            columns = _pose_columns(poses)
            which = path.rsplit("/", 1)[1]
            if which in self._paths:
                self._send_path(which, rows, poses)
        elif kind == "posed_points":
            # the points stay in their own frame; the entity's transform places them
            lengths = [len(p) for _, p in data]
            poses = np.vstack([T for T, _ in data])
            local = [p for _, p in data]
            columns = _pose_columns(poses) + _points_column(_stack_xy(local), lengths)
            if path == "world/laser":
                # the overview needs no every scan: one in LASER_MAP_EVERY feeds it
                keep = [k for k, c in enumerate(rows.cycles) if c % LASER_MAP_EVERY == 0]
                if keep:
                    kept = _posed_points(
                        poses[keep], [local[k] for k in keep], [lengths[k] for k in keep]
                    )
                    self._grow_laser_map(kept, rows.cycles[-1], rows.stamps_s[-1])
        elif kind == "points":
            columns = _points_column(_stack_xy(data), [len(p) for p in data])
        elif kind == "sonar":
            # cones and echoes in the robot frame, under the ring's pose
            cones, echoes, lengths = _sonar_rows(data, world=False)
            poses = np.vstack([row[0] for row in data])
            self.rec.send_columns(path, indexes=indexes, columns=_pose_columns(poses))
            self.rec.send_columns(
                f"{path}/cones",
                indexes=indexes,
                columns=_fixed_strips_column(cones, lengths),
            )
            path = f"{path}/echoes"
            columns = _points_column(echoes, lengths)
        elif kind == "classed_points":
            lengths = [len(p) for p, _ in data]
            columns = [
                _column(
                    rr.Points2D.descriptor_positions(), _stack_xy([p for p, _ in data]), lengths
                ),
                _class_id_column([c for _, c in data], lengths),
            ]
        elif kind == "posed_classed_points":
            # the corners stay in the view frame, under the view's pose one level up
            lengths = [len(p) for _, p, _ in data]
            poses = np.vstack([T for T, _, _ in data])
            parent = path.rsplit("/", 1)[0]
            self.rec.send_columns(parent, indexes=indexes, columns=_pose_columns(poses))
            columns = [
                _column(
                    rr.Points2D.descriptor_positions(), _stack_xy([p for _, p, _ in data]), lengths
                ),
                _class_id_column([c for _, _, c in data], lengths),
            ]
        elif kind == "ellipses":
            # all the batch's ellipses in one vectorised pass
            lengths = [len(xy) for xy, _ in data]
            covs = [c for _, c in data if len(c)]
            ellipses = covariance_ellipses(
                _stack_xy([xy for xy, _ in data]),
                np.concatenate(covs) if covs else np.zeros((0, 2, 2)),
            )
            columns = _fixed_strips_column(ellipses, lengths)
        elif kind == "fixed_strips":
            lengths = [len(s) for s in data]
            k = max((s.shape[1] for s in data if len(s)), default=2)
            stacked = [s for s in data if len(s)]
            strips = np.concatenate(stacked) if stacked else np.zeros((0, k, 2))
            columns = _fixed_strips_column(strips, lengths)
        elif kind == "strips":
            lengths = [len(s) for s in data]
            columns = [
                rr.ComponentColumn(
                    rr.LineStrips2D.descriptor_strips(),
                    _strips_batch([s for row in data for s in row]),
                    lengths=lengths,
                )
            ]
        elif kind in ("image_buffer", "depth_buffer"):
            descriptor = (
                rr.Image.descriptor_buffer()
                if kind == "image_buffer"
                else rr.DepthImage.descriptor_buffer()
            )
            columns = [
                rr.ComponentColumn(descriptor, _bytes_batch(data), lengths=np.ones(len(data)))
            ]
        elif kind == "scalar":
            values = pa.array(np.asarray(data, dtype=np.float64))
            columns = [
                rr.ComponentColumn(
                    rr.Scalars.descriptor_scalars(), _Arrow(values), lengths=np.ones(len(data))
                )
            ]
        else:  # pragma: no cover - a programming error, not input
            raise AssertionError(kind)
        self.rec.send_columns(path, indexes=indexes, columns=columns)


def _pose_columns(poses: np.ndarray) -> list:
    """Transform3D columns (translation, rotation about z) of SE(2) poses (n, 3), one a row."""
    n = len(poses)
    translation = np.zeros((n, 3), dtype=np.float32)
    translation[:, :2] = poses[:, :2]
    quaternion = np.zeros((n, 4), dtype=np.float32)  # xyzw
    quaternion[:, 2] = np.sin(0.5 * poses[:, 2])
    quaternion[:, 3] = np.cos(0.5 * poses[:, 2])
    ones = np.ones(n, dtype=np.int32)
    return [
        _column(rr.Transform3D.descriptor_translation(), translation, ones),
        _column(rr.Transform3D.descriptor_quaternion(), quaternion, ones),
    ]


def _time_columns(rows: _Rows) -> list:
    return [
        rr.TimeColumn("cycle", sequence=np.asarray(rows.cycles, dtype=np.int64)),
        rr.TimeColumn("sim_time", duration=np.asarray(rows.stamps_s, dtype=float)),
    ]


def _posed_points(poses: np.ndarray, points: list[np.ndarray], lengths: list[int]) -> np.ndarray:
    """Each row's points (frame b) through its own pose T_a_b, float32 (N, 2)."""
    out = np.empty((sum(lengths), 2), dtype=np.float32)
    start = 0
    # one small matrix product per row beats repeating the pose for every point
    for (x, y, theta), p, n in zip(poses, points, lengths, strict=True):
        if n:
            c, s = np.cos(theta), np.sin(theta)
            out[start : start + n] = p @ np.array([[c, s], [-s, c]]) + (x, y)
            start += n
    return out


def batch_local_view_arrays(views: list[LocalView]) -> dict:
    """What ``viz.drawables.local_view_arrays`` gives, for many views at once (view frames):
    the corners of all of them stacked, and how many belong to each view.

    Keys: ``corners_xy`` (N, 2), ``covs`` (N, 2, 2), ``class_ids`` (N,), ``corner_counts``;
    ``points`` = (stacked scan points, count per view); ``edges`` = (chain polylines, count
    per view); ``ending`` = (ending corners' xy, their reason class ids, count per view).
    """
    corners = [c for view in views for c in view.corners]
    n = len(corners)
    counts = [len(view.corners) for view in views]
    if n:
        xy = np.array([c.xy for c in corners], dtype=float).reshape(n, 2)
        covs = np.array([c.cov for c in corners], dtype=float).reshape(n, 2, 2)
    else:
        xy, covs = np.zeros((0, 2)), np.zeros((0, 2, 2))
    kinds = np.fromiter((CORNER_CLASS_IDS[c.kind] for c in corners), dtype=np.uint16, count=n)
    ending = kinds == CORNER_CLASS_IDS[CornerKind.ENDING]
    ending_ids = np.fromiter(
        (
            ENDING_CLASS_IDS.get(c.ending_reason, UNKNOWN_ENDING_CLASS_ID)
            for c, e in zip(corners, ending, strict=True)
            if e
        ),
        dtype=np.uint16,
    )
    first = np.concatenate([[0], np.cumsum(counts)]).astype(int)
    ending_so_far = np.concatenate([[0], np.cumsum(ending)])
    n_ending = (ending_so_far[first[1:]] - ending_so_far[first[:-1]]).tolist()
    # the chains' polylines as one gather of corner rows: ``index`` lists every vertex
    index: list[int] = []
    strip_lengths: list[int] = []
    n_edges = []
    ids = [c.id for c in corners]
    for view, base, count in zip(views, first[:-1].tolist(), counts, strict=True):
        before = len(strip_lengths)
        sequential = ids[base : base + count] == list(range(count))  # as extraction numbers
        row = None if sequential else {c.id: base + k for k, c in enumerate(view.corners)}
        for chain in view.chains:
            if row is None:
                rows = [base + i for i in chain.corner_ids if 0 <= i < count]
            else:
                rows = [row[i] for i in chain.corner_ids if i in row]
            if len(rows) < 2:
                continue
            if chain.closed:
                rows.append(rows[0])
            index += rows
            strip_lengths.append(len(rows))
        n_edges.append(len(strip_lengths) - before)
    points = [np.asarray(view.points_xy, dtype=float).reshape(-1, 2) for view in views]
    return {
        "corners_xy": xy,
        "covs": covs,
        "class_ids": kinds,
        "corner_counts": counts,
        "points": (_stack_xy(points), [len(p) for p in points]),
        "edges": (
            xy[np.asarray(index, dtype=np.intp)],
            np.asarray(strip_lengths, dtype=np.int32),
            n_edges,
        ),
        "ending": (xy[ending], ending_ids, n_ending),
    }


def _bytes_batch(images: list[np.ndarray]) -> _Arrow:
    """One blob (list of uint8) per image, straight to arrow."""
    offsets = np.zeros(len(images) + 1, dtype=np.int32)
    offsets[1:] = np.cumsum([im.size for im in images])
    flat = np.concatenate([im.reshape(-1) for im in images])
    return _Arrow(pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat)))


def _class_id_column(class_ids: list[np.ndarray], lengths) -> rr.ComponentColumn:
    ids = np.concatenate(class_ids).astype(np.uint16) if class_ids else np.zeros(0, np.uint16)
    return rr.ComponentColumn(
        rr.Points2D.descriptor_class_ids(), _Arrow(pa.array(ids)), lengths=lengths
    )


def _column(descriptor, values: np.ndarray, lengths) -> rr.ComponentColumn:
    """A column of fixed-size float32 vectors (N, k), straight to arrow."""
    values = np.ascontiguousarray(values, dtype=np.float32)
    array = pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
    return rr.ComponentColumn(descriptor, _Arrow(array), lengths=lengths)


def _fixed_strips_column(strips: np.ndarray, lengths: list[int]) -> list:
    """A LineStrips2D strips column from (S, K, 2) strips of K vertices each, straight to
    arrow (float32); ``lengths`` strips per row."""
    n, k = strips.shape[0], strips.shape[1]
    flat = np.ascontiguousarray(strips, dtype=np.float32).reshape(-1)
    points = pa.FixedSizeListArray.from_arrays(pa.array(flat), 2)
    offsets = pa.array(np.arange(n + 1, dtype=np.int32) * k)
    array = pa.ListArray.from_arrays(offsets, points)
    return [rr.ComponentColumn(rr.LineStrips2D.descriptor_strips(), _Arrow(array), lengths=lengths)]


def _points_column(positions_xy: np.ndarray, lengths: list[int]) -> list:
    """A Points2D positions column from one (N, 2) array, straight to arrow (float32)."""
    flat = np.ascontiguousarray(positions_xy, dtype=np.float32).reshape(-1)
    array = pa.FixedSizeListArray.from_arrays(pa.array(flat), 2)
    return [rr.ComponentColumn(rr.Points2D.descriptor_positions(), _Arrow(array), lengths=lengths)]


def _sonar_rows(rows: list, world: bool = True) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Cone outlines ``(K, CONE_ARC_POINTS + 2, 2)`` and echoes ``(K, 2)`` of the echoing
    transducers of many rings, and how many belong to each ring: in the world frame, or
    (``world=False``) each in its own ring's robot frame."""
    n_vertices = CONE_ARC_POINTS + 2
    if not rows:
        return np.zeros((0, n_vertices, 2)), np.zeros((0, 2)), []
    geometry = {(r[1].shape, r[2].tobytes(), r[3].tobytes(), r[4]) for r in rows}
    if len(geometry) > 1:  # rings of different make: one at a time
        parts = [sonar_cones_world_xy(r[0] if world else np.zeros(3), *r[1:]) for r in rows]
        return (
            np.concatenate([c for c, _ in parts]),
            _stack_xy([e for _, e in parts]),
            [len(e) for _, e in parts],
        )
    _, _, angles, offsets, half = rows[0]
    # every ring has the same make: the arc's unit directions are computed once
    spread = np.linspace(-half, half, CONE_ARC_POINTS)
    arc_a = angles[:, None] + spread[None, :]  # (m, P)
    unit = np.stack([np.cos(arc_a), np.sin(arc_a)], axis=-1)  # (m, P, 2)
    ranges = np.stack([r[1] for r in rows])  # (n, m)
    ok = np.isfinite(ranges)
    ring_of, sensor_of = np.nonzero(ok)
    r = ranges[ok]
    apex = offsets[sensor_of]  # (K, 2), robot frame
    cones = np.empty((len(r), n_vertices, 2))
    cones[:, 0] = apex
    cones[:, -1] = apex
    cones[:, 1:-1] = apex[:, None, :] + r[:, None, None] * unit[sensor_of]
    middle = 1 + CONE_ARC_POINTS // 2  # the arc's middle point lies on the axis: the echo
    if not world:
        return cones, cones[:, middle], ok.sum(axis=1).tolist()
    T = np.stack([row[0] for row in rows])[ring_of]  # (K, 3)
    c, s = np.cos(T[:, 2])[:, None], np.sin(T[:, 2])[:, None]
    x, y = cones[..., 0], cones[..., 1]
    world_xy = np.empty_like(cones)
    world_xy[..., 0] = T[:, 0, None] + c * x - s * y
    world_xy[..., 1] = T[:, 1, None] + s * x + c * y
    return world_xy, world_xy[:, middle], ok.sum(axis=1).tolist()


def _stack_xy(arrays: list[np.ndarray]) -> np.ndarray:
    non_empty = [a for a in arrays if len(a)]
    return np.vstack(non_empty) if non_empty else np.zeros((0, 2))


def _thinned(n: int) -> np.ndarray:
    """Indices of the first ``n`` path points, at most MAX_PATH_POINTS of them, last kept."""
    if n <= MAX_PATH_POINTS:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, MAX_PATH_POINTS).round().astype(int))


# --- opening a sink ------------------------------------------------------------------------


VIEWER_PORT = 9876  # where a spawned viewer listens (rerun's default)
FLUSH_TIMEOUT_S = 60.0


def _port_open(host: str, port: int, timeout_s: float = 2.0) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


@dataclass(frozen=True)
class ServeInfo:
    grpc_url: str
    web_url: str


def new_recording(app_id: str = APP_ID, recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream that is not the process-global default (library code passes it)."""
    return rr.RecordingStream(app_id, recording_id=recording_id, make_default=False)


def open_rerun_sink(
    *,
    rrd: str | Path | None = None,
    viewer: bool = False,
    serve: bool = False,
    grpc_port: int | None = None,
    web_port: int | None = None,
    recording: rr.RecordingStream | None = None,
    occupancy: bool = True,
    flush_every: int = 256,
    max_latency_s: float = 0.5,
    background: bool = False,
) -> tuple[RerunSink, ServeInfo | None]:
    """A rerun sink writing to exactly one of: an ``.rrd`` file, a spawned native viewer, or a
    gRPC server with the web viewer (for a browser, also on another machine: the servers
    listen on every interface). Returns the sink and, when serving, the URLs."""
    if sum([rrd is not None, viewer, serve]) != 1:
        raise ValueError("choose exactly one of rrd, viewer, serve")
    rec = recording or new_recording()
    blueprint = build_blueprint(occupancy=occupancy)
    info = None
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(rrd), default_blueprint=blueprint)
    elif viewer:
        import shutil
        import sys

        import rerun.sinks

        # the viewer ships beside this Python (the rerun-sdk wheel's CLI), found even when
        # that folder is not on PATH
        beside = Path(sys.executable).with_name("rerun")
        exe = str(beside) if beside.exists() else shutil.which("rerun")
        try:
            rerun.sinks.spawn(executable_path=exe, default_blueprint=blueprint, recording=rec)
        except RuntimeError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"cannot spawn the rerun viewer ({first}); use --rrd FILE or --serve instead"
            ) from exc
        # a viewer that cannot open a window (no display) exits at once: say so rather than
        # stream into nothing and wait for it at the end
        if not _port_open("127.0.0.1", VIEWER_PORT):
            raise ConfigError(
                "the rerun viewer did not start (no display?); use --rrd FILE or --serve instead"
            )
    else:
        grpc_url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=blueprint)
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
        port = web_port if web_port is not None else 9090
        info = ServeInfo(grpc_url=grpc_url, web_url=f"http://localhost:{port}/?url={grpc_url}")
        log.warning("web viewer at %s", info.web_url)
    sink = RerunSink(
        rec, flush_every=flush_every, max_latency_s=max_latency_s, background=background
    )
    return sink, info


__all__ = [
    "APP_ID",
    "CORNER_CLASS_IDS",
    "RerunSink",
    "ServeInfo",
    "covariance_ellipses",
    "disk_outline",
    "local_view_arrays",
    "new_recording",
    "open_rerun_sink",
    "sonar_cones_world_xy",
]
