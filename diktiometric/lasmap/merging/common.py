"""What the three merges share: the merge result, the starting estimate, the output view."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.merging.topology import MergeTopology
from diktiometric.lasmap.views import Corner, CornerKind, InternalRelation, LocalView
from sensors.errors import ConfigError
from sensors.geometry import rot2, transform_points


@dataclass(frozen=True, eq=False)
class MergeResult:
    """A new extended view (place frame) and how it was obtained.

    ``cov_place`` is the full (2k, 2k) covariance of the corners in ``view.corners`` order
    when the method computes one (the WLS does; the classical fusion reports only per-corner
    blocks, which are in the corners themselves).
    """

    view: LocalView
    topology: MergeTopology
    method: str
    iterations: int = 1
    cov_place: np.ndarray | None = None
    info: dict = field(default_factory=dict)


def check_displacement(T_place_view: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T = np.asarray(T_place_view, dtype=float).reshape(-1)
    C = np.asarray(cov, dtype=float)
    if T.shape != (3,) or not np.all(np.isfinite(T)):
        raise ConfigError(f"T_place_view must be 3 finite numbers [x, y, theta], got {T}")
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise ConfigError(f"displacement covariance must be a finite 3x3 matrix, got {C.shape}")
    if not np.allclose(C, C.T, atol=1e-12) or np.min(np.linalg.eigvalsh(C)) < -1e-12:
        raise ConfigError("displacement covariance must be symmetric positive semi-definite")
    return T, C


rotation = rot2  # the name merging has used; one copy lives in sensors.geometry


def view_in_place(
    view: LocalView, view_id: int, T: np.ndarray, cov_T: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """A view corner in the place frame, ``R L + t``, and its covariance through D (first order).

    ``∂/∂θ (R L) = S R L`` with ``S`` the 90° rotation.
    """
    c = view.corner(view_id)
    R = rot2(T[2])
    xy = R @ c.xy + T[:2]
    J_D = np.column_stack([np.eye(2), np.array([[0.0, -1.0], [1.0, 0.0]]) @ R @ c.xy])
    return xy, R @ c.cov @ R.T + J_D @ cov_T @ J_D.T


def initial_estimate(
    topology: MergeTopology, place: LocalView, view: LocalView, T: np.ndarray
) -> np.ndarray:
    """(k, 2) starting positions: the old extended view's where it has one, else D(L)."""
    xy = np.zeros((len(topology.corners), 2))
    for k, mc in enumerate(topology.corners):
        if mc.place_id is not None:
            xy[k] = place.corner(mc.place_id).xy
        else:
            xy[k] = transform_points(T, view.corner(mc.view_id).xy)[0]
    return xy


def assemble_view(
    topology: MergeTopology,
    place: LocalView,
    view: LocalView,
    corners_place_xy: np.ndarray,
    corner_covs: np.ndarray,
) -> LocalView:
    """The new extended view: estimated corners, widths carried over, chains, relations.

    A corner's width is the more precise of its two measured widths (the estimators do not
    estimate widths; they constrain positions with them). Relations of both views are kept,
    renamed to the new ids, as the record of what was measured.
    """
    # One array each for the positions and the symmetrised covariances; a corner holds its rows.
    xy = np.array(corners_place_xy, dtype=float).reshape(-1, 2)
    covs = np.asarray(corner_covs)
    covs = 0.5 * (covs + covs.transpose(0, 2, 1))
    nan = float("nan")
    corners = []
    for k, mc in enumerate(topology.corners):
        src = []
        if mc.place_id is not None:
            src.append(place.corner(mc.place_id))
        if mc.view_id is not None:
            src.append(view.corner(mc.view_id))
        if mc.kind is CornerKind.ENDING:
            width, width_var, reason = nan, nan, src[-1].ending_reason
        else:
            real = [c for c in src if c.is_real and math.isfinite(c.width_var)]
            best = min(real, key=lambda c: c.width_var) if real else src[0]
            width, width_var, reason = best.width_rad, best.width_var, None
        corners.append(Corner(mc.id, xy[k], covs[k], mc.kind, width, width_var, reason))
    relations = []
    for rels, to_new in (
        (place.relations, topology.place_to_new),
        (view.relations, topology.view_to_new),
    ):
        for r in rels:
            ids = tuple(to_new.get(i) for i in r.ids)
            if None in ids or len(set(ids)) != len(ids):
                continue
            relations.append(InternalRelation(r.kind, ids, r.value, r.var))
    return LocalView(
        corners=tuple(corners),
        chains=topology.chains,
        relations=tuple(relations),
        index=view.index,
        stamp_s=view.stamp_s,
    )
