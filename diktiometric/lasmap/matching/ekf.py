"""The displacement D between two views from corner correspondences: the Ayache–Faugeras EKF.

Ayache and Faugeras estimate a parameter vector ``x`` from *implicit* measurement equations
``f(x, a) = 0`` whose measurement ``a`` is noisy with covariance ``Λ``. Here ``x`` is
``D = T_place_view = [x, y, theta]`` (metres, radians) and one correspondence ``(p, v)`` of a
corner seen at ``p`` in the place frame and at ``v`` in the view frame gives

    f(D; p, v) = p - R(theta) v - t = 0                      (2 equations)

    M = df/dD = -[I | R'(theta) v]      W = df/da Λ df/da^T = Σ_p + R Σ_v R^T.

Each correspondence updates ``(D, P)`` with the EKF of an implicit equation, linearised at the
current estimate: ``K = P M^T (W + M P M^T)^-1``, ``D <- D - K f(D)``, ``P <- (I - K M) P``.
``estimate_displacement`` runs the same filter on all correspondences stacked at once, in
information form, re-linearising a few times (the iterated EKF); stacking is what the sequential
filter gives for a linearised model and is what makes a diffuse prior (P0 = None) well posed.
``estimate_displacement_sequential`` is the literal one-correspondence-at-a-time filter.
"""

from __future__ import annotations

import numpy as np

from sensors.geometry import rot2, wrap_angle

DIFFUSE_SIGMA = 1e3  # metres and radians: a prior that carries no information


def residuals(
    D: np.ndarray, place_xy: np.ndarray, view_xy: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """f(D) (N, 2), M = df/dD (N, 2, 3) and R (2, 2) for corresponding points."""
    R = rot2(D[2])
    c, s = R[0, 0], R[1, 0]
    pred = view_xy @ R.T + D[:2]
    f = place_xy - pred
    M = np.zeros((len(view_xy), 2, 3))
    M[:, 0, 0] = -1.0
    M[:, 1, 1] = -1.0
    # R'(theta) v
    M[:, 0, 2] = -(-s * view_xy[:, 0] - c * view_xy[:, 1])
    M[:, 1, 2] = -(c * view_xy[:, 0] - s * view_xy[:, 1])
    return f, M, R


def measurement_covs(place_cov: np.ndarray, view_cov: np.ndarray, R: np.ndarray) -> np.ndarray:
    """W (N, 2, 2) = Σ_p + R Σ_v R^T."""
    # R Σ R^T written out: einsum over tiny blocks costs more than the arithmetic.
    c, s = R[0, 0], R[1, 0]
    a, b, d = view_cov[:, 0, 0], view_cov[:, 0, 1], view_cov[:, 1, 1]
    W = place_cov.copy()
    W[:, 0, 0] += c * c * a - 2 * c * s * b + s * s * d
    W[:, 1, 1] += s * s * a + 2 * c * s * b + c * c * d
    off = c * s * (a - d) + (c * c - s * s) * b
    W[:, 0, 1] += off
    W[:, 1, 0] += off
    return W


def _inv2(W: np.ndarray) -> np.ndarray:
    """Inverses of a stack of 2×2 matrices (faster than np.linalg.inv for tiny blocks)."""
    a, b, c, d = W[:, 0, 0], W[:, 0, 1], W[:, 1, 0], W[:, 1, 1]
    det = a * d - b * c
    out = np.empty_like(W)
    out[:, 0, 0] = d / det
    out[:, 0, 1] = -b / det
    out[:, 1, 0] = -c / det
    out[:, 1, 1] = a / det
    return out


def information(
    D: np.ndarray,
    place_xy: np.ndarray,
    place_cov: np.ndarray,
    view_xy: np.ndarray,
    view_cov: np.ndarray,
) -> np.ndarray:
    """The 3×3 information about D that the correspondences carry (without any prior)."""
    _, M, R = residuals(D, place_xy, view_xy)
    Winv = _inv2(measurement_covs(place_cov, view_cov, R))
    return np.einsum("nji,njk,nkl->il", M, Winv, M)


def estimate_displacement(
    place_xy: np.ndarray,
    place_cov: np.ndarray,
    view_xy: np.ndarray,
    view_cov: np.ndarray,
    pairs_idx: np.ndarray | list[tuple[int, int]],
    T0: np.ndarray,
    P0: np.ndarray | None = None,
    iterations: int = 5,
) -> tuple[np.ndarray, np.ndarray]:
    """D = T_place_view and its 3×3 covariance from corresponding corners (iterated EKF).

    ``place_xy`` (Np, 2) and ``place_cov`` (Np, 2, 2) are corners in the place frame,
    ``view_xy``/``view_cov`` in the view frame (metres); ``pairs_idx`` rows are
    ``(place index, view index)``. ``T0`` is the initial estimate (the prior mean when ``P0``
    is given, else only the linearisation point: P0 = None is a diffuse prior).
    """
    pairs = np.asarray(pairs_idx, dtype=int).reshape(-1, 2)
    T0 = np.asarray(T0, dtype=float)
    p_xy, p_cov = place_xy[pairs[:, 0]], place_cov[pairs[:, 0]]
    v_xy, v_cov = view_xy[pairs[:, 1]], view_cov[pairs[:, 1]]
    prior_info = (
        np.eye(3) / DIFFUSE_SIGMA**2 if P0 is None else np.linalg.inv(np.asarray(P0, float))
    )
    D = T0.copy()
    info = prior_info
    vx, vy = v_xy[:, 0], v_xy[:, 1]
    # The blocks' entries as flat arrays: W = Σ_p + R Σ_v Rᵀ and its inverse are written out
    # entry by entry below (measurement_covs and _inv2's arithmetic, without the stacks).
    va, vb, vd = v_cov[:, 0, 0], v_cov[:, 0, 1], v_cov[:, 1, 1]
    p00, p01, p10, p11 = p_cov[:, 0, 0], p_cov[:, 0, 1], p_cov[:, 1, 0], p_cov[:, 1, 1]
    for _ in range(iterations):
        R = rot2(D[2])
        c, s = R[0, 0], R[1, 0]
        f = p_xy - (v_xy @ R.T + D[:2])
        # M = -[I | m] with m = R'(theta) v; the stacked sums written out (tiny blocks).
        mx, my = -s * vx - c * vy, c * vx - s * vy
        w00 = p00 + (c * c * va - 2 * c * s * vb + s * s * vd)
        w11 = p11 + (s * s * va + 2 * c * s * vb + c * c * vd)
        off = c * s * (va - vd) + (c * c - s * s) * vb
        w01, w10 = p01 + off, p10 + off
        det = w00 * w11 - w01 * w10
        a, b, d = w11 / det, -w01 / det, w00 / det
        Wm_x, Wm_y = a * mx + b * my, b * mx + d * my
        Wf_x, Wf_y = a * f[:, 0] + b * f[:, 1], b * f[:, 0] + d * f[:, 1]
        H = np.array(
            [
                [a.sum(), b.sum(), Wm_x.sum()],
                [b.sum(), d.sum(), Wm_y.sum()],
                [Wm_x.sum(), Wm_y.sum(), (mx * Wm_x + my * Wm_y).sum()],
            ]
        )
        info = prior_info + H
        dx = D - T0
        dx[2] = wrap_angle(dx[2])
        # Gauss–Newton step of the stacked implicit EKF: f(D + d) ≈ f + M d = 0.
        grad = -np.array([Wf_x.sum(), Wf_y.sum(), (mx * Wf_x + my * Wf_y).sum()])
        step = -np.linalg.solve(info, grad + prior_info @ dx)
        D = D + step
        D[2] = float(wrap_angle(D[2]))
        if np.abs(step).max() < 1e-8:
            break
    cov = np.linalg.inv(info)
    return D, 0.5 * (cov + cov.T)


def estimate_displacement_sequential(
    place_xy: np.ndarray,
    place_cov: np.ndarray,
    view_xy: np.ndarray,
    view_cov: np.ndarray,
    pairs_idx: np.ndarray | list[tuple[int, int]],
    T0: np.ndarray,
    P0: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's filter literally: one correspondence at a time, each linearised at the
    current estimate (Ayache–Faugeras). Same arguments as ``estimate_displacement``."""
    pairs = np.asarray(pairs_idx, dtype=int).reshape(-1, 2)
    D = np.asarray(T0, dtype=float).copy()
    P = np.eye(3) * DIFFUSE_SIGMA**2 if P0 is None else np.asarray(P0, float).copy()
    for ip, iv in pairs:
        f, M, R = residuals(D, place_xy[ip : ip + 1], view_xy[iv : iv + 1])
        W = measurement_covs(place_cov[ip : ip + 1], view_cov[iv : iv + 1], R)[0]
        M = M[0]
        S = W + M @ P @ M.T
        K = P @ M.T @ np.linalg.inv(S)
        D = D - K @ f[0]
        D[2] = float(wrap_angle(D[2]))
        P = (np.eye(3) - K @ M) @ P
        P = 0.5 * (P + P.T)
    return D, P


def mahalanobis2(
    D: np.ndarray,
    P: np.ndarray,
    place_xy: np.ndarray,
    place_cov: np.ndarray,
    view_xy: np.ndarray,
    view_cov: np.ndarray,
) -> np.ndarray:
    """Squared Mahalanobis distances (N,) of candidate correspondences given D ~ (D, P):
    ``f^T (W + M P M^T)^-1 f`` — the gate of the verification step (χ², 2 dof)."""
    f, M, R = residuals(D, place_xy, view_xy)
    S = measurement_covs(place_cov, view_cov, R) + np.einsum("nij,jk,nlk->nil", M, P, M)
    return np.einsum("ni,nij,nj->n", f, _inv2(S), f)
