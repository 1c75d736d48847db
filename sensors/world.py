"""Simulated worlds: obstacles of three materials, loaded from JSON, with vectorised ray casting.

World file (``data/worlds/*.json``), metres and radians::

    {"name": str, "description": str,
     "robot": {"start": [x, y, theta], "radius": r},
     "obstacles": [{"name": str, "material": "wall" | "glass" | "absorber",
                    "polygon": [[x, y], ...]}            # closed
                   | {"name": ..., "material": ..., "polyline": [[x, y], ...]}],  # open
     "route": [[x, y], ...]}                              # optional built-in route

Materials: ``wall`` echoes laser and sonar; ``glass`` echoes the sonar only (the laser passes
through it); ``absorber`` echoes the laser only (sound passes into it and never returns, so the
sonar sees through it). Every material blocks motion.

The robot must start in free space: its disk clear of every obstacle, and not inside a closed
obstacle unless that obstacle holds all the others (the outer wall round the robot's space); a
closed obstacle round the start that leaves another outside it is a solid block the robot
would be buried in. A file that is not UTF-8 text, not JSON, or breaks any of this is a
``WorldError`` naming the file and the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sensors.errors import WorldError
from sensors.geometry import points_in_polygon

MATERIALS = ("wall", "glass", "absorber")
LASER_MATERIALS = frozenset({"wall", "absorber"})
SONAR_MATERIALS = frozenset({"wall", "glass"})

_TOP_KEYS = {"name", "description", "robot", "obstacles", "route"}
_ROBOT_KEYS = {"start", "radius"}
_OBSTACLE_KEYS = {"name", "material", "polygon", "polyline"}


@dataclass(frozen=True)
class Obstacle:
    name: str
    material: str
    vertices_xy: np.ndarray  # (K, 2)
    closed: bool


@dataclass(frozen=True, eq=False)
class World:
    """A 2D world of obstacle segments, with the robot's start and an optional route."""

    name: str
    description: str
    start_pose: np.ndarray  # T_world_robot at start, [x, y, theta]
    robot_radius_m: float
    obstacles: tuple[Obstacle, ...]
    route_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    source: str = "<memory>"

    def __post_init__(self) -> None:
        a, b, mat, owner = [], [], [], []
        for k, ob in enumerate(self.obstacles):
            v = ob.vertices_xy
            ends = np.roll(v, -1, axis=0) if ob.closed else v[1:]
            starts = v if ob.closed else v[:-1]
            a.append(starts)
            b.append(ends)
            mat += [MATERIALS.index(ob.material)] * len(starts)
            owner += [k] * len(starts)
        seg_a = np.vstack(a) if a else np.zeros((0, 2))
        seg_b = np.vstack(b) if b else np.zeros((0, 2))
        object.__setattr__(self, "seg_a", seg_a)
        object.__setattr__(self, "seg_b", seg_b)
        object.__setattr__(self, "seg_material", np.asarray(mat, dtype=np.int8))
        object.__setattr__(self, "seg_obstacle", np.asarray(owner, dtype=np.int32))

    # --- queries -------------------------------------------------------------------------

    def segment_mask(self, materials: Iterable[str]) -> np.ndarray:
        codes = [MATERIALS.index(m) for m in materials]
        return np.isin(self.seg_material, codes)

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of every obstacle vertex."""
        pts = np.vstack([self.seg_a, self.seg_b])
        return (*pts.min(axis=0), *pts.max(axis=0))

    def cast_rays(
        self,
        origins_xy: np.ndarray,
        directions_rad: np.ndarray,
        materials: Iterable[str],
        max_range_m: float = np.inf,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the first segment of the given materials along each ray.

        ``origins_xy`` is (2,) or (N, 2); ``directions_rad`` is (N,). Returns ``(range_m,
        segment_index)``: ``inf`` and ``-1`` where nothing lies within ``max_range_m``.
        """
        mask = self.segment_mask(materials)
        seg_idx = np.flatnonzero(mask)
        directions_rad = np.asarray(directions_rad, dtype=float).reshape(-1)
        n = directions_rad.shape[0]
        ranges = np.full(n, np.inf)
        hit = np.full(n, -1, dtype=np.int64)
        if seg_idx.size == 0 or n == 0:
            return ranges, hit
        o = np.broadcast_to(np.asarray(origins_xy, dtype=float), (n, 2))
        dx, dy = np.cos(directions_rad)[:, None], np.sin(directions_rad)[:, None]
        p = self.seg_a[seg_idx]
        e = self.seg_b[seg_idx] - p
        ex, ey = e[None, :, 0], e[None, :, 1]
        wx = p[None, :, 0] - o[:, 0:1]
        wy = p[None, :, 1] - o[:, 1:2]
        denom = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * ey - wy * ex) / denom
            s = (wx * dy - wy * dx) / denom
        ok = (np.abs(denom) > 1e-12) & (t > 1e-9) & (s >= 0.0) & (s <= 1.0) & (t <= max_range_m)
        t = np.where(ok, t, np.inf)
        j = np.argmin(t, axis=1)
        best = t[np.arange(n), j]
        found = np.isfinite(best)
        ranges[found] = best[found]
        hit[found] = seg_idx[j[found]]
        return ranges, hit

    def segment_directions(self, segment_index: np.ndarray) -> np.ndarray:
        """Unit direction vectors (N, 2) of the given segments."""
        e = self.seg_b[segment_index] - self.seg_a[segment_index]
        return e / np.linalg.norm(e, axis=1, keepdims=True)

    def line_of_sight(
        self,
        origin_xy: np.ndarray,
        targets_xy: np.ndarray,
        materials: Iterable[str],
        tolerance_m: float = 1e-6,
    ) -> np.ndarray:
        """True for each target (N, 2) that no segment of the given materials hides from origin.

        A segment that ends at the target itself does not hide it.
        """
        targets_xy = np.asarray(targets_xy, dtype=float).reshape(-1, 2)
        d = targets_xy - np.asarray(origin_xy, dtype=float)
        dist = np.linalg.norm(d, axis=1)
        ranges, _ = self.cast_rays(origin_xy, np.arctan2(d[:, 1], d[:, 0]), materials)
        return ranges >= dist - tolerance_m

    def first_contact(self, center_xy: np.ndarray, heading_rad: float, radius_m: float) -> float:
        """Distance a disk of ``radius_m`` can travel along ``heading_rad`` before it touches an
        obstacle of any material (``inf`` if never; 0 if it already touches one and moves
        towards it)."""
        if self.seg_a.shape[0] == 0:
            return math.inf
        c = np.asarray(center_xy, dtype=float)
        u = np.array([math.cos(heading_rad), math.sin(heading_rad)])
        a, b = self.seg_a, self.seg_b
        e = b - a
        length = np.linalg.norm(e, axis=1)
        t_hat = e / length[:, None]
        normal = np.column_stack([-t_hat[:, 1], t_hat[:, 0]])
        d0 = np.einsum("ij,ij->i", c - a, normal)
        dn = normal @ u
        best = np.full(a.shape[0], np.inf)
        # Side faces: the centre reaches the line offset by the radius, foot on the segment.
        with np.errstate(divide="ignore", invalid="ignore"):
            side = np.sign(d0)
            t_face = (side * radius_m - d0) / dn
        approaching = (d0 * dn < 0) & (np.abs(dn) > 1e-12)
        with np.errstate(invalid="ignore"):
            foot = np.einsum("ij,ij->i", (c[None, :] + t_face[:, None] * u[None, :]) - a, t_hat)
        # A negative t_face means the centre is already within the radius of the segment's
        # line: that is a contact only if the disk overlaps the segment itself now (its foot on
        # the segment); beside the segment's end, the end point's circle below decides.
        foot_now = np.einsum("ij,ij->i", c[None, :] - a, t_hat)
        overlapping = (foot_now >= 0) & (foot_now <= length)
        on_face = approaching & (foot >= 0) & (foot <= length) & ((t_face >= 0) | overlapping)
        t_face = np.where(on_face, np.maximum(t_face, 0.0), np.inf)
        best = np.minimum(best, t_face)
        # End points: circles of the radius around each vertex.
        for v in (a, b):
            w = c - v
            bq = w @ u
            cq = np.einsum("ij,ij->i", w, w) - radius_m**2
            disc = bq * bq - cq
            with np.errstate(invalid="ignore"):
                t_v = -bq - np.sqrt(disc)
            hit = (disc >= 0) & (bq < 0)
            t_v = np.where(hit, np.maximum(t_v, 0.0), np.inf)
            best = np.minimum(best, t_v)
        return float(best.min())

    def clearance(self, center_xy: np.ndarray) -> float:
        """Distance from a point to the nearest obstacle segment of any material."""
        p = np.asarray(center_xy, dtype=float)
        a, e = self.seg_a, self.seg_b - self.seg_a
        s = np.clip(np.einsum("ij,ij->i", p - a, e) / np.einsum("ij,ij->i", e, e), 0.0, 1.0)
        closest = a + s[:, None] * e
        return float(np.min(np.linalg.norm(closest - p, axis=1)))


# --- loading ---------------------------------------------------------------------------------


def _err(source: str, field_name: str, message: str) -> WorldError:
    return WorldError(f"{source}: field '{field_name}': {message}")


def _points(source: str, field_name: str, value, minimum: int) -> np.ndarray:
    try:
        pts = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise _err(source, field_name, "must be a list of [x, y] numbers") from None
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise _err(source, field_name, "must be a list of [x, y] pairs")
    if pts.shape[0] < minimum:
        raise _err(source, field_name, f"needs at least {minimum} points, has {pts.shape[0]}")
    if not np.all(np.isfinite(pts)):
        raise _err(source, field_name, "holds a NaN or infinite coordinate")
    return pts


def world_from_dict(doc: dict, source: str = "<memory>") -> World:
    """Validate a parsed world document; errors name ``source`` and the field."""
    if not isinstance(doc, dict):
        raise WorldError(f"{source}: the top level must be a JSON object")
    unknown = set(doc) - _TOP_KEYS
    if unknown:
        raise _err(source, sorted(unknown)[0], "unknown key")
    for key in ("name", "robot", "obstacles"):
        if key not in doc:
            raise _err(source, key, "missing")
    name = doc["name"]
    if not isinstance(name, str) or not name:
        raise _err(source, "name", "must be a non-empty string")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise _err(source, "description", "must be a string")
    robot = doc["robot"]
    if not isinstance(robot, dict):
        raise _err(source, "robot", "must be an object")
    unknown = set(robot) - _ROBOT_KEYS
    if unknown:
        raise _err(source, f"robot.{sorted(unknown)[0]}", "unknown key")
    try:
        start = np.asarray(robot.get("start"), dtype=float)
    except (TypeError, ValueError):
        raise _err(source, "robot.start", "must be [x, y, theta]") from None
    if start.shape != (3,) or not np.all(np.isfinite(start)):
        raise _err(source, "robot.start", "must be [x, y, theta] of finite numbers")
    radius = robot.get("radius", 0.25)
    if not isinstance(radius, int | float) or isinstance(radius, bool) or not radius > 0:
        raise _err(source, "robot.radius", "must be a positive number (metres)")
    obstacles_doc = doc["obstacles"]
    if not isinstance(obstacles_doc, list) or not obstacles_doc:
        raise _err(source, "obstacles", "must be a non-empty list")
    obstacles = []
    for i, ob in enumerate(obstacles_doc):
        where = f"obstacles[{i}]"
        if not isinstance(ob, dict):
            raise _err(source, where, "must be an object")
        unknown = set(ob) - _OBSTACLE_KEYS
        if unknown:
            raise _err(source, f"{where}.{sorted(unknown)[0]}", "unknown key")
        material = ob.get("material")
        if material not in MATERIALS:
            raise _err(source, f"{where}.material", f"must be one of {', '.join(MATERIALS)}")
        has_polygon, has_polyline = "polygon" in ob, "polyline" in ob
        if has_polygon == has_polyline:
            raise _err(source, where, "needs exactly one of 'polygon' or 'polyline'")
        kind = "polygon" if has_polygon else "polyline"
        pts = _points(source, f"{where}.{kind}", ob[kind], 3 if has_polygon else 2)
        seg = (np.roll(pts, -1, axis=0) if has_polygon else pts[1:]) - (
            pts if has_polygon else pts[:-1]
        )
        if np.any(np.linalg.norm(seg, axis=1) < 1e-9):
            raise _err(source, f"{where}.{kind}", "has two equal consecutive points")
        ob_name = ob.get("name", f"obstacle{i}")
        if not isinstance(ob_name, str):
            raise _err(source, f"{where}.name", "must be a string")
        obstacles.append(Obstacle(ob_name, material, pts, has_polygon))
    route = np.zeros((0, 2))
    if "route" in doc:
        route = _points(source, "route", doc["route"], 1)
    world = World(name, description, start, float(radius), tuple(obstacles), route, source)
    if world.clearance(start[:2]) < radius:
        raise _err(source, "robot.start", "the robot's disk overlaps an obstacle there")
    inside = _solid_around(world, start[:2])
    if inside is not None:
        raise _err(
            source,
            "robot.start",
            f"inside obstacle {world.obstacles[inside].name!r} (obstacles[{inside}])",
        )
    return world


def _solid_around(world: World, point_xy: np.ndarray, tolerance_m: float = 1e-6) -> int | None:
    """The index of a closed obstacle the point lies inside as in a solid, or None.

    A closed obstacle round the point is the wall that encloses the robot's space when every
    other obstacle lies inside it or on its outline (a room's outer wall); one that leaves
    another obstacle outside is a solid block the point is buried in (a pillar, a box).
    """
    x, y = float(point_xy[0]), float(point_xy[1])
    for i, ob in enumerate(world.obstacles):
        if not ob.closed or not points_in_polygon(np.array(x), np.array(y), ob.vertices_xy):
            continue
        others = [o.vertices_xy for k, o in enumerate(world.obstacles) if k != i]
        if not others:
            continue
        pts = np.vstack(others)
        within = points_in_polygon(pts[:, 0], pts[:, 1], ob.vertices_xy)
        on_outline = _distance_to_outline(pts, ob.vertices_xy) <= tolerance_m
        if not np.all(within | on_outline):
            return i
    return None


def _distance_to_outline(points_xy: np.ndarray, polygon_xy: np.ndarray) -> np.ndarray:
    """Distance (N,) from each point to the nearest edge of a closed polygon."""
    a = polygon_xy
    e = np.roll(polygon_xy, -1, axis=0) - a
    w = points_xy[:, None, :] - a[None, :, :]
    s = np.clip(np.einsum("nkj,kj->nk", w, e) / np.einsum("kj,kj->k", e, e), 0.0, 1.0)
    closest = a[None, :, :] + s[..., None] * e[None, :, :]
    return np.min(np.linalg.norm(points_xy[:, None, :] - closest, axis=2), axis=1)


def _read_text(path: Path) -> str:
    """The file's text; a file that cannot be read or is not UTF-8 text is a WorldError."""
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise WorldError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None


def load_world(path: str | Path) -> World:
    path = Path(path)
    text = _read_text(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorldError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    return world_from_dict(doc, str(path))


def builtin_worlds_dir() -> Path:
    """Where the built-in worlds are: inside the installed package, or ``data/worlds``."""
    here = Path(__file__).resolve().parent
    packaged = here / "worlds"
    return packaged if packaged.is_dir() else here.parent / "data" / "worlds"


def builtin_world_names() -> list[str]:
    return sorted(p.stem for p in builtin_worlds_dir().glob("*.json"))


def resolve_world(name_or_path: str | Path) -> World:
    """A built-in world by name, or a world file by path."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".json" or candidate.exists():
        return load_world(candidate)
    path = builtin_worlds_dir() / f"{name_or_path}.json"
    if not path.exists():
        names = ", ".join(builtin_world_names())
        raise WorldError(f"no built-in world '{name_or_path}' (there are: {names})")
    return load_world(path)


def load_route(path: str | Path) -> np.ndarray:
    """A waypoint file: JSON ``[[x, y], ...]`` or text with one ``x y`` pair a line."""
    path = Path(path)
    text = _read_text(path)
    if text.lstrip().startswith("["):
        try:
            return _points(str(path), "route", json.loads(text), 1)
        except json.JSONDecodeError as exc:
            raise WorldError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            xy = [float(v) for v in parts]
        except ValueError:
            raise WorldError(f"{path}:{lineno}: waypoint is not two numbers") from None
        if len(xy) != 2 or not all(math.isfinite(v) for v in xy):
            raise WorldError(f"{path}:{lineno}: waypoint must be two finite numbers 'x y'")
        rows.append(xy)
    if not rows:
        raise WorldError(f"{path}: no waypoints")
    return np.asarray(rows)
