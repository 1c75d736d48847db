"""Typed gtsam keys of this project, one letter per kind of variable.

* ``c`` — a corner of a place (``gtsam.Point2`` in the place's frame), index = its corner id;
* ``x`` — a view pose in a place (``gtsam.Pose2``, ``T_place_view``), index = the view's index;
* ``p`` — a place frame in the network of places (``gtsam.Pose2``, ``T_world_place``, the world
  frame being the first place's), index = the place id (``graph/network.py``).

Indices must be non-negative and below 2⁵⁶ (gtsam's symbol index field).
"""

from __future__ import annotations

import gtsam

from sensors.errors import ConfigError

CORNER = "c"
VIEW = "x"
PLACE = "p"


def _check(index: int, what: str) -> int:
    index = int(index)
    if not 0 <= index < 2**56:
        raise ConfigError(f"{what} index must be in [0, 2^56), got {index}")
    return index


def corner_key(corner_id: int) -> int:
    """Key of the place corner ``corner_id``."""
    return gtsam.symbol(CORNER, _check(corner_id, "corner"))


def view_key(view_index: int) -> int:
    """Key of the pose of view ``view_index`` in its place."""
    return gtsam.symbol(VIEW, _check(view_index, "view"))


def place_key(place_id: int) -> int:
    """Key of the frame of place ``place_id`` in the network of places."""
    return gtsam.symbol(PLACE, _check(place_id, "place"))


def describe(key: int) -> str:
    """``'c12'`` style name of a key (for logs and errors)."""
    s = gtsam.Symbol(key)
    return f"{chr(s.chr())}{s.index()}"
