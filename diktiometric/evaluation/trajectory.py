"""Trajectory errors against a reference: ATE and the relative error of consecutive poses.

The two figures 2D SLAM tables publish (Kümmerle et al. 2009, evo's ``evo_ape`` / ``evo_rpe``):

* **ATE** — absolute trajectory error: the RMSE of the position differences (m) after the
  estimate is aligned to the reference by the rigid motion that minimises it (Umeyama's
  closed form, no scale; SE(2) for planar trajectories).
* **Relative error** between consecutive reference poses: for each pair (i, i+1) of paired
  poses, ``E = (Q_i⁻¹ Q_i+1)⁻¹ (P_i⁻¹ P_i+1)`` (Q reference, P estimate); its translation norm
  (m) and rotation angle (degrees), reported as mean ± std. No alignment is needed.

Estimated poses are paired with the reference by timestamp (the nearest estimated stamp within
``max_dt_s``); reference poses with no estimate are left out, and the "consecutive pairs" are
consecutive among the paired poses, as evo does after ``sync.associate_trajectories``. The
test suite checks every figure against evo's own library.

Poses are planar ``[x, y, theta]`` (metres, radians) in any world frame each.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from sensors.errors import ConfigError
from sensors.geometry import wrap_angle

DEFAULT_MAX_DT_S = 0.01  # the reference is keyed by the log's own stamps: pairs match exactly


@dataclass(frozen=True)
class TrajectoryErrors:
    """Errors of an estimated trajectory against a reference (metres, degrees).

    ``n_poses`` reference poses were paired with an estimate, giving ``n_pairs`` consecutive
    pairs for the relative error. ``T_ref_est`` is the SE(2) alignment used for the ATE.
    """

    n_poses: int
    n_pairs: int
    ate_rmse_m: float
    rpe_trans_mean_m: float
    rpe_trans_std_m: float
    rpe_rot_mean_deg: float
    rpe_rot_std_deg: float
    T_ref_est: tuple[float, float, float]

    def as_dict(self) -> dict:
        """Plain-JSON form (the keys of ``summary.json``)."""
        d = asdict(self)
        d["T_ref_est"] = list(self.T_ref_est)
        return d

    def line(self) -> str:
        """One human line, the published tables' way."""
        return (
            f"RPE {self.rpe_trans_mean_m:.3f} ± {self.rpe_trans_std_m:.3f} m, "
            f"{self.rpe_rot_mean_deg:.2f} ± {self.rpe_rot_std_deg:.2f}°, "
            f"ATE {self.ate_rmse_m:.3f} m over {self.n_pairs} pairs"
        )


def associate(
    est_stamps_s: np.ndarray, ref_stamps_s: np.ndarray, max_dt_s: float = DEFAULT_MAX_DT_S
) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i_est, i_ref)`` pairing each reference stamp with the nearest estimated
    stamp within ``max_dt_s`` seconds (each estimate used at most once, reference order kept)."""
    est = np.asarray(est_stamps_s, float).reshape(-1)
    ref = np.asarray(ref_stamps_s, float).reshape(-1)
    if max_dt_s < 0:
        raise ConfigError(f"max_dt_s must be >= 0, got {max_dt_s}")
    if est.size == 0 or ref.size == 0:
        return np.zeros(0, int), np.zeros(0, int)
    order = np.argsort(est, kind="stable")
    s = est[order]
    pos = np.clip(np.searchsorted(s, ref), 1, len(s) - 1) if len(s) > 1 else np.zeros_like(ref)
    pos = np.asarray(pos, int)
    left = np.maximum(pos - 1, 0)
    pick = np.where(np.abs(s[left] - ref) <= np.abs(s[pos] - ref), left, pos)
    ok = np.abs(s[pick] - ref) <= max_dt_s
    i_est = order[pick[ok]]
    i_ref = np.flatnonzero(ok)
    _, first = np.unique(i_est, return_index=True)  # one estimate for one reference pose
    keep = np.sort(first)
    return i_est[keep], i_ref[keep]


def align_se2(est_xy: np.ndarray, ref_xy: np.ndarray) -> np.ndarray:
    """``T_ref_est`` [x, y, theta]: the rigid motion minimising Σ|ref - T est|² (Umeyama, no
    scale, rotation kept proper)."""
    est_xy = np.asarray(est_xy, float).reshape(-1, 2)
    ref_xy = np.asarray(ref_xy, float).reshape(-1, 2)
    mu_e, mu_r = est_xy.mean(0), ref_xy.mean(0)
    H = (ref_xy - mu_r).T @ (est_xy - mu_e)
    U, _, Vt = np.linalg.svd(H)
    S = np.diag([1.0, float(np.sign(np.linalg.det(U @ Vt)) or 1.0)])
    R = U @ S @ Vt
    t = mu_r - R @ mu_e
    return np.array([t[0], t[1], float(np.arctan2(R[1, 0], R[0, 0]))])


def _relative(poses: np.ndarray) -> np.ndarray:
    """T_i_i+1 (N-1, 3) of consecutive poses."""
    a, b = poses[:-1], poses[1:]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[:, 2] - a[:, 2])])


def relative_errors(est_poses: np.ndarray, ref_poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(translation_m (N-1,), rotation_deg (N-1,))`` of ``E = ΔQ⁻¹ ΔP`` over consecutive pairs
    of already paired poses (N, 3) each."""
    dP, dQ = _relative(np.asarray(est_poses, float)), _relative(np.asarray(ref_poses, float))
    # E = dQ^-1 dP: translation R(-θq)(tP - tQ), rotation θP - θQ.
    c, s = np.cos(dQ[:, 2]), np.sin(dQ[:, 2])
    ex = c * (dP[:, 0] - dQ[:, 0]) + s * (dP[:, 1] - dQ[:, 1])
    ey = -s * (dP[:, 0] - dQ[:, 0]) + c * (dP[:, 1] - dQ[:, 1])
    rot = np.abs(np.rad2deg(wrap_angle(dP[:, 2] - dQ[:, 2])))
    return np.hypot(ex, ey), rot


def trajectory_errors(
    est_stamps_s: np.ndarray,
    est_poses: np.ndarray,
    ref_stamps_s: np.ndarray,
    ref_poses: np.ndarray,
    max_dt_s: float = DEFAULT_MAX_DT_S,
) -> TrajectoryErrors:
    """ATE and consecutive-pair relative error of an estimate (stamps (N,), poses (N, 3))
    against a reference (stamps (M,), poses (M, 3)), paired by timestamp."""
    est_poses = np.asarray(est_poses, float).reshape(-1, 3)
    ref_poses = np.asarray(ref_poses, float).reshape(-1, 3)
    i_est, i_ref = associate(est_stamps_s, ref_stamps_s, max_dt_s)
    if len(i_est) < 2:
        raise ConfigError(
            f"only {len(i_est)} reference poses have an estimate within {max_dt_s} s: "
            "nothing to compare (are the stamps of the same clock?)"
        )
    P, Q = est_poses[i_est], ref_poses[i_ref]
    T = align_se2(P[:, :2], Q[:, :2])
    c, s = np.cos(T[2]), np.sin(T[2])
    aligned = P[:, :2] @ np.array([[c, -s], [s, c]]).T + T[:2]
    ate = float(np.sqrt(np.mean(np.sum((aligned - Q[:, :2]) ** 2, axis=1))))
    et, er = relative_errors(P, Q)
    return TrajectoryErrors(
        n_poses=len(i_est),
        n_pairs=len(et),
        ate_rmse_m=ate,
        rpe_trans_mean_m=float(et.mean()),
        rpe_trans_std_m=float(et.std()),
        rpe_rot_mean_deg=float(er.mean()),
        rpe_rot_std_deg=float(er.std()),
        T_ref_est=(float(T[0]), float(T[1]), float(T[2])),
    )


__all__ = [
    "DEFAULT_MAX_DT_S",
    "TrajectoryErrors",
    "align_se2",
    "associate",
    "relative_errors",
    "trajectory_errors",
]
