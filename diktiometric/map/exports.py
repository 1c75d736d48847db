"""Exports of a diktiometric map for other tools: g2o, TUM, PLY (open3d), ROS map_server.

* ``network.g2o`` — the network of places (``VERTEX_SE2`` = place id and frame, ``EDGE_SE2`` =
  arcs with their information), written and read by gtsam;
* ``trajectory.tum`` — every scan's optimised pose (read by evo). A TUM file keyed by time
  cannot hold two poses at one stamp nor stamps that go back, which real logs have: poses are
  written in stamp order and a pose whose stamp repeats an earlier one is left out (the
  header comment says how many);
* ``corners.ply`` — every place's corners in the world frame (z = 0), coloured by kind;
  ``polylines.ply`` — the extended views' chains as line segments; both through open3d
  (imported only here);
* ``map.yaml`` + ``map.pgm`` — a laser occupancy grid at the optimised poses
  (``diktiometric.map.laser_grid``) with the SONMAP's map_server writer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from diktiometric.map.network import DiktiometricMap
from diktiometric.results import atomic_path
from sensors.errors import ConfigError
from sensors.logs import write_tum

# RGB in [0, 1] by corner kind (convex, concave, ending), as the figures draw them.
KIND_COLOURS = {
    "convex": (0.84, 0.15, 0.16),
    "concave": (0.12, 0.47, 0.71),
    "ending": (0.5, 0.5, 0.5),
}


def write_network_g2o(dmap: DiktiometricMap, path: str | Path) -> Path:
    return dmap.network.write_g2o(path)


def write_trajectory_tum(
    path: str | Path, stamps_s: np.ndarray, poses: np.ndarray, comment: str = ""
) -> tuple[Path, int]:
    """The trajectory in stamp order, repeated stamps dropped; returns the path and how many
    poses were dropped."""
    stamps = np.asarray(stamps_s, float)
    poses = np.asarray(poses, float).reshape(-1, 3)
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], poses[order]
    keep = np.concatenate([[True], np.diff(stamps) > 0]) if len(stamps) else np.zeros(0, bool)
    dropped = int((~keep).sum())
    note = comment + (f"\n{dropped} poses with a repeated stamp left out" if dropped else "")
    write_tum(path, stamps[keep], poses[keep], note.strip())
    return Path(path), dropped


def _open3d():
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise ConfigError(
            f"open3d cannot be imported ({exc}); it needs the system library libusb-1.0-0"
        ) from exc
    return o3d


def write_corners_ply(dmap: DiktiometricMap, path: str | Path) -> Path:
    """Corners (world frame, z = 0) as a coloured point cloud."""
    o3d = _open3d()
    xy, _, kinds = dmap.corners_world()
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.column_stack([xy, np.zeros(len(xy))]))
    pc.colors = o3d.utility.Vector3dVector(
        np.array([KIND_COLOURS.get(k, (0, 0, 0)) for k in kinds]).reshape(-1, 3)
    )
    with atomic_path(path) as tmp:
        if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=True):
            raise ConfigError(f"{path}: open3d could not write the point cloud")
    return Path(path)


def write_polylines_ply(dmap: DiktiometricMap, path: str | Path) -> Path:
    """The chains of every place's view (world frame, z = 0) as a line set."""
    o3d = _open3d()
    pts, lines = [], []
    n = 0
    for poly in dmap.polylines_world():
        pts.append(poly)
        lines.extend([n + i, n + i + 1] for i in range(len(poly) - 1))
        n += len(poly)
    P = np.vstack(pts) if pts else np.zeros((0, 2))
    ls = o3d.geometry.LineSet()
    ls.points = o3d.utility.Vector3dVector(np.column_stack([P, np.zeros(len(P))]))
    ls.lines = o3d.utility.Vector2iVector(np.asarray(lines, dtype=np.int32).reshape(-1, 2))
    with atomic_path(path) as tmp:
        if not o3d.io.write_line_set(str(tmp), ls, write_ascii=True):
            raise ConfigError(f"{path}: open3d could not write the line set")
    return Path(path)
