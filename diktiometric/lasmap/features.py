"""LASMAP Model: a laser scan becomes a local view of corners (paper, section 2).

The pipeline works in the scan's sensor frame, in metres and radians; the view it returns is in
the robot frame (the same for the simulator; moved by ``scan.T_robot_sensor`` for a laser
mounted off the robot's centre). See docs/features.md for the whole story.

1. **Chains.** Echo points in beam order are split wherever a beam has no echo or two
   consecutive points are further apart than a range-dependent threshold (the adaptive
   breakpoint of Borges & Aldon, 2004: ``r sin(dphi) / sin(lambda - dphi) + 3 sigma_r``).
2. **Edges.** Each chain is cut by split-and-merge (iterative end-point fit, then merging of
   neighbours whose joint total-least-squares fit passes a chi-square test), the cut points are
   moved to the point that fits best, a point at a cut that fits both lines joins neither, a
   few off-line end points are trimmed, and every edge is refitted by total least squares. Each
   line ``(alpha, rho)`` gets the covariance of that estimator under the scan's noise model:
   a point's error is ``range_sigma_m`` along its beam and ``r * angle_sigma_rad`` across it,
   projected onto the line's normal (first-order sandwich formula).
3. **Corners.** Consecutive edges of a chain meet at a corner: the intersection of their lines,
   with the covariance propagated from both lines, and the angular width on the side of free
   space (the side the sensor sees) with variance ``var(alpha_1) + var(alpha_2)``.
   *Convex* (the obstacle's interior angle is under 180°, free-space width over 180°) and
   *concave* (interior over 180°, free-space width under 180°) are from the obstacle's point
   of view; :mod:`diktiometric.evaluation.corners` uses the same definition.
4. **Ending corners.** The two ends of an open chain are ending corners: ``xy`` is the last
   point seen, projected onto its edge's line; the reason is ``field_of_view`` (the scan ends),
   ``no_echo`` (the next beam has no return), ``occluded`` (the next echo is nearer: a nearer
   surface hides the rest) or ``depth_jump`` (the next echo is further: this surface is the
   nearer one and its boundary turns away). Their covariance is the line's across the edge and,
   along it, the point's own noise plus ``gap² / 3``: the edge's visible end lies somewhere in
   the unseen stretch of length ``gap`` up to where the next beam would have met the line
   (capped at ``ending_gap_cap_m``), and ``gap² / 3`` is the mean square of a uniform offset
   over it.

The public entry point is :func:`extract_local_view`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    EndingReason,
    Line,
    LocalView,
    build_local_view,
)
from sensors.errors import ConfigError
from sensors.geometry import rot2
from sensors.types import LaserScan

log = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class FeatureConfig:
    """Tuning of the Model step; lengths in metres, angles in radians.

    ``range_sigma_m`` / ``angle_sigma_rad`` override the scan's own noise figures when set
    (real logs do not carry them); ``split_min_m`` and ``jump_min_m`` are lower bounds of the
    thresholds only, never of the covariances.
    """

    jump_lambda_rad: float = math.radians(10.0)  # Borges–Aldon worst incidence angle
    jump_sigmas: float = 3.0
    jump_min_m: float = 0.05
    split_sigmas: float = 4.0
    split_min_m: float = 0.02
    merge_z: float = 3.09  # one-sided normal quantile of the merge chi-square test (99.9 %)
    min_points: int = 5  # fewest points of an edge
    min_edge_length_m: float = 0.05
    min_turn_rad: float = math.radians(15.0)  # edges meeting at less are one bent edge
    refine_window: int = 3  # how far a cut between two edges may move, in points
    segment_rounds: int = 2  # merge / refine rounds after the split
    ending_gap_cap_m: float = 1.0
    trim_sigmas: float = 3.5  # an edge's end point further off its line is dropped
    trim_max: int = 3  # at most this many points dropped from an edge
    ambiguous_sigmas: float = 3.0  # a point at a cut this close to both lines joins neither
    max_range_m: float | None = None  # None: the scan's max range
    range_sigma_m: float | None = None
    angle_sigma_rad: float | None = None
    relations: str = "all"  # "all" corner pairs, "chain" pairs only, or "none"

    def __post_init__(self) -> None:
        if self.min_points < 3:
            raise ConfigError(f"features: min_points must be >= 3, got {self.min_points}")
        for name in ("jump_lambda_rad", "split_sigmas", "jump_sigmas", "merge_z"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"features: {name} must be positive")
        for name in ("range_sigma_m", "angle_sigma_rad", "max_range_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0 and (v > 0 or name[0] == "a")):
                raise ConfigError(f"features: {name} must be a positive number, got {v}")
        if self.segment_rounds < 1 or self.trim_max < 0 or self.refine_window < 0:
            raise ConfigError("features: segment_rounds >= 1, trim_max >= 0, refine_window >= 0")
        if not 0 < self.jump_lambda_rad < math.pi / 2:
            raise ConfigError("features: jump_lambda_rad must be in (0, pi/2)")
        if self.relations not in ("all", "chain", "none"):
            raise ConfigError(
                f"features: relations must be all, chain or none, not {self.relations!r}"
            )


def _chi2_upper(dof: np.ndarray, z: float) -> np.ndarray:
    """Wilson–Hilferty approximation of the chi-square quantile at normal quantile ``z``."""
    k = np.maximum(np.asarray(dof, dtype=float), 1.0)
    a = 2.0 / (9.0 * k)
    return k * (1.0 - a + z * np.sqrt(a)) ** 3


class _Points:
    """Ordered echo points of one scan with prefix sums for O(1) line fits of any run."""

    def __init__(self, xy: np.ndarray, r: np.ndarray, phi: np.ndarray, var_r, var_a) -> None:
        self.xy = xy
        self.x = np.ascontiguousarray(xy[:, 0])
        self.y = np.ascontiguousarray(xy[:, 1])
        self.r = r
        self.phi = phi
        self.var_r = var_r  # range variance, m²
        self.var_t = var_a * r * r  # across-beam variance, m²
        x, y = xy[:, 0], xy[:, 1]
        cols = np.column_stack(
            [np.ones_like(x), x, y, x * x, x * y, y * y, self.var_r + self.var_t]
        )
        self.S = np.vstack([np.zeros((1, 7)), np.cumsum(cols, axis=0)])

    def fit1(self, i: int, j: int) -> tuple[float, float]:
        """(alpha, rho) of the TLS line of run ``[i, j)``, in plain floats (no array overhead)."""
        n, sx, sy, sxx, sxy, syy, _ = (self.S[j] - self.S[i]).tolist()
        mx, my = sx / n, sy / n
        cxx, cxy, cyy = sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my
        alpha = 0.5 * math.atan2(-2.0 * cxy, cyy - cxx)
        rho = mx * math.cos(alpha) + my * math.sin(alpha)
        if rho < 0:
            return alpha + math.pi, -rho
        return alpha, rho

    def stat1(self, i: int, j: int) -> tuple[float, float, float]:
        """(RSS, n, mean isotropic variance) of the TLS line of run ``[i, j)``."""
        n, sx, sy, sxx, sxy, syy, sv = (self.S[j] - self.S[i]).tolist()
        mx, my = sx / n, sy / n
        cxx, cxy, cyy = sxx / n - mx * mx, sxy / n - mx * my, syy / n - my * my
        lam = 0.5 * (cxx + cyy) - math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
        return max(n * lam, 0.0), n, sv / n

    def fit(self, i: np.ndarray, j: np.ndarray):
        """TLS lines of runs ``[i, j)``: alpha, rho (rho >= 0), RSS, n, mean isotropic var."""
        s = self.S[j] - self.S[i]
        n = s[..., 0]
        mx, my = s[..., 1] / n, s[..., 2] / n
        cxx = s[..., 3] / n - mx * mx
        cxy = s[..., 4] / n - mx * my
        cyy = s[..., 5] / n - my * my
        alpha = 0.5 * np.arctan2(-2.0 * cxy, cyy - cxx)
        rho = mx * np.cos(alpha) + my * np.sin(alpha)
        flip = rho < 0
        rho = np.where(flip, -rho, rho)
        alpha = np.where(flip, alpha + math.pi, alpha)
        lam = 0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
        rss = np.maximum(n * lam, 0.0)
        return alpha, rho, rss, n, s[..., 6] / n


def _chains(
    r: np.ndarray,
    phi: np.ndarray,
    valid: np.ndarray,
    cfg: FeatureConfig,
    sigma_r: float,
    full: bool,
) -> tuple[list[tuple[int, int]], bool, int]:
    """Runs ``[i, j)`` of beams that form chains, counted from beam ``start`` (just after a
    break, so no run wraps round), whether a single chain closes all round, and ``start``."""
    n = r.shape[0]
    dphi = np.abs(np.diff(phi, append=phi[0] + _TWO_PI if full else phi[-1]))
    nxt = np.arange(1, n + 1)
    nxt[-1] = 0
    r_min = np.minimum(r, r[nxt])
    with np.errstate(invalid="ignore"):
        dphi_c = np.minimum(dphi, cfg.jump_lambda_rad * 0.5)
        d_max = r_min * np.sin(dphi_c) / np.sin(cfg.jump_lambda_rad - dphi_c)
        d_max = np.maximum(d_max + cfg.jump_sigmas * sigma_r, cfg.jump_min_m)
        dx = r * np.cos(phi) - r[nxt] * np.cos(phi[nxt])
        dy = r * np.sin(phi) - r[nxt] * np.sin(phi[nxt])
        linked = valid & valid[nxt] & (dx * dx + dy * dy <= d_max * d_max)
    if not full:
        linked[-1] = False
    if linked.all():
        return [(0, n)], True, 0
    # Start after the last break, so that no run wraps round the end of the beams; runs are
    # returned counted from that start.
    breaks = np.flatnonzero(~linked)
    start = int(breaks[-1] + 1) % n if full else 0
    runs = []
    i = 0
    for b in ((breaks - start) % n).tolist() if start else breaks.tolist():
        if valid[(i + start) % n]:
            runs.append((i, b + 1))
        i = b + 1
    return runs, False, start


def _split(P: _Points, thr: np.ndarray, i0: int, i1: int) -> list[int]:
    """Iterative end-point fit of run ``[i0, i1)``: the sorted cut indices inside it."""
    cuts = []
    stack = [(i0, i1)]
    X, Y = P.x, P.y  # contiguous columns: cheaper slices than the (N, 2) array
    while stack:
        i, j = stack.pop()
        if j - i < 3:
            continue
        ax, ay, bx, by = X[i], Y[i], X[j - 1], Y[j - 1]
        dx, dy = bx - ax, by - ay
        L = math.hypot(dx, dy)
        if L < 1e-9:
            dist = np.hypot(X[i:j] - ax, Y[i:j] - ay)
        else:
            dist = np.abs((X[i:j] - ax) * (dy / L) - (Y[i:j] - ay) * (dx / L))
        dist -= thr[i:j]
        k = int(dist.argmax())
        if dist[k] <= 0.0 or k == 0 or k == j - i - 1:
            continue
        c = i + k + 1  # the farthest point closes the first piece; refinement may move it
        cuts.append(c)
        stack.append((i, c))
        stack.append((c, j))
    cuts.sort()
    return cuts


def _merge(P: _Points, bounds: list[int], cfg: FeatureConfig) -> list[int]:
    """Merge neighbouring pieces whose joint TLS fit is consistent with the noise (the best
    pair first, then look again)."""
    z = cfg.merge_z
    while len(bounds) > 2:
        best, best_k = math.inf, -1
        for k in range(len(bounds) - 2):
            rss, n, var = P.stat1(bounds[k], bounds[k + 2])
            dof = max(n - 2.0, 1.0)
            stat = rss / max(var, 1e-18)
            a = 2.0 / (9.0 * dof)
            if stat <= dof * (1.0 - a + z * math.sqrt(a)) ** 3 and stat / dof < best:
                best, best_k = stat / dof, k
        if best_k < 0:
            break
        del bounds[best_k + 1]
    return bounds


def _refine(P: _Points, bounds: list[int], cfg: FeatureConfig) -> list[int]:
    """Move each inner cut to where the two neighbouring lines fit their points best.

    The lines are fitted without the points near the cut (when enough remain), so that a
    point of one surface that went into the other's fit cannot tilt that line towards itself
    and keep its place; each point's misfit is measured in its own noise across each line.
    """
    w = cfg.refine_window
    for k in range(1, len(bounds) - 1):
        lo, c, hi = bounds[k - 1], bounds[k], bounds[k + 1]
        if c - lo < 3 or hi - c < 3:
            continue
        s, e = max(lo + 2, c - w), min(hi - 2, c + w)
        if e <= s:
            continue
        a1, r1 = P.fit1(lo, s) if s - lo >= 3 else P.fit1(lo, c)
        a2, r2 = P.fit1(e, hi) if hi - e >= 3 else P.fit1(c, hi)
        # A handful of points: plain floats beat numpy's per-call overhead.
        ca1, sa1, ca2, sa2 = math.cos(a1), math.sin(a1), math.cos(a2), math.sin(a2)
        d1, d2 = [], []
        for (x, y), phi, vr, vt in zip(
            P.xy[s:e].tolist(),
            P.phi[s:e].tolist(),
            P.var_r[s:e].tolist(),
            P.var_t[s:e].tolist(),
            strict=True,
        ):
            c1 = math.cos(phi - a1) ** 2
            c2 = math.cos(phi - a2) ** 2
            d1.append((x * ca1 + y * sa1 - r1) ** 2 / (vr * c1 + vt * (1.0 - c1)))
            d2.append((x * ca2 + y * sa2 - r2) ** 2 / (vr * c2 + vt * (1.0 - c2)))
        # Cost of cutting before point s+m: the first m points on line 1, the rest on line 2.
        best_m, best_cost = 0, sum(d2)
        cost = best_cost
        for m_, (u1, u2) in enumerate(zip(d1, d2, strict=True), start=1):
            cost += u1 - u2
            if cost < best_cost:
                best_m, best_cost = m_, cost
        bounds[k] = s + best_m
    return bounds


def _line_covs(P: _Points, starts: np.ndarray, ends: np.ndarray, alpha, rho):
    """(K, 2, 2) covariances of (alpha, rho) of TLS fits of runs [starts, ends), and (K,) the
    expected residual sum of squares of each fit under the noise model."""
    lengths = ends - starts
    seg = np.repeat(np.arange(starts.shape[0]), lengths)
    idx = np.concatenate([np.arange(s, e) for s, e in zip(starts, ends, strict=True)])
    ca, sa = np.cos(alpha)[seg], np.sin(alpha)[seg]
    x, y = P.xy[idx, 0], P.xy[idx, 1]
    s_along = -x * sa + y * ca
    cos_in = np.cos(P.phi[idx] - alpha[seg])  # beam direction · line normal
    var_p = P.var_r[idx] * cos_in**2 + P.var_t[idx] * (1.0 - cos_in**2)
    K = starts.shape[0]

    def total(v):
        return np.bincount(seg, weights=v, minlength=K)

    # Sums about the segment's mean along-coordinate, for conditioning.
    n = lengths.astype(float)
    s_mean = total(s_along) / n
    sc = s_along - s_mean[seg]
    A = np.zeros((K, 2, 2))  # normal matrix of (d_alpha, d_rho'), rho' at the mean
    A[:, 0, 0] = total(sc * sc)
    A[:, 1, 1] = n
    B = np.zeros((K, 2, 2))
    B[:, 0, 0] = total(var_p * sc * sc)
    B[:, 0, 1] = B[:, 1, 0] = -total(var_p * sc)
    B[:, 1, 1] = total(var_p)
    Ainv = np.zeros_like(A)
    with np.errstate(divide="ignore"):
        Ainv[:, 0, 0] = 1.0 / A[:, 0, 0]
    Ainv[:, 1, 1] = 1.0 / n
    C = Ainv @ B @ Ainv
    # d rho = d rho' + s_mean d alpha: back from the mean point to the Hessian rho.
    T = np.zeros((K, 2, 2))
    T[:, 0, 0] = 1.0
    T[:, 1, 0] = s_mean
    T[:, 1, 1] = 1.0
    expected_rss = B[:, 1, 1] * (n - 2.0) / n
    return T @ C @ np.transpose(T, (0, 2, 1)), expected_rss


def _intersect(a1, r1, a2, r2):
    """Intersection of two Hessian lines and its 2×2 Jacobians wrt (alpha, rho) of each."""
    c1, s1, c2, s2 = math.cos(a1), math.sin(a1), math.cos(a2), math.sin(a2)
    det = c1 * s2 - s1 * c2
    # Columns of N^-1 for N = [[c1, s1], [c2, s2]].
    u0, u1 = s2 / det, -c2 / det
    v0, v1 = -s1 / det, c1 / det
    px, py = u0 * r1 + v0 * r2, u1 * r1 + v1 * r2
    k1 = -(-s1 * px + c1 * py)
    k2 = -(-s2 * px + c2 * py)
    J1 = np.array([[u0 * k1, u0], [u1 * k1, u1]])
    J2 = np.array([[v0 * k2, v0], [v1 * k2, v1]])
    return np.array([px, py]), J1, J2


def ending_jacobian(alpha: float, xy: np.ndarray) -> np.ndarray:
    """Jacobian wrt (alpha, rho) of a point's projection onto a line, at the projection."""
    n = np.array([math.cos(alpha), math.sin(alpha)])
    t = np.array([-math.sin(alpha), math.cos(alpha)])
    return np.outer(n, [-(t @ xy), 1.0])


def intersection_jacobians(line_a: Line, line_b: Line) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of the intersection of two lines wrt (alpha, rho) of each."""
    _, J1, J2 = _intersect(line_a.alpha_rad, line_a.rho_m, line_b.alpha_rad, line_b.rho_m)
    return J1, J2


def _empty(scan_points: np.ndarray, index: int, stamp_s: float) -> LocalView:
    return LocalView(corners=(), index=index, stamp_s=stamp_s, points_xy=scan_points)


def extract_local_view(
    scan: LaserScan,
    config: FeatureConfig = FeatureConfig(),
    index: int = -1,
    stamp_s: float = float("nan"),
) -> LocalView:
    """The local view of one scan: corners, chains and internal relations in the scan's frame.

    Degenerate scans (no echo, a few points, NaN ranges) give an empty or partial view.
    Corner ids are ``0..N-1`` in chain order.
    """
    cfg = config
    phi_all = np.asarray(scan.angles_rad, dtype=float)
    r_all = np.asarray(scan.ranges_m, dtype=float)
    if phi_all.shape[0] > 1 and not np.all(np.diff(phi_all) > 0):
        # Everything below walks the beams counter-clockwise (that fixes convex vs concave).
        keep = np.isfinite(phi_all)
        order = np.argsort(phi_all[keep], kind="stable")
        phi_all, r_all = phi_all[keep][order], r_all[keep][order]
    max_r = cfg.max_range_m if cfg.max_range_m is not None else scan.max_range_m
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r_all) & np.isfinite(phi_all) & (r_all > 0.0)
        if max_r is not None and math.isfinite(max_r):
            valid &= r_all < max_r * (1.0 - 1e-6)
    n = r_all.shape[0]
    points_all = np.column_stack(
        [
            np.where(valid, r_all, np.nan) * np.cos(phi_all),
            np.where(valid, r_all, np.nan) * np.sin(phi_all),
        ]
    )
    points_xy = points_all[valid]
    if int(valid.sum()) < cfg.min_points or n < cfg.min_points:
        return _empty(points_xy, index, stamp_s)
    sigma_r = cfg.range_sigma_m if cfg.range_sigma_m is not None else scan.range_sigma_m
    sigma_a = cfg.angle_sigma_rad if cfg.angle_sigma_rad is not None else scan.angle_sigma_rad
    sigma_r = float(sigma_r) if math.isfinite(sigma_r) and sigma_r > 0 else 0.01
    sigma_a = float(sigma_a) if math.isfinite(sigma_a) and sigma_a >= 0 else 0.0
    step = abs(float(phi_all[-1] - phi_all[0])) / (n - 1) if n > 1 else 0.0  # mean spacing
    span = float(phi_all[-1] - phi_all[0]) + step
    full = span >= _TWO_PI - 0.5 * step

    r_safe = np.where(valid, r_all, np.inf)
    runs, closed_all, start = _chains(
        np.where(valid, r_all, 0.0), phi_all, valid, cfg, sigma_r, full
    )

    # Beam-ordered arrays starting just after a break, so that no chain wraps; a chain that
    # closes all round needs two turns, to start again at one of its cuts.
    if closed_all:
        order = np.concatenate([np.arange(n), np.arange(n)])
        wrapped = np.arange(2 * n) >= n
    else:
        order = np.concatenate([np.arange(start, n), np.arange(start)])
        wrapped = np.arange(n) >= n - start
    r_o = np.where(valid, r_all, 1.0)[order]
    phi_o = phi_all[order] + np.where(wrapped, _TWO_PI, 0.0)
    xy_o = np.column_stack([r_o * np.cos(phi_o), r_o * np.sin(phi_o)])
    P = _Points(xy_o, r_o, phi_o, np.full(r_o.shape, sigma_r**2), sigma_a**2)
    P.beam = order.tolist()
    thr = np.maximum(cfg.split_sigmas * np.sqrt(sigma_r**2 + (sigma_a * r_o) ** 2), cfg.split_min_m)

    pieces: list[list[tuple[int, int]]] = []  # per chain, the runs [i, j) that are edges
    closed_piece = False  # the only chain goes all round and every piece of it is an edge
    for i0, i1 in runs:
        if i1 - i0 < cfg.min_points:
            continue
        bounds = _segment(P, thr, i0, i1, cfg)
        if closed_all and len(bounds) > 2:
            # A closed chain has no natural start: start again at a cut, so that no edge
            # straddles the arbitrary first beam.
            c = bounds[1]
            bounds = _segment(P, thr, c, c + n, cfg)
        # A piece too small to be an edge breaks its chain (clutter, a mixed reading).
        group: list[tuple[int, int]] = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            if b - a >= cfg.min_points and _length(P, a, b) >= cfg.min_edge_length_m:
                group.append((a, b))
            elif group:
                pieces.append(group)
                group = []
        if group:
            pieces.append(group)
        closed_piece = closed_all and len(pieces) == 1 and len(group) == len(bounds) - 1
    if not pieces:
        return _empty(points_xy, index, stamp_s)

    pieces = [_drop_ambiguous(P, g, cfg) for g in pieces]
    pieces = [[_trim(P, a, b, cfg) for a, b in g] for g in pieces]
    flat = [p for g in pieces for p in g]
    starts = np.array([p[0] for p in flat])
    ends = np.array([p[1] for p in flat])
    alpha, rho, rss, npts, _ = P.fit(starts, ends)
    covs, exp_var = _line_covs(P, starts, ends, alpha, rho)
    # A piece that does not fit a line as well as the noise says (a slightly bent wall, which
    # was merged because its cut was too shallow to be a corner) gets its covariance scaled by
    # its a-posteriori variance factor; a consistent fit keeps the a-priori covariance.
    factor = rss / np.maximum(exp_var, 1e-18)
    bad = factor > _chi2_upper(npts - 2, cfg.merge_z) / np.maximum(npts - 2, 1)
    scale = np.where(bad, factor, 1.0)
    covs = covs * scale[:, None, None]
    lines = [
        Line(a, r, c, int(m))
        for a, r, c, m in zip(alpha.tolist(), rho.tolist(), covs, npts.tolist(), strict=True)
    ]

    # Plain lists: the per-corner code reads single elements, which numpy makes slow.
    beams = _Beams(n, full, r_safe.tolist(), valid.tolist(), phi_all.tolist(), sigma_r, sigma_a)
    builder = _ViewBuilder(P, beams, cfg)
    k = 0
    for g in pieces:
        builder.emit_chains(g, lines[k : k + len(g)], closed_piece)
        k += len(g)
    corners, chains = builder.corners, builder.chains
    T = np.asarray(scan.T_robot_sensor, dtype=float)
    if T.shape == (3,) and np.any(T != 0.0):
        corners, chains, points_xy = _to_robot_frame(T, corners, chains, points_xy)
    return build_local_view(
        corners,
        chains,
        index=index,
        stamp_s=stamp_s,
        points_xy=points_xy,
        relations=cfg.relations,
    )


def _to_robot_frame(T_robot_sensor: np.ndarray, corners, chains, points_xy):
    """Corners, edge lines and points from the sensor frame into the robot frame (a real
    robot's laser sits ahead of its centre). Widths, kinds and relations are unchanged."""
    import dataclasses

    R = rot2(T_robot_sensor[2])
    t = T_robot_sensor[:2]
    out_corners = [dataclasses.replace(k, xy=R @ k.xy + t, cov=R @ k.cov @ R.T) for k in corners]
    out_chains = []
    for ch in chains:
        edges = []
        for e in ch.edges:
            alpha = e.alpha_rad + T_robot_sensor[2]
            n = np.array([math.cos(alpha), math.sin(alpha)])
            tn = np.array([-math.sin(alpha), math.cos(alpha)])
            rho = e.rho_m + float(n @ t)
            J = np.array([[1.0, 0.0], [float(tn @ t), 1.0]])  # d(alpha', rho')/d(alpha, rho)
            if rho < 0:
                alpha, rho = alpha + math.pi, -rho
                J[1] *= -1.0
            edges.append(Line(float(alpha), float(rho), J @ e.cov @ J.T, e.n_points))
        out_chains.append(dataclasses.replace(ch, edges=tuple(edges)))
    return out_corners, out_chains, points_xy @ R.T + t


def _segment(P: _Points, thr: np.ndarray, i0: int, i1: int, cfg: FeatureConfig) -> list[int]:
    """Split-and-merge of run ``[i0, i1)``: the cut indices, ends included."""
    bounds = [i0, *_split(P, thr, i0, i1), i1]
    # Moving a cut changes both neighbours' lines, which may make them mergeable (a cut the
    # end-point fit placed badly): repeat until nothing changes.
    for _ in range(cfg.segment_rounds):
        before = len(bounds)
        bounds = _merge(P, bounds, cfg)
        bounds = _absorb_tiny(P, bounds, cfg.min_points)
        bounds = _refine(P, bounds, cfg)
        bounds = _merge_shallow(P, bounds, cfg)
        if len(bounds) == before or len(bounds) <= 2:
            break  # only cuts moved: another round would place them about the same
    return bounds


def _absorb_tiny(P: _Points, bounds: list[int], min_points: int) -> list[int]:
    """A piece too short to be an edge between two edges whose lines meet right there is a
    corner's few points that the end-point fit cut off on their own: replace it by one cut in
    its middle, for :func:`_refine` to place where the two lines fit best. A short piece away
    from where its neighbours meet (a small surface of its own) is left alone."""
    k = 1
    while k < len(bounds) - 2:
        lo, a, b, hi = bounds[k - 1], bounds[k], bounds[k + 1], bounds[k + 2]
        if b - a < min_points and a - lo >= min_points and hi - b >= min_points:
            a1, r1 = P.fit1(lo, a)
            a2, r2 = P.fit1(b, hi)
            turn = abs((a2 - a1 + math.pi) % _TWO_PI - math.pi)
            if math.radians(5.0) < turn < math.pi - math.radians(5.0):
                p, _, _ = _intersect(a1, r1, a2, r2)
                reach = max(math.hypot(*(P.xy[a - 1] - P.xy[b])), 1e-3)
                if math.hypot(*(P.xy[(a + b) // 2] - p)) <= reach:
                    bounds[k : k + 2] = [(a + b) // 2]
                    continue
        k += 1
    return bounds


def _point_z2(P: _Points, i: int, alpha: float, rho: float) -> float:
    """Squared distance of point i from a line, in units of the point's noise across it."""
    x, y = P.xy[i].tolist()
    d = x * math.cos(alpha) + y * math.sin(alpha) - rho
    c2 = math.cos(P.phi[i] - alpha) ** 2
    return d * d / (P.var_r[i] * c2 + P.var_t[i] * (1.0 - c2))


def _drop_ambiguous(P: _Points, group: list[tuple[int, int]], cfg: FeatureConfig):
    """At a cut between two edges, a point that fits the *other* edge's line too (within
    ``ambiguous_sigmas``) may belong to either surface; giving it to the line it fits best
    would make that line look better than it is, so it is given to neither."""
    if cfg.ambiguous_sigmas <= 0 or len(group) < 2:
        return group
    z2 = cfg.ambiguous_sigmas**2
    out = [list(p) for p in group]
    for k in range(len(out) - 1):
        (a0, a1), (b0, b1) = out[k], out[k + 1]
        if a1 != b0 or a1 - a0 <= cfg.min_points or b1 - b0 <= cfg.min_points:
            continue
        la, lb = P.fit1(a0, a1), P.fit1(b0, b1)
        if _point_z2(P, a1 - 1, *lb) < z2:
            out[k][1] -= 1
        if _point_z2(P, b0, *la) < z2:
            out[k + 1][0] += 1
    return [tuple(p) for p in out]


def _trim(P: _Points, a: int, b: int, cfg: FeatureConfig) -> tuple[int, int]:
    """Drop end points of an edge that lie off its line by more than ``trim_sigmas`` of their
    own noise across it: the beam next to a corner or an occlusion may have hit the other
    surface, and one such point biases a line far beyond its covariance."""
    limit = cfg.trim_sigmas**2
    for _ in range(cfg.trim_max):
        if b - a <= cfg.min_points:
            break
        alpha, rho = P.fit1(a, b)
        ca, sa = math.cos(alpha), math.sin(alpha)
        worst, z2 = None, limit
        for i in (a, b - 1):
            x, y = P.xy[i].tolist()
            d = x * ca + y * sa - rho
            c2 = math.cos(P.phi[i] - alpha) ** 2
            var = P.var_r[i] * c2 + P.var_t[i] * (1.0 - c2)
            if d * d / var > z2:
                worst, z2 = i, d * d / var
        if worst is None:
            break
        if worst == a:
            a += 1
        else:
            b -= 1
    return a, b


def _length(P: _Points, a: int, b: int) -> float:
    d = P.xy[b - 1] - P.xy[a]
    return math.hypot(d[0], d[1])


def _merge_shallow(P: _Points, bounds: list[int], cfg: FeatureConfig) -> list[int]:
    """Merge neighbouring pieces whose lines meet at under ``min_turn_rad``: not a corner."""
    k = 1
    while k < len(bounds) - 1:
        lo, c, hi = bounds[k - 1], bounds[k], bounds[k + 1]
        if c - lo >= 3 and hi - c >= 3:
            a0, _ = P.fit1(lo, c)
            a1, _ = P.fit1(c, hi)
            turn = abs((a1 - a0 + math.pi) % _TWO_PI - math.pi)
            turn = min(turn, math.pi - turn)
            if turn < cfg.min_turn_rad:
                del bounds[k]
                continue
        k += 1
    return bounds


def _turn(line_a: Line, line_b: Line) -> float:
    """Signed turn (radians) from edge a to edge b, walking along the chain: in beam order
    (counter-clockwise round the sensor) with rho >= 0 the walk goes along +t = n rotated +90°,
    so the turn is the signed angle from t_a to t_b, i.e. alpha_b - alpha_a wrapped."""
    return (line_b.alpha_rad - line_a.alpha_rad + math.pi) % _TWO_PI - math.pi


def _corner_between(P, piece_a, piece_b, la: Line, lb: Line, cfg, sigma_r):
    """The real corner joining two consecutive edges, or None if they do not meet there."""
    turn = _turn(la, lb)
    if abs(turn) < cfg.min_turn_rad or abs(turn) > math.pi - cfg.min_turn_rad:
        return None
    p, J1, J2 = _intersect(la.alpha_rad, la.rho_m, lb.alpha_rad, lb.rho_m)
    end_a, start_b = P.xy[piece_a[1] - 1], P.xy[piece_b[0]]
    r = max(math.hypot(*end_a), math.hypot(*start_b))
    step = abs(P.phi[piece_b[0]] - P.phi[piece_a[1] - 1])
    # The corner must lie within reach of both edges' end points: a beam spacing at that range
    # (at the worst incidence the chaining accepts) plus the noise.
    gap = r * math.sin(max(step, 1e-3)) / math.sin(cfg.jump_lambda_rad) + 3.0 * sigma_r + 0.02
    if np.hypot(*(p - end_a)) > gap or np.hypot(*(p - start_b)) > gap:
        return None
    cov = J1 @ la.cov @ J1.T + J2 @ lb.cov @ J2.T
    width = math.pi - turn  # free-space side: concave corners turn towards the sensor
    kind = CornerKind.CONCAVE if width < math.pi else CornerKind.CONVEX
    width_var = float(la.cov[0, 0] + lb.cov[0, 0])
    return dict(xy=p, cov=0.5 * (cov + cov.T), kind=kind, width_rad=width, width_var=width_var)


@dataclass(frozen=True, eq=False)
class _Beams:
    """What the corner code reads of the scan's beams, in beam order as scanned (sensor
    frame): their count, whether they go all round, each beam's range (``inf``: no echo),
    whether it echoed and its bearing (radians), and the noise of a range (metres) and of a
    bearing (radians). Plain lists: single elements are read, which numpy makes slow."""

    n: int
    full: bool
    r_safe: list[float]
    valid: list[bool]
    phi: list[float]
    sigma_r: float
    sigma_a: float


class _ViewBuilder:
    """The corners and chains of one view, emitted run by run of edges from the scan's ordered
    points ``P`` (the pipeline's beam order, starting just after a break) and its beams."""

    def __init__(self, P: _Points, beams: _Beams, cfg: FeatureConfig) -> None:
        self.P = P
        self.beams = beams
        self.cfg = cfg
        self.corners: list[Corner] = []
        self.chains: list[Chain] = []

    def add(self, **kw) -> int:
        cid = len(self.corners)
        self.corners.append(Corner(id=cid, **kw))
        return cid

    def emit_chains(self, group: list[tuple[int, int]], lines: list[Line], closed: bool) -> None:
        """Turn one run of edges into corners and chains; a corner whose intersection lies far
        from its edges' ends (a depth step the chaining did not break) splits the chain."""
        P, cfg, n, sigma_r = self.P, self.cfg, self.beams.n, self.beams.sigma_r
        m = len(group)
        # Decide which consecutive pairs make a real corner.
        joins = []
        for k in range(m - 1 + (1 if closed and m > 1 else 0)):
            a, b = k, (k + 1) % m
            # The join round the end of a closed chain meets its first edge one turn later.
            piece_b = group[b] if b > 0 else (group[0][0] + n, group[0][1] + n)
            joins.append(_corner_between(P, group[a], piece_b, lines[a], lines[b], cfg, sigma_r))
        # Cut the run into chains at failed joins.
        if closed and m > 1 and all(j is not None for j in joins):
            ids = [self.add(**j) for j in joins]
            ids = ids[-1:] + ids[:-1]  # corner k sits at the start of edge k
            self.chains.append(Chain(tuple(ids), tuple(lines), closed=True))
            return
        if closed and m > 1:
            # Rotate so that the run starts just after a failed join.
            f = max(k for k, j in enumerate(joins) if j is None)
            rot = (f + 1) % m
            group = group[rot:] + group[:rot]
            lines = lines[rot:] + lines[:rot]
            joins = joins[rot:] + joins[:rot]
            joins = joins[:-1]
        # Cut the run into open chains at failed joins: edges first..last of each.
        cuts = [k for k, j in enumerate(joins[: m - 1]) if j is None]
        for first, last in zip([0] + [k + 1 for k in cuts], cuts + [m - 1], strict=True):
            self._emit_open(group, lines, joins, first, last)

    def _emit_open(
        self,
        group: list[tuple[int, int]],
        lines: list[Line],
        joins: list[dict | None],
        first: int,
        last: int,
    ) -> None:
        """An open chain of edges ``first..last``: an ending corner, the real corners, another
        ending corner."""
        ids = [self._add_ending(group[first], lines[first], -1)]
        for k in range(first, last):
            ids.append(self.add(**joins[k]))
        ids.append(self._add_ending(group[last], lines[last], +1))
        self.chains.append(Chain(tuple(ids), tuple(lines[first : last + 1]), closed=False))

    def _add_ending(self, piece: tuple[int, int], line: Line, side: int) -> int:
        """The ending corner at the start (side -1) or end (+1) of an edge."""
        P, cfg, beams = self.P, self.cfg, self.beams
        n, phi_all, sigma_r, sigma_a = beams.n, beams.phi, beams.sigma_r, beams.sigma_a
        i = piece[0] if side < 0 else piece[1] - 1
        beam = P.beam[i]
        qx, qy = P.xy[i].tolist()
        ca, sa = math.cos(line.alpha_rad), math.sin(line.alpha_rad)
        off = ca * qx + sa * qy - line.rho_m
        x, y = qx - off * ca, qy - off * sa
        nb = beam + side
        if not beams.full and (nb < 0 or nb >= n):
            reason = EndingReason.FIELD_OF_VIEW
            nb_phi = phi_all[beam] + side * (abs(phi_all[1] - phi_all[0]) if n > 1 else 0.0)
        else:
            nb %= n
            nb_phi = phi_all[nb]
            if not beams.valid[nb]:
                reason = EndingReason.NO_ECHO
            elif beams.r_safe[nb] < beams.r_safe[beam]:
                reason = EndingReason.OCCLUDED
            else:
                reason = EndingReason.DEPTH_JUMP
        # Where the next beam's ray would meet the edge's line: the stretch up to there is
        # unseen.
        ux, uy = math.cos(nb_phi), math.sin(nb_phi)
        denom = ux * ca + uy * sa
        gap = cfg.ending_gap_cap_m
        if denom > 1e-9:
            k = line.rho_m / denom
            gap = min(math.hypot(k * ux - x, k * uy - y), cfg.ending_gap_cap_m)
        # Across the edge: the line's uncertainty at that point (J = n [-(t.xy), 1]); along
        # it: the point's own noise plus the unseen stretch.
        s_along = -sa * x + ca * y
        C = line.cov
        var_across = s_along * s_along * C[0, 0] - 2.0 * s_along * C[0, 1] + C[1, 1]
        cos_in = math.cos(P.phi[i] - line.alpha_rad)
        var_along = (
            sigma_r**2 * (1 - cos_in**2) + (sigma_a * P.r[i]) ** 2 * cos_in**2 + gap * gap / 3.0
        )
        # var_across n nᵀ + var_along t tᵀ (n the line's normal, t its direction), entry by entry.
        cc, cs, ss = ca * ca, ca * sa, sa * sa
        off = var_across * cs + var_along * -cs
        cov = np.array(
            [[var_across * cc + var_along * ss, off], [off, var_across * ss + var_along * cc]]
        )
        xy = np.array([x, y])
        return self.add(xy=xy, cov=cov, kind=CornerKind.ENDING, ending_reason=reason)
