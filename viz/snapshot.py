"""Look at a saved recording without a viewer: read an ``.rrd`` back and draw the latest value
of every entity at one cycle with matplotlib, panel by panel like the blueprint's views
(world, local view, occupancy).

It reads what was actually saved (through ``rerun.chunk.RrdReader``), so a figure that looks
right means the recording holds the right data at the right entity paths and times. It does
not reproduce rerun's own rendering (e.g. the y-up mirror is implied: the panels draw world
coordinates with y up).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viz.drawables import CORNER_CLASS_IDS
from viz.style import (
    CORNER_COLOURS,
    EDGE_COLOUR,
    LASER_COLOUR,
    MATERIAL_COLOURS,
    MATERIAL_STYLES,
    PATH_COLOURS,
    SONAR_COLOUR,
    save_figure,
)

CLASS_COLOURS = {cid: CORNER_COLOURS[str(kind)] for kind, cid in CORNER_CLASS_IDS.items()}


@dataclass
class RecordingState:
    """The latest value of each component of each entity at one cycle (statics included)."""

    cycle: int
    entities: dict[str, dict[str, object]] = field(default_factory=dict)
    cycles: list[int] = field(default_factory=list)

    def get(self, entity: str, component: str, default=None):
        return self.entities.get(entity, {}).get(component, default)

    def paths(self) -> list[str]:
        return sorted(self.entities)


def read_rrd_state(path: str | Path, cycle: int | None = None) -> RecordingState:
    """Latest-at query of a recording on the ``cycle`` timeline (None: its last cycle)."""
    from rerun.chunk import RrdReader

    chunks = list(RrdReader(str(path)).stream())
    all_cycles: set[int] = set()
    for c in chunks:
        if not c.is_static and "cycle" in c.timeline_names:
            all_cycles.update(c.to_record_batch().column("cycle").to_pylist())
    cycles = sorted(all_cycles)
    at = cycles[-1] if (cycle is None and cycles) else (cycle if cycle is not None else 0)
    state = RecordingState(cycle=at, cycles=cycles)
    latest: dict[tuple[str, str], tuple[int, int, object]] = {}
    for order, c in enumerate(chunks):
        batch = c.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]
        entity = c.entity_path.lstrip("/")
        if c.is_static:
            for n in names:
                # static data wins over temporal data of the same component
                latest[(entity, n)] = (2**62, order, batch.column(n)[0].as_py())
            continue
        if "cycle" not in c.timeline_names:
            continue
        row_cycles = np.asarray(batch.column("cycle").to_pylist())
        ok = np.nonzero(row_cycles <= at)[0]
        if not len(ok):
            continue
        k = int(ok[np.argmax(row_cycles[ok])])
        for n in names:
            key = (entity, n)
            value = batch.column(n)[k].as_py()
            if value is None:
                continue
            prev = latest.get(key)
            if prev is None or (row_cycles[k], order) >= prev[:2]:
                latest[key] = (int(row_cycles[k]), order, value)
    for (entity, comp), (_, _, value) in latest.items():
        state.entities.setdefault(entity, {})[comp] = value
    return state


def joined_path(state: RecordingState, which: str) -> np.ndarray:
    """The whole ``true``/``odometry`` path at the state's cycle: ``robot/paths/{which}/before``
    joined to ``robot/paths/{which}`` (they share their joining point)."""
    now = _strips(state.get(f"robot/paths/{which}", "LineStrips2D:strips"))
    before = _strips(state.get(f"robot/paths/{which}/before", "LineStrips2D:strips"))
    if not now:
        return np.zeros((0, 2))
    if before and len(now[0]) and np.allclose(before[0][-1], now[0][0]):
        return np.vstack([before[0][:-1], now[0]])
    return now[0]


def positions_in_world(
    state: RecordingState, entity: str, component: str = "Points2D:positions"
) -> np.ndarray:
    """An entity's 2D positions through its own and its ancestors' transforms, up to (not
    including) its top-level root, e.g. ``world/laser`` (sensor frame) into the world frame."""
    xy = _xy(state.get(entity, component))
    return _through_transforms(state, entity, xy)


def _through_transforms(state: RecordingState, entity: str, xy: np.ndarray) -> np.ndarray:
    parts = entity.split("/")
    for depth in range(len(parts), 1, -1):  # the entity itself first, the root excluded
        pose = _pose_of(state, "/".join(parts[:depth]))
        if pose is not None and len(xy):
            xy = _apply(pose, xy)
    return xy


def _pose_of(state: RecordingState, entity: str) -> np.ndarray | None:
    t = _one(state.get(entity, "Transform3D:translation"))
    q = _one(state.get(entity, "Transform3D:quaternion"))
    if t is None:
        return None
    t = np.asarray(t, dtype=float).reshape(-1)
    theta = 0.0 if q is None else 2.0 * np.arctan2(q[2], q[3])
    return np.array([t[0], t[1], theta])


def _one(batch):
    """The single value of a one-element component batch (None if absent)."""
    return batch[0] if batch else None


def _xy(value) -> np.ndarray:
    if not value:
        return np.zeros((0, 2))
    return np.asarray(value, dtype=float).reshape(-1, 2)


def _strips(value) -> list[np.ndarray]:
    return [np.asarray(s, dtype=float).reshape(-1, 2) for s in (value or []) if s]


def _apply(T: np.ndarray, xy: np.ndarray) -> np.ndarray:
    c, s = np.cos(T[2]), np.sin(T[2])
    return xy @ np.array([[c, s], [-s, c]]) + T[:2]


def _image(state: RecordingState, entity: str) -> np.ndarray | None:
    for arch in ("Image", "DepthImage"):
        buf = _one(state.get(entity, f"{arch}:buffer"))
        fmt = _one(state.get(entity, f"{arch}:format"))
        if buf is None or fmt is None:
            continue
        dtype = np.uint8  # both grids are logged as 8-bit images
        return np.frombuffer(bytes(buf), dtype=dtype).reshape(fmt["height"], fmt["width"])
    return None


def _draw_points_by_class(ax, xy, class_ids, size: float, label_prefix: str = "") -> None:
    ids = np.asarray(class_ids if class_ids is not None else [], dtype=int).reshape(-1)
    if len(ids) != len(xy):
        ids = np.full(len(xy), ids[0] if len(ids) else 0)
    for cid, colour in CLASS_COLOURS.items():
        m = ids == cid
        if np.any(m):
            name = {1: "convex", 2: "concave", 3: "ending"}[cid]
            ax.scatter(*xy[m].T, s=size, color=colour, zorder=5, label=f"{label_prefix}{name}")


def render_rrd_snapshot(
    rrd_path: str | Path, png_path: str | Path, cycle: int | None = None
) -> Path:
    """Draw a recording's world, local view and occupancy panels at ``cycle`` into a PNG."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    state = read_rrd_state(rrd_path, cycle)
    has_grid = state.get("grid/occupancy/image", "Image:buffer") is not None
    ncols = 3 if has_grid else 2
    fig, axes = plt.subplots(1, ncols, figsize=(6.0 * ncols, 5.5), dpi=110)
    for ax in axes:
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3, alpha=0.5)
    _draw_world(axes[0], state)
    _draw_local_view(axes[1], state)
    if has_grid:
        _draw_grid(axes[2], state)
    fig.suptitle(f"{Path(rrd_path).name} at cycle {state.cycle} (of {len(state.cycles)})")
    save_figure(fig, png_path)
    return Path(png_path)


def _draw_world(ax, state: RecordingState) -> None:
    for entity in state.paths():
        if entity.startswith("world/obstacles/"):
            material = entity.rsplit("/", 1)[1]
            for k, seg in enumerate(_strips(state.get(entity, "LineStrips2D:strips"))):
                ax.plot(
                    *seg.T,
                    MATERIAL_STYLES.get(material, "-"),
                    color=MATERIAL_COLOURS.get(material, "#888888"),
                    lw=1.5,
                    label=material if k == 0 else None,
                )
    for which in ("true", "odometry"):
        path = joined_path(state, which)
        if len(path):
            ax.plot(*path.T, color=PATH_COLOURS[which], lw=1.2, label=f"{which} path")
        pose = _pose_of(state, f"robot/{which}")
        body = _strips(state.get(f"robot/{which}/body", "LineStrips2D:strips"))
        if pose is not None:
            for s in body:
                ax.plot(*_apply(pose, s).T, color=PATH_COLOURS[which], lw=1.4)
    seen = _xy(state.get("world/laser_map", "Points2D:positions"))
    if len(seen):
        ax.scatter(*seen.T, s=0.5, color="#9a9a9a", lw=0, label="laser hits so far")
    laser = positions_in_world(state, "world/laser")
    if len(laser):
        ax.scatter(*laser.T, s=2, color=LASER_COLOUR, lw=0, label="laser hits")
    cones = _strips(state.get("world/sonar/cones", "LineStrips2D:strips"))
    for k, cone in enumerate(cones):
        cone = _through_transforms(state, "world/sonar/cones", cone)
        ax.plot(*cone.T, color=SONAR_COLOUR, lw=0.6, label="sonar cones" if k == 0 else None)
    echoes = positions_in_world(state, "world/sonar/echoes")
    if len(echoes):
        ax.scatter(*echoes.T, s=10, color=SONAR_COLOUR, marker="s", label="sonar echoes")
    corners = positions_in_world(state, "world/local_view/corners")
    if len(corners):
        _draw_points_by_class(
            ax, corners, state.get("world/local_view/corners", "Points2D:class_ids"), 16
        )
    ax.set_title("world")
    ax.legend(fontsize=6, loc="upper right")


def _draw_local_view(ax, state: RecordingState) -> None:
    for s in _strips(state.get("local_view/robot", "LineStrips2D:strips")):
        ax.plot(*s.T, color="#777777", lw=1.0)
    scan = _xy(state.get("local_view/scan", "Points2D:positions"))
    if len(scan):
        ax.scatter(*scan.T, s=2, color=LASER_COLOUR, lw=0, label="scan")
    for k, e in enumerate(_strips(state.get("local_view/edges", "LineStrips2D:strips"))):
        ax.plot(*e.T, color=EDGE_COLOUR, lw=1.2, label="chain edges" if k == 0 else None)
    for e in _strips(state.get("local_view/covariances", "LineStrips2D:strips")):
        ax.plot(*e.T, color="#5a5a5a", lw=0.5)
    corners = _xy(state.get("local_view/corners", "Points2D:positions"))
    if len(corners):
        _draw_points_by_class(
            ax, corners, state.get("local_view/corners", "Points2D:class_ids"), 18
        )
    ending = _xy(state.get("local_view/ending", "Points2D:positions"))
    from viz.drawables import ENDING_CLASS_IDS

    reasons = {cid: str(reason) for reason, cid in ENDING_CLASS_IDS.items()}
    ids = state.get("local_view/ending", "Points2D:class_ids") or []
    labels = [reasons.get(i, "ending") for i in ids]
    if len(ending):
        ax.scatter(*ending.T, s=90, facecolors="none", edgecolors=CORNER_COLOURS["ending"], lw=1.2)
        for (x, y), text in zip(ending, labels, strict=False):
            ax.annotate(text, (x, y), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax.set_title("local view (robot frame)")
    ax.legend(fontsize=6, loc="upper right")


def _draw_grid(ax, state: RecordingState) -> None:
    img = _image(state, "grid/occupancy/image")
    t = np.asarray(_one(state.get("grid/occupancy", "Transform3D:translation")), float)
    res = float(_one(state.get("grid/occupancy", "Transform3D:scale"))[0])
    h, w = img.shape
    extent = (t[0], t[0] + w * res, t[1], t[1] + h * res)
    ax.imshow(img, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=255)
    pose = _pose_of(state, "robot/true")
    if pose is None:
        pose = _pose_of(state, "robot/odometry")
    path = joined_path(state, "true")
    if not len(path):
        path = joined_path(state, "odometry")
    if len(path):
        ax.plot(*path.T, color=PATH_COLOURS["true"], lw=1.0)
    if pose is not None:
        ax.plot(*pose[:2], "o", color=PATH_COLOURS["true"])
    ax.set_title("occupancy (black occupied, white free)")
