"""Scan-to-place registration: a scan against a place's accumulated points (a local map).

A place keeps the points of its views in its own frame (:class:`PlaceMap`: a voxel grid with at
most one point a cell, so adding a scan costs the new cells only, and each point's 2D normal
from a PCA of its neighbours in the map). :func:`register_scan` finds ``T_place_scan`` for
scan points given in the scan's (robot's) frame, from a prior (the odometry):

1. optionally a small correlative search (a grid of poses around the prior scored on a
   distance field of the place), when the prior may be far off;
2. Gauss–Newton on point-to-line residuals ``n·(T p - q)`` (q the nearest place point, n its
   normal), coarse to fine over the correspondence gates, Huber-weighted; the prior can enter
   as a Gaussian term (``prior_information``) so a direction the geometry leaves free (a
   corridor's axis) is held by the odometry instead of drifting (the scan's information along
   such a direction is removed first: what is left there is the normals' noise); a stage
   ends when the step is small, the finest also when a step undoes the last one (a cycle:
   the nearest neighbours flipping between two sets), at the midpoint;
3. a verdict: refused when too few scan points find a partner, the inlier residual is too
   high, or the geometry alone cannot fix the pose (smallest over largest eigenvalue of the
   translational information, as in :mod:`~diktiometric.lasmap.matching.icp`, its weakest
   axis measured by the slide below).

The covariance is ``s² H⁻¹`` from the final Gauss–Newton Hessian of the scan's residuals alone
(not the prior), ``s²`` the inlier residual variance, times ``cov_inflation`` — the factor by
which neighbouring residuals are not independent, measured in docs/registration.md. Along the
weakest translation ``u`` of a fit whose ratio is under ``slide_below_ratio``, with
``slide_steps_m`` given (off by default; exploration turns it on), H's curvature is
replaced by the *slide's* where that is lower: the cost's rise when the fit moves ±L along u
(L the steps, ``SLIDE_STEPS_M``: 2, 4, 8 cm), every correspondence found anew. Along a
corridor ``JᵀJ`` counts each wall point's normal, a little off the wall's, as a pull along the
axis; once the partners have moved on the cost does not rise for it, only for what truly
stops the slide (a door frame, the corridor's end). The ratio and the verdict are on that
information. It is the covariance of ξ in ``T_place_scan · Exp(ξ)`` (gtsam's ``Pose2``
convention: translation in the scan's frame, then angle), ready for a ``BetweenFactorPose2``.

Units: metres and radians; poses ``[x, y, theta]``. scipy's cKDTree is used (faster than
open3d's for 2D queries, TECH-NOTES).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from diktiometric.lasmap.matching.icp import neighbourhood_normals
from sensors.errors import ConfigError
from sensors.geometry import wrap_angle

ACCEPTED = "accepted"
REFUSED = "refused"
# The slide's steps (ScanToMapConfig.slide_steps_m): past a map cell (5 cm), within the gate.
SLIDE_STEPS_M = (0.02, 0.04, 0.08)


@dataclass(frozen=True)
class ScanToMapConfig:
    """Registration settings (metres, radians)."""

    gates_m: tuple[float, ...] = (0.5, 0.2, 0.1)  # correspondence gates, coarse to fine
    max_iterations: int = 12  # Gauss–Newton steps at the finest gate at most
    coarse_iterations: int = 12  # ... and at each coarser gate
    coarse_stride: int = 1  # coarser gates use every n-th scan point
    converged_m: float = 5e-4  # a stage ends when the step is below this ...
    converged_rad: float = 5e-4  # ... and this
    # ... and the finest when a step undoes the last one (to within those), under these: the nearest
    # neighbours flip back and forth between two sets, a fixed point of the fit, ended at the
    # midpoint. (Corridor, seed 2: ±0.86 mm for ever, with 100 % inliers at 8 mm RMSE.)
    cycle_m: float = 5e-3
    cycle_rad: float = 5e-3
    huber_m: float = 0.03  # residuals beyond this get weight huber / |r|
    min_inlier_fraction: float = 0.4  # scan points with a partner within the finest gate
    max_rmse_m: float = 0.06  # inlier point-to-line RMSE
    min_information_ratio: float = 0.02  # a room ~0.3, two parallel walls ~1e-3
    max_sigma_xy_m: float = 0.10
    max_sigma_theta_rad: float = float(np.deg2rad(2.0))
    min_points: int = 20
    cov_inflation: float = 1.0  # see the module docstring
    # The information along the weakest translation, from the cost's rise when the fit slides
    # ±L along it, the correspondences found anew (module docstring; SLIDE_STEPS_M), for fits
    # whose Gauss–Newton ratio is under slide_below_ratio; () keeps Gauss–Newton's information.
    slide_steps_m: tuple[float, ...] = ()
    slide_below_ratio: float = 0.25
    point_sigma_m: float = 0.02  # a residual's σ, to weigh the scan against a given prior
    # Correlative search around the prior: "never", "always" (before Gauss–Newton), or
    # "on-doubt" (again from the search's best pose when the plain fit is refused or has an
    # inlier fraction under doubt_inlier_fraction; the better of the two is kept).
    search: str = "never"
    doubt_inlier_fraction: float = 0.8
    search_xy_m: float = 0.3
    search_theta_rad: float = float(np.deg2rad(10.0))
    search_step_m: float = 0.05
    search_step_rad: float = float(np.deg2rad(1.0))

    def __post_init__(self) -> None:
        if not self.gates_m or min(self.gates_m) <= 0:
            raise ConfigError("ScanToMapConfig.gates_m must be positive distances")
        if self.huber_m <= 0 or self.cov_inflation <= 0:
            raise ConfigError("ScanToMapConfig.huber_m and cov_inflation must be positive")
        if self.search not in ("never", "always", "on-doubt"):
            raise ConfigError("ScanToMapConfig.search must be never, always or on-doubt")
        if self.search_xy_m < 0 or self.search_step_m <= 0 or self.search_step_rad <= 0:
            raise ConfigError("ScanToMapConfig: search widths must be >= 0 and steps > 0")
        if not isinstance(self.slide_steps_m, tuple) or any(
            not isinstance(v, (int, float)) or not v > 0 for v in self.slide_steps_m
        ):
            raise ConfigError("ScanToMapConfig.slide_steps_m must be a tuple of distances > 0")
        if not 0 < self.slide_below_ratio <= 1:
            raise ConfigError("ScanToMapConfig.slide_below_ratio must lie in (0, 1]")


@dataclass(frozen=True)
class ScanToMapResult:
    """``T_place_scan`` registering the scan's points onto the place's, and how well.

    ``T_place_scan`` and ``cov`` are filled even when refused (for diagnostics); use them only
    when ``accepted``. ``information_ratio`` is the smallest over largest eigenvalue of the
    translational information of the scan's residuals (with ``slide_steps_m``, the slide's
    along the weakest axis).
    """

    status: str  # ACCEPTED | REFUSED
    T_place_scan: np.ndarray
    cov: np.ndarray | None
    inlier_fraction: float
    rmse_m: float
    information_ratio: float
    iterations: int
    searched: bool = False
    reason: str = ""
    converged: bool = True  # the last step at the finest gate was under the thresholds

    @property
    def accepted(self) -> bool:
        return self.status == ACCEPTED


def normals_of(points_xy: np.ndarray, tree: cKDTree, k: int) -> np.ndarray:
    """Unit normals (N, 2) of ``points_xy`` from the PCA of their ``k`` nearest neighbours in
    ``tree`` (the smallest-variance direction)."""
    k = min(k, tree.n)
    if len(points_xy) == 0 or k < 3:
        return np.tile([1.0, 0.0], (len(points_xy), 1))
    _, idx = tree.query(points_xy, k=k)
    return neighbourhood_normals(tree.data[idx])


class PlaceMap:
    """A place's points in its own frame, voxel-downsampled, with 2D normals and a k-d tree.

    ``add`` keeps the first point that falls in each ``voxel_m`` cell; the tree and the new
    points' normals are rebuilt lazily, on the next query. Normals of a point are computed once,
    from the map as it is when the point arrives plus the points after it in the same batch.
    With ``rebuild_fraction`` > 0 the registration's view (:meth:`matching_view`) waits until
    the points not yet in the tree reach that fraction of those in it: a tree rebuild costs
    more than a registration, and a scan's new cells are mostly at the edge of what the next
    scan sees. :meth:`add_batch` instead seals its points: their normals are those of the map
    as it stands after them, whatever is added before the next query, computed (with the
    tree of that map) only when the cloud is next read — a cloud that is grown but not read
    costs its voxel test alone.
    """

    def __init__(
        self, voxel_m: float = 0.05, normal_neighbours: int = 8, rebuild_fraction: float = 0.0
    ) -> None:
        if voxel_m <= 0 or normal_neighbours < 3 or rebuild_fraction < 0:
            raise ConfigError(
                "PlaceMap: voxel_m must be > 0, normal_neighbours >= 3, rebuild_fraction >= 0"
            )
        self.voxel_m = voxel_m
        self.normal_neighbours = normal_neighbours
        self.rebuild_fraction = rebuild_fraction
        self._n_pending = 0
        self._cells: set[int] = set()
        self._xy = np.zeros((0, 2))
        self._n = np.zeros((0, 2))
        self._pending: list[np.ndarray] = []
        self._sealed: list[int] = []  # len(_pending) after each sealed batch
        self._tree: cKDTree | None = None
        self._table: np.ndarray | None = None
        self._field: tuple | None = None

    def __len__(self) -> int:
        return len(self._xy) + sum(len(p) for p in self._pending)

    def add(self, points_place_xy: np.ndarray) -> int:
        """Add points (N, 2, place frame); returns how many new cells they filled."""
        p = np.asarray(points_place_xy, float).reshape(-1, 2)
        p = p[np.all(np.isfinite(p), axis=1)]
        if not len(p):
            return 0
        ij = np.floor(p / self.voxel_m).astype(np.int64)
        keys = (ij[:, 0] << 32) + ij[:, 1]
        uk, first = np.unique(keys, return_index=True)
        cells = self._cells
        fresh = [i for k, i in zip(uk.tolist(), first.tolist(), strict=True) if k not in cells]
        if not fresh:
            return 0
        cells.update(keys[fresh].tolist())
        self._pending.append(p[np.sort(fresh)])
        self._n_pending += len(fresh)
        self._field = None
        return len(fresh)

    def add_batch(self, points_place_xy: np.ndarray) -> int:
        """:meth:`add`, the points sealed as one batch (see the class docstring): once flushed,
        the cloud is the one a flush after every batch would have built."""
        n = self.add(points_place_xy)
        if self._pending and (not self._sealed or self._sealed[-1] < len(self._pending)):
            self._sealed.append(len(self._pending))
        return n

    def matching_view(self) -> tuple[cKDTree, np.ndarray]:
        """``(tree, table)`` for registration, possibly without the latest points (see the
        class docstring)."""
        if self._tree is None or self._n_pending > self.rebuild_fraction * len(self._xy):
            self._flush()
        return self._tree, self._table_now()

    def _flush(self) -> None:
        if self._pending:
            n = len(self._pending)
            cuts = [0] + [c for c in self._sealed if c < n]
            groups = [self._pending[a:b] for a, b in zip(cuts, [*cuts[1:], n], strict=True)]
            self._pending, self._sealed = [], []
            self._n_pending = 0
            self._table = None
            for group in groups:
                new = np.vstack(group)
                self._xy = np.vstack([self._xy, new])
                self._tree = cKDTree(self._xy, balanced_tree=False)
                normals = normals_of(new, self._tree, self.normal_neighbours)
                self._n = np.vstack([self._n, normals])
        elif self._tree is None:
            self._tree = cKDTree(self._xy, balanced_tree=False)

    @property
    def points_xy(self) -> np.ndarray:
        """Points (N, 2) in the place frame."""
        self._flush()
        return self._xy

    @property
    def normals_xy(self) -> np.ndarray:
        """Unit normals (N, 2), one per point."""
        self._flush()
        return self._n

    @property
    def table(self) -> np.ndarray:
        """``[x, y, nx, ny]`` (N + 1, 4) of every point, then a row of zeros (the "no partner"
        row a k-d tree query's missing index points at)."""
        self._flush()
        return self._table_now()

    def _table_now(self) -> np.ndarray:
        if self._table is None:
            self._table = np.zeros((len(self._xy) + 1, 4))
            self._table[:-1, :2] = self._xy
            self._table[:-1, 2:] = self._n
        return self._table

    @property
    def tree(self) -> cKDTree:
        self._flush()
        return self._tree

    def within(self, center_xy: np.ndarray, radius_m: float) -> np.ndarray:
        """The points (K, 2) within ``radius_m`` of ``center_xy``."""
        self._flush()
        if not len(self._xy):
            return self._xy
        return self._xy[self.tree.query_ball_point(np.asarray(center_xy, float), radius_m)]

    def distance_field(self, resolution_m: float) -> tuple[np.ndarray, np.ndarray, float]:
        """``(field, origin_xy, resolution)``: distance (m) from each cell to the nearest point,
        for the correlative search; cached until the next ``add``."""
        if self._field is not None and self._field[2] == resolution_m:
            return self._field
        from scipy.ndimage import distance_transform_edt

        xy = self.points_xy
        origin = xy.min(0) - 1.0
        shape = np.ceil((xy.max(0) + 1.0 - origin) / resolution_m).astype(int) + 1
        occ = np.ones(shape, bool)
        ij = np.floor((xy - origin) / resolution_m).astype(int)
        occ[ij[:, 0], ij[:, 1]] = False
        self._field = (distance_transform_edt(occ) * resolution_m, origin, resolution_m)
        return self._field


def _correlative(
    scan_xy: np.ndarray, place: PlaceMap, T0: np.ndarray, c: ScanToMapConfig
) -> np.ndarray:
    """The grid pose around ``T0`` whose points lie nearest the place's (truncated distance)."""
    res = c.search_step_m / 2
    field, origin, res = place.distance_field(res)
    trunc = 2 * c.search_step_m
    score_field = np.minimum(field, trunc)
    n_xy = int(round(c.search_xy_m / c.search_step_m))
    n_th = int(round(c.search_theta_rad / c.search_step_rad))
    offs = np.arange(-n_xy, n_xy + 1) * c.search_step_m
    dx, dy = np.meshgrid(offs, offs, indexing="ij")
    dx, dy = dx.ravel(), dy.ravel()
    best = (math.inf, T0)
    if len(scan_xy) > 90:  # a subsample scores as well and costs less
        scan_xy = scan_xy[:: len(scan_xy) // 90 + 1]
    for th in T0[2] + np.arange(-n_th, n_th + 1) * c.search_step_rad:
        cth, sth = math.cos(th), math.sin(th)
        px = cth * scan_xy[:, 0] - sth * scan_xy[:, 1] + T0[0] - origin[0]
        py = sth * scan_xy[:, 0] + cth * scan_xy[:, 1] + T0[1] - origin[1]
        i = np.floor((px[None, :] + dx[:, None]) / res).astype(int)
        j = np.floor((py[None, :] + dy[:, None]) / res).astype(int)
        inside = (i >= 0) & (j >= 0) & (i < field.shape[0]) & (j < field.shape[1])
        d = np.where(
            inside,
            score_field[np.clip(i, 0, field.shape[0] - 1), np.clip(j, 0, field.shape[1] - 1)],
            trunc,
        )
        cost = d.sum(1)
        k = int(np.argmin(cost))
        if cost[k] < best[0]:
            best = (float(cost[k]), np.array([T0[0] + dx[k], T0[1] + dy[k], th]))
    return best[1]


def register_scan(
    scan_xy: np.ndarray,
    place: PlaceMap,
    T_place_prior: np.ndarray,
    config: ScanToMapConfig = ScanToMapConfig(),
    prior_information: np.ndarray | None = None,
    hold_free_axis: bool = False,
) -> ScanToMapResult:
    """Register scan points (M, 2, scan frame) onto ``place``, from the prior ``T_place_prior``.

    ``prior_information`` (3×3, on [x, y, theta] of the place frame) adds the prior as a
    Gaussian term, e.g. the inverse of the odometry's covariance; None registers on the scan
    alone. ``hold_free_axis``: the scan's information along its weakest translation is removed
    at every step whatever its ratio (a fit the verdict found degenerate, registered again
    with the prior holding that axis). See the module docstring for the steps and the verdict.
    """
    c = config
    src = np.asarray(scan_xy, float).reshape(-1, 2)
    T = np.asarray(T_place_prior, float).copy()
    if len(src) < c.min_points or len(place) < c.min_points:
        return ScanToMapResult(
            REFUSED, T, None, 0.0, math.inf, 0.0, 0, reason="too few points to register"
        )
    T_prior = np.asarray(T_place_prior, float)
    Lp = None if prior_information is None else np.asarray(prior_information, float)
    if hold_free_axis and Lp is None:
        raise ConfigError("register_scan: hold_free_axis needs a prior_information")
    hold = math.inf if hold_free_axis else c.min_information_ratio
    if c.search == "always":
        return _gauss_newton(src, place, _correlative(src, place, T, c), T_prior, Lp, hold, c, True)
    res = _gauss_newton(src, place, T, T_prior, Lp, hold, c, False)
    if c.search == "on-doubt" and (
        not res.accepted or not res.converged or res.inlier_fraction < c.doubt_inlier_fraction
    ):
        T1 = _correlative(src, place, T, c)
        other = _gauss_newton(src, place, T1, T_prior, Lp, hold, c, True)

        def rank(x: ScanToMapResult) -> tuple:
            return (x.accepted, x.converged, x.inlier_fraction)

        if rank(other) > rank(res):
            return other
    return res


def _gauss_newton(
    src: np.ndarray,
    place: PlaceMap,
    T: np.ndarray,
    T_prior: np.ndarray,
    Lp: np.ndarray | None,
    hold_ratio: float,
    c: ScanToMapConfig,
    searched: bool,
) -> ScanToMapResult:
    """Point-to-line Gauss–Newton from ``T``, coarse to fine, then the verdict; with a prior
    the scan's weakest translation is removed where its information ratio is under
    ``hold_ratio``."""
    tree, table = place.matching_view()
    tx, ty, th = (float(v) for v in T)
    # Coarse gates on every coarse_stride-th point (the pose is only roughed in there).
    sub = src[:: c.coarse_stride] if len(src) >= c.coarse_stride * c.min_points else src
    stage_points = [sub] * (len(c.gates_m) - 1) + [src]
    n_map = tree.n
    iterations = 0
    stage = 0
    last = None  # the finest stage's correspondences, for the verdict
    converged = False
    last_step = (math.inf, math.inf, math.inf)
    budget = np.cumsum([c.coarse_iterations] * (len(c.gates_m) - 1) + [c.max_iterations])
    while iterations < budget[-1]:
        gate = c.gates_m[stage]
        iterations += 1
        pts = stage_points[stage]
        sx, sy = pts[:, 0], pts[:, 1]
        moved = np.empty_like(pts)
        J = np.empty((3, len(pts)))
        cth, sth = math.cos(th), math.sin(th)
        rx = cth * sx - sth * sy
        ry = sth * sx + cth * sy
        moved[:, 0] = rx + tx
        moved[:, 1] = ry + ty
        _, idx = tree.query(moved, k=1, distance_upper_bound=gate)
        # Unmatched points index the table's last row: a zero normal, so no residual and
        # no Jacobian, without boolean indexing.
        G = table[idx]
        matched = int(np.count_nonzero(idx < n_map))
        if matched < c.min_points:
            last = None
            break
        nx, ny = G[:, 2], G[:, 3]
        r = nx * (moved[:, 0] - G[:, 0]) + ny * (moved[:, 1] - G[:, 1])
        J[0], J[1] = nx, ny
        J[2] = ny * rx - nx * ry
        w = np.minimum(1.0, c.huber_m / np.maximum(np.abs(r), 1e-12))
        Jw = J * w
        H = Jw @ J.T
        g = Jw @ r
        if Lp is not None:
            # The scan's terms weighed as residuals of σ = point_sigma_m, against the prior's.
            e = np.array([tx, ty, th]) - T_prior
            e[2] = wrap_angle(e[2])
            k = 1.0 / (c.point_sigma_m**2 * c.cov_inflation)
            H, g = _without_degenerate(H, g, hold_ratio)
            H, g = k * H + Lp, k * g + Lp @ e
        dx, dy, dth = _solve3(H, g)
        converged = abs(dx) + abs(dy) < c.converged_m and abs(dth) < c.converged_rad
        finest = stage == len(c.gates_m) - 1
        if finest and not converged and _cycles((dx, dy, dth), last_step, c):
            dx, dy, dth, converged = dx / 2.0, dy / 2.0, dth / 2.0, True
        last_step = (dx, dy, dth)
        tx, ty = tx - dx, ty - dy
        th = (th - dth + math.pi) % (2.0 * math.pi) - math.pi
        if finest:
            last = (idx < n_map, G, rx, ry, r)
            if converged:
                break
        elif converged or iterations >= budget[stage]:
            stage += 1
            last_step = (math.inf, math.inf, math.inf)  # a cycle is one stage's
    T = np.array([tx, ty, th])
    verdict = _verdict(src, last, T, (tree, table), c, iterations, searched)
    return replace(verdict, converged=converged)


def _cycles(step, last_step, c: ScanToMapConfig) -> bool:
    """Whether ``step`` undoes ``last_step`` (their sum within the convergence thresholds) and
    is under the cycle's bounds: the fit oscillates between two poses."""
    (dx, dy, dth), (px, py, pth) = step, last_step
    back = abs(dx + px) + abs(dy + py) < c.converged_m and abs(dth + pth) < c.converged_rad
    return back and abs(dx) + abs(dy) < c.cycle_m and abs(dth) < c.cycle_rad


def _solve3(H: np.ndarray, g: np.ndarray) -> tuple[float, float, float]:
    """``H⁻¹ g`` for a symmetric 3×3 H, in closed form (numpy's solve costs ~20× more at this
    size); least squares when H is singular."""
    (a, b, c), (_, d, e), (_, _, f) = H.tolist()
    g0, g1, g2 = g.tolist()
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    if abs(det) <= 1e-12 * max(abs(a * d * f), 1e-300):
        return tuple(float(v) for v in np.linalg.lstsq(H, g, rcond=None)[0])
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    return (
        (A * g0 + B * g1 + C * g2) / det,
        (B * g0 + D * g1 + E * g2) / det,
        (C * g0 + E * g1 + F * g2) / det,
    )


def _free_axis(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The eigenvalues of a 3×3 information's translation block, ascending, and the projector
    ``I − u uᵀ`` off its weakest translation direction ``u`` (the angle untouched)."""
    w, V = np.linalg.eigh(H[:2, :2])
    u = np.array([V[0, 0], V[1, 0], 0.0])
    return w, np.eye(3) - np.outer(u, u)


def without_free_axis(information: np.ndarray) -> np.ndarray:
    """A scan's information (3×3) without its weakest translation direction: what is left
    there is the normals' noise, not a measurement, so a prior alone must hold it."""
    _, P = _free_axis(information)
    return P @ information @ P


def _without_degenerate(
    H: np.ndarray, g: np.ndarray, min_ratio: float
) -> tuple[np.ndarray, np.ndarray]:
    """H and g with the scan's information along a translation it does not fix removed (a
    corridor's axis), so the prior alone decides there: the normals' noise would otherwise
    lend that direction a spurious, confident pull."""
    w, P = _free_axis(H)
    if w[0] >= min_ratio * max(w[1], 1e-300):
        return H, g
    return P @ H @ P, P @ g


def _direction(v: np.ndarray) -> np.ndarray:
    """A unit direction with one sign (first non-zero component positive), rounded to print."""
    v = np.round(v, 2) + 0.0
    return -v + 0.0 if v[0] < 0 or (v[0] == 0 and v[1] < 0) else v


def _huber_cost(r: np.ndarray, huber_m: float) -> float:
    """Σ ρ(r): r² within ``huber_m``, linear beyond (the weights Gauss–Newton uses)."""
    a = np.abs(r)
    return float(np.where(a <= huber_m, r * r, 2.0 * huber_m * a - huber_m**2).sum())


def _slide_curvature(src, tree, table, T, u_xy, c: ScanToMapConfig) -> float:
    """The cost's curvature along ``u_xy`` (unit, place frame) as the fit slides: the
    smallest over ``slide_steps_m`` of (C(+L) + C(−L) − 2 C(0)) / 2L², C the Huber cost of the
    scan's point-to-line residuals with every correspondence found anew at the finest gate (a
    point left without a partner costs the gate). On the units of JᵀJ: a wall's curvature is
    the same whatever the scale, while the normals' noise along a straight wall adds to JᵀJ
    but not to C once the partners have moved on by a cell."""
    gate = min(c.gates_m)
    n_map = tree.n
    cth, sth = math.cos(T[2]), math.sin(T[2])
    base = np.column_stack(
        [cth * src[:, 0] - sth * src[:, 1] + T[0], sth * src[:, 0] + cth * src[:, 1] + T[1]]
    )

    def cost(d: float) -> float:
        moved = base + d * u_xy
        _, idx = tree.query(moved, k=1, distance_upper_bound=gate)
        G = table[idx]
        r = G[:, 2] * (moved[:, 0] - G[:, 0]) + G[:, 3] * (moved[:, 1] - G[:, 1])
        return _huber_cost(np.where(idx < n_map, r, gate), c.huber_m)

    c0 = cost(0.0)
    return min((cost(L) + cost(-L) - 2.0 * c0) / (2.0 * L * L) for L in c.slide_steps_m)


def _honest_information(H: np.ndarray, src, tree, table, T, c: ScanToMapConfig) -> np.ndarray:
    """``H`` (JᵀJ, place frame) with its curvature along the weakest translation ``u`` lowered
    to the slide's (:func:`_slide_curvature`) where that is lower; kept positive definite (the
    curvature at least what u's coupling to the other two coordinates holds, plus 1e-6 of the
    largest eigenvalue: such a fit is then degenerate by its ratio)."""
    w, V = np.linalg.eigh(H[:2, :2])
    if not c.slide_steps_m or w[0] >= c.slide_below_ratio * max(w[1], 1e-300):
        return H
    u = np.array([V[0, 0], V[1, 0], 0.0])
    P = np.array([[V[0, 1], 0.0], [V[1, 1], 0.0], [0.0, 1.0]])  # the other two coordinates
    Hu = H @ u
    try:
        coupled = float(Hu @ P @ np.linalg.solve(P.T @ H @ P, P.T @ Hu))
    except np.linalg.LinAlgError:
        return H  # singular: the verdict refuses it as such
    k_gn = float(u @ Hu)
    k = min(k_gn, max(_slide_curvature(src, tree, table, T, u[:2], c), coupled + 1e-6 * w[1]))
    return H - (k_gn - k) * np.outer(u, u)


def _verdict(src, last, T, view, c: ScanToMapConfig, iterations, searched) -> ScanToMapResult:
    """Accept or refuse from the finest stage's last correspondences (``ok`` mask, Jacobian
    and residuals of the scan alone, one step before the final pose: the step is converged),
    the information along the weakest axis the slide's (``view``: the place's tree and table;
    :func:`_honest_information`)."""
    gate = min(c.gates_m)
    frac = 0.0 if last is None else float(last[0].mean())

    def refuse(reason, cov=None, rmse=math.inf, ratio=0.0):
        return ScanToMapResult(REFUSED, T, cov, frac, rmse, ratio, iterations, searched, reason)

    if last is None:
        return refuse(f"fewer than {c.min_points} scan points have a partner within the gates")
    ok, G, rx, ry, r = last
    G, r = G[ok], r[ok]
    J = np.column_stack([G[:, 2], G[:, 3], G[:, 3] * rx[ok] - G[:, 2] * ry[ok]])
    rmse = float(np.sqrt(np.mean(r**2)))
    H = _honest_information(J.T @ J, src, *view, T, c)
    wt = np.linalg.eigvalsh(H[:2, :2])
    ratio = float(wt[0] / max(wt[1], 1e-300))
    dof = max(len(r) - 3, 1)
    s2 = max(float(np.sum(r**2)) / dof, 1e-8)
    try:
        cov_world = s2 * np.linalg.inv(H) * c.cov_inflation
    except np.linalg.LinAlgError:
        return refuse("singular information: the scan does not fix the pose", None, rmse, ratio)
    # From [x, y, theta] of the place frame to gtsam's local (scan-frame) tangent.
    cth, sth = math.cos(T[2]), math.sin(T[2])
    A = np.array([[cth, sth, 0.0], [-sth, cth, 0.0], [0.0, 0.0, 1.0]])
    cov = A @ cov_world @ A.T
    if frac < c.min_inlier_fraction:
        return refuse(
            f"inlier fraction {frac:.2f} < {c.min_inlier_fraction} within {gate} m",
            cov,
            rmse,
            ratio,
        )
    if rmse > c.max_rmse_m:
        return refuse(f"inlier rmse {rmse:.3f} m > {c.max_rmse_m} m", cov, rmse, ratio)
    wc, V = np.linalg.eigh(cov_world[:2, :2])
    if ratio < c.min_information_ratio:
        axis = _direction(V[:, -1])
        return refuse(
            f"degenerate: the place does not fix the pose along ({axis[0]:+.2f}, "
            f"{axis[1]:+.2f}) (information ratio {ratio:.4f})",
            cov,
            rmse,
            ratio,
        )
    if math.sqrt(wc[-1]) > c.max_sigma_xy_m or math.sqrt(cov[2, 2]) > c.max_sigma_theta_rad:
        return refuse(
            f"uncertain: σ {math.sqrt(wc[-1]):.3f} m, {math.degrees(math.sqrt(cov[2, 2])):.2f}°",
            cov,
            rmse,
            ratio,
        )
    return ScanToMapResult(ACCEPTED, T, cov, frac, rmse, ratio, iterations, searched)


__all__ = [
    "ACCEPTED",
    "REFUSED",
    "PlaceMap",
    "ScanToMapConfig",
    "SLIDE_STEPS_M",
    "ScanToMapResult",
    "normals_of",
    "register_scan",
    "without_free_axis",
]
