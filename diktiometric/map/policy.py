"""The place policy: when a located view merges into the current place, when the place is closed
and when a view opens a new place (paper, section 1).

The paper: a view that cannot self-locate "is not allowed to be merged into any place"; a new
place is inserted and joined to the place the robot was related to by an arc. It keeps "the
geometric uncertainty inside a place" low. This module adds the bounds that keep a place small
once it does locate: a number of views, an extent, an uncertainty of D (all optional but the
first, whose default is the one the merge comparison has always used).

The policy is pure: ``close_reason`` and ``opens_place`` look at plain numbers and a view.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError

# Why a place was closed: the first word of ``close_reason``'s answer.
REFUSED = "refused"
FULL_VIEWS = "full: views"
FULL_EXTENT = "full: extent"
UNCERTAIN = "uncertain"


@dataclass(frozen=True)
class PlacePolicy:
    """When a place is closed (metres; None switches a bound off).

    * ``max_views`` (10): a place holds at most this many views, its first included; a located
      view beyond it closes the place and opens the next.
    * ``max_extent_m`` (None): a view located further than this from the place's origin (the
      robot's position at the place's first view) closes it.
    * ``max_D_sigma_m`` (None): a view whose D = T_place_view has a position σ (square root of
      the largest eigenvalue of its x-y covariance) over this closes the place.
    * ``min_corners`` (2): a view with fewer corners opens no place (the robot is then related
      to no place until a later view opens one).
    * ``count_endings`` (False): whether ending corners count for ``min_corners``. An extracted
      ending is the last point seen of an edge, not a point of the world; the synthetic corner
      sensor of the merge comparison puts its endings on true vertices and counts them.
    """

    max_views: int | None = 10
    max_extent_m: float | None = None
    max_D_sigma_m: float | None = None
    min_corners: int = 2
    count_endings: bool = False

    def __post_init__(self) -> None:
        if self.max_views is not None and self.max_views < 1:
            raise ConfigError(f"PlacePolicy.max_views must be >= 1 or None, got {self.max_views}")
        for name in ("max_extent_m", "max_D_sigma_m"):
            v = getattr(self, name)
            if v is not None and not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"PlacePolicy.{name} must be positive, finite or None, got {v}")
        if self.min_corners < 0:
            raise ConfigError(f"PlacePolicy.min_corners must be >= 0, got {self.min_corners}")


def close_reason(
    policy: PlacePolicy,
    n_views: int,
    matched: bool,
    refusal: str = "",
    T_place_view: np.ndarray | None = None,
    cov: np.ndarray | None = None,
) -> str | None:
    """Why the current place (holding ``n_views`` views) takes no new view, or None: merge.

    ``matched``: the view self-located in the place, at D = ``T_place_view`` (place frame, [x,
    y, theta]) with 3×3 ``cov``; else ``refusal`` is the matcher's reason.
    """
    if not matched:
        return f"{REFUSED}: {refusal}" if refusal else REFUSED
    if policy.max_views is not None and n_views >= policy.max_views:
        return FULL_VIEWS
    if T_place_view is not None and policy.max_extent_m is not None:
        if float(np.hypot(*T_place_view[:2])) > policy.max_extent_m:
            return FULL_EXTENT
    if cov is not None and policy.max_D_sigma_m is not None:
        sigma_m = math.sqrt(max(0.0, float(np.linalg.eigvalsh(np.asarray(cov)[:2, :2])[-1])))
        if sigma_m > policy.max_D_sigma_m:
            return UNCERTAIN
    return None


def opens_place(policy: PlacePolicy, view: LocalView) -> bool:
    """Whether ``view`` has corners enough to be a new place."""
    n = len(view) if policy.count_endings else len(view.real_corners())
    return n >= policy.min_corners


__all__ = [
    "FULL_EXTENT",
    "FULL_VIEWS",
    "REFUSED",
    "UNCERTAIN",
    "PlacePolicy",
    "close_reason",
    "opens_place",
]
