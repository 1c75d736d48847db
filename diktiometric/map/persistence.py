"""Save, load and continue a diktiometric map: one versioned JSON file, written atomically.

Layout (``docs/mapping.md``)::

    {"format": "diktiometric-map", "version": 1,
     "places": [{"id", "T_world_place", "keyframes", "view_poses", "points_place_xy",
                 "normals_place_xy",
                 "view": {"corners": [...], "chains": [...], "relations": [...], "index",
                          "stamp_s", "points_xy"}}],
     "arcs": [{"source", "target", "T_source_target", "cov", "kind", "loop", "rejected"}],
     "robot": {"place_id", "T_place_key", "cov_place_key", "odom_key"} | null,
     "keyframes": {"last": {"index", "stamp_s", "odom"} | null, "skipped": [...]},
     "trajectory": {"indices", "stamps_s", "place_ids", "T_place_robot", "keyframe"},
     "steps": [{"index", "stamp_s", "place_id", "action", "arc_kind", "reason",
                "loop_closures"}],
     "refusals": {...}, "last_stamp_s", "first_stamp_s", "n_scans", "n_observations",
     "indeterminate"}

Floats are written by ``repr`` (json's way) so they read back bit for bit; a NaN (the width of
an ending corner) is written ``null``. Frames are stored as estimated, so a loaded map derives
the same products without solving again; loading rebuilds the network (one iSAM2 update over
every arc) so mapping can continue, and keeps the stored frames as its estimate.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from diktiometric.lasmap.matching.scan_to_map import PlaceMap as PointMap
from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    EndingReason,
    InternalRelation,
    Line,
    LocalView,
)
from diktiometric.map.mapping import Mapper, MappingConfig, MapStep, RobotState, Trajectory
from diktiometric.map.network import Arc, Place
from diktiometric.results import write_json
from diktiometric.sink import Sink
from sensors.errors import ConfigError
from sensors.types import Observation

FORMAT_NAME = "diktiometric-map"
FORMAT_VERSION = 1


def _f(x: float) -> float | None:
    return None if not math.isfinite(float(x)) else float(x)


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def _a(x) -> list:
    return np.asarray(x, float).tolist()


def view_to_dict(view: LocalView) -> dict:
    return {
        "corners": [
            {
                "id": c.id,
                "xy": _a(c.xy),
                "cov": _a(c.cov),
                "kind": str(c.kind),
                "width_rad": _f(c.width_rad),
                "width_var": _f(c.width_var),
                "ending_reason": None if c.ending_reason is None else str(c.ending_reason),
            }
            for c in view.corners
        ],
        "chains": [
            {
                "corner_ids": list(ch.corner_ids),
                "closed": ch.closed,
                "edges": [[e.alpha_rad, e.rho_m, _a(e.cov), e.n_points] for e in ch.edges],
            }
            for ch in view.chains
        ],
        "relations": [[r.kind, list(r.ids), r.value, r.var] for r in view.relations],
        "index": view.index,
        "stamp_s": _f(view.stamp_s),
        "points_xy": _a(view.points_xy),
    }


def view_from_dict(d: dict) -> LocalView:
    corners = tuple(
        Corner(
            int(c["id"]),
            np.asarray(c["xy"], float),
            np.asarray(c["cov"], float),
            CornerKind(c["kind"]),
            _nan(c["width_rad"]),
            _nan(c["width_var"]),
            None if c["ending_reason"] is None else EndingReason(c["ending_reason"]),
        )
        for c in d["corners"]
    )
    chains = tuple(
        Chain(
            tuple(int(i) for i in ch["corner_ids"]),
            tuple(
                Line(float(a), float(r), np.asarray(C, float), int(n)) for a, r, C, n in ch["edges"]
            ),
            bool(ch["closed"]),
        )
        for ch in d["chains"]
    )
    relations = tuple(
        InternalRelation(k, tuple(int(i) for i in ids), float(v), float(var))
        for k, ids, v, var in d["relations"]
    )
    points = np.asarray(d["points_xy"], float).reshape(-1, 2)
    return LocalView(corners, chains, relations, int(d["index"]), _nan(d["stamp_s"]), points)


def map_to_dict(mapper: Mapper) -> dict:
    """The whole state of a map builder as plain JSON data."""
    dm = mapper.map
    r = mapper.robot
    last = mapper.selector._last
    t = mapper.trajectory
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "places": [
            {
                "id": p.id,
                "T_world_place": _a(dm.T_world_place(p.id)),
                "keyframes": list(p.keyframes),
                "view_poses": [_a(T) for T in p.view_poses],
                "points_place_xy": _a(p.points_place_xy),
                "normals_place_xy": _a(p.cloud.normals_xy),
                "view": view_to_dict(p.view),
            }
            for p in dm.places.values()
        ],
        "arcs": [
            {
                "source": a.source,
                "target": a.target,
                "T_source_target": _a(a.T_source_target),
                "cov": _a(a.cov),
                "kind": a.kind,
                "loop": a.loop,
                "rejected": k in dm.rejected_loops,
            }
            for k, a in enumerate(dm.arcs)
        ],
        "robot": None
        if r is None
        else {
            "place_id": r.place_id,
            "T_place_key": _a(r.T_place_key),
            "cov_place_key": _a(r.cov_place_key),
            "odom_key": _a(mapper.odom_key),
        },
        "keyframes": {
            "last": None
            if last is None
            else {"index": last.index, "stamp_s": last.stamp_s, "odom": _a(last.odom_pose)},
            "skipped": list(mapper.selector._skipped),
        },
        "trajectory": {
            "indices": t.indices,
            "stamps_s": t.stamps_s,
            "place_ids": t.place_ids,
            "T_place_robot": [_a(T) for T in t.T_place_robot],
            "keyframe": t.keyframe,
        },
        "steps": [vars(s) for s in mapper.steps],
        "refusals": dict(mapper.refusals),
        "last_stamp_s": _f(mapper.last_stamp_s),
        "n_scans": mapper.n_scans,
        "n_observations": mapper.n_observations,
        "first_stamp_s": mapper.first_stamp_s,
        "indeterminate": mapper.indeterminate,
    }


def save_map(mapper: Mapper, path: str | Path) -> Path:
    """Write the map atomically (a temporary file, then a rename)."""
    return write_json(path, map_to_dict(mapper))


def load_map(
    path: str | Path, config: MappingConfig = MappingConfig(), sink: Sink | None = None
) -> Mapper:
    """A map builder in the state ``save_map`` wrote, ready to take the next observations."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the map: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT_NAME:
        raise ConfigError(f"{path}: not a {FORMAT_NAME} file")
    if doc.get("version") != FORMAT_VERSION:
        raise ConfigError(
            f"{path}: map version {doc.get('version')!r}, this software reads {FORMAT_VERSION}"
        )
    try:
        return _mapper_from_dict(doc, config, sink)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed map ({type(exc).__name__}: {exc})") from exc


def _cloud(voxel_m: float, points_xy: np.ndarray, normals_xy: np.ndarray) -> PointMap:
    """A place's point map as saved: the same points (one a voxel already, so ``add`` keeps
    them all, in order) and the saved normals. A point's normal depends on the map as it was
    when the point arrived, so recomputing them at once would move later registrations by a
    millimetre or so; the normals are put back as they were (``PlaceMap`` has no public way)."""
    cloud = PointMap(voxel_m)
    cloud.add(points_xy)
    if len(cloud.points_xy) != len(normals_xy):
        raise ValueError(f"{len(points_xy)} points but {len(normals_xy)} normals")
    cloud._n = normals_xy.copy()
    return cloud


def _mapper_from_dict(doc: dict, config: MappingConfig, sink: Sink | None) -> Mapper:
    m = Mapper(config, sink)
    frames = {}
    for d in doc["places"]:
        cloud = _cloud(
            config.point_cell_m,
            np.asarray(d["points_place_xy"], float).reshape(-1, 2),
            np.asarray(d["normals_place_xy"], float).reshape(-1, 2),
        )
        place = Place(
            int(d["id"]),
            view_from_dict(d["view"]),
            cloud,
            [int(k) for k in d["keyframes"]],
            [np.asarray(T, float) for T in d["view_poses"]],
        )
        frames[place.id] = np.asarray(d["T_world_place"], float)
        m.map.add_place(place, frames[place.id])
    for k, d in enumerate(doc["arcs"]):
        m.map.add_arc(
            Arc(
                int(d["source"]),
                int(d["target"]),
                np.asarray(d["T_source_target"], float),
                np.asarray(d["cov"], float),
                str(d["kind"]),
                bool(d["loop"]),
            )
        )
        if d["rejected"]:
            m.map.rejected_loops.add(k)
    m.indeterminate = doc["indeterminate"]
    m._update()
    m.map.network.adopt(frames)
    r = doc["robot"]
    if r is not None:
        m.robot = RobotState(
            int(r["place_id"]),
            np.asarray(r["T_place_key"], float),
            np.asarray(r["cov_place_key"], float),
        )
        m.odom_key = np.asarray(r["odom_key"], float)
        m.cycle._odom_last_view = m.odom_key.copy()
        m.cycle.n_cycles = len(doc["steps"])
        m.cycle._T_world_first = m.map.T_world_place(min(m.map.places))
    last = doc["keyframes"]["last"]
    if last is not None:
        m.selector._last = Observation(int(last["index"]), float(last["stamp_s"]), last["odom"])
    m.selector._skipped = [int(i) for i in doc["keyframes"]["skipped"]]
    t = doc["trajectory"]
    m.trajectory = Trajectory(
        [int(i) for i in t["indices"]],
        [float(s) for s in t["stamps_s"]],
        [int(p) for p in t["place_ids"]],
        [np.asarray(T, float) for T in t["T_place_robot"]],
        [bool(k) for k in t["keyframe"]],
    )
    m.steps = [MapStep(**s) for s in doc["steps"]]
    m.refusals = {str(k): int(v) for k, v in doc["refusals"].items()}
    m.last_stamp_s = _nan(doc["last_stamp_s"]) if doc["last_stamp_s"] is not None else -np.inf
    m.n_scans = int(doc["n_scans"])
    m.n_observations = int(doc["n_observations"])
    m.first_stamp_s = None if doc["first_stamp_s"] is None else float(doc["first_stamp_s"])
    return m
