"""Save, load and continue a diktiometric map: one versioned JSON file, written atomically.

Layout (``docs/mapping.md``)::

    {"format": "diktiometric-map", "version": 2,
     "options": {...MappingConfig, nested groups as objects...},
     "places": [{"id", "T_world_place", "keyframes", "view_poses", "points_place_xy",
                 "cloud_sizes",
                 "view": {"corners": [...], "chains": [...], "relations": [...], "index",
                          "stamp_s", "points_xy"}}],
     "arcs": [{"source", "target", "T_source_target", "cov", "kind", "loop", "rejected"}],
     "robot": {"place_id", "T_place_key", "cov_place_key", "path_m", "odom_key"} | null,
     "tracking": {"anchor_id", "points_xy", "sizes", "T_anchor_place", "loose"} | null,
     "keyframes": {"last": {"index", "stamp_s", "odom"} | null, "skipped": [...]},
     "trajectory": {"indices", "stamps_s", "place_ids", "T_place_robot", "keyframe"},
     "steps": [{"index", "stamp_s", "place_id", "action", "arc_kind", "reason",
                "loop_closures"}],
     "refusals": {...}, "last_stamp_s", "first_stamp_s", "n_scans", "n_observations",
     "indeterminate"}

Floats are written by ``repr`` (json's way) so they read back bit for bit; a NaN (the width of
an ending corner) is written ``null``. Frames are stored as estimated, so a loaded map derives
the same products without solving again; loading rebuilds the network (one iSAM2 update over
every arc) so mapping can continue, and keeps the stored frames as its estimate. A point cloud
is stored as its points and its size after each batch (``diktiometric.map.tracking.grow``):
replaying the batches gives the same normals. The map continues with the options it was saved
with; other options given to :func:`load_map` are an error naming the ones that differ.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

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
from diktiometric.map.tracking import TrackingMap, replay
from diktiometric.results import write_json
from diktiometric.sink import Sink
from sensors.errors import ConfigError
from sensors.types import Observation

FORMAT_NAME = "diktiometric-map"
FORMAT_VERSION = 2  # 2: the options, the tracking map, clouds as batches (no normals)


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


def config_to_dict(config: MappingConfig) -> dict:
    """The mapping options as plain JSON data (nested groups as objects)."""
    return dataclasses.asdict(config)


def config_from_dict(doc: dict, default=MappingConfig(), where: str = "options") -> MappingConfig:
    """Options written by :func:`config_to_dict`; a group or setting the document lacks takes
    ``default``'s value (a map saved before it existed), one this software lacks is an error."""
    if not isinstance(doc, dict):
        raise ConfigError(f"{where}: expected an object, got {type(doc).__name__}")
    names = {f.name for f in dataclasses.fields(default)}
    unknown = sorted(set(doc) - names)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: no such option (have {', '.join(sorted(names))})")
    changes = {}
    for name, value in doc.items():
        current = getattr(default, name)
        if dataclasses.is_dataclass(current):
            value = config_from_dict(value, current, f"{where}.{name}")
        elif isinstance(current, tuple) and isinstance(value, list):
            value = tuple(value)
        changes[name] = value
    return dataclasses.replace(default, **changes)


def config_differences(a, b, where: str = "") -> list[str]:
    """The dotted names of the options where ``a`` and ``b`` differ."""
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x) and dataclasses.is_dataclass(y):
            out.extend(config_differences(x, y, f"{where}{f.name}."))
        elif x != y:
            out.append(f"{where}{f.name}")
    return out


def _tracking_to_dict(tr: TrackingMap | None) -> dict | None:
    if tr is None:
        return None
    return {
        "anchor_id": tr.anchor_id,
        "points_xy": _a(tr.cloud.points_xy),
        "sizes": list(tr.sizes),
        "T_anchor_place": [[p, _a(T)] for p, T in tr.T_anchor_place.items()],
        "loose": sorted(tr.loose),
    }


def _tracking_from_dict(d: dict | None, cell_m: float) -> TrackingMap | None:
    if d is None:
        return None
    sizes = [int(n) for n in d["sizes"]]
    cloud = replay(cell_m, np.asarray(d["points_xy"], float).reshape(-1, 2), sizes)
    frames = {int(p): np.asarray(T, float) for p, T in d["T_anchor_place"]}
    loose = {int(p) for p in d.get("loose", [])}  # absent before loose frames were kept
    return TrackingMap(int(d["anchor_id"]), cloud, sizes, frames, loose)


def map_to_dict(mapper: Mapper) -> dict:
    """The whole state of a map builder as plain JSON data."""
    dm = mapper.map
    r = mapper.robot
    last = mapper.selector.last
    t = mapper.trajectory
    return {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "options": config_to_dict(mapper.config),
        "places": [
            {
                "id": p.id,
                "T_world_place": _a(dm.T_world_place(p.id)),
                "keyframes": list(p.keyframes),
                "view_poses": [_a(T) for T in p.view_poses],
                "points_place_xy": _a(p.points_place_xy),
                "cloud_sizes": list(p.cloud_sizes),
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
            "path_m": r.path_m,
            "odom_key": _a(mapper.odom_key),
        },
        "tracking": _tracking_to_dict(mapper.tracking),
        "keyframes": {
            "last": None
            if last is None
            else {"index": last.index, "stamp_s": last.stamp_s, "odom": _a(last.odom_pose)},
            "skipped": list(mapper.selector.skipped),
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
    return write_json(path, map_to_dict(mapper), pretty=False)  # millions of numbers


def load_map(
    path: str | Path, config: MappingConfig | None = None, sink: Sink | None = None
) -> Mapper:
    """A map builder in the state ``save_map`` wrote, ready to take the next observations,
    with the options it was built with. ``config``, if given, must equal them (continuing with
    other options would not be the run it continues): a difference is an error naming it."""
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
        saved = config_from_dict(doc["options"])
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed options ({type(exc).__name__}: {exc})") from exc
    if config is not None and config != saved:
        diff = config_differences(saved, config)
        raise ConfigError(
            f"{path}: the map was built with other options ({', '.join(diff)}); continue it "
            "with the options it was saved with"
        )
    try:
        return _mapper_from_dict(doc, saved, sink)
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"{path}: malformed map ({type(exc).__name__}: {exc})") from exc


def _mapper_from_dict(doc: dict, config: MappingConfig, sink: Sink | None) -> Mapper:
    m = Mapper(config, sink)
    frames = {}
    for d in doc["places"]:
        sizes = [int(n) for n in d["cloud_sizes"]]
        points = np.asarray(d["points_place_xy"], float).reshape(-1, 2)
        place = Place(
            int(d["id"]),
            view_from_dict(d["view"]),
            replay(config.point_cell_m, points, sizes),
            [int(k) for k in d["keyframes"]],
            [np.asarray(T, float) for T in d["view_poses"]],
            sizes,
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
    m.update_network()
    m.map.network.adopt(frames)
    r = doc["robot"]
    if r is not None:
        m.robot = RobotState(
            int(r["place_id"]),
            np.asarray(r["T_place_key"], float),
            np.asarray(r["cov_place_key"], float),
            float(r["path_m"]),
        )
        m.odom_key = np.asarray(r["odom_key"], float)
        m.cycle.resume(len(doc["steps"]), m.odom_key, m.map.T_world_place(min(m.map.places)))
    m.tracking = _tracking_from_dict(doc["tracking"], config.point_cell_m)
    last = doc["keyframes"]["last"]
    m.selector.restore(
        None
        if last is None
        else Observation(int(last["index"]), float(last["stamp_s"]), last["odom"]),
        doc["keyframes"]["skipped"],
    )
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
