"""The classical fusion the paper argues against (its Fig. 2.b).

Each common corner is fused on its own, by one EKF update: the extended view's estimate is the
prior, the local view's corner carried into the place frame through D (its covariance and D's,
to first order) the measurement. Corners seen by one view only are copied (the local view's
through D). No internal relation is used and the correlation that D induces between corners
is ignored — that is the classical approach as the paper describes it.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from diktiometric.lasmap.merging.common import (
    MergeResult,
    assemble_view,
    check_displacement,
    view_in_place,
)
from diktiometric.lasmap.merging.topology import build_topology
from diktiometric.lasmap.views import LocalView


def merge_classical(
    place: LocalView,
    view: LocalView,
    pairs: Iterable[tuple[int, int]],
    T_place_view: np.ndarray,
    cov_T: np.ndarray,
) -> MergeResult:
    """Merge by per-corner EKF fusion through D (frames and units as in ``merge_wls``)."""
    T, cov_T = check_displacement(T_place_view, cov_T)
    topology = build_topology(place, view, pairs, T)
    k = len(topology.corners)
    xy = np.zeros((k, 2))
    covs = np.zeros((k, 2, 2))
    for i, mc in enumerate(topology.corners):
        if mc.view_id is not None:
            z, Rz = view_in_place(view, mc.view_id, T, cov_T)
        if mc.place_id is None:
            xy[i], covs[i] = z, Rz
            continue
        e = place.corner(mc.place_id)
        if mc.view_id is None:
            xy[i], covs[i] = e.xy, e.cov
            continue
        # EKF update, measurement model h(x) = x (the corner is measured in the place frame)
        S = e.cov + Rz
        K = np.linalg.solve(S.T, e.cov.T).T
        xy[i] = e.xy + K @ (z - e.xy)
        P = (np.eye(2) - K) @ e.cov
        covs[i] = 0.5 * (P + P.T)
    return MergeResult(assemble_view(topology, place, view, xy, covs), topology, "classical")
