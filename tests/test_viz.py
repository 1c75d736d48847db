"""GUIEX: the sink protocol, the rerun sink's entity tree and contents, the live commands."""

from __future__ import annotations

import dataclasses
import json
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from diktiometric.lasmap.views import Chain, Corner, CornerKind, EndingReason, LocalView
from diktiometric.runners.replay import replay
from diktiometric.sink import NullSink, Sink, log_observation
from sensors.errors import ConfigError
from sensors.geometry import transform_points
from sensors.types import LaserScan, Observation, SonarRing

RERUN = Path(sys.executable).with_name("rerun")
PY = sys.executable

SEGMENTS = {
    "wall": np.array([[[0.0, 0.0], [4.0, 0.0]], [[4.0, 0.0], [4.0, 3.0]]]),
    "glass": np.array([[[0.0, 3.0], [4.0, 3.0]]]),
}


def _obs(k: int) -> Observation:
    """Cycle k: true pose (1, 2, pi/2), one laser point 1 m ahead, two of four sonars echo."""
    scan = LaserScan(
        angles_rad=np.array([0.0, np.pi / 2, np.pi]),
        ranges_m=np.array([1.0, np.inf, 2.0]),
        max_range_m=8.0,
    )
    ring = SonarRing(
        angles_rad=np.array([0.0, np.pi / 2, np.pi, 3 * np.pi / 2]),
        ranges_m=np.array([1.5, np.inf, 0.5, np.inf]),
        offsets_robot_xy=np.zeros((4, 2)),
        max_range_m=6.0,
        half_angle_rad=0.2,
        range_sigma_m=0.02,
    )
    return Observation(
        index=k,
        stamp_s=10.0 + k,
        odom_pose=np.array([1.0 + 0.1 * k, 2.0, np.pi / 2]),
        scan=scan,
        sonar=ring,
        true_pose=np.array([1.01, 2.0 + k, np.pi / 2]),  # x off the 5 cm cell edges
    )


def _view() -> LocalView:
    """One convex, one concave, one ending (occluded) corner on one open chain."""
    cov = np.diag([1e-4, 4e-4])
    corners = (
        Corner(0, np.array([1.0, 0.0]), cov, CornerKind.CONVEX, width_rad=1.5),
        Corner(1, np.array([1.0, 1.0]), cov, CornerKind.CONCAVE, width_rad=1.6),
        Corner(
            2, np.array([0.0, 1.0]), cov, CornerKind.ENDING, ending_reason=EndingReason.OCCLUDED
        ),
    )
    points = np.array([[1.0, 0.0], [-2.0, 0.0]])  # the scan of _obs, in the view frame
    return LocalView(corners=corners, chains=(Chain((0, 1, 2)),), points_xy=points)


def _record(
    tmp_path: Path,
    cycles: int = 3,
    flush_every: int = 32,
    view: bool = True,
    background: bool = True,
    map_and_negotiation: bool = False,
) -> Path:
    from viz.rerun.sink import RerunSink, new_recording

    rec = new_recording()
    mem = rec.memory_recording()
    sink = RerunSink(rec, flush_every=flush_every, background=background)
    sink.world(SEGMENTS, np.array([1.0, 2.0, 0.0]), 0.25)
    for k in range(cycles):
        log_observation(sink, _obs(k))
        if view:
            sink.local_view(_view())
        if map_and_negotiation:
            sink.map(*_map(k))
            sink.negotiation(*_negotiation(k))
            sink.agent_message("EXPLORER", "*", "call", f"proposals for round {k}")
        if k == cycles - 1:
            prob = np.array([[1.0, 0.0, 0.5], [0.25, 0.75, 0.5]])
            sink.occupancy(prob, np.ones_like(prob), np.array([-1.0, -2.0]), 0.1)
            sink.text("INFO", "done")
    sink.close()
    path = tmp_path / f"mem-{flush_every}-{background}.rrd"
    path.write_bytes(mem.drain_as_bytes())
    return path


def _map(k: int):
    """Places 0..k along x (place k current), odometry / corners arcs, a loop closure from the
    last place back to 0 (rejected at odd k)."""
    from diktiometric.sink import ArcDrawing, PlaceDrawing

    places = [
        PlaceDrawing(i, np.array([2.0 * i, 0.0, 0.1 * i]), _view(), 1 + i) for i in range(k + 1)
    ]
    arcs = [ArcDrawing(i, i + 1, ("corners", "icp", "odometry")[i % 3]) for i in range(k)]
    if k >= 2:
        arcs.append(ArcDrawing(k, 0, "loop", accepted=k % 2 == 0))
    return places, arcs, k


def _negotiation(k: int):
    """Round k: LASMAP's proposal vetoed by SONMAP, LASMAP's counter, SONMAP's own; the counter
    is chosen; a three-point path to it."""
    from diktiometric.sink import ProposalDrawing

    proposals = [
        ProposalDrawing(
            0, "LASMAP", np.array([5.0, 1.0]), float("nan"), (("SONMAP", "occupied cell"),)
        ),
        ProposalDrawing(1, "LASMAP", np.array([4.0, 1.0]), 0.7, counter_to=0),
        ProposalDrawing(2, "SONMAP", np.array([1.0, 3.0]), 0.4 + 0.1 * k),
    ]
    path = np.array([[1.0, 2.0 + k], [2.5, 1.5], [4.0, 1.0]])
    return k, proposals, 1, path


def _chunks(path: Path):
    from rerun.chunk import RrdReader

    return list(RrdReader(str(path)).stream())


def _reference_datatypes() -> dict[str, object]:
    """Component (``Archetype:field``) -> the Arrow datatype rerun's own archetypes give it:
    the reference the sink's columns are held to (not our own decoding)."""
    import rerun as rr

    xy, strip = [[0.0, 0.0]], [[[0.0, 0.0], [1.0, 1.0]]]
    looks = {"colors": [(1, 2, 3)], "radii": [0.1], "labels": ["a"], "show_labels": True}
    samples = [
        rr.Points2D(positions=xy, class_ids=[1], draw_order=1.0, **looks),
        rr.LineStrips2D(strip, class_ids=[1], draw_order=1.0, **looks),
        rr.Arrows2D(origins=xy, vectors=[[1.0, 0.0]], class_ids=[1], draw_order=1.0, **looks),
        rr.Transform3D(
            translation=[0, 0, 0], quaternion=[0, 0, 0, 1], scale=[1, 1, 1], mat3x3=np.eye(3)
        ),
        rr.Scalars(1.0),
        rr.Image(np.zeros((2, 2), np.uint8), color_model="L"),
        rr.DepthImage(
            np.zeros((2, 2), np.uint8), meter=1.0, colormap="viridis", depth_range=(0, 1)
        ),
        rr.TextLog("x", level="INFO"),
        rr.AnnotationContext([(1, "a", (1, 2, 3))]),
        rr.GraphNodes(["a"], positions=xy, labels=["a"], colors=[(1, 2, 3)], radii=[1.0]),
        rr.GraphEdges([("a", "b")], graph_type="directed"),
        rr.SeriesLines(colors=[(1, 2, 3)], names=["a"], widths=[1.0]),
    ]
    return {
        str(b.component_descriptor().component): b.as_arrow_array().type
        for sample in samples
        for b in sample.as_component_batches()
    }


def _component_datatypes(path: Path) -> dict[tuple[str, str], object]:
    """(entity, component) -> the Arrow datatype of one row's values, as the recording holds it
    (every chunk, static or not; a component column is a list of such values a row)."""
    out: dict[tuple[str, str], object] = {}
    for chunk in _chunks(path):
        if chunk.entity_path.startswith("/__"):
            continue  # rerun's own recording properties
        for f in chunk.to_record_batch().schema:
            if ":" in f.name:
                out.setdefault((chunk.entity_path, f.name), set()).add(f.type.value_type)
    return out


def test_every_column_has_the_datatype_reruns_own_api_gives_it(tmp_path):
    """Issue 11: columns built by hand as FixedSizeList(2 x nullable Float32) were recorded,
    decoded by our own reader and never drawn by rerun's viewer, which wants rerun's types
    (non-null items). Every component the sink sends, static or per cycle, must carry exactly
    the Arrow datatype rerun's archetype gives that component."""
    reference = _reference_datatypes()
    seen = _component_datatypes(_record(tmp_path, cycles=4, map_and_negotiation=True))
    wrong = []
    for (entity, component), types in sorted(seen.items()):
        if component not in reference:
            wrong.append(f"{entity} {component}: no reference (add one to _reference_datatypes)")
            continue
        for t in types:
            if t != reference[component]:
                wrong.append(f"{entity} {component}: {t}, rerun gives {reference[component]}")
    assert not wrong, "\n".join(wrong)
    # the test sees the per-cycle columns, not only the static ones logged through rr.log
    assert ("/world/laser", "Points2D:positions") in seen
    assert ("/local_view/edges", "LineStrips2D:strips") in seen


# --- the protocol ----------------------------------------------------------------------------


def test_null_sink_is_a_sink_and_replay_counts_every_and_limit():
    assert isinstance(NullSink(), Sink)
    obs = [_obs(k) for k in range(10)]
    assert replay(obs, NullSink()).count == 10
    assert replay(obs, NullSink(), every=3).count == 4  # 0, 3, 6, 9
    assert replay(obs, NullSink(), every=2, limit=3).count == 3
    assert replay([], NullSink()).count == 0
    with pytest.raises(ConfigError):
        replay(obs, NullSink(), every=0)


def test_rerun_sink_is_a_sink():
    from viz.rerun.sink import RerunSink, new_recording

    rec = new_recording()
    rec.memory_recording()
    assert isinstance(RerunSink(rec), Sink)


# --- what arrives in the recording -----------------------------------------------------------

EXPECTED_TEMPORAL = {
    "robot/true",
    "robot/odometry",
    "robot/paths/true",
    "robot/paths/odometry",
    "world/laser",
    "world/laser_map",
    "world/sonar",
    "world/sonar/cones",
    "world/sonar/echoes",
    "world/local_view",
    "world/local_view/corners",
    "local_view/scan",
    "local_view/corners",
    "local_view/edges",
    "local_view/ending",
    "local_view/covariances",
    "grid/occupancy",
    "grid/occupancy/image",
    "grid/entropy",
    "grid/entropy/image",
    "stats/laser/points",
    "stats/sonar/echoes",
    "log",
}
EXPECTED_STATIC = {
    "world",
    "robot",
    "local_view",
    "grid",
    "world/obstacles/wall",
    "world/obstacles/glass",
    "robot/true/body",
    "robot/odometry/body",
    "local_view/robot",
}


def test_entity_tree_static_and_temporal(tmp_path):
    chunks = _chunks(_record(tmp_path))
    static = {c.entity_path.lstrip("/") for c in chunks if c.is_static}
    temporal = {c.entity_path.lstrip("/") for c in chunks if not c.is_static}
    assert EXPECTED_STATIC <= static
    assert EXPECTED_TEMPORAL <= temporal
    # what never changes is never logged per cycle
    assert not ({p for p in temporal if p.startswith("world/obstacles")})
    for c in chunks:
        if not c.is_static:
            assert {"cycle", "sim_time"} <= set(c.timeline_names), c.entity_path


def test_recording_holds_the_known_answers(tmp_path):
    from viz.rerun.sink import ENDING_CLASS_IDS
    from viz.snapshot import joined_path, positions_in_world, read_rrd_state

    state = read_rrd_state(_record(tmp_path), cycle=1)
    assert state.cycles == [0, 1, 2]
    # laser: sensor point (1, 0) at true pose (1.01, 3, pi/2) lands at (1.01, 4); (-2, 0) at
    # (1.01, 1)
    laser = positions_in_world(state, "world/laser")
    np.testing.assert_allclose(laser, [[1.01, 4.0], [1.01, 1.0]], atol=1e-5)
    # logged in the sensor frame, under the sensor's pose
    sensor_xy = state.get("world/laser", "Points2D:positions")
    np.testing.assert_allclose(sensor_xy, [[1, 0], [-2, 0]], atol=1e-6)
    np.testing.assert_allclose(
        state.get("local_view/scan", "Points2D:positions"), [[1.0, 0.0], [-2.0, 0.0]], atol=1e-6
    )
    # sonar: two echoes, on the cone axes: 1.5 m ahead (north) and 0.5 m behind (south)
    echoes = positions_in_world(state, "world/sonar/echoes")
    np.testing.assert_allclose(echoes, [[1.01, 4.5], [1.01, 2.5]], atol=1e-5)
    assert len(state.get("world/sonar/cones", "LineStrips2D:strips")) == 2
    # poses: translation and heading of both robots at cycle 1
    np.testing.assert_allclose(
        state.get("robot/true", "Transform3D:translation"), [[1.01, 3, 0]], atol=1e-6
    )
    q = np.asarray(state.get("robot/true", "Transform3D:quaternion"))[0]
    assert 2 * np.arctan2(q[2], q[3]) == pytest.approx(np.pi / 2, abs=1e-6)
    np.testing.assert_allclose(
        state.get("robot/odometry", "Transform3D:translation"), [[1.1, 2, 0]], atol=1e-6
    )
    # the paths so far: two points at cycle 1
    np.testing.assert_allclose(joined_path(state, "true"), [[1.01, 2], [1.01, 3]], atol=1e-6)
    # the local view: kinds as class ids, the chain through its corners, the ending reason
    assert state.get("local_view/corners", "Points2D:class_ids") == [1, 2, 3]
    (edge,) = state.get("local_view/edges", "LineStrips2D:strips")
    np.testing.assert_allclose(edge, [[1, 0], [1, 1], [0, 1]])
    np.testing.assert_allclose(state.get("local_view/ending", "Points2D:positions"), [[0, 1]])
    # the real corners' 2-sigma ellipses, twenty times larger: the convex corner (1, 0) with
    # sigma 1 cm in x, 2 cm in y spans +-0.4 m and +-0.8 m; the ending corner has none
    convex, concave = (
        np.asarray(e) for e in state.get("local_view/covariances", "LineStrips2D:strips")
    )
    np.testing.assert_allclose(convex.min(axis=0), [0.6, -0.8], atol=1e-3)
    np.testing.assert_allclose(convex.max(axis=0), [1.4, 0.8], atol=1e-3)
    np.testing.assert_allclose(
        (concave.min(axis=0) + concave.max(axis=0)) / 2, [1.0, 1.0], atol=1e-3
    )
    # the ending reason is the point's class, whose annotation label the viewer shows
    occluded = ENDING_CLASS_IDS[EndingReason.OCCLUDED]
    assert state.get("local_view/ending", "Points2D:class_ids") == [occluded]
    context = state.get("", "AnnotationContext:context")
    labels = {c["class_id"]: c["class_description"]["info"]["label"] for c in context[0]}
    assert labels[occluded] == "occluded" and labels[1] == "convex"
    # corners in the world view: view frame through the true pose (1.01, 3, pi/2)
    np.testing.assert_allclose(
        positions_in_world(state, "world/local_view/corners"),
        [[1.01, 4], [0.01, 4], [0.01, 3]],
        atol=1e-5,
    )
    assert state.get("stats/sonar/echoes", "Scalars:scalars") == [2.0]


def test_grid_image_and_its_placement(tmp_path):
    from viz.snapshot import read_rrd_state

    state = read_rrd_state(_record(tmp_path))
    fmt = state.get("grid/occupancy/image", "Image:format")[0]
    assert (fmt["height"], fmt["width"]) == (2, 3)
    pixels = np.frombuffer(bytes(state.get("grid/occupancy/image", "Image:buffer")[0]), np.uint8)
    # occupied is black, free white, unknown mid-grey; rows are cells along y
    assert pixels.reshape(2, 3).tolist() == [[0, 255, 128], [191, 64, 128]]
    np.testing.assert_allclose(
        state.get("grid/occupancy", "Transform3D:translation"), [[-1, -2, 0]]
    )
    np.testing.assert_allclose(
        state.get("grid/occupancy", "Transform3D:scale"), [[0.1, 0.1, 1]], atol=1e-7
    )


def test_later_grids_arrive_whole_at_their_own_cycles(tmp_path):
    """The first grid is logged whole (frame, format, pixels); later ones of the same format
    travel as pixel columns in the batch: each cycle still shows its own grid."""
    from viz.rerun.sink import RerunSink, new_recording
    from viz.snapshot import read_rrd_state

    rec = new_recording()
    mem = rec.memory_recording()
    sink = RerunSink(rec, flush_every=3, background=False)
    grids = [np.full((2, 3), p) for p in (0.0, 0.5, 1.0, 0.25, 0.75)]
    for k, prob in enumerate(grids):
        sink.set_time(k, float(k))
        sink.occupancy(prob, np.full_like(prob, 0.2 * k), np.array([-1.0, -2.0]), 0.1)
    sink.close()
    path = tmp_path / "grids.rrd"
    path.write_bytes(mem.drain_as_bytes())
    for k, prob in enumerate(grids):
        state = read_rrd_state(path, k)
        fmt = state.get("grid/occupancy/image", "Image:format")[0]
        assert (fmt["height"], fmt["width"]) == (2, 3)
        grey = np.frombuffer(bytes(state.get("grid/occupancy/image", "Image:buffer")[0]), np.uint8)
        assert grey.tolist() == [round(255 * (1 - prob[0, 0]))] * 6, k
        ent = state.get("grid/entropy/image", "DepthImage:buffer")[0]
        assert np.frombuffer(bytes(ent), np.uint8).tolist() == [round(51 * k)] * 6, k
        assert state.get("grid/entropy/image", "DepthImage:meter") == [255.0]
    # the frame was logged once, at the first grid
    chunks = [c for c in _chunks(path) if c.entity_path == "/grid/occupancy"]
    assert sum(c.num_rows for c in chunks if not c.is_static) == 1


def test_batching_does_not_change_what_arrives(tmp_path):
    from viz.snapshot import joined_path, positions_in_world, read_rrd_state

    # batches of 1, 2 and 64 cycles, sent by the worker thread or synchronously
    runs = [_record(tmp_path, cycles=5, flush_every=n) for n in (1, 2, 64)]
    runs.append(_record(tmp_path, cycles=5, flush_every=2, background=False))
    paths = {"robot/paths/true", "robot/paths/odometry"}
    for cycle in range(5):
        states = [read_rrd_state(r, cycle) for r in runs]
        for entity in EXPECTED_TEMPORAL - {"log", "world/laser_map"} - paths:
            values = [s.entities.get(entity, {}) for s in states]
            assert all(v == values[0] for v in values[1:]), (cycle, entity)
        for which in ("true", "odometry"):
            whole = [joined_path(s, which) for s in states]
            assert len(whole[0]) == cycle + 1
            for w in whole[1:]:
                np.testing.assert_allclose(w, whole[0])
    # the laser map: one point per 5 cm cell of the hits of every 4th cycle so far
    for flushed in runs:
        m = read_rrd_state(flushed, 4).get("world/laser_map", "Points2D:positions")
        cells = {tuple(np.floor(np.asarray(p) / 0.05).astype(int)) for p in m}
        hits = [positions_in_world(read_rrd_state(flushed, c), "world/laser") for c in (0, 4)]
        expected = {tuple(np.floor(np.asarray(p) / 0.05).astype(int)) for h in hits for p in h}
        assert len(m) == len(cells) and cells == expected


def test_long_paths_join_across_windows_and_batches(tmp_path):
    """Paths are cut into 32-cycle windows inside batches: every cycle still shows the whole
    path, whatever the batch size."""
    from viz.snapshot import joined_path, read_rrd_state

    runs = [_record(tmp_path, cycles=75, flush_every=n, view=False) for n in (1, 40, 256)]
    for cycle in (0, 31, 32, 33, 40, 63, 64, 74):
        whole = [joined_path(read_rrd_state(r, cycle), "true") for r in runs]
        expected = np.column_stack([np.full(cycle + 1, 1.01), 2.0 + np.arange(cycle + 1)])
        for w in whole:
            np.testing.assert_allclose(w, expected, atol=1e-5)


def test_laser_map_keeps_one_point_per_cell():
    from viz.rerun.sink import RerunSink, new_recording

    rec = new_recording()
    rec.memory_recording()
    sink = RerunSink(rec)
    pts = np.array([[0.01, 0.01], [0.02, 0.03], [1.0 + 1e-3, 0.01]])  # two cells
    sink._grow_laser_map([pts], [0], [0.0])
    sink._grow_laser_map([pts + 0.005], [1], [1.0])  # the same cells again
    assert sum(len(m) for m in sink._laser_map) == 2
    sink._grow_laser_map([np.array([[0.07, 0.01]])], [2], [2.0])  # the next cell along x
    assert sum(len(m) for m in sink._laser_map) == 3
    # each cell is drawn at its centre, negative cells too
    sink._grow_laser_map([np.array([[-0.01, -1.02], [-0.04, -1.04], [0.07, 0.02]])], [3], [3.0])
    centres = np.vstack(sink._laser_map)
    np.testing.assert_allclose(
        centres, [[0.025, 0.025], [1.025, 0.025], [0.075, 0.025], [-0.025, -1.025]], atol=1e-6
    )


def test_laser_map_grows_as_the_cursor_moves(tmp_path):
    """A row of the laser map whenever it has grown by a tenth: at each cycle the map holds
    the cells of the hits so far, not those of later cycles; after the last cycle, every cell."""
    from viz.rerun.sink import LASER_MAP_CELL_M, LASER_MAP_EVERY, RerunSink, new_recording
    from viz.snapshot import read_rrd_state

    rec = new_recording()
    mem = rec.memory_recording()
    sink = RerunSink(rec, flush_every=1000)  # one batch: rows inside it, not per batch
    n_cycles = 40
    for k in range(n_cycles):
        sink.set_time(k, float(k))
        # a new 5 cm cell per cycle along x, one more every 8th cycle
        points = np.array([[0.01 + LASER_MAP_CELL_M * k, 0.01]])
        if k % 8 == 0:
            points = np.vstack([points, [0.01, 1.0 + k]])
        sink.laser(np.zeros(3), points)
    sink.close()
    path = tmp_path / "map.rrd"
    path.write_bytes(mem.drain_as_bytes())
    fed = [k for k in range(n_cycles) if k % LASER_MAP_EVERY == 0]
    sizes = []
    for k in range(n_cycles):
        m = read_rrd_state(path, k).get("world/laser_map", "Points2D:positions") or []
        cells_fed = sum(1 + (c % 8 == 0) for c in fed if c <= k)
        assert len(m) <= cells_fed, k  # nothing from the future
        sizes.append(len(m))
    assert sizes[0] == 2 and sizes == sorted(sizes) and len(set(sizes)) > 4  # it grows
    assert sizes[-1] == sum(1 + (c % 8 == 0) for c in fed)  # complete at the end


def test_batched_local_view_arrays_match_one_view_at_a_time():
    """The sink turns a batch's local views into arrays in one pass: the same as one view at a
    time (as a figure asks), for real views (fig3), an empty one, a closed chain and corner
    ids that are not their positions."""
    from diktiometric.lasmap.features import extract_local_view
    from diktiometric.runners.simulate import observations_of
    from sensors.world import resolve_world
    from viz.drawables import local_view_arrays

    observations = observations_of(resolve_world("fig3"), seed=1)[:12]
    views = [extract_local_view(o.scan) for o in observations if o.scan is not None]
    closed = LocalView(corners=_view().corners, chains=(Chain((0, 1, 2), closed=True),))
    # corner ids that are not their positions (and a chain naming a missing corner)
    renumbered = LocalView(
        corners=tuple(dataclasses.replace(c, id=7 - c.id) for c in _view().corners),
        chains=(Chain((5, 6, 7)), Chain((7, 3))),
    )
    views = [views[0], LocalView(corners=()), closed, renumbered, *views[1:], LocalView(())]
    batch = local_view_arrays(views)
    ones = [local_view_arrays([v]) for v in views]
    assert batch.corner_counts == [len(v.corners) for v in views]
    np.testing.assert_array_equal(batch.corners_xy, np.vstack([o.corners_xy for o in ones]))
    np.testing.assert_array_equal(batch.covs, np.concatenate([o.covs for o in ones]))
    np.testing.assert_array_equal(batch.class_ids, np.concatenate([o.class_ids for o in ones]))
    assert batch.edge_counts == [len(o.edges()) for o in ones]
    assert sum(batch.edge_counts) > len(views)  # real views have chains
    want = [e for o in ones for e in o.edges()]
    assert batch.edge_lengths.tolist() == [len(e) for e in want]
    np.testing.assert_array_equal(batch.edge_vertices_xy, np.vstack(want))
    # the closed chain comes back to its start
    closed_edge = batch.edges()[batch.edge_counts[0] + batch.edge_counts[1]]
    np.testing.assert_array_equal(closed_edge, [[1, 0], [1, 1], [0, 1], [1, 0]])
    # the renumbered view's chain 5, 6, 7 is corners 2, 1, 0 by position; (7, 3) has one corner
    (renumbered_edge,) = ones[3].edges()
    np.testing.assert_array_equal(renumbered_edge, [[0, 1], [1, 1], [1, 0]])
    assert batch.ending_counts == [len(o.ending_xy) for o in ones]
    np.testing.assert_array_equal(batch.ending_xy, np.vstack([o.ending_xy for o in ones]))
    np.testing.assert_array_equal(
        batch.ending_class_ids, np.concatenate([o.ending_class_ids for o in ones])
    )
    assert batch.point_counts == [len(v.points_xy) for v in views]
    np.testing.assert_array_equal(
        batch.points_xy, np.vstack([v.points_xy for v in views if len(v.points_xy)])
    )


def test_empty_scan_and_ring_give_empty_rows(tmp_path):
    from viz.rerun.sink import RerunSink, new_recording
    from viz.snapshot import read_rrd_state

    rec = new_recording()
    mem = rec.memory_recording()
    sink = RerunSink(rec)
    sink.world({}, np.zeros(3), 0.3)
    for k in range(2):
        sink.set_time(k, float(k))
        sink.robot(np.zeros(3), None)
        pts = np.zeros((0, 2)) if k else np.array([[1.0, 0.0]])
        sink.laser(np.zeros(3), pts)
        sink.sonar(np.zeros(3), np.full(3, np.inf), np.zeros(3), np.zeros((3, 2)), 0.1)
        sink.local_view(LocalView(corners=()))
    sink.close()
    path = tmp_path / "empty.rrd"
    path.write_bytes(mem.drain_as_bytes())
    state = read_rrd_state(path, 1)
    assert state.get("world/laser", "Points2D:positions") == []  # cleared, not the old point
    assert state.get("world/sonar/cones", "LineStrips2D:strips") == []
    assert state.get("local_view/corners", "Points2D:positions") == []
    assert "robot/true" not in state.entities  # no ground truth: no true robot


def test_vectorised_sonar_rows_match_one_ring_at_a_time():
    from viz.drawables import sonar_cones_world_xy, sonar_rows

    rng = np.random.default_rng(3)
    rows = []
    for _ in range(4):
        ranges = rng.uniform(0.2, 5.0, 24)
        ranges[rng.random(24) < 0.3] = np.inf
        bearings = np.arange(24) * np.pi / 12
        offsets = 0.25 * np.column_stack([np.cos(bearings), np.sin(bearings)])
        rows.append((rng.uniform(-3, 3, 3), ranges, bearings, offsets, 0.2))
    for world in (True, False):
        cones, echoes, lengths = sonar_rows(rows, world=world)
        one = [sonar_cones_world_xy(r[0] if world else np.zeros(3), *r[1:]) for r in rows]
        np.testing.assert_allclose(cones, np.concatenate([c for c, _ in one]), atol=1e-12)
        np.testing.assert_allclose(echoes, np.concatenate([e for _, e in one]), atol=1e-12)
        assert lengths == [len(e) for _, e in one]


def test_blueprint_names_its_views():
    """Issue 7's names: world, local view, grid and entropy; issues 12 and 13's: map, map graph,
    negotiation and messages; the timelines cycle (the time panel's) and sim_time. One view
    alone on request (the screenshots)."""
    from sensors.errors import ConfigError
    from viz.blueprint import TIMELINES, VIEW_NAMES, build_blueprint

    for occupancy in (True, False):
        bp = build_blueprint(occupancy=occupancy)
        views, containers = _named(bp.root_container)
        expected = {"world", "local view", "map", "map graph", "negotiation"}
        expected |= {"stats", "log", "messages"}
        if occupancy:
            expected |= {"grid", "entropy"}
        assert set(views) == expected
        tabs = ["map", "map graph", "negotiation"]
        assert containers["maps"] == (["grid", "entropy"] if occupancy else []) + tabs
        assert "+ /world/**" in views["world"] and "+ /robot/**" in views["world"]
        assert views["local view"] == ["+ /local_view/**"]
        assert "+ /negotiation/**" in views["negotiation"]
        assert "+ /world/obstacles/**" in views["negotiation"]
        if occupancy:
            assert "+ /grid/occupancy/**" in views["grid"]
            assert "+ /grid/entropy/**" in views["entropy"]
        assert bp.time_panel.timeline == TIMELINES[0] == "cycle"
    assert TIMELINES == ("cycle", "sim_time")
    assert set(VIEW_NAMES) == expected | {"grid", "entropy"}
    for name in VIEW_NAMES:
        views, _ = _named(build_blueprint(only=name).root_container)
        assert list(views) == [name]
    with pytest.raises(ConfigError, match="no view 'wrld'"):
        build_blueprint(only="wrld")


def _named(node) -> tuple[dict, dict]:
    """Views by name (their contents) and containers by name (their children's names)."""
    views, containers = {}, {}
    name = getattr(node, "name", None)
    children = list(getattr(node, "contents", []) or [])
    if hasattr(node, "class_identifier"):
        contents = node.contents if isinstance(node.contents, list) else [node.contents]
        views[str(name)] = [str(c) for c in contents]
        return views, containers
    if name:
        containers[str(name)] = [str(getattr(c, "name", "")) for c in children]
    for child in children:
        v, c = _named(child)
        views |= v
        containers |= c
    return views, containers


# --- files and commands ----------------------------------------------------------------------


def _cli(*args, check=True, timeout=120):
    out = subprocess.run(
        [PY, "-m", "diktiometric.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check:
        assert out.returncode == 0, out.stderr
    return out


def _verify(rrd: Path) -> None:
    out = subprocess.run(
        [str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_saved_rrd_passes_rerun_verify_and_carries_the_blueprint(tmp_path):
    from rerun.chunk import RrdReader

    from viz.rerun.sink import open_rerun_sink

    rrd = tmp_path / "out" / "run.rrd"
    sink, info = open_rerun_sink(rrd=rrd)
    assert info is None
    sink.world(SEGMENTS, np.zeros(3), 0.25)
    for k in range(4):
        log_observation(sink, _obs(k))
        sink.local_view(_view())
    sink.close()
    sink.rec.disconnect()
    _verify(rrd)
    assert len(RrdReader(str(rrd)).blueprints()) == 1


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory):
    """``simulate --rrd`` on the corridor world: the run folder and its recording."""
    out = tmp_path_factory.mktemp("corridor")
    _cli("simulate", "--world", "corridor", "--seed", "2", "--out", out, "--rrd", out / "r.rrd")
    return out


def test_simulate_rrd_streams_the_world_local_views_and_grid(corridor_run):
    from viz.snapshot import joined_path, positions_in_world, read_rrd_state

    rrd = corridor_run / "r.rrd"
    _verify(rrd)
    summary = json.loads((corridor_run / "summary.json").read_text())
    state = read_rrd_state(rrd)
    assert len(state.cycles) == summary["steps"]
    assert state.get("world/obstacles/wall", "LineStrips2D:strips")
    assert len(joined_path(state, "true")) == summary["steps"]
    assert state.get("local_view/corners", "Points2D:positions")  # local views computed
    assert state.get("grid/occupancy/image", "Image:buffer") is not None
    # the local view's points, placed at the true pose, are the world view's laser hits
    q = state.get("robot/true", "Transform3D:quaternion")[0]
    x, y, _ = state.get("robot/true", "Transform3D:translation")[0]
    T = np.array([x, y, 2 * np.arctan2(q[2], q[3])])
    local = np.asarray(state.get("local_view/scan", "Points2D:positions"))
    hits = positions_in_world(state, "world/laser")
    assert len(local) > 100 and len(hits) > 100
    from scipy.spatial import cKDTree

    gap_m, _ = cKDTree(hits).query(transform_points(T, local))
    assert gap_m.max() < 1e-4


def test_streaming_does_not_change_the_run(tmp_path):
    """The sink draws no random numbers and changes nothing the runner records."""
    from diktiometric.runners.simulate import simulate_run
    from sensors.logs import read_run_log
    from sensors.world import resolve_world
    from viz.rerun.sink import RerunSink, new_recording

    world = resolve_world("corridor")
    rec = new_recording()
    rec.memory_recording()
    a = simulate_run(world, tmp_path / "a", seed=4, figure=False)
    b = simulate_run(world, tmp_path / "b", seed=4, figure=False, sink=RerunSink(rec))
    assert a.summary() == b.summary()
    la, lb = read_run_log(a.log_path), read_run_log(b.log_path)
    for oa, ob in zip(la.observations, lb.observations, strict=True):
        np.testing.assert_array_equal(oa.scan.ranges_m, ob.scan.ranges_m)
        np.testing.assert_array_equal(oa.odom_pose, ob.odom_pose)


def test_view_replays_a_run_log_with_its_world(corridor_run, tmp_path):
    from viz.snapshot import read_rrd_state

    rrd, png = tmp_path / "v.rrd", tmp_path / "v.png"
    out = _cli("view", corridor_run / "run.jsonl", "--rrd", rrd, "--every", "2", "--snapshot", png)
    assert "replayed" in out.stdout and png.stat().st_size > 10_000
    state = read_rrd_state(rrd)
    steps = json.loads((corridor_run / "summary.json").read_text())["steps"]
    assert state.cycles == list(range(0, steps, 2))  # cycles are the observations' indices
    assert state.get("world/obstacles/wall", "LineStrips2D:strips")
    assert state.get("local_view/edges", "LineStrips2D:strips") is not None


def test_view_replays_a_carmen_log(tmp_path):
    """Three FLASER scans of a wall 2 m ahead; no world, no sonar: no obstacles, no grid."""
    from viz.snapshot import positions_in_world, read_rrd_state

    lines = []
    for k in range(3):
        ranges = " ".join(["2.0"] * 181)
        pose = f"{0.5 * k} 0 0"
        lines.append(f"FLASER 181 {ranges} {pose} {pose} {100.0 + k} host {100.0 + k}")
    log = tmp_path / "tiny.log"
    log.write_text("\n".join(lines) + "\n")
    rrd = tmp_path / "c.rrd"
    _cli("view", log, "--rrd", rrd, "--reference", "no")
    state = read_rrd_state(rrd)
    assert state.cycles == [0, 1, 2]
    assert not any(p.startswith("world/obstacles") for p in state.paths())
    assert "grid/occupancy/image" not in state.entities
    np.testing.assert_allclose(state.get("robot/odometry", "Transform3D:translation"), [[1, 0, 0]])
    laser = positions_in_world(state, "world/laser")
    assert len(laser) == 181 and np.all(np.hypot(laser[:, 0] - 1.0, laser[:, 1]) > 1.99)


@pytest.mark.realdata
def test_view_replays_the_real_intel_log(shared_data, tmp_path):
    from viz.snapshot import read_rrd_state

    rrd = tmp_path / "intel.rrd"
    _cli("view", shared_data / "intel-corrected.log.gz", "--rrd", rrd, "--limit", "30")
    _verify(rrd)
    state = read_rrd_state(rrd)
    assert len(state.cycles) == 30
    assert "robot/true" in state.entities  # corrected poses are the reference
    assert len(state.get("world/laser_map", "Points2D:positions")) > 500
    assert state.get("local_view/corners", "Points2D:positions")


def test_view_errors_are_one_clear_line(tmp_path):
    out = _cli("view", tmp_path / "none.log", "--rrd", tmp_path / "x.rrd", check=False)
    assert out.returncode == 1 and "none.log" in out.stderr and "Traceback" not in out.stderr
    out = _cli("view", tmp_path / "none.log", check=False)
    assert out.returncode == 1 and "--viewer, --serve or --rrd" in out.stderr
    out = _cli(
        "view", tmp_path / "none.log", "--rrd", tmp_path / "x.rrd", "--limit", "0", check=False
    )
    assert out.returncode == 1 and "--limit" in out.stderr
    bad = tmp_path / "bad.log"
    bad.write_text("FLASER 3 1.0 1.0\n")
    out = _cli("view", bad, "--rrd", tmp_path / "x.rrd", check=False)
    assert out.returncode == 1 and "bad.log" in out.stderr and ":1" in out.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_starts_the_web_viewer_and_stops(tmp_path):
    """--serve: the web viewer answers on localhost while serving; the process ends after
    --serve-linger. (A browser on another machine cannot be tried here.)"""
    grpc_port, web_port = _free_port(), _free_port()
    proc = subprocess.Popen(
        [
            PY,
            "-m",
            "diktiometric.cli",
            "simulate",
            "--world",
            "corridor",
            "--out",
            str(tmp_path / "s"),
            "--no-figure",
            "--serve",
            "--grpc-port",
            str(grpc_port),
            "--web-port",
            str(web_port),
            "--serve-linger",
            "4",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        status = None
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and status is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                    status = r.status
            except OSError:
                time.sleep(0.2)
        assert status == 200
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err
        assert f"http://localhost:{web_port}/?url=rerun+http://" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_covariance_ellipses_span_two_sigma_along_the_principal_axes():
    from viz.drawables import covariance_ellipses

    rot = np.array([[np.cos(0.5), -np.sin(0.5)], [np.sin(0.5), np.cos(0.5)]])
    covs = np.stack([np.diag([0.01, 0.04]), rot @ np.diag([0.09, 0.01]) @ rot.T])
    centres = np.array([[1.0, 2.0], [-1.0, 0.0]])
    ell = covariance_ellipses(centres, covs)
    assert ell.shape[0] == 2 and np.allclose(ell[:, 0], ell[:, -1])  # closed
    d0 = ell[0] - centres[0]
    assert np.abs(d0[:, 0]).max() == pytest.approx(0.2, rel=1e-3)
    assert np.abs(d0[:, 1]).max() == pytest.approx(0.4, rel=1e-2)
    # every point of an n-sigma ellipse has Mahalanobis distance n
    for c, cov, e in zip(centres, covs, ell, strict=True):
        d = e - c
        m = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
        np.testing.assert_allclose(m, 4.0, rtol=1e-9)
    assert covariance_ellipses(np.zeros((0, 2)), np.zeros((0, 2, 2))).shape[0] == 0


def test_static_local_view_figure_draws_the_corners_without_rerun(tmp_path):
    """The static figures share the views' drawables (viz.drawables) but never import rerun."""
    code = (
        "import sys, numpy as np\n"
        "from tests.test_viz import _view\n"
        "from viz.figures import plot_local_view\n"
        f"plot_local_view({str(tmp_path / 'lv.png')!r}, _view(), 'hand-made view')\n"
        "print('rerun' in sys.modules)\n"
    )
    out = subprocess.run(
        [PY, "-c", code], capture_output=True, text=True, check=True, cwd=Path(__file__).parents[1]
    )
    assert out.stdout.strip() == "False"
    assert (tmp_path / "lv.png").stat().st_size > 5_000


def test_drawn_local_view_places_corners_by_kind():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from viz.figures import draw_local_view

    fig, ax = plt.subplots()
    draw_local_view(ax, _view(), T_world_view=np.array([1.0, 2.0, np.pi / 2]))
    by_label = {c.get_label(): c.get_offsets() for c in ax.collections if c.get_label()}
    np.testing.assert_allclose(by_label["convex"], [[1.0, 3.0]], atol=1e-9)
    np.testing.assert_allclose(by_label["concave"], [[0.0, 3.0]], atol=1e-9)
    np.testing.assert_allclose(by_label["ending"], [[0.0, 2.0]], atol=1e-9)
    plt.close(fig)
