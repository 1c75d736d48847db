"""The diktiometric map (paper, section 2 and Fig. 1): places joined by arcs, and the network
that optimises the places' frames.

* A **place** keeps its contents in its own frame: its local or extended view (corners,
  chains) and the echo points of the scans merged into it (for scan-to-place registration).
  Its frame is the frame of the view that opened it.
* An **arc** holds the rigid displacement ``T_source_target`` between two place frames with
  its covariance, and says where it came from: ``corners`` (the corner matcher), ``icp`` (scan
  registration, ``lasmap.matching.scan_to_map``), ``odometry`` (odometry alone). A
  loop-closure arc (``loop=True``) joins the new place to an older one its view self-located
  in.
* Only place frames are optimised (``graph.network.PlaceNetwork``: iSAM2 as the map grows, a
  robust batch solve offline); corners never leave their place's frame. Global products —
  corners in one frame, the trajectory — are *derived* by composing the current frames.

Covariances are in the additive ``[x, y, theta]`` form (``diktiometric.map.se2``); they are
converted to gtsam's tangent space only when handed to the network.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.matching.scan_to_map import PlaceMap as PointMap
from diktiometric.lasmap.matching.scan_to_map import ScanToMapConfig, register_scan
from diktiometric.lasmap.views import LocalView
from diktiometric.map import se2
from diktiometric.sink import ArcDrawing, PlaceDrawing
from graph.network import BatchSolution, PlaceNetwork
from sensors.geometry import compose, transform_points

ARC_SOURCES = ("corners", "icp", "odometry")


@dataclass
class Place:
    """One place: its view and echo points in the place frame, the keyframes merged into it.

    ``cloud`` holds the echoes (m, place frame) of its scans, one point per voxel, with their
    normals (``lasmap.matching.scan_to_map.PlaceMap``), for scan-to-place registration;
    ``view_poses`` the ``T_place_view`` of each merged keyframe; ``cloud_sizes`` the cloud's
    size after each batch of points (``diktiometric.map.tracking.grow``: how it is saved).
    """

    id: int
    view: LocalView
    cloud: PointMap
    keyframes: list[int] = field(default_factory=list)
    view_poses: list[np.ndarray] = field(default_factory=list)
    cloud_sizes: list[int] = field(default_factory=list)

    @property
    def points_place_xy(self) -> np.ndarray:
        return self.cloud.points_xy

    @property
    def n_views(self) -> int:
        return len(self.keyframes)

    @property
    def extent_m(self) -> float:
        """Largest distance of a merged view's position from the place origin."""
        if not self.view_poses:
            return 0.0
        return float(max(np.hypot(T[0], T[1]) for T in self.view_poses))


@dataclass(frozen=True)
class Arc:
    """``T_source_target`` [x, y, theta] (m, rad) between two place frames, its 3×3 covariance
    (additive form, source frame), the source of the displacement and whether it closes a loop."""

    source: int
    target: int
    T_source_target: np.ndarray
    cov: np.ndarray
    kind: str  # one of ARC_SOURCES
    loop: bool = False

    @property
    def source_id(self) -> int:  # the names of diktiometric.map.places.Arc
        return self.source

    @property
    def target_id(self) -> int:
        return self.target


def register_points(
    points_view_xy: np.ndarray,
    cloud: PointMap,
    T_place_prior: np.ndarray,
    config: ScanToMapConfig,
    cov_floor: np.ndarray,
    prior_cov: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:
    """Scan-to-place registration of view points (view frame) from a prior ``T_place_view``:
    the registered pose and its covariance (additive form, floored), or None if refused.

    ``prior_cov`` (3×3, additive form, place frame) enters the registration as a Gaussian
    term, so a direction the scans leave weak (along a corridor) is held by the prior rather
    than by the normals' noise; the covariance returned is the scans' alone."""
    info = None if prior_cov is None else np.linalg.inv(se2.symmetrise(prior_cov, cov_floor))
    r = register_scan(points_view_xy, cloud, T_place_prior, config, prior_information=info)
    if not r.accepted:
        return None
    cov = se2.from_tangent(r.T_place_scan, r.cov)
    return r.T_place_scan, se2.symmetrise(cov, cov_floor)


class DiktiometricMap:
    """Places, arcs and the network over their frames.

    ``network_options`` go to :class:`graph.network.PlaceNetwork` (the robust kernel of loop
    arcs). The first place anchors the world frame at ``T_world_first``.
    """

    def __init__(self, loop_kernel: str = "cauchy", loop_kernel_k: float = 1.0) -> None:
        self.places: dict[int, Place] = {}
        self.arcs: list[Arc] = []
        self.network = PlaceNetwork(loop_kernel=loop_kernel, loop_kernel_k=loop_kernel_k)
        self.rejected_loops: set[int] = set()  # arc indices the robust solve gave weight 0
        # Marginals of place frames, computed once when first asked. A new place at the end of
        # a chain leaves older places' marginals unchanged, and a loop closure only shrinks
        # them: a cached covariance is never smaller than the current one, so it can only widen
        # the loop gate, never hide a candidate. Recomputing every place's marginal at every
        # new place would make mapping quadratic in the number of places.
        self._cov_cache: dict[int, np.ndarray] = {}

    # -- growing -------------------------------------------------------------------------
    def add_place(self, place: Place, T_world_place_guess: np.ndarray) -> None:
        self.places[place.id] = place
        self.network.add_place(place.id, T_world_place_guess)

    def add_arc(self, arc: Arc) -> int:
        """Add an arc; returns its index (the same in ``arcs`` and in the network)."""
        cov_t = se2.to_tangent(arc.T_source_target, arc.cov)
        k = self.network.add_arc(arc.source, arc.target, arc.T_source_target, cov_t, arc.loop)
        self.arcs.append(arc)
        return k

    def update(self) -> None:
        """Optimise incrementally (iSAM2) with what was added since the last update."""
        self.network.update()

    def solve_offline(self, method: str = "gnc") -> BatchSolution:
        """The robust batch solve; its frames become the map's, its rejections are kept."""
        sol = self.network.solve_batch(method)
        self.network.adopt(sol.poses)
        self._cov_cache.clear()
        self.rejected_loops = {k for k, w in sol.loop_weights.items() if w < 0.5}
        return sol

    # -- estimates -----------------------------------------------------------------------
    def T_world_place(self, place_id: int) -> np.ndarray:
        return self.network.estimate(place_id)

    def cov_world_place(self, place_id: int) -> np.ndarray:
        """Marginal covariance of a place frame (additive form, world frame)."""
        cov = self._cov_cache.get(place_id)
        if cov is None:
            T = self.T_world_place(place_id)
            cov = se2.from_tangent(T, self.network.marginal_cov(place_id))
            self._cov_cache[place_id] = cov
        return cov

    def T_world_places(self, place_ids: list[int]) -> np.ndarray:
        """(N, 3) frames of many places (:meth:`T_world_place` of each)."""
        return self.network.estimates_of(place_ids)

    def cov_world_places(self, place_ids: list[int]) -> np.ndarray:
        """(N, 3, 3) marginal covariances of many places (:meth:`cov_world_place` of each)."""
        cached = self._cov_cache.get
        covs = [cached(p) for p in place_ids]
        for k, cov in enumerate(covs):
            if cov is None:
                covs[k] = self.cov_world_place(place_ids[k])
        return np.array(covs, float).reshape(-1, 3, 3)

    def T_world(self, place_id: int, T_place_x: np.ndarray) -> np.ndarray:
        return compose(self.T_world_place(place_id), T_place_x)

    # -- derived products ----------------------------------------------------------------
    def corners_world(self) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Every place's corners in the world frame: (N, 2) positions, (N,) place ids, kinds."""
        xy, ids, kinds = [], [], []
        for p in self.places.values():
            if not p.view.corners:
                continue
            xy.append(transform_points(self.T_world_place(p.id), p.view.corners_xy))
            ids.extend([p.id] * len(p.view.corners))
            kinds.extend(str(c.kind) for c in p.view.corners)
        if not xy:
            return np.zeros((0, 2)), np.zeros(0, dtype=int), []
        return np.vstack(xy), np.asarray(ids), kinds

    def polylines_world(self) -> list[np.ndarray]:
        """Each chain of every place's view as a polyline (K, 2) in the world frame (closed
        chains repeat their first corner)."""
        out = []
        for p in self.places.values():
            T = self.T_world_place(p.id)
            for chain in p.view.chains:
                if len(chain.corner_ids) < 2:
                    continue
                pts = np.vstack([p.view.corner(i).xy for i in chain.corner_ids])
                if chain.closed:
                    pts = np.vstack([pts, pts[:1]])
                out.append(transform_points(T, pts))
        return out

    def arcs_by_source(self) -> dict[str, int]:
        counts = {k: 0 for k in ARC_SOURCES}
        for a in self.arcs:
            if not a.loop:
                counts[a.kind] += 1
        return counts

    def loop_arcs_by_source(self) -> dict[str, int]:
        counts = {k: 0 for k in ARC_SOURCES}
        for a in self.arcs:
            if a.loop:
                counts[a.kind] += 1
        return counts

    def drawings(self) -> tuple[list[PlaceDrawing], list[ArcDrawing]]:
        """What a sink or the map figure draws, from the current frames."""
        places = [
            PlaceDrawing(p.id, self.T_world_place(p.id), p.view, p.n_views)
            for p in self.places.values()
        ]
        arcs = [
            ArcDrawing(
                a.source, a.target, "loop" if a.loop else a.kind, k not in self.rejected_loops
            )
            for k, a in enumerate(self.arcs)
        ]
        return places, arcs
