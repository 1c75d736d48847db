"""GUIEX live views: a ``diktiometric.sink.Sink`` that logs to rerun (viewer, web, .rrd, memory).

Entity-path tree (one tree). All 2D content is in metres in the world frame unless it says
otherwise. Every column is built by rerun's own column builders (``viz.rerun.columns``), so
it carries the Arrow datatype rerun's viewer draws (a test compares them with rerun's).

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
local_view/covariances            LineStrips2D: 2-sigma ellipses of the real corners, their
                                  axes ELLIPSE_MAGNIFY (20) times longer
grid                              y-up mirror — static
grid/occupancy                    Transform3D: origin of cell (0, 0), scale = cell size
grid/occupancy/image              Image (L8): occupied black, free white, unknown grey;
                                  row iy = cells along y
grid/entropy                      Transform3D, likewise
grid/entropy/image                DepthImage (u8, meter 255: value/255 = bits) of the
                                  cells' entropy, 0..1 bit, viridis
stats/{name}                      Scalars per cycle (laser/points, sonar/echoes, ...)
log                               TextLog
map                               y-up mirror — static. Everything below: world frame, the
                                  whole map at each cycle it changed (viz.rerun.places)
map/places/frames                 Arrows2D: each place frame's x (red) and y (green) axes
map/places/labels                 Points2D at the place origins, labelled "P{id} ({views})"
map/places/views                  LineStrips2D: the extended views' chains through corners
map/places/corners                Points2D by kind (class ids)
map/places/extents                LineStrips2D: each place's extent (its view's box)
map/current                       LineStrips2D: the current place's extent, highlighted
map/arcs                          LineStrips2D: arcs between place origins, coloured by
                                  kind (corners, icp, odometry, loop: bowed), rejected
                                  loop closures grey
map/graph                         GraphNodes + GraphEdges: the same network as a graph
negotiation                       y-up mirror — static. World frame, one row per round
negotiation/proposals             Points2D at the targets, the proposer's colour, labelled
                                  "#id PROPOSER c=consensus" (or "vetoed", "counter to #k")
negotiation/vetoes                Points2D (red disks) at vetoed targets, labelled with the
                                  vetoing agents and their reasons
negotiation/counters              Arrows2D from a vetoed proposal to its counter-proposal
negotiation/chosen                Points2D (green disk) at the chosen target, labelled
negotiation/path                  LineStrips2D: PP's planned path to the chosen target
negotiation/messages              TextLog: the agents' messages "[kind] SENDER -> RECEIVER"
```

Timelines: ``cycle`` (sequence) and ``sim_time`` (duration, the observation's stamp).

Speed: per-cycle data is buffered and sent in columns (``send_columns``) every
``flush_every`` cycles or ``max_latency_s`` of wall time, whichever comes first; one columnar
call costs about as much as one ``log`` call, so batching is what keeps the sink cheap
(``viz.rerun.columns``). A live
viewer lags by at most that latency (or one cycle, if a cycle takes longer). Local views are
kept as they are and turned into arrays for a whole batch at once
(``viz.drawables.local_view_arrays``); an occupancy grid after the
first (same frame and format) sends its pixels only, in the batch. Measured figures:
``docs/viz.md`` (``diktiometric bench viz``).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Mapping, Sequence

import numpy as np
import rerun as rr

from diktiometric.lasmap.views import CornerKind, LocalView
from diktiometric.sink import ArcDrawing, PlaceDrawing, ProposalDrawing
from sensors.errors import ConfigError
from viz.drawables import (
    CORNER_CLASS_IDS,
    ENDING_CLASS_IDS,
    UNKNOWN_ENDING_CLASS_ID,
    covariance_ellipses,
    disk_outline,
    local_view_arrays,
    sonar_rows,
    stack_xy,
)
from viz.rerun import places
from viz.rerun.columns import (
    GrowingXY,
    Rows,
    fixed_strips_columns,
    image_buffer_columns,
    points_columns,
    pose_columns,
    posed_points,
    rows_time_columns,
    scalar_columns,
    strip_list_columns,
    strips_columns,
    text_log_columns,
    thinned,
    time_columns,
)
from viz.rerun.open import APP_ID, FLUSH_TIMEOUT_S, ServeInfo, new_recording, open_rerun_sink
from viz.rerun.places import ViewArrayCache, map_key
from viz.style import (
    CORNER_COLOURS,
    EDGE_COLOUR,
    LASER_COLOUR,
    LASER_MAP_COLOUR,
    MATERIAL_COLOURS,
    ROBOT_COLOURS,
    SONAR_COLOUR,
    rgb,
)

log = logging.getLogger(__name__)

PATH_WINDOW = 32  # cycles: a path row holds at most this many new points
LASER_MAP_CELL_M = 0.05
LASER_MAP_EVERY = 4  # cycles: the laser map is an overview, one scan in four feeds it
ELLIPSE_MAGNIFY = 20.0  # the local view's ellipses: 2 sigma, axes twenty times longer
LASER_MAP_GROWTH = 0.1  # a new row of the laser map when it has grown by a tenth
ROOTS_2D = ("world", "robot", "local_view", "grid", "map", "negotiation")
_Y_UP = rr.Transform3D(mat3x3=np.diag([1.0, -1.0, 1.0]))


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
            raise ConfigError(f"rerun sink: flush_every must be >= 1, got {flush_every}")
        self.rec = recording
        self.flush_every = flush_every
        self.max_latency_s = max_latency_s
        self._cycle = 0
        self._stamp_s = 0.0
        self._rows: dict[tuple[str, str], Rows] = {}
        self._cycles_buffered = 0
        self._last_flush = time.perf_counter()
        self._radius_m = 0.3
        self._true_body_logged = False
        self._T_world_robot: np.ndarray | None = None
        self._paths = {"true": GrowingXY(), "odometry": GrowingXY()}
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
        self._laser_map_n = 0  # cells in the laser map
        self._laser_map_sent = 0  # cells in its last row sent
        self._laser_map_last = (0, 0.0)  # the last cycle (and stamp) that fed it
        self._messages: list[tuple[int, float, str]] = []
        self._view_cache = ViewArrayCache()
        self._last_map_key: tuple | None = None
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
            raise ConfigError(f"rerun sink: occupancy grids of shapes {prob.shape} and {ent.shape}")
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

    def map(
        self,
        places: Sequence[PlaceDrawing],
        arcs: Sequence[ArcDrawing],
        current_place_id: int | None,
    ) -> None:
        # an unchanged map sends no row (latest-at keeps showing the last one)
        key = map_key(places, arcs, current_place_id)
        if key == self._last_map_key:
            return
        self._last_map_key = key
        self._add("map", "map", (tuple(places), tuple(arcs), current_place_id))

    def negotiation(
        self,
        round_id: int,
        proposals: Sequence[ProposalDrawing],
        chosen_id: int | None,
        path_world_xy: np.ndarray,
    ) -> None:
        path = np.asarray(path_world_xy, dtype=float).reshape(-1, 2)
        self._add("negotiation", "negotiation", (int(round_id), tuple(proposals), chosen_id, path))

    def agent_message(self, sender: str, receiver: str, kind: str, text: str) -> None:
        # several a cycle: kept in order, not latest-wins like the other rows
        self._messages.append(
            (self._cycle, self._stamp_s, f"[{kind}] {sender} -> {receiver}: {text}")
        )

    def scalar(self, name: str, value: float) -> None:
        self._add(f"stats/{name}", "scalar", float(value))

    def text(self, level: str, message: str) -> None:
        self._set_recording_time()
        self.rec.log("log", rr.TextLog(message, level=level))

    def flush(self, wait: bool = True) -> None:
        """Send the buffered cycles; ``wait=False`` leaves the sending to the worker."""
        self._raise_worker_error()
        batch = [(path, kind, rows) for (path, kind), rows in self._rows.items() if rows.cycles]
        if self._messages:
            batch.append(("negotiation/messages", "messages", self._messages))
        self._rows = {}
        self._messages = []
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
        if self._laser_map_n > self._laser_map_sent:  # what grew after its last row
            self._send_laser_map_rows([(*self._laser_map_last, self._laser_map_n)])
            self._laser_map_sent = self._laser_map_n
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
            # a pale band under the walls (lines draw at 30): what the laser has seen so far
            "world/laser_map": rr.Points2D.from_fields(
                colors=[rgb(LASER_MAP_COLOUR)], radii=[0.04], draw_order=20.0
            ),
            "world/sonar/echoes": rr.Points2D.from_fields(colors=[rgb(SONAR_COLOUR)], radii=[0.05]),
            "world/sonar/cones": rr.LineStrips2D.from_fields(
                colors=[rgb(SONAR_COLOUR)], radii=[0.008]
            ),
            # corners by colour only: a class label on every corner would bury the view
            "world/local_view/corners": rr.Points2D.from_fields(radii=[0.09], show_labels=False),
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
            "local_view/corners": rr.Points2D.from_fields(radii=[0.06], show_labels=False),
            "local_view/ending": rr.Points2D.from_fields(radii=[0.12], show_labels=True),
            "local_view/covariances": rr.LineStrips2D.from_fields(
                colors=[(90, 90, 90)], radii=[0.006]
            ),
            # entropy in 1/255 bit steps, 0..1 bit
            "grid/entropy/image": rr.DepthImage.from_fields(
                meter=255.0, colormap="viridis", depth_range=(0.0, 255.0)
            ),
        }
        looks |= places.looks()
        for path, look in looks.items():
            rec.log(path, look, static=True)

    @staticmethod
    def _body_strips(radius_m: float) -> list[np.ndarray]:
        return [disk_outline(radius_m), np.array([[0.0, 0.0], [radius_m, 0.0]])]

    def _add_laser_cells(self, points_world_xy: np.ndarray) -> None:
        """Add the LASER_MAP_CELL_M cells these points hit to the laser map, one point (the
        cell's centre) a new cell. Cells are int64 keys kept sorted: a plain sort and a
        binary search cost a tenth of ``np.unique(..., return_index=True)``."""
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
        self._laser_map_n += len(centres)

    def _grow_laser_map(
        self, points_by_cycle: list[np.ndarray], cycles: list[int], stamps_s: list[float]
    ) -> None:
        """Grow the laser map by each cycle's hits (world frame) and send a row, the whole map
        so far, at every cycle where it has grown by LASER_MAP_GROWTH since the last row: the
        map grows as the time cursor moves, and a long log sends O(log n) rows of it, not
        one per cycle. On a real log (no true world) it draws the building; in simulation,
        what the laser saw. What grew after the last row is sent by ``close``."""
        rows: list[tuple[int, float, int]] = []
        for points, cycle, stamp_s in zip(points_by_cycle, cycles, stamps_s, strict=True):
            self._add_laser_cells(points)
            grown = self._laser_map_n - self._laser_map_sent
            if grown and grown >= LASER_MAP_GROWTH * self._laser_map_sent:
                rows.append((cycle, stamp_s, self._laser_map_n))
                self._laser_map_sent = self._laser_map_n
            self._laser_map_last = (cycle, stamp_s)
        self._send_laser_map_rows(rows)

    def _send_laser_map_rows(self, rows: list[tuple[int, float, int]]) -> None:
        """Rows (cycle, stamp, n): the first n cells of the laser map at that cycle."""
        if not rows:
            return
        full = np.vstack(self._laser_map)
        self._laser_map = [full]  # one array from now on
        counts = [n for _, _, n in rows]
        self.rec.send_columns(
            "world/laser_map",
            indexes=time_columns([c for c, _, _ in rows], [t for _, t, _ in rows]),
            columns=points_columns(np.vstack([full[:n] for n in counts]), counts),
        )

    def _send_path(self, which: str, rows: Rows, poses: np.ndarray) -> None:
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
                indexes=time_columns(
                    [rows.cycles[k] for k in firsts], [rows.stamps_s[k] for k in firsts]
                ),
                columns=strip_list_columns(
                    [full[thinned(starts[k] + 1)] for k in firsts], np.ones(len(firsts), int)
                ),
            )
        # row k holds full[starts[k] : n0 + k + 1]: all rows' vertices in one gather
        lengths = n0 + k_all + 1 - starts
        ends = np.cumsum(lengths)
        index = np.arange(ends[-1]) + np.repeat(starts - (ends - lengths), lengths)
        self.rec.send_columns(
            entity,
            indexes=rows_time_columns(rows),
            columns=strips_columns(full[index], lengths, np.ones(len(lengths), int)),
        )

    def _add(self, path: str, kind: str, item) -> None:
        rows = self._rows.get((path, kind))
        if rows is None:
            rows = self._rows[(path, kind)] = Rows()
        rows.add(self._cycle, self._stamp_s, item)

    def _send_local_views(self, rows: Rows) -> None:
        """The batch's local views: their scan points, corners, chain edges, ending corners and
        ellipses (view frame), and the corners placed at the robot's pose in the world view."""
        parts = local_view_arrays([view for view, _ in rows.data])
        indexes = rows_time_columns(rows)
        n_corners = parts.corner_counts
        send = self.rec.send_columns
        send(
            "local_view/scan",
            indexes=indexes,
            columns=points_columns(parts.points_xy, parts.point_counts),
        )
        send(
            "local_view/corners",
            indexes=indexes,
            columns=points_columns(parts.corners_xy, n_corners, parts.class_ids),
        )
        send(
            "local_view/edges",
            indexes=indexes,
            columns=strips_columns(parts.edge_vertices_xy, parts.edge_lengths, parts.edge_counts),
        )
        send(
            "local_view/ending",
            indexes=indexes,
            columns=points_columns(parts.ending_xy, parts.ending_counts, parts.ending_class_ids),
        )
        # the real corners' ellipses (as in the figures: an ending corner's is long along its
        # ray and says little), magnified: a centimetre does not show at room scale
        real = parts.class_ids != CORNER_CLASS_IDS[CornerKind.ENDING]
        view_of_corner = np.repeat(np.arange(len(n_corners)), n_corners)
        ellipses = covariance_ellipses(
            parts.corners_xy[real], parts.covs[real] * ELLIPSE_MAGNIFY**2
        )
        n_real = np.bincount(view_of_corner[real], minlength=len(n_corners))
        send(
            "local_view/covariances",
            indexes=indexes,
            columns=fixed_strips_columns(ellipses, n_real),
        )
        placed = [k for k, (_, T) in enumerate(rows.data) if T is not None]
        if not placed:
            return
        # views before the robot's first pose are not placed in the world view
        keep = np.isin(view_of_corner, placed)
        sub = rows.subset(placed)
        indexes = rows_time_columns(sub)
        send(
            "world/local_view",
            indexes=indexes,
            columns=pose_columns(np.vstack([T for _, T in sub.data])),
        )
        send(
            "world/local_view/corners",
            indexes=indexes,
            columns=points_columns(
                parts.corners_xy[keep], [n_corners[k] for k in placed], parts.class_ids[keep]
            ),
        )

    def _send(self, path: str, kind: str, rows) -> None:
        if kind == "local_view":
            self._send_local_views(rows)
            return
        if kind == "map":
            places.send_map(self.rec, rows, self._view_cache)
            return
        if kind == "negotiation":
            places.send_negotiation(self.rec, rows)
            return
        if kind == "messages":  # a list of (cycle, stamp, text), several a cycle
            cycles, stamps, texts = zip(*rows, strict=True)
            self.rec.send_columns(
                path,
                indexes=time_columns(cycles, stamps),
                columns=text_log_columns(texts, ["INFO"] * len(texts)),
            )
            return
        indexes = rows_time_columns(rows)
        data = rows.data
        if kind == "transform":
            poses = np.vstack(data)
            columns = pose_columns(poses)
            which = path.rsplit("/", 1)[1]
            if which in self._paths:
                self._send_path(which, rows, poses)
        elif kind == "posed_points":
            # the points stay in their own frame; the entity's transform places them
            poses = np.vstack([T for T, _ in data])
            local = [p for _, p in data]
            self.rec.send_columns(path, indexes=indexes, columns=pose_columns(poses))
            columns = points_columns(stack_xy(local), [len(p) for p in local])
            if path == "world/laser":
                # the overview needs no every scan: one in LASER_MAP_EVERY feeds it
                keep = [k for k, c in enumerate(rows.cycles) if c % LASER_MAP_EVERY == 0]
                if keep:
                    world_xy = [posed_points(poses[k : k + 1], [local[k]]) for k in keep]
                    self._grow_laser_map(
                        world_xy, [rows.cycles[k] for k in keep], [rows.stamps_s[k] for k in keep]
                    )
        elif kind == "sonar":
            # cones and echoes in the robot frame, under the ring's pose
            cones, echoes, lengths = sonar_rows(data, world=False)
            poses = np.vstack([row[0] for row in data])
            self.rec.send_columns(path, indexes=indexes, columns=pose_columns(poses))
            self.rec.send_columns(
                f"{path}/cones", indexes=indexes, columns=fixed_strips_columns(cones, lengths)
            )
            path = f"{path}/echoes"
            columns = points_columns(echoes, lengths)
        elif kind in ("image_buffer", "depth_buffer"):
            columns = image_buffer_columns(data, depth=kind == "depth_buffer")
        elif kind == "scalar":
            columns = scalar_columns(data)
        else:  # pragma: no cover - a programming error, not input
            raise AssertionError(kind)
        self.rec.send_columns(path, indexes=indexes, columns=columns)


__all__ = [
    "APP_ID",
    "CORNER_CLASS_IDS",
    "ENDING_CLASS_IDS",
    "RerunSink",
    "ServeInfo",
    "new_recording",
    "open_rerun_sink",
]
