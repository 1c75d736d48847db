"""Figures of a merged place against the truth: corner position error, the angle at a corner,
the walls' orthogonality, NEES per corner, and time per merge (the merge comparison's metrics).

Figures per method: corner position RMSE (m), angular error of corners (deg: estimated angle
between a corner's two walls against the true one), deviation from orthogonality (deg, over all
pairs of truly orthogonal walls), ANEES per corner (2 DOF) against its 95 % interval, and time
per merge (ms).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from diktiometric.lasmap.views import LocalView

# The three merges compared, in the tables' order.
METHODS = ("classical", "wls", "factor_graph")
FIELDS = ("position_m", "angle_deg", "orthogonality_deg", "nees", "time_ms")


@dataclass(frozen=True)
class Truth:
    """True corners (place frame) keyed like the estimate's corner ids, and the walls."""

    xy: dict[int, np.ndarray]
    walls: tuple[tuple[int, int], ...]  # corner ids joined by a true wall
    triples: tuple[tuple[int, int, int], ...]  # (a, b, c): corner b between walls b-a, b-c


def angle_rad(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """The angle at ``b`` between the rays to ``a`` and ``c``, in [0, pi]."""
    u, v = a - b, c - b
    return math.atan2(abs(u[0] * v[1] - u[1] * v[0]), float(u @ v))


@dataclass
class Errors:
    """Samples of every figure, accumulated over trials for one method."""

    position_m: list[float] = field(default_factory=list)
    angle_deg: list[float] = field(default_factory=list)
    orthogonality_deg: list[float] = field(default_factory=list)
    nees: list[float] = field(default_factory=list)
    time_ms: list[float] = field(default_factory=list)

    def add_view(self, view: LocalView, truth: Truth) -> None:
        ids = {c.id: c for c in view.corners}
        for cid, xy_true in truth.xy.items():
            c = ids.get(cid)
            if c is None:
                continue
            e = c.xy - xy_true
            self.position_m.append(float(np.hypot(*e)))
            self.nees.append(float(e @ np.linalg.solve(c.cov, e)))
        for a, b, cc in truth.triples:
            if a in ids and b in ids and cc in ids:
                est = angle_rad(ids[a].xy, ids[b].xy, ids[cc].xy)
                tru = angle_rad(truth.xy[a], truth.xy[b], truth.xy[cc])
                self.angle_deg.append(math.degrees(abs(est - tru)))
        walls = [(a, b) for a, b in truth.walls if a in ids and b in ids]
        for i in range(len(walls)):
            for j in range(i + 1, len(walls)):
                (a1, b1), (a2, b2) = walls[i], walls[j]
                t1, t2 = truth.xy[b1] - truth.xy[a1], truth.xy[b2] - truth.xy[a2]
                if abs(t1 @ t2) > 1e-6 * np.linalg.norm(t1) * np.linalg.norm(t2):
                    continue  # not truly orthogonal
                e1, e2 = ids[b1].xy - ids[a1].xy, ids[b2].xy - ids[a2].xy
                ang = math.degrees(angle_rad(e1, np.zeros(2), e2))
                self.orthogonality_deg.append(abs(ang - 90.0))

    def extend(self, other: Errors) -> None:
        """Add another set of samples to these."""
        for f in FIELDS:
            getattr(self, f).extend(getattr(other, f))

    def summary(self) -> dict:
        from scipy.stats import chi2

        def stats(x: list[float]) -> dict:
            a = np.asarray(x, float)
            if a.size == 0:
                return {"n": 0, "mean": None, "median": None, "p90": None}
            return {
                "n": int(a.size),
                "mean": float(a.mean()),
                "median": float(np.median(a)),
                "p90": float(np.percentile(a, 90)),
            }

        pos = np.asarray(self.position_m)
        m = len(self.nees)
        anees = float(np.mean(self.nees)) if m else None
        lo, hi = (chi2.ppf([0.025, 0.975], 2 * m) / m).tolist() if m else (None, None)
        return {
            "rmse_m": float(np.sqrt(np.mean(pos**2))) if pos.size else None,
            "position_m": stats(self.position_m),
            "angle_error_deg": stats(self.angle_deg),
            "orthogonality_deg": stats(self.orthogonality_deg),
            "anees": anees,
            "nees_interval_95": [lo, hi],
            "nees_in_interval": bool(lo <= anees <= hi) if m else None,
            "time_per_merge_ms": stats(self.time_ms),
        }


def timed(fn: Callable[[], object]) -> tuple[object, float]:
    """``fn()`` and its wall time [ms]."""
    t0 = time.perf_counter()
    out = fn()
    return out, (time.perf_counter() - t0) * 1e3
