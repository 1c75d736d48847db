"""Scan registration by ICP (the baseline beside the corner matcher): open3d point-to-plane.

Scans are embedded in 3D at z = 0. open3d's own normal estimation gives ±z normals for planar
clouds (point-to-plane then does not move), so the 2D normals are computed here: PCA of each
point's neighbours in the plane (scipy k-d tree), z = 0. open3d is imported only when called.
Registration runs coarse to fine over ``max_correspondence_m`` from the initial estimate T0
(the odometry), projecting back to SE(2) between stages.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from sensors.errors import ConfigError
from sensors.geometry import rot2, transform_points, wrap_angle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class IcpConfig:
    """ICP settings (metres)."""

    max_correspondence_m: tuple[float, ...] = (1.0, 0.5, 0.2, 0.1)  # coarse to fine
    max_iterations: int = 30  # per stage
    normal_neighbours: int = 8  # PCA neighbourhood of a 2D normal
    min_fitness: float = 0.5  # fraction of view points with a partner at the finest stage
    max_rmse_m: float = 0.1  # refuse above this inlier RMSE
    max_sigma_xy_m: float = 0.10  # refuse if the fit leaves D this uncertain
    max_sigma_theta_rad: float = float(np.deg2rad(2.0))
    # Smallest over largest eigenvalue of the translational information: two parallel walls
    # give ~1e-3 (only the normals' noise "constrains" along them), a room ~0.3.
    min_information_ratio: float = 0.02

    def __post_init__(self) -> None:
        if not self.max_correspondence_m or min(self.max_correspondence_m) <= 0:
            raise ConfigError("IcpConfig.max_correspondence_m must be positive distances")
        if self.normal_neighbours < 3:
            raise ConfigError("IcpConfig.normal_neighbours must be >= 3")


@dataclass(frozen=True)
class IcpResult:
    """``T_place_view`` [x, y, theta] registering the view's points onto the place's."""

    status: str  # "matched" | "refused"
    T_place_view: np.ndarray | None
    cov: np.ndarray | None
    fitness: float  # fraction of view points with a partner within the finest distance
    rmse_m: float
    reason: str = ""

    @property
    def matched(self) -> bool:
        return self.status == "matched"

    @classmethod
    def refused(cls, fitness: float, rmse_m: float, reason: str) -> IcpResult:
        return cls("refused", None, None, fitness, rmse_m, reason)


def normals_2d(points_xy: np.ndarray, k: int) -> np.ndarray:
    """Unit normals (N, 2) of a 2D point set: the least-variance direction of each point's
    ``k`` nearest neighbours."""
    n = points_xy.shape[0]
    if n < 3:
        return np.tile([1.0, 0.0], (n, 1))
    k = min(k, n)
    _, idx = cKDTree(points_xy).query(points_xy, k=k)
    return neighbourhood_normals(points_xy[idx])


def neighbourhood_normals(nb_xy: np.ndarray) -> np.ndarray:
    """Unit normals (N, 2) of neighbourhoods ``(N, k, 2)``: each one's least-variance
    direction."""
    d = nb_xy - nb_xy.mean(axis=1, keepdims=True)
    cxx = (d[..., 0] ** 2).mean(1)
    cyy = (d[..., 1] ** 2).mean(1)
    cxy = (d[..., 0] * d[..., 1]).mean(1)
    # Direction of the smallest eigenvalue of [[cxx, cxy], [cxy, cyy]], in closed form.
    phi = 0.5 * np.arctan2(2 * cxy, cxx - cyy) + 0.5 * np.pi
    return np.column_stack([np.cos(phi), np.sin(phi)])


def _to_se2(T4: np.ndarray) -> np.ndarray:
    return np.array([T4[0, 3], T4[1, 3], float(np.arctan2(T4[1, 0], T4[0, 0]))])


def _to_4x4(T: np.ndarray) -> np.ndarray:
    M = np.eye(4)
    M[:2, :2] = rot2(T[2])
    M[:2, 3] = T[:2]
    return M


def _cloud(o3d, xy: np.ndarray, normals: np.ndarray | None = None):
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.column_stack([xy, np.zeros(len(xy))]))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.column_stack([normals, np.zeros(len(xy))]))
    return pc


def _point_to_plane_cov(
    T: np.ndarray, view_xy: np.ndarray, place_xy: np.ndarray, place_n: np.ndarray, gate_m: float
) -> tuple[np.ndarray | None, float, float]:
    """Covariance of D from the final point-to-plane fit (σ² from the residuals), fitness and
    inlier RMSE."""
    pred = transform_points(T, view_xy)
    dist, idx = cKDTree(place_xy).query(pred, k=1, distance_upper_bound=gate_m)
    ok = np.isfinite(dist)
    if ok.sum() < 3:
        return None, float(ok.mean()) if len(ok) else 0.0, float("inf")
    n = place_n[idx[ok]]
    r = np.einsum("ij,ij->i", pred[ok] - place_xy[idx[ok]], n)
    c, s = np.cos(T[2]), np.sin(T[2])
    v = view_xy[ok]
    dR_v = np.column_stack([-s * v[:, 0] - c * v[:, 1], c * v[:, 0] - s * v[:, 1]])
    J = np.column_stack([n, np.einsum("ij,ij->i", n, dR_v)])
    sigma2 = max(float(np.mean(r**2)), 1e-8)
    info = J.T @ J / sigma2
    cov = np.linalg.pinv(info) if np.linalg.eigvalsh(info)[0] > 1e-9 else None
    return cov, float(ok.mean()), float(np.sqrt(np.mean(dist[ok] ** 2)))


def icp_register(
    points_view_xy: np.ndarray,
    points_place_xy: np.ndarray,
    T0: np.ndarray,
    config: IcpConfig = IcpConfig(),
) -> IcpResult:
    """Register view points (M, 2, view frame) onto place points (N, 2, place frame), starting
    from ``T0`` = T_place_view [x, y, theta]; point-to-plane ICP with 2D normals."""
    view_xy = np.asarray(points_view_xy, float).reshape(-1, 2)
    place_xy = np.asarray(points_place_xy, float).reshape(-1, 2)
    if len(view_xy) < 3 or len(place_xy) < 3:
        return IcpResult.refused(0.0, float("inf"), "fewer than 3 points")
    try:
        import open3d as o3d
    except ImportError as exc:  # pragma: no cover - depends on the machine
        raise ConfigError(
            f"open3d cannot be imported ({exc}); it needs the system library libusb-1.0-0"
        ) from exc
    place_n = normals_2d(place_xy, config.normal_neighbours)
    source, target = _cloud(o3d, view_xy), _cloud(o3d, place_xy, place_n)
    T = np.asarray(T0, float).copy()
    reg = o3d.pipelines.registration
    estimator = reg.TransformationEstimationPointToPlane()
    criteria = reg.ICPConvergenceCriteria(max_iteration=config.max_iterations)
    for dmax in config.max_correspondence_m:
        res = reg.registration_icp(source, target, dmax, _to_4x4(T), estimator, criteria)
        # The plane problem leaves z, roll and pitch free: keep only the SE(2) part.
        T = _to_se2(np.asarray(res.transformation))
        T[2] = float(wrap_angle(T[2]))
    gate = min(config.max_correspondence_m)
    cov, fitness, rmse = _point_to_plane_cov(T, view_xy, place_xy, place_n, gate)
    if fitness < config.min_fitness:
        return IcpResult.refused(fitness, rmse, f"fitness {fitness:.2f} too low")
    if rmse > config.max_rmse_m:
        return IcpResult.refused(fitness, rmse, f"rmse {rmse:.3f} m too high")
    if cov is None:
        return IcpResult.refused(fitness, rmse, "degenerate geometry")
    w, V = np.linalg.eigh(cov[:2, :2])
    if w[0] / max(w[-1], 1e-300) < config.min_information_ratio:
        return IcpResult.refused(
            fitness,
            rmse,
            f"the scans cannot fix D along ({V[0, -1]:+.2f}, {V[1, -1]:+.2f}): information "
            f"ratio {w[0] / w[-1]:.3f}",
        )
    if np.sqrt(w[-1]) > config.max_sigma_xy_m or np.sqrt(cov[2, 2]) > config.max_sigma_theta_rad:
        return IcpResult.refused(
            fitness,
            rmse,
            f"the scans cannot fix D: σ {np.sqrt(w[-1]):.2f} m along "
            f"({V[0, -1]:+.2f}, {V[1, -1]:+.2f})",
        )
    return IcpResult("matched", T, cov, fitness, rmse)
