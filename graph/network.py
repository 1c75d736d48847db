"""The network of places: place frames as ``Pose2`` variables joined by arcs.

Variables (keys in ``graph/keys.py``): one ``p_i`` (``gtsam.Pose2``, ``T_world_place``) per
place, the world frame being the anchored place's (the first one). Factors, all built-in C++:

* anchor — a ``PriorFactorPose2`` on the first place (fixes the gauge);
* arc — a ``BetweenFactorPose2(p_source, p_target, T_source_target, noise)`` with the arc's own
  3×3 covariance (Gaussian from the registration or odometry model, never identity);
* loop-closure arc — the same factor under a robust kernel (``graph.noise.robust``), because a
  verified match is sometimes wrong.

Two solvers over the same factors:

* incremental — iSAM2 receives only the places and arcs added since its last update; the
  buffers are cleared after each update (re-sending them would double-count). Marginal
  covariances of place frames come from it, for gating loop-closure candidates;
* offline batch — Levenberg–Marquardt (Gaussian or with robust loop arcs) or graduated
  non-convexity (``GncLMOptimizer``, loop arcs Gaussian, the anchor and sequential arcs given as
  known inliers, see TECH-NOTES), returning each loop arc's inlier weight.

An arc set that leaves a place unconnected to the anchor is an indeterminate system: it is
refused with :class:`IndeterminateSystemError` naming the places, before gtsam sees it (so
the iSAM2 state stays usable). The interface is numpy only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
import scipy.sparse as sp

from graph.keys import place_key
from graph.noise import ROBUST_KERNELS, gaussian, robust
from graph.selected_inverse import SelectedInverse
from sensors.errors import ConfigError, DiktiometricError

log = logging.getLogger(__name__)

BATCH_METHODS = ("gauss", *ROBUST_KERNELS, "gnc")
CHI2_3DOF_99 = 11.345  # χ²(3) at 99 %: a loop arc's residual over this is an outlier


class IndeterminateSystemError(DiktiometricError):
    """The arcs do not fix every place frame (a place unconnected to the anchor)."""


@dataclass(frozen=True)
class NetworkArc:
    """An arc as the network holds it: ``T_source_target`` [x, y, theta] (m, rad) with its 3×3
    covariance; ``loop`` marks a loop closure (robust kernel, not a known inlier)."""

    source: int
    target: int
    T_source_target: np.ndarray
    cov: np.ndarray
    loop: bool = False


@dataclass(frozen=True)
class BatchSolution:
    """Place frames ``T_world_place`` after an offline solve; ``loop_weights`` maps an arc's index
    to its inlier weight in [0, 1] (GNC's weight, or for the other methods 1 when the arc's
    Mahalanobis residual is within χ²(3) 99 %, else 0)."""

    poses: dict[int, np.ndarray]
    loop_weights: dict[int, float]
    method: str
    error_initial: float
    error_final: float


def _pose(T: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(T[0]), float(T[1]), float(T[2]))


def _xyt(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


class PlaceNetwork:
    """Place frames and arcs, solved by iSAM2 as they come and in batch offline.

    Call ``add_place`` / ``add_arc`` for what one step created, then ``update()``.
    """

    def __init__(
        self,
        loop_kernel: str = "cauchy",
        loop_kernel_k: float = 1.0,
        anchor_sigmas: tuple[float, float, float] = (1e-3, 1e-3, 1e-4),
        relinearize_threshold: float = 1e-3,
    ) -> None:
        if loop_kernel not in ("gauss", *ROBUST_KERNELS):
            raise ConfigError(
                f"loop_kernel must be gauss or one of {ROBUST_KERNELS}, got {loop_kernel!r}"
            )
        self.loop_kernel = loop_kernel
        self.loop_kernel_k = float(loop_kernel_k)
        self._anchor_cov = np.diag(np.square(anchor_sigmas))
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._guess: dict[int, np.ndarray] = {}
        self._in_isam: set[int] = set()
        self._anchor: int | None = None
        self.arcs: list[NetworkArc] = []
        self._gaussians: dict[int, tuple[NetworkArc, gtsam.noiseModel.Base]] = {}
        self._parent: dict[int, int] = {}
        self._estimate: dict[int, np.ndarray] = {}

    # -- building ------------------------------------------------------------------------
    @property
    def place_ids(self) -> list[int]:
        return sorted(self._guess)

    @property
    def anchor(self) -> int | None:
        return self._anchor

    def add_place(self, place_id: int, T_world_place_guess: np.ndarray) -> None:
        """A new place frame with its starting estimate; the first place is the anchor."""
        place_id = int(place_id)
        if place_id in self._guess:
            raise ConfigError(f"place {place_id} is already in the network")
        T = np.asarray(T_world_place_guess, float).reshape(3)
        self._guess[place_id] = T.copy()
        self._estimate[place_id] = T.copy()
        self._parent[place_id] = place_id
        self._new_values.insert(place_key(place_id), _pose(T))
        if self._anchor is None:
            self._anchor = place_id
            self._new_factors.add(
                gtsam.PriorFactorPose2(
                    place_key(place_id), _pose(T), gaussian(self._anchor_cov, "anchor")
                )
            )

    def _noise(self, arc: NetworkArc, robust_loops: bool) -> gtsam.noiseModel.Base:
        # an arc's Gaussian model is built once (checked, factorised), for iSAM2 and each graph
        held = self._gaussians.get(id(arc))
        if held is not None and held[0] is arc:
            base = held[1]
        else:
            base = gaussian(arc.cov, f"covariance of arc {arc.source}->{arc.target}")
            self._gaussians[id(arc)] = (arc, base)
        if arc.loop and robust_loops and self.loop_kernel != "gauss":
            return robust(base, self.loop_kernel, self.loop_kernel_k)
        return base

    def _factor(self, arc: NetworkArc, robust_loops: bool) -> gtsam.BetweenFactorPose2:
        return gtsam.BetweenFactorPose2(
            place_key(arc.source),
            place_key(arc.target),
            _pose(arc.T_source_target),
            self._noise(arc, robust_loops),
        )

    def add_arc(
        self,
        source: int,
        target: int,
        T_source_target: np.ndarray,
        cov: np.ndarray,
        loop: bool = False,
    ) -> int:
        """An arc between two known places; returns its index in ``arcs``."""
        for p in (source, target):
            if p not in self._guess:
                raise ConfigError(f"arc {source}->{target}: place {p} is not in the network")
        if source == target:
            raise ConfigError(f"arc {source}->{target}: an arc joins two different places")
        arc = NetworkArc(
            int(source),
            int(target),
            np.asarray(T_source_target, float).reshape(3).copy(),
            np.asarray(cov, float).reshape(3, 3).copy(),
            bool(loop),
        )
        self._new_factors.add(self._factor(arc, robust_loops=True))
        self.arcs.append(arc)
        self._union(arc.source, arc.target)
        return len(self.arcs) - 1

    # -- connectivity (an unconnected place makes the system indeterminate) -------------
    def _find(self, p: int) -> int:
        while self._parent[p] != p:
            self._parent[p] = self._parent[self._parent[p]]
            p = self._parent[p]
        return p

    def _union(self, a: int, b: int) -> None:
        ra, rb = self._find(a), self._find(b)
        if ra != rb:
            self._parent[max(ra, rb)] = min(ra, rb)

    def unconnected(self) -> list[int]:
        """Places no chain of arcs joins to the anchor."""
        if self._anchor is None:
            return []
        root = self._find(self._anchor)
        return [p for p in self.place_ids if self._find(p) != root]

    def _check_determined(self) -> None:
        loose = self.unconnected()
        if loose:
            shown = ", ".join(str(p) for p in loose[:10]) + (" ..." if len(loose) > 10 else "")
            raise IndeterminateSystemError(
                f"indeterminate network: {len(loose)} place(s) joined to the anchor place "
                f"{self._anchor} by no arc: {shown}"
            )

    # -- incremental solve ---------------------------------------------------------------
    def update(self) -> None:
        """Hand iSAM2 what was added since the last update, then clear the buffers."""
        if self._new_factors.size() == 0 and self._new_values.size() == 0:
            return
        self._check_determined()
        try:
            self._isam.update(self._new_factors, self._new_values)
            estimate = self._isam.calculateEstimate()
        except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException
            raise IndeterminateSystemError(f"indeterminate network: {exc}") from exc
        self._in_isam.update(self._guess.keys())
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        # Every frame in one call (the network holds place frames only, in key order).
        ids = sorted(self._in_isam)
        xyt = gtsam.utilities.extractPose2(estimate)
        self._estimate = dict(zip(ids, xyt, strict=True))

    def estimate(self, place_id: int) -> np.ndarray:
        """``T_world_place`` after the last update (the starting guess before it)."""
        return self._estimate[int(place_id)].copy()

    def estimates_of(self, place_ids: list[int]) -> np.ndarray:
        """(N, 3) ``T_world_place`` of ``place_ids`` after the last update, in one array."""
        est = self._estimate
        return np.array([est[p] for p in place_ids], float).reshape(-1, 3)

    def estimates(self) -> dict[int, np.ndarray]:
        return {p: T.copy() for p, T in self._estimate.items()}

    def marginal_cov(self, place_id: int) -> np.ndarray:
        """3×3 marginal covariance of ``T_world_place`` (Pose2 tangent space: x, y, theta in
        the place's own frame), from iSAM2."""
        if int(place_id) not in self._in_isam:
            raise ConfigError(f"place {place_id} has not been through an update yet")
        return np.asarray(self._isam.marginalCovariance(place_key(place_id)))

    def relative(self, source: int, targets: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        """``T_source_target`` predicted by the current estimate for each target, with its 3×3
        covariance (Pose2 tangent space of ``T_source_target``) from iSAM2's *joint* marginal of
        the frames: two places that share a chain of arcs share most of their uncertainty, which
        independent marginals would count twice."""
        source = int(source)
        keys = [source, *(int(t) for t in targets)]
        for p in keys:
            if p not in self._in_isam:
                raise ConfigError(f"place {p} has not been through an update yet")
        if not targets:
            return []
        joint = self._isam.jointMarginalCovariance([place_key(p) for p in keys])
        ks = place_key(source)
        return [
            _relative(
                np.asarray(joint.at(ks, ks)),
                np.asarray(joint.at(ks, place_key(t))),
                np.asarray(joint.at(place_key(t), place_key(t))),
                source,
                t,
                self._estimate,
            )
            for t in keys[1:]
        ]

    def relative_batch(
        self, pairs: list[tuple[int, int]], poses: dict[int, np.ndarray]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """As :meth:`relative` for each ``(source, target)`` of ``pairs``, from the whole
        network in batch rather than from iSAM2: the Gaussian graph of every arc (loops too:
        give only the arcs to trust) linearised at ``poses``, its joint marginals through
        one sparse factorisation and the selected entries of its inverse
        (:class:`graph.selected_inverse.SelectedInverse`: the blocks of the pairs' frames, not
        one ``gtsam.Marginals`` joint a pair)."""
        self._check_determined()
        graph, _ = self._graph(robust_loops=False)
        places = sorted(self._guess)
        values = self._values({p: poses[p] for p in places})
        n = 3 * len(places)
        # whitened Jacobian (1-based triplets, columns in key order, then b's column)
        i, j, v = graph.linearize(values).sparseJacobian_()
        i, j = i.astype(int) - 1, j.astype(int) - 1
        keep = j < n
        jac = sp.csr_matrix((v[keep], (i[keep], j[keep])), shape=(int(i.max()) + 1, n))
        first = {p: 3 * r for r, p in enumerate(places)}
        index = np.array(
            [[first[s] + u for u in range(3)] + [first[t] + u for u in range(3)] for s, t in pairs],
            int,
        ).reshape(-1, 6)
        # every entry of each pair's 6×6 joint is wanted (a zero of Λ is not in its pattern)
        wanted = np.stack(np.broadcast_arrays(index[:, :, None], index[:, None, :]), -1)
        try:
            sigma = SelectedInverse(jac.T @ jac, wanted.reshape(-1, 2)).blocks(index)
        except RuntimeError as exc:
            raise IndeterminateSystemError(f"indeterminate network: {exc}") from exc
        return [
            _relative(S[:3, :3], S[:3, 3:], S[3:, 3:], s, t, poses)
            for (s, t), S in zip(pairs, sigma, strict=True)
        ]

    # -- offline batch solve -------------------------------------------------------------
    def _graph(self, robust_loops: bool) -> tuple[gtsam.NonlinearFactorGraph, list[int]]:
        """The whole network as one graph; also the factor indices of the known inliers."""
        graph = gtsam.NonlinearFactorGraph()
        inliers = []
        if self._anchor is not None:
            graph.add(
                gtsam.PriorFactorPose2(
                    place_key(self._anchor),
                    _pose(self._guess[self._anchor]),
                    gaussian(self._anchor_cov, "anchor"),
                )
            )
            inliers.append(0)
        for arc in self.arcs:
            if not arc.loop:
                inliers.append(graph.size())
            graph.add(self._factor(arc, robust_loops))
        return graph, inliers

    def _values(self, start: dict[int, np.ndarray]) -> gtsam.Values:
        values = gtsam.Values()
        for p, T in start.items():
            values.insert(place_key(p), _pose(T))
        return values

    def solve_batch(
        self, method: str = "gnc", start: dict[int, np.ndarray] | None = None
    ) -> BatchSolution:
        """Optimise the whole network at once from ``start`` (default: the current estimate).

        ``method``: ``gauss`` (LM, every arc Gaussian), a robust kernel name (LM, loop arcs
        under that kernel), or ``gnc`` (graduated non-convexity, Geman–McClure schedule; the
        anchor and the sequential arcs are known inliers).
        """
        if method not in BATCH_METHODS:
            raise ConfigError(f"batch method must be one of {BATCH_METHODS}, got {method!r}")
        self._check_determined()
        start = self.estimates() if start is None else start
        values = self._values({p: start.get(p, self._guess[p]) for p in self._guess})
        if method == "gnc":
            graph, inliers = self._graph(robust_loops=False)
            params = gtsam.GncLMParams()
            params.setKnownInliers(inliers)
            opt = gtsam.GncLMOptimizer(graph, values, params)
        else:
            kernel_graph = self.loop_kernel
            self.loop_kernel = method
            try:
                graph, _ = self._graph(robust_loops=method != "gauss")
            finally:
                self.loop_kernel = kernel_graph
            opt = gtsam.LevenbergMarquardtOptimizer(graph, values)
        error_initial = float(graph.error(values))
        try:
            result = opt.optimize()
        except RuntimeError as exc:
            raise IndeterminateSystemError(f"indeterminate network: {exc}") from exc
        poses = {p: _xyt(result.atPose2(place_key(p))) for p in self._guess}
        weights = self._loop_weights(result, opt if method == "gnc" else None)
        return BatchSolution(poses, weights, method, error_initial, float(graph.error(result)))

    def _loop_weights(self, result: gtsam.Values, gnc) -> dict[int, float]:
        weights: dict[int, float] = {}
        gnc_w = np.asarray(gnc.getWeights()) if gnc is not None else None
        offset = 1 if self._anchor is not None else 0
        for i, arc in enumerate(self.arcs):
            if not arc.loop:
                continue
            if gnc_w is not None:
                weights[i] = float(gnc_w[offset + i])
            else:
                d2 = 2.0 * self._factor(arc, robust_loops=False).error(result)
                weights[i] = 1.0 if d2 <= CHI2_3DOF_99 else 0.0
        return weights

    def adopt(self, poses: dict[int, np.ndarray]) -> None:
        """Take a batch solution as the current estimate (the iSAM2 state is left as it is:
        a later update recomputes from it)."""
        for p, T in poses.items():
            self._estimate[int(p)] = np.asarray(T, float).copy()

    # -- g2o -----------------------------------------------------------------------------
    def write_g2o(self, path: str | Path, poses: dict[int, np.ndarray] | None = None) -> Path:
        """The network as a 2D g2o file (``VERTEX_SE2 id x y theta`` with id = place id,
        ``EDGE_SE2`` per arc with its information), through ``gtsam.writeG2o``."""
        poses = self.estimates() if poses is None else poses
        graph = gtsam.NonlinearFactorGraph()
        for arc in self.arcs:
            graph.add(
                gtsam.BetweenFactorPose2(
                    arc.source,
                    arc.target,
                    _pose(arc.T_source_target),
                    gaussian(arc.cov, f"covariance of arc {arc.source}->{arc.target}"),
                )
            )
        values = gtsam.Values()
        for p in self.place_ids:
            values.insert(p, _pose(poses[p]))
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        gtsam.writeG2o(graph, values, str(tmp))
        tmp.replace(path)
        return path


def _relative(S_ss, S_st, S_tt, source: int, target: int, poses) -> tuple[np.ndarray, np.ndarray]:
    """``T_source_target`` of ``poses`` and its covariance from the joint marginal's blocks of
    the two frames (``S_st``: source rows, target columns)."""
    rel = _pose(poses[source]).between(_pose(poses[target]))
    # T_st perturbed: exp(-Ad(T_ts) ξ_s) · exp(ξ_t), so J = [-Ad(T_ts), I].
    A = -np.asarray(rel.inverse().AdjointMap())
    cov = A @ S_ss @ A.T + A @ S_st + S_st.T @ A.T + S_tt
    return _xyt(rel), 0.5 * (cov + cov.T)


def read_g2o(path: str | Path) -> tuple[dict[int, np.ndarray], list[NetworkArc]]:
    """Place frames and arcs of a 2D g2o file, through ``gtsam.readG2o`` (loop flags are not
    stored in g2o: every arc comes back with ``loop=False``)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such g2o file")
    try:
        graph, values = gtsam.readG2o(str(path), False)
    except RuntimeError as exc:
        raise ConfigError(f"{path}: not a readable 2D g2o file: {exc}") from exc
    poses = {int(k): _xyt(values.atPose2(k)) for k in values.keys()}
    arcs = []
    for i in range(graph.size()):
        f = graph.at(i)
        if not isinstance(f, gtsam.BetweenFactorPose2):
            continue
        a, b = f.keys()
        model = f.noiseModel()
        cov = np.asarray(model.covariance())
        arcs.append(NetworkArc(int(a), int(b), _xyt(f.measured()), cov))
    return poses, arcs
