"""Hypothesis generation: which corners of a new view may be which corners of a place.

The search is *constrained seed-and-extend* (hypothesise-and-test in the manner of Grimson's
interpretation tree, cut at depth two):

1. **Unary compatibility** (the tree's node test): a view corner may be a place corner only if
   they are of the same kind and, for real corners, their angular widths agree within a gate
   and so do the lengths of their adjacent edges — exactly where both ends of an edge are real
   corners, as a lower bound where an end is an ending corner (the edge may go on unseen).
2. **Seeds** (the tree's depth-two nodes): pairs of point corners of the view ``(a, b)``
   (real corners, and ending corners where a surface really ends) against pairs of place
   corners ``(p, q)`` that are unary-compatible, keep the internal relation
   ``|a - b| = |p - q|`` within its gate, and whose edges leave both corners the same way
   under the seed's rotation. Each seed fixes one displacement D.
3. **Support** (extension of the branch): every point corner of the view is predicted into the
   place with that D and counted if a compatible place corner lies within a small radius (a
   k-d tree) with its edges leaving alike.
4. **Depth one**, only when no pair seed validates: one point corner and the bearings of its
   edges fix D (``single_seed_hypotheses``).

Why not the full interpretation tree or joint compatibility (JCBB): their cost grows with the
number of corners in the worst case exponentially, and in the rectilinear scenes of buildings
(all corners 90°, many equal distances) the pruning is weak. A depth-two seed fixes D, after
which extension is a nearest-neighbour query: the work is (seeds × view corners × log place
corners), all vectorised; seeds are capped by choosing a few distinctive view pairs (edges
with both ends real first, then long baselines). Seeds that give the same D are merged.
The few best-supported branches then go to the verification of ``matcher.py`` (EKF and
Mahalanobis gating), which is where the paper's one-to-one, consistent hypothesis is decided.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from diktiometric.lasmap.views import CornerKind, EndingReason, LocalView

KIND_CODE = {CornerKind.CONVEX: 0, CornerKind.CONCAVE: 1, CornerKind.ENDING: 2}
# An ending corner whose chain ends at a depth jump is where the surface really ends (the
# boundary turns away from the sensor): a point that other views see at the same place,
# possibly as a convex corner. Other endings (occluded, no echo, field of view) depend on the
# viewpoint: only their edge's line is a feature.
ENDING = KIND_CODE[CornerKind.ENDING]
STABLE_ENDING = 3
STABLE_REASONS = (EndingReason.DEPTH_JUMP,)


@dataclass(frozen=True, eq=False)
class CornerTable:
    """A view's corners as arrays, ready for matching (all in the view's frame, metres).

    ``cov`` includes the configured floor and, for an ending corner, a large variance along
    its edge: an ending corner is the last point seen of an edge, so it says where the edge's
    line is, not where along it the corner lies.
    """

    ids: np.ndarray  # (N,) corner ids
    xy: np.ndarray  # (N, 2)
    cov: np.ndarray  # (N, 2, 2)
    kind: np.ndarray  # (N,) KIND_CODE
    width_rad: np.ndarray  # (N,) nan for ending corners
    width_var: np.ndarray  # (N,)
    edge_len_m: np.ndarray  # (N, 2) lengths of the edges before/after (nan: no edge)
    edge_end_real: np.ndarray  # (N, 2) bool: the other end of that edge is a real corner
    real: np.ndarray  # (N,) bool: both edges seen
    point: np.ndarray  # (N,) bool: a point feature (real, or a stable ending corner)
    dir_rad: np.ndarray  # (N, 2) bearings of the edges leaving the corner (nan: no edge)
    nb_rows: np.ndarray  # (N, 2) rows of the neighbours before/after along the chain, -1: none
    usable: np.ndarray  # (N,) bool: real, or ending with a known edge direction

    def __len__(self) -> int:
        return int(self.ids.shape[0])


def corner_table(
    view: LocalView,
    floor_sigma_m: float,
    ending_along_sigma_m: float,
    width_sigma_rad: float,
    stable_ending_sigma_m: float,
) -> CornerTable:
    """Arrays of a view's corners for matching (cached on the view per parameter set).

    A depth-jump ending whose own σ along its edge is at most ``stable_ending_sigma_m`` is a
    point feature; the Model's along-edge σ says how far the unseen stretch reaches (a wall
    seen at grazing incidence may end anywhere in a long gap)."""
    key = (
        "corner_table",
        floor_sigma_m,
        ending_along_sigma_m,
        width_sigma_rad,
        stable_ending_sigma_m,
    )
    if key in view.derived:
        return view.derived[key]
    corners = view.corners
    n = len(corners)
    ids = np.array([c.id for c in corners], dtype=int)
    xy = view.corners_xy.reshape(n, 2).astype(float)
    cov = view.corner_covs.reshape(n, 2, 2).astype(float) + floor_sigma_m**2 * np.eye(2)
    kind = np.array([KIND_CODE[c.kind] for c in corners], dtype=int)
    real = kind != KIND_CODE[CornerKind.ENDING]
    stable = np.zeros(n, dtype=bool)
    maybe = [
        k
        for k, c in enumerate(corners)
        if c.kind is CornerKind.ENDING and c.ending_reason in STABLE_REASONS
    ]
    if maybe:
        top = np.linalg.eigvalsh(np.stack([corners[k].cov for k in maybe]))[:, -1]
        stable[maybe] = np.sqrt(np.maximum(top, 0.0)) <= stable_ending_sigma_m
    kind[stable] = STABLE_ENDING
    point = real | stable
    width = np.array([c.width_rad for c in corners], dtype=float)
    wvar = np.array([c.width_var for c in corners], dtype=float)
    wvar = np.where(np.isfinite(wvar), wvar, width_sigma_rad**2)
    # Neighbours along the chains, both sides at once: rows (k, side) -> neighbour row j.
    row = {int(cid): k for k, cid in enumerate(ids)}
    nb_rows = np.full((n, 2), -1, dtype=int)
    for k, c in enumerate(corners):
        for side, nb in enumerate(view.neighbours(c.id)):
            if nb is not None:
                nb_rows[k, side] = row.get(nb, -1)
    has = nb_rows >= 0
    j = np.where(has, nb_rows, 0)
    d = xy[j] - xy[:, None, :]
    dir_rad = np.where(has, np.arctan2(d[..., 1], d[..., 0]), np.nan)
    edge_len = np.where(has, np.hypot(d[..., 0], d[..., 1]), np.nan)
    edge_real = has & point[j]
    usable = real | stable
    # An ending corner's edge direction, from its first neighbour along the chain: its
    # covariance is made free along that edge.
    ends = np.flatnonzero(~real & ~stable & has.any(axis=1))
    nb = np.where(has[ends, 0], nb_rows[ends, 0], nb_rows[ends, 1])
    e = xy[ends] - xy[nb]
    norm = np.hypot(e[:, 0], e[:, 1])
    ends, e, norm = ends[norm >= 1e-6], e[norm >= 1e-6], norm[norm >= 1e-6]
    u = e / norm[:, None]
    cov[ends] = cov[ends] + ending_along_sigma_m**2 * (u[:, :, None] * u[:, None, :])
    usable[ends] = True
    table = CornerTable(
        ids, xy, cov, kind, width, wvar, edge_len, edge_real, real, point, dir_rad, nb_rows, usable
    )
    return view.derived.put(key, table)


def directions_agree(
    view: CornerTable,
    place: CornerTable,
    v: np.ndarray,
    p: np.ndarray,
    theta: np.ndarray,
    tol_rad: float,
) -> np.ndarray:
    """(K,) bool: the edges leaving view corner ``v``, turned by ``theta``, leave place corner
    ``p`` the same way (as many as both corners have). This is what tells a wall's two ends,
    or a room's opposite corners, apart: position and kind alone allow a half-turn."""
    vd = view.dir_rad[v] + np.asarray(theta)[..., None]  # (K, 2)
    pd = place.dir_rad[p]
    diff = np.abs((vd[:, :, None] - pd[:, None, :] + np.pi) % (2 * np.pi) - np.pi)  # (K, 2, 2)
    hit = diff <= tol_rad  # nan (a missing edge) is never a hit
    n_hit = hit.any(axis=2).sum(axis=1)
    need = np.minimum(np.isfinite(vd).sum(axis=1), np.isfinite(pd).sum(axis=1))
    return n_hit >= need


def _edge_ok(lv, rv, lp, rp, tol):
    """Edge lengths compatible: equal where both ends are real in both views, else the seen
    part no longer than the complete edge (an unseen continuation only lengthens it).
    A missing edge (nan) is compatible with anything (comparisons with nan are False)."""
    bad_eq = rv & rp & (np.abs(lv - lp) > tol)
    bad_v = ~rv & rp & (lv > lp + tol)  # the view's edge may be cut short, not longer
    bad_p = rv & ~rp & (lp > lv + tol)
    return ~(bad_eq | bad_v | bad_p)


def unary_compatibility(
    view: CornerTable, place: CornerTable, width_gate: float, length_tol_m: float
) -> np.ndarray:
    """(Nv, Np) bool: view corner i may correspond to place corner j."""
    vk, pk = view.kind[:, None], place.kind[None, :]
    same = vk == pk
    # A surface's end seen from one side is a convex corner seen from both.
    same |= ((vk == STABLE_ENDING) & (pk == 0)) | ((vk == 0) & (pk == STABLE_ENDING))
    # A viewpoint-dependent ending lies on its edge's line: it may be any ending of that line.
    same |= ((vk == ENDING) & (pk == STABLE_ENDING)) | ((vk == STABLE_ENDING) & (pk == ENDING))
    C = same & view.usable[:, None] & place.usable[None, :]
    both_real = view.real[:, None] & place.real[None, :]
    dw = np.abs(view.width_rad[:, None] - place.width_rad[None, :])
    tol_w = width_gate * np.sqrt(view.width_var[:, None] + place.width_var[None, :])
    C &= ~both_real | (dw <= tol_w)
    # Adjacent edges, in either order (chains of different views may run either way).
    lv0, lv1 = view.edge_len_m[:, 0, None], view.edge_len_m[:, 1, None]
    rv0, rv1 = view.edge_end_real[:, 0, None], view.edge_end_real[:, 1, None]
    lp0, lp1 = place.edge_len_m[None, :, 0], place.edge_len_m[None, :, 1]
    rp0, rp1 = place.edge_end_real[None, :, 0], place.edge_end_real[None, :, 1]
    straight = _edge_ok(lv0, rv0, lp0, rp0, length_tol_m) & _edge_ok(
        lv1, rv1, lp1, rp1, length_tol_m
    )
    crossed = _edge_ok(lv0, rv0, lp1, rp1, length_tol_m) & _edge_ok(
        lv1, rv1, lp0, rp0, length_tol_m
    )
    C &= ~both_real | straight | crossed
    return C


def choose_seed_pairs(view: CornerTable, min_baseline_m: float, max_pairs: int) -> np.ndarray:
    """(S, 2) row indices of point-feature view corners to seed hypotheses with.

    Edges with both ends real come first (their length is the most distinctive relation and
    both ends are likely seen from the place too), then the longest baselines (they fix the
    rotation best); no corner seeds more than twice so one bad corner cannot spoil them all.
    """
    rows = np.flatnonzero(view.point)
    if rows.size < 2:
        return np.zeros((0, 2), dtype=int)
    a, b = np.triu_indices(rows.size, 1)
    ia, ib = rows[a], rows[b]
    d = np.hypot(*(view.xy[ia] - view.xy[ib]).T)
    keep = d >= min_baseline_m
    ia, ib, d = ia[keep], ib[keep], d[keep]
    adjacent = (view.nb_rows[ia] == ib[:, None]).any(axis=1)
    order = np.lexsort((-d, ~adjacent))
    used: dict[int, int] = {}
    chosen = []
    for k in order:
        x, y = int(ia[k]), int(ib[k])
        if used.get(x, 0) >= 2 or used.get(y, 0) >= 2:
            continue
        chosen.append((x, y))
        used[x] = used.get(x, 0) + 1
        used[y] = used.get(y, 0) + 1
        if len(chosen) >= max_pairs:
            break
    return np.array(chosen, dtype=int).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class Seeds:
    """Hypotheses of depth two: view rows (a, b) ↔ place rows (p, q), each with its D."""

    view_rows: np.ndarray  # (H, 2)
    place_rows: np.ndarray  # (H, 2)
    D: np.ndarray  # (H, 3) T_place_view
    support: np.ndarray  # (H,) corners predicted onto a compatible place corner


def seed_hypotheses(
    view: CornerTable,
    place: CornerTable,
    C: np.ndarray,
    seed_pairs: np.ndarray,
    distance_gate: float,
    support_radius_m: float,
    place_tree: cKDTree | None,
    place_point_rows: np.ndarray,
    direction_tol_rad: float,
) -> Seeds:
    """All seeds of the chosen view pairs, their displacements and their support."""
    empty = Seeds(np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros((0, 3)), np.zeros(0))
    if seed_pairs.size == 0 or place_point_rows.size < 2 or place_tree is None:
        return empty
    pr = place_point_rows
    pxy = place.xy[pr]
    DP = np.hypot(pxy[:, None, 0] - pxy[None, :, 0], pxy[:, None, 1] - pxy[None, :, 1])
    psig2 = 0.5 * np.trace(place.cov[pr], axis1=1, axis2=2)
    vsig2 = 0.5 * np.trace(view.cov, axis1=1, axis2=2)
    a, b = seed_pairs[:, 0], seed_pairs[:, 1]
    dv = np.hypot(*(view.xy[a] - view.xy[b]).T)
    tol = distance_gate * np.sqrt(
        vsig2[a, None, None] + vsig2[b, None, None] + psig2[None, :, None] + psig2[None, None, :]
    )
    Cr = C[:, pr]
    mask = Cr[a][:, :, None] & Cr[b][:, None, :] & (np.abs(DP[None] - dv[:, None, None]) <= tol)
    s, p, q = np.nonzero(mask)
    if s.size == 0:
        return empty
    va, vb = view.xy[a[s]], view.xy[b[s]]
    pa, pb = pxy[p], pxy[q]
    dvec, dpvec = vb - va, pb - pa
    theta = np.arctan2(dpvec[:, 1], dpvec[:, 0]) - np.arctan2(dvec[:, 1], dvec[:, 0])
    theta = (theta + np.pi) % (2 * np.pi) - np.pi
    c, sn = np.cos(theta), np.sin(theta)
    vm, pm = 0.5 * (va + vb), 0.5 * (pa + pb)
    t = pm - np.column_stack([c * vm[:, 0] - sn * vm[:, 1], sn * vm[:, 0] + c * vm[:, 1]])
    D = np.column_stack([t, theta])
    ok = directions_agree(view, place, a[s], pr[p], theta, direction_tol_rad) & directions_agree(
        view, place, b[s], pr[q], theta, direction_tol_rad
    )
    D, s, p, q = D[ok], s[ok], p[ok], q[ok]
    if s.size == 0:
        return empty
    # Merge seeds that agree on D (several seeds of one true hypothesis are common).
    first = _dedupe(D)
    D, s, p, q = D[first], s[first], p[first], q[first]
    return Seeds(
        view_rows=np.column_stack([a[s], b[s]]),
        place_rows=np.column_stack([pr[p], pr[q]]),
        D=D,
        support=_support(view, place, Cr, D, place_tree, pr, support_radius_m, direction_tol_rad),
    )


def _support(view, place, Cr, D, place_tree, pr, radius_m, direction_tol_rad) -> np.ndarray:
    """Predict every point corner of the view into the place with each D; count those that
    fall within ``radius_m`` of a compatible place point corner whose edges leave alike."""
    vr = np.flatnonzero(view.point)
    c, sn = np.cos(D[:, 2]), np.sin(D[:, 2])
    vx, vy = view.xy[vr, 0], view.xy[vr, 1]
    px = c[:, None] * vx[None] - sn[:, None] * vy[None] + D[:, 0, None]
    py = sn[:, None] * vx[None] + c[:, None] * vy[None] + D[:, 1, None]
    dist, idx = place_tree.query(
        np.column_stack([px.ravel(), py.ravel()]), k=1, distance_upper_bound=radius_m
    )
    found = np.isfinite(dist)
    idx = np.where(found, idx, 0)
    vrows = np.tile(vr, D.shape[0])
    ok = found & Cr[vrows, idx]
    ok &= directions_agree(
        view, place, vrows, pr[idx], np.repeat(D[:, 2], vr.size), direction_tol_rad
    )
    return ok.reshape(D.shape[0], vr.size).sum(axis=1).astype(float)


def _dedupe(D: np.ndarray) -> np.ndarray:
    """Indices of the first seed of each cell of D (5 cm, 1°): one test per displacement."""
    cell = np.column_stack(
        [np.round(D[:, 0] / 0.05), np.round(D[:, 1] / 0.05), np.round(D[:, 2] / np.deg2rad(1.0))]
    )
    _, first = np.unique(cell, axis=0, return_index=True)
    return np.sort(first)


def single_seed_hypotheses(
    view: CornerTable,
    place: CornerTable,
    C: np.ndarray,
    support_radius_m: float,
    place_tree: cKDTree | None,
    place_point_rows: np.ndarray,
    direction_tol_rad: float,
) -> Seeds:
    """Depth-one seeds: one point corner and the directions of its edges fix D.

    Used when no pair of shared point corners exists (views with one corner and the rest
    ending corners). ``view_rows[:, 1]`` and ``place_rows[:, 1]`` are -1."""
    empty = Seeds(np.zeros((0, 2), int), np.zeros((0, 2), int), np.zeros((0, 3)), np.zeros(0))
    pr = place_point_rows
    if place_tree is None or pr.size == 0:
        return empty
    Cr = C[:, pr]
    v, k = np.nonzero(Cr & view.point[:, None])
    if v.size == 0:
        return empty
    p = pr[k]
    thetas, vs, ps = [], [], []
    for side_v in (0, 1):
        for side_p in (0, 1):
            th = place.dir_rad[p, side_p] - view.dir_rad[v, side_v]
            ok = np.isfinite(th)
            thetas.append(th[ok])
            vs.append(v[ok])
            ps.append(p[ok])
    theta = (np.concatenate(thetas) + np.pi) % (2 * np.pi) - np.pi
    v, p = np.concatenate(vs), np.concatenate(ps)
    ok = directions_agree(view, place, v, p, theta, direction_tol_rad)
    v, p, theta = v[ok], p[ok], theta[ok]
    if v.size == 0:
        return empty
    c, sn = np.cos(theta), np.sin(theta)
    vx, vy = view.xy[v, 0], view.xy[v, 1]
    t = place.xy[p] - np.column_stack([c * vx - sn * vy, sn * vx + c * vy])
    D = np.column_stack([t, theta])
    first = _dedupe(D)
    D, v, p = D[first], v[first], p[first]
    minus = np.full(v.shape, -1)
    return Seeds(
        view_rows=np.column_stack([v, minus]),
        place_rows=np.column_stack([p, minus]),
        D=D,
        support=_support(view, place, Cr, D, place_tree, pr, support_radius_m, direction_tol_rad),
    )
