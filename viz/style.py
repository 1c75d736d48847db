"""One look shared by every static figure: colours of materials, corner kinds and paths."""

from __future__ import annotations

MATERIAL_COLOURS = {"wall": "#222222", "glass": "#3b8fd9", "absorber": "#b5651d"}
MATERIAL_STYLES = {"wall": "-", "glass": "--", "absorber": "-."}
PATH_COLOURS = {"true": "#1a9850", "odometry": "#d73027", "estimate": "#4575b4"}
CORNER_COLOURS = {"convex": "#e41a1c", "concave": "#377eb8", "ending": "#ff7f00"}
LASER_COLOUR = "#7b3294"
SONAR_COLOUR = "#41ab5d"
FIGSIZE_IN = (9.0, 6.5)
DPI = 130


def new_figure(figsize=FIGSIZE_IN):
    """A matplotlib figure on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=figsize, dpi=DPI)
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return fig, ax


def save_figure(fig, path) -> None:
    """Save atomically and close."""
    import matplotlib.pyplot as plt

    from diktiometric.results import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, bbox_inches="tight")
    plt.close(fig)


# rerun live views use the same look: the same colours as 8-bit RGB
ROBOT_COLOURS = {"true": PATH_COLOURS["true"], "odometry": PATH_COLOURS["odometry"]}
EDGE_COLOUR = "#444444"


def rgb(hex_colour: str) -> tuple[int, int, int]:
    """'#rrggbb' -> (r, g, b) in 0..255."""
    h = hex_colour.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
