"""Self-location on pairs of views (``diktiometric match-eval`` → ``match-eval.png``): success
rate, false-match rate and median position error per separation band, one bar per method."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viz.style import GOAL_LINE_COLOUR, method_colour, new_panels, save_figure

# the acceptance lines drawn across the panels: success >= 95 %, false matches <= 1 %
SUCCESS_GOAL_PCT = 95.0
FALSE_MATCH_GOAL_PCT = 1.0
PANELS = (
    ("success_rate", 100.0, "success (%)"),
    ("false_match_rate", 100.0, "false matches (%)"),
    ("err_m_median", 100.0, "median error (cm)"),
)


def _value(figures: dict, key: str, scale: float) -> float:
    """A band's figure, NaN (no bar) when the band is empty or the figure undefined."""
    if not figures.get("n") or figures.get(key) is None:
        return float("nan")
    return scale * float(figures[key])


def plot_match_eval(summary: dict, path: str | Path, title: str) -> Path:
    """Bars per separation band and method from a match-eval summary
    (``diktiometric.evaluation.matching.summarise``: ``bands`` [[lo, hi] m, ...] and
    ``methods`` name → ``{"bands": {label: figures}}``), as a PNG."""
    names = list(summary.get("methods", {}))
    bands = [f"{lo:g}–{hi:g}" for lo, hi in summary.get("bands", [])]
    x = np.arange(len(bands))
    w = 0.8 / max(len(names), 1)
    fig, axes = new_panels(1, len(PANELS), (15.0, 4.2), maps=False)
    axes = axes.ravel()
    for k, m in enumerate(names):
        per_band = list(summary["methods"][m]["bands"].values())
        for ax, (key, scale, _) in zip(axes, PANELS, strict=True):
            ax.bar(
                x + k * w,
                [_value(f, key, scale) for f in per_band],
                w,
                color=method_colour(m, k),
                label=m,
            )
    for ax, (_, _, label) in zip(axes, PANELS, strict=True):
        ax.set_xticks(x + 0.4 - w / 2, bands)
        ax.set_xlabel("true separation (m)")
        ax.set_title(label)
        ax.grid(False)
        ax.grid(axis="y", alpha=0.3)
    axes[0].axhline(SUCCESS_GOAL_PCT, color=GOAL_LINE_COLOUR, lw=0.8, ls="--")
    axes[1].axhline(FALSE_MATCH_GOAL_PCT, color=GOAL_LINE_COLOUR, lw=0.8, ls="--")
    if names:
        axes[0].legend(fontsize=8, loc="lower left")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)
