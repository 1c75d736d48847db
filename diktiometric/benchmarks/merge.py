"""Merge time against the number of corners of the place: the paper's WLS (dense, as written),
the same estimator sparse, and the factor-graph place (iSAM2).

Scene: a place of ``n`` corners along a staircase of orthogonal walls (1 m steps), known to
σ 3 cm each; a local view sees 20 consecutive corners from the middle of it (σ 1 cm, widths
σ 0.1°, consecutive distances σ 1 cm), D known to σ 3 cm / 1°. Every method produces the whole
new extended view: all ``n`` corner estimates and their covariances. Widths enter both as
distances between non-consecutive corners (the paper's form; for the factor graph it keeps
every factor in C++). The WLS is timed at the paper's single linearisation
(``iterations=1``); the factor graph's time is one incremental merge into a place that already
holds the ``n`` corners (iSAM2 update, two relinearisation passes, marginals of every corner).
"""

from __future__ import annotations

import math

import numpy as np

from diktiometric.benchmarks import time_ms
from diktiometric.lasmap.merging import FactorGraphPlace, merge_wls
from diktiometric.lasmap.views import Chain, Corner, CornerKind, InternalRelation, LocalView
from sensors.geometry import inverse, transform_points

SIZES = (50, 200, 1000)
VIEW_CORNERS = 20


def staircase(n: int) -> np.ndarray:
    """(n, 2) corners of a staircase of unit steps: walls alternately along x and y."""
    k = np.arange(n)
    return np.column_stack([(k + 1) // 2, k // 2]).astype(float)


def _widths(xy: np.ndarray) -> np.ndarray:
    w = np.full(len(xy), math.pi / 2)
    w[1::2] = 1.5 * math.pi
    return w


def scene(
    n: int, rng: np.random.Generator
) -> tuple[LocalView, LocalView, list, np.ndarray, np.ndarray]:
    """(place, view, pairs, T_place_view, cov_T) of the benchmark for ``n`` place corners."""
    P = staircase(n)
    w = _widths(P)
    sp, sv, sw, sd = 0.03, 0.01, math.radians(0.1), 0.01
    place = LocalView(
        tuple(
            Corner(
                i, P[i] + rng.normal(0, sp, 2), np.eye(2) * sp**2, CornerKind.CONCAVE, w[i], sw**2
            )
            for i in range(n)
        ),
        (Chain(tuple(range(n))),),
    )
    m = min(VIEW_CORNERS, n)
    first = (n - m) // 2
    seen = list(range(first, first + m))
    T = np.array([P[seen[m // 2], 0] + 0.3, P[seen[m // 2], 1] - 0.3, 0.2])
    L = transform_points(inverse(T), P[seen])
    ids = [1000 + i for i in seen]
    rels = [InternalRelation("width", (ids[j],), float(w[i]), sw**2) for j, i in enumerate(seen)]
    rels += [
        InternalRelation(
            "distance", (ids[j], ids[j + 1]), float(np.linalg.norm(P[i + 1] - P[i])), sd**2
        )
        for j, i in enumerate(seen[:-1])
    ]
    view = LocalView(
        tuple(
            Corner(
                ids[j],
                L[j] + rng.normal(0, sv, 2),
                np.eye(2) * sv**2,
                CornerKind.CONCAVE,
                w[i],
                sw**2,
            )
            for j, i in enumerate(seen)
        ),
        (Chain(tuple(ids)),),
        tuple(rels),
    )
    cov_T = np.diag([0.03**2, 0.03**2, math.radians(1.0) ** 2])
    T_hat = T + rng.multivariate_normal(np.zeros(3), cov_T)
    return place, view, [(i, 1000 + i) for i in seen], T_hat, cov_T


def measure(n: int, repeats: int) -> dict:
    """Timings of the three merges for a place of ``n`` corners."""
    rng = np.random.default_rng(n)
    place, view, pairs, T, cov_T = scene(n, rng)
    warm = 1 if n >= 1000 else 3
    row = {}
    for solver in ("dense", "sparse"):
        row[f"wls_{solver}"] = time_ms(
            lambda s=solver: merge_wls(
                place, view, pairs, T, cov_T, solver=s, iterations=1, width_as="distance"
            ),
            repeats,
            warmup=warm,
        )
    row["wls_default_iterations"] = merge_wls(
        place, view, pairs, T, cov_T, solver="sparse", width_as="distance"
    ).iterations
    fg = FactorGraphPlace.from_extended_view(place)
    counter = iter(range(10**6))
    row["factor_graph"] = time_ms(
        lambda: fg.merge(
            view, pairs, T, view_index=next(counter), cov_T=cov_T, width_as="distance"
        ),
        repeats,
        warmup=warm,
    )
    return row


def run(repeats: int = 3, sizes: tuple[int, ...] = SIZES) -> dict:
    """Median/p90/mean milliseconds per merge for each size and method, and growth ratios."""
    out: dict = {"view_corners": VIEW_CORNERS, "sizes": list(sizes), "by_size": {}}
    for n in sizes:
        out["by_size"][str(n)] = measure(n, repeats)
    methods = ("wls_dense", "wls_sparse", "factor_graph")
    med = {m: [out["by_size"][str(n)][m]["median_ms"] for n in sizes] for m in methods}
    out["median_ms"] = med
    if len(sizes) >= 2:
        growth = sizes[-1] / sizes[-2]
        out[f"growth_{sizes[-2]}_to_{sizes[-1]}"] = {
            "corners": growth,
            **{m: v[-1] / v[-2] for m, v in med.items()},
        }
    faster = [f < d for f, d in zip(med["factor_graph"], med["wls_dense"], strict=True)]
    out["factor_graph_faster_than_dense_from"] = next(
        (n for k, n in enumerate(sizes) if all(faster[k:])), None
    )
    return out
