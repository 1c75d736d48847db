"""The factor-graph merge: a place kept as a ``graph.place.PlaceGraph`` and updated by iSAM2.

Every view merged into the place stays in the graph as its own measurements (external factors
in the view's frame, its internal relations), and its pose D is a variable estimated jointly
with the corners — unlike the paper, where D is fixed by the matcher and the old extended view
is compressed into per-corner covariances. The topology (corners, ids, chains) is the same as the
paper's (``topology.py``).

Graph variables are not the extended view's corner ids one for one: when an ending corner is
replaced by the real corner, the real corner gets a fresh variable (the old ending's
measurements were of the last point seen of an edge, not of that corner).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from diktiometric.lasmap.merging.common import (
    MergeResult,
    assemble_view,
    check_displacement,
)
from diktiometric.lasmap.merging.relations import view_distances, view_widths
from diktiometric.lasmap.merging.topology import build_topology, is_point
from diktiometric.lasmap.views import LocalView
from graph.place import PlaceGraph, locate_view
from sensors.errors import ConfigError
from sensors.geometry import rot2, transform_points

# The first view fixes the place frame: its pose is the identity to this standard deviation.
FRAME_SIGMA = 1e-6
# An ending that is only the last point seen of an edge still lies on the edge's line: it
# constrains the corner it was merged into across the edge, and this loosely along it (m; the
# matcher's ``ending_along_sigma_m``).
ENDING_ALONG_SIGMA_M = 5.0


def _line_constraint_cov(view: LocalView, view_id: int) -> np.ndarray | None:
    """Covariance of an ending corner as a point free along its edge (view frame), or None if
    the edge direction is unknown (no chain neighbour)."""
    c = view.corner(view_id)
    before, after = view.neighbours(view_id)
    nbr = before if before is not None else after
    if nbr is None:
        return None
    d = c.xy - view.corner(nbr).xy
    n = float(np.linalg.norm(d))
    if n <= 0:
        return None
    u = d / n
    return c.cov + ENDING_ALONG_SIGMA_M**2 * np.outer(u, u)


class FactorGraphPlace:
    """A place estimated by a factor graph; ``view`` is its current extended view."""

    def __init__(
        self,
        *,
        relinearize_threshold: float = 1e-3,
        extra_iterations: int = 2,
        robust_k: float | None = None,
    ) -> None:
        self.graph = PlaceGraph(relinearize_threshold, extra_iterations, robust_k)
        self.view = LocalView(corners=())
        self._var_of: dict[int, int] = {}  # extended-view corner id -> graph corner variable
        self._next_var = 0

    def _new_var(self, corner_id: int, xy_place: np.ndarray) -> int:
        var = self._next_var
        self._next_var += 1
        self.graph.add_corner(var, xy_place)
        self._var_of[corner_id] = var
        return var

    @classmethod
    def from_extended_view(cls, extended: LocalView, **kwargs) -> FactorGraphPlace:
        """A place whose prior knowledge is an extended view: a prior factor on each corner."""
        place = cls(**kwargs)
        for c in extended.corners:
            var = place._new_var(c.id, c.xy)
            place.graph.add_corner_prior(var, c.xy, c.cov)
        place.graph.update()
        place.view = extended
        return place

    def _locate(
        self,
        view: LocalView,
        pairs: list[tuple[int, int]],
        T_guess: np.ndarray,
        odometry: tuple[int, np.ndarray, np.ndarray],
    ) -> np.ndarray:
        """The view's pose from its paired point corners (place estimates and marginals) and
        the odometry from the previous view (its estimate and marginal).

        Why: after a turn, odometry alone can be off by ~0.3 rad (σ of a 90° turn is 0.22
        rad); the topology then compared edge directions and ending extents in a wrong frame
        and kept far-off endings as new corners, which the graph could not repair (office
        route, an ending 0.7 m off with NEES in the thousands)."""
        prev, T_prev_this, cov_odo = odometry
        pts = [
            (p, v)
            for p, v in pairs
            if p in self._var_of and is_point(self.view.corner(p)) and is_point(view.corner(v))
        ]
        if not pts or prev not in self.graph.view_ids:
            return T_guess
        vars_ = [self._var_of[p] for p, _ in pts]
        g = self.graph
        return locate_view(
            T_guess,
            g.corners_xy(vars_),
            g.corner_covariances(vars_),
            np.array([view.corner(v).xy for _, v in pts]),
            np.array([view.corner(v).cov for _, v in pts]),
            previous=(g.view_pose(prev), g.view_covariance(prev), T_prev_this, cov_odo),
        )

    def merge(
        self,
        view: LocalView,
        pairs: Iterable[tuple[int, int]],
        T_place_view: np.ndarray,
        *,
        view_index: int,
        cov_T: np.ndarray | None = None,
        odometry: tuple[int, np.ndarray, np.ndarray] | None = None,
        relations: bool = True,
        place_relations: bool = False,
        width_as: str = "angle",
        locate: bool = True,
    ) -> MergeResult:
        """Add a local view to the place and re-estimate it incrementally.

        ``T_place_view`` (``[x, y, theta]``) is the starting value of the view's pose; with
        ``cov_T`` it is also a prior on it (the matcher's D). ``odometry = (previous view
        index, T_prev_this, cov)`` adds a relative-motion factor instead of (or besides) the
        prior. The first view of an empty place fixes the frame (its pose is the identity).
        ``width_as``: ``"angle"`` (a Python angle factor, as the WLS's angle rows) or
        ``"distance"`` (law of cosines, ``RangeFactor2``, all C++).
        ``locate`` (with odometry and no ``cov_T``): first re-estimate the starting pose from
        the paired point corners and the odometry (``graph.place.locate_view``), because the
        topology compares edges in that pose and new corners start from it; False keeps the
        given ``T_place_view`` (the first round's behaviour).
        """
        if width_as not in ("angle", "distance"):
            raise ConfigError(f"width_as must be 'angle' or 'distance', got {width_as!r}")
        T = np.asarray(T_place_view, dtype=float)
        first = not self.graph.view_ids and not self.view.corners
        if first:
            T = np.zeros(3)
        elif cov_T is None and odometry is None:
            raise ConfigError("a view merged into a place needs cov_T (a D prior) or odometry")
        check_displacement(T, np.zeros((3, 3)) if cov_T is None else cov_T)
        pairs = list(pairs)
        if locate and not first and cov_T is None and odometry is not None:
            T = self._locate(view, pairs, T, odometry)
        topology = build_topology(self.view, view, pairs, T)
        g = self.graph
        g.add_view(view_index, T)
        if first:
            g.add_view_prior(view_index, np.zeros(3), np.eye(3) * FRAME_SIGMA**2)
        if cov_T is not None and not first:
            # D's covariance is over [a, b, θ] in the place frame; a Pose2 prior's is in the
            # pose's own (body) tangent frame: rotate the translation block by Rᵀ
            A = np.eye(3)
            A[:2, :2] = rot2(T[2]).T
            g.add_view_prior(view_index, T, A @ np.asarray(cov_T, float) @ A.T)
        if odometry is not None and not first:
            prev, T_prev_this, cov = odometry
            g.add_view_between(prev, view_index, T_prev_this, cov)
        replaced = set(topology.replaced_endings)
        for mc in topology.corners:
            if mc.view_id is None:
                continue
            c = view.corner(mc.view_id)
            if mc.id not in self._var_of or mc.id in replaced:
                self._new_var(mc.id, transform_points(T, c.xy)[0])
            g.add_corner_measurement(view_index, self._var_of[mc.id], c.xy, c.cov)
        # a dropped ending of the view (an edge's last point seen) lies on the line of the edge
        # whose corner it was merged into: a factor free along that edge (not in the paper)
        n_lines = 0
        for v in topology.dropped_view_ids:
            cov = _line_constraint_cov(view, v)
            target = topology.view_to_new.get(v)
            if cov is None or target not in self._var_of:
                continue
            g.add_corner_measurement(view_index, self._var_of[target], view.corner(v).xy, cov)
            n_lines += 1
        n_rel = 0
        if relations:
            sources = [(view, topology.view_measured())]
            if place_relations:
                sources.append((self.view, topology.place_measured()))
            for v, to_new in sources:
                for m in view_distances(v, to_new, widths=width_as == "distance"):
                    g.add_distance(self._var_of[m.a], self._var_of[m.b], m.distance_m, m.var_m2)
                    n_rel += 1
                if width_as == "angle":
                    for w in view_widths(v, to_new):
                        va, vb, vc = (self._var_of[i] for i in (w.a, w.b, w.c))
                        g.add_angle(va, vb, vc, w.inner_rad, w.var_rad2)
                        n_rel += 1
        g.update()
        ids = [mc.id for mc in topology.corners]
        vars_ = [self._var_of[i] for i in ids]
        xy = g.corners_xy(vars_)
        covs = g.corner_covariances(vars_)
        self.view = assemble_view(topology, self.view, view, xy, covs)
        return MergeResult(
            self.view,
            topology,
            method="factor-graph",
            info={
                "relations": n_rel,
                "ending_lines": n_lines,
                "factors": g.n_factors,
                "T_place_view": g.view_pose(view_index),
            },
        )


def merge_factor_graph(
    place: LocalView,
    view: LocalView,
    pairs: Iterable[tuple[int, int]],
    T_place_view: np.ndarray,
    cov_T: np.ndarray,
    *,
    relations: bool = True,
    place_relations: bool = False,
    width_as: str = "angle",
) -> MergeResult:
    """One merge with the same inputs as ``merge_wls``: the old extended view as corner priors,
    D as a pose variable under the matcher's prior, the local view's factors."""
    fg = FactorGraphPlace.from_extended_view(place)
    return fg.merge(
        view,
        pairs,
        T_place_view,
        view_index=0,
        cov_T=cov_T,
        relations=relations,
        place_relations=place_relations,
        width_as=width_as,
    )
