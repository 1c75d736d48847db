"""Merge step B (paper, section 2.2.B): the Markov weighted-least-squares estimate of the corners.

    θ̂ = (ΦᵀV⁻¹Φ)⁻¹ ΦᵀV⁻¹ y,     var[θ̂] = (ΦᵀV⁻¹Φ)⁻¹

θ holds the (x, y) of every corner of the new extended view, in the place frame, in the order of
``MergeTopology.corners``. The rows of ``y = Φθ + v``:

* **external, old extended view**: ``N_i = E_i`` (Φ block ``I``, V block ``cov(E_i)``);
* **external, local view through D**: the paper's rows ``Rᵀ N_i = L_i + Rᵀ t`` with
  ``D = T_place_view = [a, b, θ]`` (``p_place = R(θ) p_view + [a, b]``). Written out,
  ``Rᵀ t = [a cosθ + b sinθ, −a sinθ + b cosθ]``: exactly the paper's ``y`` rows, so the paper's
  D and this project's ``T_place_view`` are the same displacement (no sign flip). The
  uncertainty of D is carried into V: with ``G_i = [−Rᵀ, SᵀRᵀ(N_i − t)]`` (S the 90° rotation),
  ``V_ij = δ_ij cov(L_i) + G_i cov(D) G_jᵀ`` — a dense block coupling every local-view row;
* **internal**: distances between corners of the local view, linearised at the current
  estimate: ``u·(N_b − N_a) = d`` with ``u`` the unit vector from ``N_a`` to ``N_b``; and its
  angular widths, either as angle rows ``g·(N_a, N_b, N_c) = w − φ(θ0) + g·θ0`` (default) or,
  the paper's literal way, as distances between non-consecutive corners (``relations.py``).

Linearisation: the paper takes one step from the starting estimate (``iterations=1``). The
default here iterates (Gauss–Newton: relinearise the internal rows and ``G_i`` at the new
estimate) until the step is under ``tol_m``, at most ``iterations=10``; D stays the matcher's.

Two solvers give the same answer:

* ``"dense"`` — as written: dense Φ, y, V; V⁻¹ applied by whitening with the Cholesky factor of
  V (never an explicit inverse, TECH-NOTES). O(N³); this is what the benchmark calls the paper's.
* ``"sparse"`` — the same linear model with D's error as three extra unknowns under a prior
  ``cov(D)``: eliminating them gives back exactly the dense V (Woodbury), but every block is now
  small, so the whitened Φ is sparse (scipy.sparse, sparse LU of the normal matrix).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from diktiometric.lasmap.merging.common import (
    MergeResult,
    assemble_view,
    check_displacement,
    initial_estimate,
)
from diktiometric.lasmap.merging.relations import (
    DistanceMeasurement,
    WidthMeasurement,
    inner_angle_and_gradient,
    view_distances,
    view_widths,
)
from diktiometric.lasmap.merging.topology import MergeTopology, build_topology
from diktiometric.lasmap.views import LocalView
from sensors.errors import ConfigError
from sensors.geometry import rot2

log = logging.getLogger(__name__)

_S = np.array([[0.0, -1.0], [1.0, 0.0]])


class _Rows:
    """The measurements of one merge, independent of the linearisation point."""

    def __init__(
        self,
        topology: MergeTopology,
        place: LocalView,
        view: LocalView,
        relations: bool,
        place_relations: bool = False,
        width_as: str = "angle",
    ) -> None:
        self.k = len(topology.corners)
        self.e_idx, self.e_xy, self.e_cov = [], [], []
        self.l_idx, self.l_xy, self.l_cov = [], [], []
        for i, mc in enumerate(topology.corners):
            if mc.place_id is not None:
                c = place.corner(mc.place_id)
                self.e_idx.append(i)
                self.e_xy.append(c.xy)
                self.e_cov.append(c.cov)
            if mc.view_id is not None:
                c = view.corner(mc.view_id)
                self.l_idx.append(i)
                self.l_xy.append(c.xy)
                self.l_cov.append(c.cov)
        self.e_xy = np.array(self.e_xy, float).reshape(-1, 2)
        self.e_cov = np.array(self.e_cov, float).reshape(-1, 2, 2)
        self.l_xy = np.array(self.l_xy, float).reshape(-1, 2)
        self.l_cov = np.array(self.l_cov, float).reshape(-1, 2, 2)
        index = topology.index_of()
        as_distance = width_as == "distance"
        sources = []
        if relations:
            sources.append((view, topology.view_measured()))
            if place_relations:
                sources.append((place, topology.place_measured()))
        self.dist: list[DistanceMeasurement] = []
        self.width: list[WidthMeasurement] = []
        for v, to_new in sources:
            self.dist += view_distances(v, to_new, widths=as_distance)
            if not as_distance:
                self.width += view_widths(v, to_new)
        self.d_a = np.array([index[m.a] for m in self.dist], dtype=int)
        self.d_b = np.array([index[m.b] for m in self.dist], dtype=int)
        self.d_val = np.array([m.distance_m for m in self.dist], float)
        self.d_var = np.array([m.var_m2 for m in self.dist], float)
        self.w_abc = np.array(
            [[index[m.a], index[m.b], index[m.c]] for m in self.width], dtype=int
        ).reshape(-1, 3)
        self.w_val = np.array([m.inner_rad for m in self.width], float)
        self.w_var = np.array([m.var_rad2 for m in self.width], float)

    @property
    def n_rows(self) -> int:
        return 2 * len(self.e_idx) + 2 * len(self.l_idx) + len(self.dist) + len(self.width)

    def width_rows(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Linearised angle rows at ``theta``: gradients (n, 3, 2) on (a, b, c) and
        ``y = w − φ(θ0) + g·θ0``."""
        xy = theta.reshape(-1, 2)
        a, b, c = (xy[self.w_abc[:, j]] for j in range(3))
        phi, ga, gb, gc = inner_angle_and_gradient(a, b, c)
        g = np.stack([ga, gb, gc], axis=1)
        y = self.w_val - phi + np.einsum("njk,njk->n", g, np.stack([a, b, c], axis=1))
        return g, y

    def distance_units(self, theta: np.ndarray) -> np.ndarray:
        xy = theta.reshape(-1, 2)
        d = xy[self.d_b] - xy[self.d_a]
        r = np.linalg.norm(d, axis=1, keepdims=True)
        return d / np.where(r > 0, r, 1.0)

    def G(self, theta: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(m, 2, 3) sensitivity of the local-view rows to D's error, at ``theta``."""
        R = rot2(T[2])
        xy = theta.reshape(-1, 2)[self.l_idx] - T[:2]
        col_theta = (_S.T @ R.T @ xy.T).T  # SᵀRᵀ(N_i − t)
        G = np.zeros((len(self.l_idx), 2, 3))
        G[:, :, :2] = -R.T
        G[:, :, 2] = col_theta
        return G


def _dense_system(rows: _Rows, theta: np.ndarray, T: np.ndarray, cov_T: np.ndarray):
    """Φ (N, 2k), y (N,), V (N, N) of the paper, linearised at ``theta``."""
    k, ne, nl, nd = rows.k, len(rows.e_idx), len(rows.l_idx), len(rows.dist)
    N = rows.n_rows
    Phi = np.zeros((N, 2 * k))
    y = np.zeros(N)
    V = np.zeros((N, N))
    r = 0
    for j, i in enumerate(rows.e_idx):
        Phi[r : r + 2, 2 * i : 2 * i + 2] = np.eye(2)
        y[r : r + 2] = rows.e_xy[j]
        V[r : r + 2, r : r + 2] = rows.e_cov[j]
        r += 2
    R = rot2(T[2])
    l0 = r
    for j, i in enumerate(rows.l_idx):
        Phi[r : r + 2, 2 * i : 2 * i + 2] = R.T
        y[r : r + 2] = rows.l_xy[j] + R.T @ T[:2]
        V[r : r + 2, r : r + 2] = rows.l_cov[j]
        r += 2
    if nl:
        G = rows.G(theta, T).reshape(2 * nl, 3)
        V[l0 : l0 + 2 * nl, l0 : l0 + 2 * nl] += G @ cov_T @ G.T
    if nd:
        u = rows.distance_units(theta)
        idx = np.arange(r, r + nd)
        for c in range(2):
            Phi[idx, 2 * rows.d_a + c] -= u[:, c]
            Phi[idx, 2 * rows.d_b + c] += u[:, c]
        y[idx] = rows.d_val  # u·(N_b0 − N_a0) − d0 cancels: y is the measured distance
        V[idx, idx] = rows.d_var
        r += nd
    nw = len(rows.width)
    if nw:
        g, yw = rows.width_rows(theta)
        idx = np.arange(r, r + nw)
        for j in range(3):
            for c in range(2):
                Phi[idx, 2 * rows.w_abc[:, j] + c] += g[:, j, c]
        y[idx] = yw
        V[idx, idx] = rows.w_var
    del ne
    return Phi, y, V


def _solve_dense(rows: _Rows, theta: np.ndarray, T: np.ndarray, cov_T: np.ndarray):
    Phi, y, V = _dense_system(rows, theta, T, cov_T)
    # V⁻¹ by whitening: V = L Lᵀ, Φ_w = L⁻¹Φ, y_w = L⁻¹y (never a dense inverse)
    Lc = sla.cholesky(V, lower=True)
    Phi_w = sla.solve_triangular(Lc, Phi, lower=True)
    y_w = sla.solve_triangular(Lc, y, lower=True)
    H = Phi_w.T @ Phi_w
    cho = sla.cho_factor(H, lower=True)
    theta_new = sla.cho_solve(cho, Phi_w.T @ y_w)
    cov = sla.cho_solve(cho, np.eye(H.shape[0]))
    return theta_new, cov


def _inv_chol_blocks(covs: np.ndarray) -> np.ndarray:
    """(m, 2, 2) whitening blocks W with W cov Wᵀ = I."""
    if len(covs) == 0:
        return np.zeros((0, 2, 2))
    L = np.linalg.cholesky(covs)
    return np.linalg.inv(L)  # 2×2 triangular inverses only


def _solve_sparse(rows: _Rows, theta: np.ndarray, T: np.ndarray, cov_T: np.ndarray):
    k, nl, nd = rows.k, len(rows.l_idx), len(rows.dist)
    with_D = bool(np.any(cov_T != 0))
    nx = 2 * k + (3 if with_D else 0)
    # Triplets block by block, each block's entries in row-major order (the order a matrix
    # assembled row by row would have).
    ri, ci, vals, rhs = [], [], [], []
    r = 0
    pair = np.arange(2)
    # external rows of E: W_i N_i = W_i E_i
    ne = len(rows.e_idx)
    if ne:
        W = _inv_chol_blocks(rows.e_cov)
        e2 = 2 * np.asarray(rows.e_idx)
        ri.append(np.repeat(r + np.arange(2 * ne), 2))
        ci.append(np.tile(e2[:, None] + pair, (1, 2)).reshape(-1))
        vals.append(W.reshape(-1))
        rhs.append(np.matmul(W, rows.e_xy[:, :, None]).reshape(-1))
        r += 2 * ne
    # external rows of L: W_i (Rᵀ N_i + G_i δD) = W_i (L_i + Rᵀ t)
    if nl:
        R = rot2(T[2])
        W = _inv_chol_blocks(rows.l_cov)
        A = np.matmul(W, R.T)  # (nl, 2, 2)
        l2 = 2 * np.asarray(rows.l_idx)
        cols = np.tile(l2[:, None] + pair, (1, 2)).reshape(nl, 2, 2)
        if with_D:
            WG = np.matmul(W, rows.G(theta, T))  # (nl, 2, 3)
            A = np.concatenate([A, WG], axis=2)
            cols = np.concatenate([cols, np.broadcast_to(2 * k + np.arange(3), (nl, 2, 3))], 2)
        ri.append(np.repeat(r + np.arange(2 * nl), A.shape[2]))
        ci.append(cols.reshape(-1))
        vals.append(A.reshape(-1))
        y = rows.l_xy + R.T @ T[:2]
        rhs.append(np.matmul(W, y[:, :, None]).reshape(-1))
        r += 2 * nl
    # internal rows: u·(N_b − N_a)/σ = d/σ
    if nd:
        u = rows.distance_units(theta)
        s = 1.0 / np.sqrt(rows.d_var)
        ri.append(np.repeat(r + np.arange(nd), 4))
        ends = np.stack([2 * rows.d_a, 2 * rows.d_b], axis=1)  # (nd, 2): a then b
        ci.append((ends[:, None, :] + pair[None, :, None]).reshape(-1))  # c, then a/b
        su = u * s[:, None]
        vals.append(np.stack([-u * s[:, None], su], axis=2).reshape(-1))
        rhs.append(rows.d_val * s)
        r += nd
    nw = len(rows.width)
    if nw:
        g, yw = rows.width_rows(theta)
        s = 1.0 / np.sqrt(rows.w_var)
        ri.append(np.repeat(r + np.arange(nw), 6))
        ci.append((2 * rows.w_abc[:, :, None] + pair).reshape(-1))
        vals.append((g * s[:, None, None]).reshape(-1))
        rhs.append(yw * s)
        r += nw
    # D's error: a zero-mean prior with cov(D)
    if with_D:
        WD = np.linalg.inv(np.linalg.cholesky(cov_T))
        a, b = np.nonzero(WD != 0)
        ri.append(r + a)
        ci.append(2 * k + b)
        vals.append(WD[a, b])
        rhs.append(np.zeros(3))
        r += 3
    ri, ci, vals = np.concatenate(ri), np.concatenate(ci), np.concatenate(vals)
    rhs = np.concatenate(rhs) if rhs else np.zeros(0)
    A = sp.csr_matrix((vals, (ri, ci)), shape=(r, nx))
    b = rhs
    H = (A.T @ A).tocsc()
    lu = spla.splu(H)
    x = lu.solve(A.T @ b)
    E = np.zeros((nx, 2 * k))
    E[: 2 * k] = np.eye(2 * k)
    cov = lu.solve(E)[: 2 * k]
    return x[: 2 * k], 0.5 * (cov + cov.T)


def merge_wls(
    place: LocalView,
    view: LocalView,
    pairs: Iterable[tuple[int, int]],
    T_place_view: np.ndarray,
    cov_T: np.ndarray,
    *,
    iterations: int = 10,
    tol_m: float = 1e-9,
    solver: str = "dense",
    relations: bool = True,
    place_relations: bool = False,
    width_as: str = "angle",
) -> MergeResult:
    """Merge a local view into an extended view by the paper's Markov estimator.

    ``place``: the old extended view (place frame); ``view``: the local view (its own frame);
    ``pairs``: ``(place_corner_id, view_corner_id)``; ``T_place_view``: D, ``[a, b, θ]`` (m,
    rad) with ``cov_T`` its 3×3 covariance (may be all zeros for an exactly known D).
    ``iterations=1`` is the paper's single linearisation; the default iterates. ``solver``:
    ``"dense"`` (as written) or ``"sparse"``. ``relations=False`` leaves the internal relations
    out (external relations only). ``place_relations=True`` also uses the old extended view's
    own relations — right only when they have not already shaped its corners (a synthetic
    extended view); in a sequence of merges they have, so the default is False.
    ``width_as``: ``"angle"`` (default) linearises each angular width as an angle row;
    ``"distance"`` is the paper's literal way, a distance between the corner's two neighbours
    by the law of cosines (``relations.py``) — weaker, since that distance also carries the
    uncertainty of the two wall lengths.
    """
    if width_as not in ("angle", "distance"):
        raise ConfigError(f"width_as must be 'angle' or 'distance', got {width_as!r}")
    if solver not in ("dense", "sparse"):
        raise ConfigError(f"WLS solver must be 'dense' or 'sparse', got {solver!r}")
    if iterations < 1:
        raise ConfigError(f"WLS iterations must be at least 1, got {iterations}")
    T, cov_T = check_displacement(T_place_view, cov_T)
    topology = build_topology(place, view, pairs, T)
    if not topology.corners:
        return MergeResult(
            assemble_view(topology, place, view, np.zeros((0, 2)), np.zeros((0, 2, 2))),
            topology,
            f"wls-{solver}",
            0,
        )
    rows = _Rows(topology, place, view, relations, place_relations, width_as)
    theta = initial_estimate(topology, place, view, T).reshape(-1)
    solve = _solve_dense if solver == "dense" else _solve_sparse
    done = 0
    while done < iterations:
        theta_new, cov = solve(rows, theta, T, cov_T)
        done += 1
        step = float(np.max(np.abs(theta_new - theta)))
        theta = theta_new
        if step < tol_m:
            break
    k = rows.k
    blocks = np.stack([cov[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] for i in range(k)])
    new_view = assemble_view(topology, place, view, theta.reshape(-1, 2), blocks)
    return MergeResult(
        new_view,
        topology,
        method=f"wls-{solver}",
        iterations=done,
        cov_place=cov,
        info={"rows": rows.n_rows, "relations": len(rows.dist) + len(rows.width)},
    )
