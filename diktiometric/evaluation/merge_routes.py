"""Set-up (b) of the merge comparison: the simulated robot drives a built-in world's route and
every observation goes through the cycle (``diktiometric.cycle``), whose places are grown by
the three merges side by side.

Two view sources, one cycle:

* ``synthetic`` — the corner sensor of ``merge_scenes`` (ground-truth association): a view
  joins the current place while it shares ``min_common`` corners with it. D for the classical
  and WLS merges comes from ``lasmap.matching.ekf.estimate_displacement`` on those pairs; the
  factor graph gets odometry between consecutive views instead and estimates D itself.
* ``features`` — the real pipeline: views from ``lasmap.features.extract_local_view`` on the
  simulated scans, pairs and D from ``lasmap.matching.match_views`` against the paper-WLS
  place (the same pairs and D go to all three merges; the factor graph uses D only as a
  starting value, with odometry as its factor). Only real corners within ``truth_radius_m``
  of a world vertex are scored.

In both, the place policy (``map.policy``) closes a place that is refused or full, and a closed
place is scored against the world (``merge_metrics``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict
from functools import partial

import numpy as np

from diktiometric.cycle import Cycle, CycleConfig, ViewModel
from diktiometric.evaluation.merge_metrics import METHODS, Errors, Truth, timed
from diktiometric.evaluation.merge_scenes import (
    RouteConfig,
    synthetic_view,
    truth_tags,
    world_corners,
)
from diktiometric.lasmap.matching import MATCHED, REFUSED, MatchResult
from diktiometric.lasmap.merging import FactorGraphPlace, merge_classical, merge_wls
from diktiometric.lasmap.views import LocalView
from diktiometric.map.places import Locator, Place, PlaceMap, corner_locator
from sensors.errors import ConfigError
from sensors.geometry import compose, inverse, transform_points
from sensors.odometry import OdometryConfig, motion_covariance, motion_covariance_mc
from sensors.robot import RobotConfig
from sensors.types import Observation
from sensors.world import World

SOURCES = ("synthetic", "features")

# A view's ground truth, by view index: for each corner id the world vertex it stands for
# (None: no true corner, e.g. an ending or a spurious corner). The view source writes it, the
# side-by-side merger reads it.
Tags = dict[int, dict[int, int | None]]
WorldCorners = tuple[np.ndarray, list[tuple[int, int, int]], list[int]]


def odometry_cov_of(
    config: RouteConfig, odometry: OdometryConfig, rng: np.random.Generator
) -> Callable[[np.ndarray], np.ndarray]:
    """The factor graph's odometry covariance as ``config`` asks (``rng``: Monte Carlo's)."""
    if config.odometry_covariance == "first_order":
        return partial(motion_covariance, config=odometry)
    return partial(
        motion_covariance_mc, rng=rng, config=odometry, samples=config.odometry_mc_samples
    )


class SideBySideMerger:
    """One place grown by the three merges side by side from the same views (a
    ``map.mergers.PlaceMerger``: the matcher locates against the WLS place).

    A new corner of a place inherits the tag of the view corner that created it, so a closed
    place can be scored against the world (``score``).
    """

    def __init__(
        self,
        first: LocalView,
        first_pose_true: np.ndarray,
        errs: dict[str, Errors],
        tags: Tags,
        relations: bool = True,
        odometry_cov: Callable[[np.ndarray], np.ndarray] = motion_covariance,
        locate: bool = True,
    ):
        self.relations = relations
        self.locate = locate
        self.odometry_cov = odometry_cov
        self.first_pose_true = first_pose_true
        self.errs = errs
        self.tags = tags
        view_tags = tags[first.index]
        (w, t_w) = timed(
            lambda: merge_wls(
                LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)), relations=relations
            )
        )
        (c, t_c) = timed(
            lambda: merge_classical(LocalView(()), first, [], np.zeros(3), np.zeros((3, 3)))
        )
        fg = FactorGraphPlace()
        (f, t_f) = timed(
            lambda: fg.merge(first, [], np.zeros(3), view_index=first.index, relations=relations)
        )
        self.views = {"wls": w.view, "classical": c.view, "factor_graph": f.view}
        self.fg = fg
        self.vertex_of = {
            m: self._vertices({}, r.topology, view_tags)
            for m, r in (("wls", w), ("classical", c), ("factor_graph", f))
        }
        self.D = {"wls": np.zeros(3), "classical": np.zeros(3)}
        self.D_cov = np.zeros((3, 3))
        self.prev_index = first.index
        for m, t in (("wls", t_w), ("classical", t_c), ("factor_graph", t_f)):
            errs[m].time_ms.append(t)

    @property
    def view(self) -> LocalView:
        """The WLS place: what the matcher locates the next view against."""
        return self.views["wls"]

    @staticmethod
    def _vertices(vertex_of: dict[int, int], topology, tags: dict[int, int | None]):
        out = dict(vertex_of)
        for v, n in topology.view_measured().items():
            if tags.get(v) is not None:
                out.setdefault(n, tags[v])
        return out

    def common(self, view: LocalView) -> list[tuple[int, int]]:
        """Ground-truth pairs of a synthetic view (its ids are world vertices)."""
        by_vertex = {v: n for n, v in self.vertex_of["wls"].items()}
        return [(by_vertex[c.id], c.id) for c in view.corners if c.id in by_vertex]

    def merge(
        self, view: LocalView, match: MatchResult, odom_delta: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Merge one view by all three methods. Without the matcher's D (ground-truth pairs),
        the classical and WLS merges take D from the EKF estimate on the pairs (the matcher's
        work, not timed) and the factor graph starts from odometry; with it, all take it."""
        pairs = [tuple(map(int, p)) for p in match.pairs]
        if match.T_place_view is None:
            displacement = partial(_gt_displacement, view=view, pairs=pairs)
            fg_guess = None
        else:
            D, cov = match.T_place_view, match.cov
            displacement = lambda m, E, T0: (D, cov)  # noqa: E731
            fg_guess = D
        tags = self.tags[view.index]
        wls = partial(merge_wls, relations=self.relations)
        for m, fn in (("classical", merge_classical), ("wls", wls)):
            E = self.views[m]
            D, cov = displacement(m, E, compose(self.D[m], odom_delta))
            r, t = timed(lambda E=E, fn=fn, D=D, cov=cov: fn(E, view, pairs, D, cov))
            self.D[m] = D
            if m == "wls":
                self.D_cov = cov
            self.views[m] = r.view
            self.vertex_of[m] = self._vertices(self.vertex_of[m], r.topology, tags)
            self.errs[m].time_ms.append(t)
        if fg_guess is None:
            fg_guess = compose(self.fg.graph.view_pose(self.prev_index), odom_delta)
        odo = (self.prev_index, odom_delta, self.odometry_cov(odom_delta))
        r, t = timed(
            lambda: self.fg.merge(
                view,
                pairs,
                fg_guess,
                view_index=view.index,
                odometry=odo,
                relations=self.relations,
                locate=self.locate,
            )
        )
        self.views["factor_graph"] = r.view
        self.vertex_of["factor_graph"] = self._vertices(
            self.vertex_of["factor_graph"], r.topology, tags
        )
        self.errs["factor_graph"].time_ms.append(t)
        self.prev_index = view.index
        return self.D["wls"], self.D_cov

    def score(self, corners: WorldCorners) -> None:
        """The place's three extended views against the world's corners (place frame: the
        true pose of its first view)."""
        world_xy, triples, _ = corners
        T_place_world = inverse(self.first_pose_true)
        for m in METHODS:
            vertex_of = self.vertex_of[m]
            new_of = {v: n for n, v in vertex_of.items()}
            xy = {n: transform_points(T_place_world, world_xy[v])[0] for n, v in vertex_of.items()}
            walls = set()
            tri = []
            for a, b, c in triples:
                if b in new_of:
                    for o in (a, c):
                        if o >= 0 and o in new_of:
                            walls.add(tuple(sorted((new_of[o], new_of[b]))))
                    if a >= 0 and c >= 0 and a in new_of and c in new_of:
                        tri.append((new_of[a], new_of[b], new_of[c]))
            self.errs[m].add_view(self.views[m], Truth(xy, tuple(sorted(walls)), tuple(tri)))


def _gt_displacement(
    method: str, E: LocalView, T0: np.ndarray, *, view: LocalView, pairs: list[tuple[int, int]]
) -> tuple[np.ndarray, np.ndarray]:
    """D and its covariance from known pairs: the matcher's EKF estimate, without its search."""
    from diktiometric.lasmap.matching.ekf import estimate_displacement

    idx_p = {c.id: k for k, c in enumerate(E.corners)}
    idx_v = {c.id: k for k, c in enumerate(view.corners)}
    return estimate_displacement(
        E.corners_xy,
        E.corner_covs,
        view.corners_xy,
        view.corner_covs,
        [(idx_p[p], idx_v[v]) for p, v in pairs],
        T0,
    )


def ground_truth_locator(min_common: int) -> Locator:
    """Match by ground truth: a synthetic view locates in a place with which it shares
    ``min_common`` world corners (the pairs; D is left to the merges)."""

    def locate(view: LocalView, place: Place, prior: np.ndarray, prior_cov: np.ndarray):
        pairs = tuple(place.merger.common(view))
        if len(pairs) >= min_common:
            return MatchResult(MATCHED, None, None, pairs, "ground truth")
        return MatchResult(
            REFUSED, None, None, pairs, f"{len(pairs)} corners in common, {min_common} needed"
        )

    return locate


def synthetic_model(
    world: World,
    corners: WorldCorners,
    rng: np.random.Generator,
    config: RouteConfig,
    tags: Tags,
) -> ViewModel:
    """Model by the synthetic corner sensor at the true pose (noise from ``rng``, between the
    robot's own draws); its ids are world vertices, so they are their own tags."""

    def model(obs: Observation) -> LocalView:
        view = synthetic_view(world, corners, obs.true_pose, rng, config, index=obs.index)
        tags[view.index] = {c.id: c.id for c in view.corners}
        return view

    return model


def feature_model(corners: WorldCorners, tags: Tags, truth_radius_m: float) -> ViewModel:
    """Model by the feature extractor; a real corner is tagged with the world vertex within
    ``truth_radius_m`` of it through the true pose."""
    from diktiometric.lasmap.features import extract_local_view

    def model(obs: Observation) -> LocalView:
        view = extract_local_view(obs.scan, index=obs.index, stamp_s=obs.stamp_s)
        tags[view.index] = truth_tags(view, obs.true_pose, corners[0], truth_radius_m)
        return view

    return model


def run_route(
    world: World,
    rng: np.random.Generator,
    config: RouteConfig = RouteConfig(),
    source: str = "synthetic",
    truth_radius_m: float = 0.15,
) -> tuple[dict[str, Errors], int, int]:
    """Drive one world's route once through the cycle, its places grown by all three merges,
    views from ``source`` (see the module doc).

    Returns the errors per method, the number of places and of merges.
    """
    from diktiometric.runners.simulate import drive

    if source not in SOURCES:
        raise ConfigError(f"route source must be 'synthetic' or 'features', got {source!r}")
    if len(world.route_xy) == 0:
        raise ConfigError(f"world {world.name!r} has no route")
    corners = world_corners(world)
    odometry = RobotConfig().odometry  # the simulated robot's
    # the Monte Carlo covariances draw from their own generator, so they leave the scene's alone
    odo_cov = odometry_cov_of(config, odometry, np.random.default_rng(rng.integers(2**63)))
    errs = {m: Errors() for m in METHODS}
    tags: Tags = {}
    truth: dict[int, np.ndarray] = {}  # true pose of each view, by index
    if source == "synthetic":
        model = synthetic_model(world, corners, rng, config, tags)
        locate = ground_truth_locator(config.min_common)
    else:
        model = feature_model(corners, tags, truth_radius_m)
        locate = corner_locator()

    def new_place(first: LocalView) -> SideBySideMerger:
        return SideBySideMerger(
            first, truth[first.index], errs, tags, config.relations, odo_cov, config.locate_views
        )

    policy = config.policy(count_endings=source == "synthetic")
    # the matcher's odometric prior: the motion model's default parameters
    place_map = PlaceMap(policy, new_place, locate, OdometryConfig())
    cycle = Cycle(CycleConfig(policy=policy), model=model, place_map=place_map)
    n_places = n_merges = 0
    for obs in drive(world, rng):
        truth[obs.index] = obs.true_pose
        record = cycle.step(obs)
        n_places += record.new_place
        n_merges += record.merged
        if record.closed_place_id is not None:
            place_map.place(record.closed_place_id).merger.score(corners)
    if place_map.current is not None:
        place_map.current.merger.score(corners)
    return errs, n_places, n_merges


def run_routes(
    worlds: Sequence[World],
    trials: int,
    rng: np.random.Generator,
    config: RouteConfig = RouteConfig(),
    source: str = "synthetic",
) -> dict:
    """Monte Carlo over the routes: each trial drives every world once with fresh noise.

    ``source``: ``"synthetic"`` (corner views from the world, ground-truth association) or
    ``"features"`` (extracted views and the matcher)."""
    if source not in SOURCES:
        raise ConfigError(f"route source must be 'synthetic' or 'features', got {source!r}")
    if trials < 1:
        raise ConfigError(f"trials must be at least 1, got {trials}")
    total = {m: Errors() for m in METHODS}
    per_world = {}
    for world in worlds:
        acc = {m: Errors() for m in METHODS}
        places = merges = 0
        for _ in range(trials):
            errs, p, n = run_route(world, rng, config, source)
            places, merges = places + p, merges + n
            for m in METHODS:
                acc[m].extend(errs[m])
                total[m].extend(errs[m])
        per_world[world.name] = {
            "places": places,
            "merges": merges,
            **{m: acc[m].summary() for m in METHODS},
        }
    out = {m: total[m].summary() for m in METHODS}
    out["worlds"] = per_world
    out["trials"] = trials
    out["source"] = source
    out["config"] = asdict(config)
    return out


__all__ = [
    "SOURCES",
    "SideBySideMerger",
    "feature_model",
    "ground_truth_locator",
    "odometry_cov_of",
    "run_route",
    "run_routes",
    "synthetic_model",
]
