"""Ground-truth visible corners of a simulated world, and corner detection precision/recall.

**True corners.** Every *junction* of laser-visible segments (``wall`` and ``absorber``; the
laser passes through glass) is a candidate: an obstacle vertex, or the end of a segment lying
on another segment (a partition meeting a wall: a T-junction). The segments leaving a junction
cut the plane round it into wedges of free space; each wedge whose angle is not within
``min_turn_rad`` of 180° is a true corner *seen from inside that wedge*. Its kind follows the
rule of :mod:`diktiometric.lasmap.features`, from the obstacle's point of view: **convex** if the
obstacle's interior angle is under 180° (the free-space wedge is over 180°), **concave** if it
is over 180° (a room's corner seen from inside). A polyline's end (one segment) is no corner.

**Visible.** A true corner is visible from a robot pose when all of this holds:

- the robot is inside its wedge and strictly on the front side of both edges' lines (a vertex
  whose edge is seen edge-on or from behind is not detectable);
- the vertex is in line of sight of the laser (nothing laser-visible in between) and within
  ``radius_m`` (6 m) and the laser's range;
- the nominal beams of the scan, cast without noise, hit **each** of its two edges at least
  ``min_points`` times (the fewest points the extractor fits an edge to): a corner whose edge
  is hidden or seen under too few beams cannot be detected from that scan;
- the beam to the vertex meets each edge at no more than ``max_incidence_rad`` (80°) from its
  normal: a surface seen more obliquely is sampled, near the vertex, at ``r·dphi/cos(incidence)``
  (over 5.8 beam spacings), too sparsely to tie it to the vertex; this is the classic limit of
  laser line extraction (the adaptive breakpoint of Borges & Aldon uses the same 10° margin).

A corner that passes the first two tests but has between 1 and ``min_points - 1`` hits on an
edge, or is seen only more obliquely than ``max_incidence_rad``, or lies within ``tolerance_m``
beyond ``radius_m``, is *ambiguous*: a detection that matches it is neither a true nor a false
positive, and it is not counted as missed. This keeps precision and recall fair at the edges
of what a scan can show.

**Matching.** Detected real corners (convex and concave) within ``radius_m`` of the robot are
matched one-to-one, nearest first, to true corners of the same kind within ``tolerance_m``
(0.1 m). Position errors of the matches give the RMSE and, with each detection's covariance,
the NEES (``e^T P^-1 e``, chi-square with 2 degrees of freedom if the covariances are honest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.views import CornerKind, LocalView
from sensors.geometry import inverse, transform_points
from sensors.types import LaserScan
from sensors.world import LASER_MATERIALS, World

_EPS = 1e-6


@dataclass(frozen=True, eq=False)
class TrueCorners:
    """Candidate corners of a world, one row per (junction, wedge), in the world frame.

    ``ray_a`` and ``ray_b`` (M, 2) are unit directions of the wedge's two edges (counter-
    clockwise from a to b through the wedge); ``len_a``, ``len_b`` how far each edge runs to the
    next junction; ``wedge_rad`` the free-space angle of the wedge.
    """

    xy: np.ndarray
    ray_a: np.ndarray
    ray_b: np.ndarray
    len_a: np.ndarray
    len_b: np.ndarray
    wedge_rad: np.ndarray

    @property
    def kinds(self) -> list[CornerKind]:
        return [CornerKind.CONCAVE if w < math.pi else CornerKind.CONVEX for w in self.wedge_rad]

    def __len__(self) -> int:
        return int(self.xy.shape[0])


def true_corners(world: World, min_turn_rad: float = math.radians(15.0)) -> TrueCorners:
    """Every corner of the world's laser-visible segments (see the module's docstring)."""
    mask = world.segment_mask(LASER_MATERIALS)
    a, b = world.seg_a[mask], world.seg_b[mask]
    pts = np.vstack([a, b]) if a.size else np.zeros((0, 2))
    junctions = np.unique(np.round(pts, 9), axis=0)
    rows = {k: [] for k in ("xy", "ray_a", "ray_b", "len_a", "len_b", "wedge")}
    e = b - a
    seg_len = np.linalg.norm(e, axis=1)
    for j in junctions:
        rays = []
        da = np.linalg.norm(a - j, axis=1)
        db = np.linalg.norm(b - j, axis=1)
        # Junction on a segment's interior: distance to the line, parameter inside (0, 1).
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.einsum("ij,ij->i", j - a, e) / (seg_len**2)
            perp = np.abs((j - a)[:, 0] * e[:, 1] - (j - a)[:, 1] * e[:, 0]) / seg_len
        for k in range(a.shape[0]):
            if da[k] < _EPS:
                rays.append(e[k] / seg_len[k])
            elif db[k] < _EPS:
                rays.append(-e[k] / seg_len[k])
            elif perp[k] < _EPS and _EPS < s[k] * seg_len[k] < seg_len[k] - _EPS:
                rays.append(e[k] / seg_len[k])
                rays.append(-e[k] / seg_len[k])
        if len(rays) < 2:
            continue
        ang = np.unique(np.round(np.arctan2([r[1] for r in rays], [r[0] for r in rays]), 9))
        # Merge directions equal up to rounding across -pi / pi.
        if ang.size > 1 and ang[-1] - ang[0] > 2 * math.pi - 1e-8:
            ang = ang[1:]
        if ang.size < 2:
            continue
        for m in range(ang.size):
            a0, a1 = ang[m], ang[(m + 1) % ang.size]
            wedge = (a1 - a0) % (2 * math.pi)
            if abs(wedge - math.pi) < min_turn_rad or wedge < 1e-9:
                continue
            ra = np.array([math.cos(a0), math.sin(a0)])
            rb = np.array([math.cos(a1), math.sin(a1)])
            rows["xy"].append(j)
            rows["ray_a"].append(ra)
            rows["ray_b"].append(rb)
            rows["len_a"].append(_run_to_next(j, ra, junctions))
            rows["len_b"].append(_run_to_next(j, rb, junctions))
            rows["wedge"].append(wedge)
    if not rows["xy"]:
        z = np.zeros((0, 2))
        return TrueCorners(z, z, z, np.zeros(0), np.zeros(0), np.zeros(0))
    return TrueCorners(
        np.array(rows["xy"]),
        np.array(rows["ray_a"]),
        np.array(rows["ray_b"]),
        np.array(rows["len_a"]),
        np.array(rows["len_b"]),
        np.array(rows["wedge"]),
    )


def _run_to_next(j: np.ndarray, ray: np.ndarray, junctions: np.ndarray) -> float:
    d = junctions - j
    along = d @ ray
    perp = np.abs(d[:, 0] * ray[1] - d[:, 1] * ray[0])
    ok = (along > _EPS) & (perp < _EPS)
    return float(along[ok].min()) if ok.any() else math.inf


@dataclass(frozen=True, eq=False)
class VisibleCorners:
    """True corners visible from one pose, in the **robot** frame."""

    xy: np.ndarray  # (K, 2)
    kinds: tuple[CornerKind, ...]
    ambiguous: np.ndarray  # (K,) bool: neither to be found nor a false positive if found
    world_index: np.ndarray  # (K,) row in TrueCorners


def visible_corners(
    world: World,
    truth: TrueCorners,
    T_world_robot: np.ndarray,
    scan: LaserScan,
    radius_m: float = 6.0,
    min_points: int = 5,
    tolerance_m: float = 0.1,
    max_incidence_rad: float = math.radians(80.0),
) -> VisibleCorners:
    """The true corners a scan taken at ``T_world_robot`` can show (module docstring)."""
    empty = VisibleCorners(np.zeros((0, 2)), (), np.zeros(0, bool), np.zeros(0, int))
    if len(truth) == 0:
        return empty
    R = np.asarray(T_world_robot[:2], dtype=float)
    d = R - truth.xy
    dist = np.linalg.norm(d, axis=1)
    # In the wedge: counter-clockwise from ray a, before ray b.
    ang_r = np.arctan2(d[:, 1], d[:, 0])
    ang_a = np.arctan2(truth.ray_a[:, 1], truth.ray_a[:, 0])
    rel = (ang_r - ang_a) % (2 * math.pi)
    inside = (rel > _EPS) & (rel < truth.wedge_rad - _EPS)
    # Front side of both edges: the wedge lies counter-clockwise of a and clockwise of b.
    cross_a = truth.ray_a[:, 0] * d[:, 1] - truth.ray_a[:, 1] * d[:, 0]
    cross_b = truth.ray_b[:, 0] * d[:, 1] - truth.ray_b[:, 1] * d[:, 0]
    front = (cross_a > 1e-3) & (cross_b < -1e-3)
    max_r = min(scan.max_range_m, radius_m + tolerance_m)
    cand = np.flatnonzero(inside & front & (dist <= max_r))
    if cand.size == 0:
        return empty
    los = world.line_of_sight(R, truth.xy[cand], LASER_MATERIALS, tolerance_m=1e-4)
    cand = cand[los]
    if cand.size == 0:
        return empty
    # Noise-free hits of the scan's beams.
    dirs = T_world_robot[2] + np.asarray(T_world_robot[2] * 0 + scan.angles_rad)
    rng, _ = world.cast_rays(R, dirs, LASER_MATERIALS, scan.max_range_m)
    ok = np.isfinite(rng)
    hits = R + rng[ok, None] * np.column_stack([np.cos(dirs[ok]), np.sin(dirs[ok])])
    n_a = _hits_on(hits, truth.xy[cand], truth.ray_a[cand], truth.len_a[cand])
    n_b = _hits_on(hits, truth.xy[cand], truth.ray_b[cand], truth.len_b[cand])
    # Incidence of the beam to the vertex on each edge: past max_incidence_rad from the
    # normal a surface is sampled too sparsely near the vertex to be tied to it.
    u = truth.xy[cand] - R
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    cos_a = np.abs(truth.ray_a[cand, 0] * u[:, 1] - truth.ray_a[cand, 1] * u[:, 0])
    cos_b = np.abs(truth.ray_b[cand, 0] * u[:, 1] - truth.ray_b[cand, 1] * u[:, 0])
    facing = np.minimum(cos_a, cos_b) >= math.cos(max_incidence_rad)
    hit = (n_a >= min_points) & (n_b >= min_points)
    seen = hit & facing
    partly = ~seen & (n_a >= 1) & (n_b >= 1)
    beyond = dist[cand] > radius_m
    keep = seen | partly
    cand, seen, partly, beyond = cand[keep], seen[keep], partly[keep], beyond[keep]
    kinds = truth.kinds
    xy_robot = transform_points(inverse(np.asarray(T_world_robot, float)), truth.xy[cand])
    return VisibleCorners(
        xy_robot, tuple(kinds[i] for i in cand), partly | beyond, cand.astype(int)
    )


def _hits_on(hits: np.ndarray, origin: np.ndarray, ray: np.ndarray, length: np.ndarray):
    """How many hit points (H, 2) lie on each edge ray (K) from origin, up to its length."""
    d = hits[None, :, :] - origin[:, None, :]
    along = np.einsum("khj,kj->kh", d, ray)
    perp = np.abs(d[:, :, 0] * ray[:, None, 1] - d[:, :, 1] * ray[:, None, 0])
    on = (perp < 1e-6) & (along > 1e-6) & (along <= length[:, None] + 1e-6)
    return on.sum(axis=1)


@dataclass
class CornerScore:
    """Counts and errors of corner detection over one or many scans."""

    true_positives: int = 0
    false_positives: int = 0
    false_negatives: int = 0
    ignored: int = 0
    errors_xy: list[np.ndarray] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    by_kind: dict[str, list[int]] = field(default_factory=dict)  # kind -> [tp, fp, fn]

    def add(self, other: CornerScore) -> None:
        self.true_positives += other.true_positives
        self.false_positives += other.false_positives
        self.false_negatives += other.false_negatives
        self.ignored += other.ignored
        self.errors_xy += other.errors_xy
        self.nees += other.nees
        for k, v in other.by_kind.items():
            acc = self.by_kind.setdefault(k, [0, 0, 0])
            for i in range(3):
                acc[i] += v[i]

    @property
    def precision(self) -> float:
        n = self.true_positives + self.false_positives
        return self.true_positives / n if n else float("nan")

    @property
    def recall(self) -> float:
        n = self.true_positives + self.false_negatives
        return self.true_positives / n if n else float("nan")

    @property
    def rmse_m(self) -> float:
        if not self.errors_xy:
            return float("nan")
        e = np.vstack(self.errors_xy)
        return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))

    @property
    def mean_nees(self) -> float:
        return float(np.mean(self.nees)) if self.nees else float("nan")

    def nees_interval(self, confidence: float = 0.95) -> tuple[float, float]:
        """Where the mean of this many chi-square(2) samples lies with that probability."""
        from scipy.stats import chi2

        n = len(self.nees)
        if n == 0:
            return (float("nan"), float("nan"))
        lo = chi2.ppf((1 - confidence) / 2, 2 * n) / n
        hi = chi2.ppf((1 + confidence) / 2, 2 * n) / n
        return (float(lo), float(hi))

    def summary(self) -> dict:
        """Plain JSON figures; a figure that has no samples (no detection, no match) is None."""
        lo, hi = self.nees_interval()

        def num(v: float) -> float | None:
            return None if math.isnan(v) else float(v)

        return {
            "true_positives": self.true_positives,
            "false_positives": self.false_positives,
            "false_negatives": self.false_negatives,
            "ignored_ambiguous": self.ignored,
            "precision": num(self.precision),
            "recall": num(self.recall),
            "position_rmse_m": num(self.rmse_m),
            "mean_nees": num(self.mean_nees),
            "nees_95_interval": [num(lo), num(hi)],
            "nees_consistent": bool(lo <= self.mean_nees <= hi) if self.nees else False,
            "by_kind": {
                k: dict(zip(("tp", "fp", "fn"), v, strict=True)) for k, v in self.by_kind.items()
            },
        }


def score_view(
    view: LocalView, visible: VisibleCorners, radius_m: float = 6.0, tolerance_m: float = 0.1
) -> CornerScore:
    """Match a view's real corners within ``radius_m`` to the visible true corners."""
    score = CornerScore()
    det = [c for c in view.corners if c.is_real and float(np.hypot(*c.xy)) <= radius_m]
    n_t = visible.xy.shape[0]
    pairs = []
    for di, c in enumerate(det):
        if n_t:
            dd = np.linalg.norm(visible.xy - c.xy, axis=1)
            for ti in np.flatnonzero(dd <= tolerance_m):
                if visible.kinds[ti] == c.kind:
                    pairs.append((float(dd[ti]), di, int(ti)))
    pairs.sort()
    used_d, used_t = set(), set()
    for _, di, ti in pairs:
        if di in used_d or ti in used_t:
            continue
        used_d.add(di)
        used_t.add(ti)
        c = det[di]
        if visible.ambiguous[ti]:
            score.ignored += 1
            continue
        e = c.xy - visible.xy[ti]
        score.true_positives += 1
        score.errors_xy.append(e)
        score.nees.append(float(e @ np.linalg.solve(c.cov, e)))
        score.by_kind.setdefault(str(c.kind), [0, 0, 0])[0] += 1
    for di, c in enumerate(det):
        if di not in used_d:
            score.false_positives += 1
            score.by_kind.setdefault(str(c.kind), [0, 0, 0])[1] += 1
    for ti in range(n_t):
        if ti not in used_t and not visible.ambiguous[ti]:
            score.false_negatives += 1
            score.by_kind.setdefault(str(visible.kinds[ti]), [0, 0, 0])[2] += 1
    return score


def evaluate_views(
    world: World,
    poses_world_robot: list[np.ndarray],
    scans: list[LaserScan],
    views: list[LocalView],
    radius_m: float = 6.0,
    tolerance_m: float = 0.1,
    min_points: int = 5,
    max_incidence_rad: float = math.radians(80.0),
) -> CornerScore:
    """Precision, recall, RMSE and NEES of the views of scans taken at known true poses."""
    truth = true_corners(world)
    total = CornerScore()
    for T, scan, view in zip(poses_world_robot, scans, views, strict=True):
        vis = visible_corners(
            world, truth, T, scan, radius_m, min_points, tolerance_m, max_incidence_rad
        )
        total.add(score_view(view, vis, radius_m, tolerance_m))
    return total
