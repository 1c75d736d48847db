"""Coverage over distance travelled, one curve per label (e.g. exploration strategy), with the
target line and where each curve first reaches it (``explore`` → ``coverage.png``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from viz.style import GOAL_LINE_COLOUR, coverage_colour, new_panels, save_figure

COVERAGE_FIGSIZE_IN = (8.0, 5.0)


def first_reach_m(distance_m: np.ndarray, coverage: np.ndarray, target: float) -> float:
    """The distance [m] at which ``coverage`` first reaches ``target`` (nan: never)."""
    reached = np.flatnonzero(np.asarray(coverage, dtype=float) >= target)
    return float(np.asarray(distance_m, dtype=float)[reached[0]]) if len(reached) else float("nan")


def plot_coverage(
    path: str | Path,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    title: str = "",
    target: float = 0.9,
) -> Path:
    """Coverage (fraction in [0, 1]) over distance travelled [m], one curve per label:
    ``curves[label] = (distance_m (N,), coverage (N,))``; the ``target`` as a horizontal line
    and, per curve, a dotted vertical line where it first reaches the target (the legend gives
    that distance). A PNG of ``COVERAGE_FIGSIZE_IN`` x ``DPI`` pixels."""
    fig, axes = new_panels(1, 1, COVERAGE_FIGSIZE_IN, maps=False)
    ax = axes[0, 0]
    for k, (label, (distance_m, coverage)) in enumerate(curves.items()):
        d = np.asarray(distance_m, dtype=float).reshape(-1)
        c = np.asarray(coverage, dtype=float).reshape(-1)
        if d.shape != c.shape:
            from sensors.errors import ConfigError

            raise ConfigError(
                f"coverage curve {label!r}: {d.size} distances but {c.size} coverage values"
            )
        colour = coverage_colour(label, k)
        reach = first_reach_m(d, c, target)
        where = f"{target:.0%} at {reach:.1f} m" if np.isfinite(reach) else f"never {target:.0%}"
        ax.plot(d, c, "-", color=colour, lw=1.6, label=f"{label} ({where})")
        if np.isfinite(reach):
            ax.axvline(reach, color=colour, lw=0.8, ls=":")
    ax.axhline(target, color=GOAL_LINE_COLOUR, lw=0.9, ls="--", label=f"target {target:.0%}")
    ax.set_xlabel("distance travelled [m]")
    ax.set_ylabel("coverage (fraction)")
    ax.set_ylim(0.0, 1.02)
    ax.set_xlim(left=0.0)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return save_figure(fig, path, tight=False)


__all__ = ["first_reach_m", "plot_coverage"]
