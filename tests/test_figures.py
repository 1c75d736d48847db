"""The static figures: plotting lives in viz/ only, every figure function writes a PNG from
tiny plain data, and each draws what its command promises, in the shared look."""

from pathlib import Path

import numpy as np
import pytest

from diktiometric.lasmap.views import Chain, Corner, CornerKind, EndingReason, LocalView

REPO = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def test_importing_the_figures_does_not_load_matplotlib():
    import subprocess
    import sys

    code = "import sys, viz.figures, viz.style; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# --- tiny plain data -------------------------------------------------------------------------

COV = np.diag([1e-4, 4e-4])  # σ 1 cm along x, 2 cm along y


def _view() -> LocalView:
    """A convex and a concave corner, two ending corners (occluded, no echo), one chain."""
    corners = (
        Corner(0, np.array([1.0, 0.0]), COV, CornerKind.CONVEX, width_rad=1.5),
        Corner(1, np.array([1.0, 1.0]), COV, CornerKind.CONCAVE, width_rad=1.6),
        Corner(
            2, np.array([0.0, 1.0]), COV, CornerKind.ENDING, ending_reason=EndingReason.OCCLUDED
        ),
        Corner(
            3, np.array([1.0, -1.0]), COV, CornerKind.ENDING, ending_reason=EndingReason.NO_ECHO
        ),
    )
    points = np.array([[1.0, -0.5], [1.0, 0.5], [0.5, 1.0]])
    return LocalView(corners=corners, chains=(Chain((3, 0, 1, 2)),), points_xy=points)


SQUARE = {0: np.array([0.0, 0.0]), 1: np.array([4.0, 0.0]), 2: np.array([4.0, 3.0])}
SQUARE[3] = np.array([0.0, 3.0])


def _room_view(offset_by_id: dict[int, np.ndarray]) -> LocalView:
    corners = tuple(
        Corner(i, SQUARE[i] + offset_by_id.get(i, 0.0), COV, CornerKind.CONCAVE) for i in SQUARE
    )
    return LocalView(corners=corners, chains=(Chain((0, 1, 2, 3), closed=True),))


def _summary(methods=("corners", "icp")) -> dict:
    def figs(n, success, false, err):
        return {"n": n, "success_rate": success, "false_match_rate": false, "err_m_median": err}

    return {
        "bands": [[0.25, 0.5], [0.5, 1.0]],
        "methods": {
            m: {"bands": {"0.25-0.5": figs(10, 0.9 - 0.1 * k, 0.0, 0.002), "0.5-1": {"n": 0}}}
            for k, m in enumerate(methods)
        },
    }


@pytest.fixture
def captured(monkeypatch):
    """The figures saved while a test runs (saved for real too): module name -> [figure]."""
    import viz.figures.coverage
    import viz.figures.diktiometric_map
    import viz.figures.local_view
    import viz.figures.matching
    import viz.figures.merging
    import viz.figures.occupancy
    import viz.figures.run
    import viz.style

    figs: dict[str, list] = {}
    real_save = viz.style.save_figure

    def keep(module_name):
        def save(fig, path, **kw):
            figs.setdefault(module_name, []).append(fig)
            # draw before closing: the artists stay readable afterwards
            fig.canvas.draw()
            return real_save(fig, path, **kw)

        return save

    modules = (
        viz.figures.run,
        viz.figures.local_view,
        viz.figures.merging,
        viz.figures.matching,
        viz.figures.occupancy,
        viz.figures.diktiometric_map,
        viz.figures.coverage,
    )
    for mod in modules:
        monkeypatch.setattr(mod, "save_figure", keep(mod.__name__.rsplit(".", 1)[-1]))
    return figs


def _assert_png(path: Path, min_bytes: int = 3_000) -> None:
    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > min_bytes
    assert not list(Path(path).parent.glob(".*.tmp*")), "a temporary file was left behind"


def _run_args(laser_xy=None, sonar_xy=None):
    walls = {"wall": np.array([[[0.0, 0.0], [4.0, 0.0]], [[4.0, 0.0], [4.0, 3.0]]])}
    walls["glass"] = np.array([[[0.0, 3.0], [4.0, 3.0]]])
    true_xy = np.array([[0.5, 0.5], [1.5, 1.0], [2.5, 1.5]])
    odom_xy = true_xy + [[0.0, 0.0], [0.05, -0.05], [0.1, -0.12]]
    laser = np.array([[3.9, 0.5], [3.9, 1.0], [2.0, 0.1]]) if laser_xy is None else laser_xy
    sonar = np.array([[3.8, 2.0]]) if sonar_xy is None else sonar_xy
    return walls, true_xy, odom_xy, laser, sonar


def _grid_args():
    """A 4 m x 3 m grid at 0.5 m: free but for an occupied right-hand column."""
    p = np.full((6, 8), 0.2)
    p[:, -1] = 0.9
    entropy = np.linspace(0.0, 1.0, 48).reshape(6, 8)
    walls, true_xy, _, _, _ = _run_args()
    return p, entropy, (0.0, 4.0, 0.0, 3.0), walls, true_xy


# --- every figure writes a PNG from tiny plain data --------------------------------------------


def test_every_figure_function_writes_a_png(tmp_path):
    from viz.figures import (
        plot_fig2,
        plot_local_view,
        plot_match_eval,
        plot_occupancy,
        plot_scan_features,
        plot_simulated_run,
    )

    walls, true_xy, odom_xy, laser, sonar = _run_args()
    written = [
        plot_simulated_run(tmp_path / "run.png", walls, true_xy, odom_xy, laser, sonar, "run"),
        plot_local_view(tmp_path / "lv.png", _view(), "view"),
        plot_scan_features(tmp_path / "scan.png", _view(), "scan", np.array([[1.0, 0.0]])),
        plot_fig2(
            tmp_path / "fig2.png",
            SQUARE,
            _room_view({1: np.array([0.02, 0.0])}),
            np.array([[4.0, 0.01], [4.0, 3.0]]),
            [1, 2],
            np.array([2.0, 1.5]),
            {"classical": (_room_view({}), 0.4), "wls": (_room_view({}), 3.0)},
        ),
        plot_match_eval(_summary(), tmp_path / "me.png", "match-eval"),
        plot_occupancy(tmp_path / "grid.png", *_grid_args()),
    ]
    for path in written:
        _assert_png(path)


def test_figures_of_empty_data_are_empty_figures_not_crashes(tmp_path):
    from viz.figures import plot_match_eval, plot_scan_features, plot_simulated_run

    empty = np.zeros((0, 2))
    plot_simulated_run(tmp_path / "run.png", {}, empty, empty, empty, empty, "nothing")
    plot_scan_features(tmp_path / "scan.png", LocalView(corners=()), "empty scan", empty)
    plot_match_eval({"bands": [], "methods": {}}, tmp_path / "me.png", "no pairs")
    for name in ("run.png", "scan.png", "me.png"):
        _assert_png(tmp_path / name, min_bytes=1_000)


# --- what each figure shows --------------------------------------------------------------------


def _laser_pixels(path: Path) -> int:
    """Pixels of the laser colour (blended on white at any alpha): purple, r and b above g."""
    import matplotlib.image

    from viz.style import LASER_COLOUR, rgb

    img = matplotlib.image.imread(str(path))[..., :3] * 255.0
    target = np.array(rgb(LASER_COLOUR), dtype=float)
    white = np.full(3, 255.0)
    # the alpha that would blend the laser colour on white into each pixel, least squares
    a = np.clip(((img - white) @ (target - white)) / ((target - white) @ (target - white)), 0, 1)
    blended = white + a[..., None] * (target - white)
    close = np.linalg.norm(img - blended, axis=-1) < 12.0
    return int(np.sum(close & (a > 0.25)))


def test_laser_hits_are_visible_in_the_run_figure(tmp_path):
    """Twenty isolated laser hits must make some ten pixels of laser colour each (at s=0.6,
    alpha 0.35 they made ~4, legend included: invisible on a whole run)."""
    from viz.figures import plot_simulated_run

    hits = np.column_stack([np.linspace(0.5, 3.5, 20), np.full(20, 2.2)])
    walls, true_xy, odom_xy, _, sonar = _run_args()
    plot_simulated_run(tmp_path / "with.png", walls, true_xy, odom_xy, hits, sonar, "hits")
    plot_simulated_run(tmp_path / "without.png", walls, true_xy, odom_xy, hits[:0], sonar, "-")
    extra = _laser_pixels(tmp_path / "with.png") - _laser_pixels(tmp_path / "without.png")
    assert extra >= 20 * 10


def test_run_figure_draws_materials_paths_and_hits_in_the_shared_colours(tmp_path, captured):
    import matplotlib.colors as mcolors

    from viz.figures import plot_simulated_run
    from viz.style import LASER_COLOUR, MATERIAL_COLOURS, PATH_COLOURS, SONAR_COLOUR

    walls, true_xy, odom_xy, laser, sonar = _run_args()
    plot_simulated_run(tmp_path / "run.png", walls, true_xy, odom_xy, laser, sonar, "run")
    (fig,) = captured["run"]
    ax = fig.axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    assert mcolors.same_color(lines["wall"].get_color(), MATERIAL_COLOURS["wall"])
    assert mcolors.same_color(lines["glass"].get_color(), MATERIAL_COLOURS["glass"])
    assert lines["glass"].get_linestyle() == "--"
    np.testing.assert_allclose(lines["true path"].get_xydata(), true_xy)
    np.testing.assert_allclose(lines["odometry"].get_xydata(), odom_xy)
    assert mcolors.same_color(lines["odometry"].get_color(), PATH_COLOURS["odometry"])
    scatters = {c.get_label(): c for c in ax.collections}
    np.testing.assert_allclose(scatters["laser hits"].get_offsets(), laser)
    np.testing.assert_allclose(scatters["sonar echoes"].get_offsets(), sonar)
    assert mcolors.same_color(scatters["laser hits"].get_facecolor()[0][:3], LASER_COLOUR)
    assert mcolors.same_color(scatters["sonar echoes"].get_facecolor()[0][:3], SONAR_COLOUR)


def test_scan_figure_marks_endings_by_reason_truth_and_magnified_ellipses(tmp_path, captured):
    import matplotlib.colors as mcolors

    from viz.figures import plot_scan_features
    from viz.style import CORNER_COLOURS, ENDING_MARKERS

    truth = np.array([[1.0, 0.0], [1.0, 1.0]])
    plot_scan_features(tmp_path / "scan.png", _view(), "scan 0", truth, ellipse_magnify=10.0)
    (fig,) = captured["local_view"]
    ax = fig.axes[0]
    assert "2 corners, 2 ending corners, 1 chains" in ax.get_title()
    lines = {ln.get_label(): ln for ln in ax.lines}
    for reason, xy in (("occluded", [0.0, 1.0]), ("no_echo", [1.0, -1.0])):
        ln = lines[f"ending: {reason}"]
        assert ln.get_marker() == ENDING_MARKERS[reason]
        assert mcolors.same_color(ln.get_markeredgecolor(), CORNER_COLOURS["ending"])
        np.testing.assert_allclose(ln.get_xydata(), [xy])
    np.testing.assert_allclose(lines["true visible corner"].get_xydata(), truth)
    np.testing.assert_allclose(lines["sensor"].get_xydata(), [[0.0, 0.0]])
    scatters = {c.get_label(): c.get_offsets() for c in ax.collections if c.get_label()}
    np.testing.assert_allclose(scatters["convex"], [[1.0, 0.0]])
    np.testing.assert_allclose(scatters["concave"], [[1.0, 1.0]])
    assert "ending" not in scatters  # endings are drawn by reason, not as plain dots
    # the convex corner's 3σ ellipse, ten times larger: ±0.3 m in x, ±0.6 m in y
    ring = [
        ln.get_xydata()
        for ln in ax.lines
        if mcolors.same_color(ln.get_color(), CORNER_COLOURS["convex"])
        and ln.get_marker() in ("None", "")
    ]
    assert len(ring) == 1
    xy = ring[0][np.isfinite(ring[0][:, 0])]
    np.testing.assert_allclose(xy.min(axis=0), [0.7, -0.6], atol=5e-3)
    np.testing.assert_allclose(xy.max(axis=0), [1.3, 0.6], atol=5e-3)


def test_fig2_magnifies_errors_colours_estimators_and_reports_the_worst_angle(tmp_path, captured):
    import matplotlib.colors as mcolors

    from viz.figures import plot_fig2
    from viz.style import ESTIMATOR_COLOURS

    skewed = _room_view({2: np.array([0.01, 0.0])})  # corner 2 off by 1 cm in x
    merges = {"classical": (skewed, 0.5), "wls": (_room_view({}), 2.0)}
    plot_fig2(
        tmp_path / "fig2.png",
        SQUARE,
        _room_view({}),
        np.array([[4.0, 0.0]]),
        [1],
        np.array([2.0, 1.5]),
        merges,
        magnify=15.0,
    )
    (fig,) = captured["merging"]
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 3  # (a) and one panel per estimator
    b, c = axes[1], axes[2]
    assert b.get_title().startswith("(b) classical") and c.get_title().startswith("(c)")
    (room_b,) = [ln for ln in b.lines if ln.get_label().startswith("N (")]
    assert mcolors.same_color(room_b.get_color(), ESTIMATOR_COLOURS["classical"])
    # the 1 cm error is drawn 15 cm off
    np.testing.assert_allclose(room_b.get_xydata()[2], [4.15, 3.0], atol=1e-9)
    (room_c,) = [ln for ln in c.lines if ln.get_label().startswith("N (")]
    assert mcolors.same_color(room_c.get_color(), ESTIMATOR_COLOURS["wls"])
    # a 1 cm shift over a 3 m wall turns the corners by atan(0.01 / 3)
    worst = np.degrees(np.arctan(0.01 / 3.0))
    assert f"{worst:.2f}°" in b.get_title()
    assert "0.00°" in c.get_title()


@pytest.mark.parametrize(
    ("loop", "expected_deg"),
    [
        ([[0, 0], [2, 0], [2, 1], [0, 1]], 0.0),
        ([[0, 0], [2, 0], [3, 1], [1, 1]], 45.0),  # a parallelogram: 45° and 135° corners
        ([[0, 0], [1, 0]], 0.0),  # too few corners to have an angle
    ],
)
def test_worst_right_angle(loop, expected_deg):
    from viz.figures import worst_right_angle_deg

    assert worst_right_angle_deg(np.array(loop, dtype=float)) == pytest.approx(expected_deg)


def test_match_eval_bars_follow_the_summary_in_the_method_colours(tmp_path, captured):
    import matplotlib.colors as mcolors

    from viz.figures import plot_match_eval
    from viz.style import METHOD_COLOURS

    plot_match_eval(_summary(("corners", "icp")), tmp_path / "me.png", "match-eval")
    (fig,) = captured["matching"]
    success = fig.axes[0]
    bars = {}
    for patch in success.patches:
        colour = mcolors.to_hex(patch.get_facecolor())
        bars.setdefault(colour, []).append(patch.get_height())
    corners = bars[mcolors.to_hex(METHOD_COLOURS["corners"])]
    icp = bars[mcolors.to_hex(METHOD_COLOURS["icp"])]
    assert corners[0] == pytest.approx(90.0) and icp[0] == pytest.approx(80.0)
    assert np.isnan(corners[1]) and np.isnan(icp[1])  # an empty band has no bar
    err = [p.get_height() for p in fig.axes[2].patches]
    assert err[0] == pytest.approx(0.2)  # 2 mm in cm
    labels = [t.get_text() for t in success.get_legend().get_texts()]
    assert labels == ["corners", "icp"]


def test_occupancy_figure_shows_the_grids_targets_and_goals(tmp_path, captured):
    import matplotlib.colors as mcolors

    from viz.figures import plot_occupancy
    from viz.style import REACHABLE_COLOURS, TARGET_COLOUR

    p, entropy, extent, walls, path_xy = _grid_args()
    targets = [(np.array([1.0, 1.0]), 12.4), (np.array([2.0, 2.5]), 3.0)]
    goals = [(np.array([3.75, 1.0]), False), (np.array([0.5, 0.5]), True)]
    plot_occupancy(
        tmp_path / "grid.png", p, entropy, extent, walls, path_xy, "true", targets, goals
    )
    (fig,) = captured["occupancy"]
    occ, ent = fig.axes[0], fig.axes[1]
    np.testing.assert_allclose(occ.images[0].get_array(), p)
    np.testing.assert_allclose(ent.images[0].get_array(), entropy)
    assert occ.images[0].get_extent() == list(extent)
    texts = [t.get_text() for t in ent.texts]
    assert texts == ["1: 12b", "2: 3b"]
    assert all(mcolors.same_color(t.get_color(), TARGET_COLOUR) for t in ent.texts)
    lines = {ln.get_label(): ln for ln in occ.lines}
    np.testing.assert_allclose(lines["goal unreachable"].get_xydata(), [[3.75, 1.0]])
    np.testing.assert_allclose(lines["goal reachable"].get_xydata(), [[0.5, 0.5]])
    assert mcolors.same_color(lines["goal unreachable"].get_color(), REACHABLE_COLOURS[False])
    np.testing.assert_allclose(lines["true path"].get_xydata(), path_xy)
    assert "wall" in lines and "glass" in lines


def test_occupancy_figure_without_world_path_or_targets(tmp_path):
    from viz.figures import plot_occupancy

    p, entropy, extent, _, _ = _grid_args()
    _assert_png(plot_occupancy(tmp_path / "grid.png", p, entropy, extent), min_bytes=1_000)


# --- the diktiometric map, the paper's Fig. 3, coverage ----------------------------------------


def _png_size(path: Path) -> tuple[int, int]:
    """(width, height) from the PNG's IHDR chunk."""
    data = Path(path).read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _colour_pixels(path: Path, hex_colour: str, tol: float = 20.0) -> int:
    """How many pixels of the PNG are within ``tol`` (RGB distance, 0..255) of a colour."""
    import matplotlib.image

    from viz.style import rgb

    img = matplotlib.image.imread(str(path))[..., :3] * 255.0
    return int(np.sum(np.linalg.norm(img - np.array(rgb(hex_colour)), axis=-1) < tol))


def _places(n: int = 3):
    from diktiometric.sink import PlaceDrawing

    return [PlaceDrawing(k, np.array([3.0 * k, 0.0, 0.0]), _view(), 2) for k in range(n)]


def test_map_figure_draws_places_arcs_and_loop_closures_distinctly(tmp_path, captured):
    import matplotlib.colors as mcolors

    import viz.figures.diktiometric_map as dm
    from diktiometric.sink import ArcDrawing
    from viz.style import ARC_COLOURS, DPI, PLACE_EXTENT_COLOUR, REJECTED_COLOUR

    chain = [ArcDrawing(0, 1, "corners"), ArcDrawing(1, 2, "icp")]
    accepted = tmp_path / "accepted.png"
    rejected = tmp_path / "rejected.png"
    dm.plot_diktiometric_map(accepted, _places(), [*chain, ArcDrawing(2, 0, "loop")])
    dm.plot_diktiometric_map(rejected, _places(), [*chain, ArcDrawing(2, 0, "loop", False)])
    w, h = dm.MAP_FIGSIZE_IN
    assert _png_size(accepted) == (round(w * DPI), round(h * DPI))
    # the accepted closure in the loop colour, the rejected one in grey and not in that colour
    assert _colour_pixels(accepted, ARC_COLOURS["loop"]) > 200
    assert _colour_pixels(rejected, ARC_COLOURS["loop"]) < 20
    assert _colour_pixels(rejected, REJECTED_COLOUR, tol=12) > 100
    ax = captured["diktiometric_map"][0].axes[0]
    lines = {ln.get_label(): ln for ln in ax.lines}
    # place 0's extent: the box round the view's corners padded by 0.2 m, dashed
    extent = lines["place extent"]
    assert extent.get_linestyle() == "--"
    assert mcolors.same_color(extent.get_color(), PLACE_EXTENT_COLOUR)
    np.testing.assert_allclose(extent.get_xydata().min(axis=0), [-0.2, -1.2])
    np.testing.assert_allclose(extent.get_xydata().max(axis=0), [1.2, 1.2])
    np.testing.assert_allclose(lines["arc: corners"].get_xydata(), [[0, 0], [3, 0]])
    loop = lines["loop closure"].get_xydata()
    np.testing.assert_allclose(loop[[0, -1]], [[6, 0], [0, 0]])  # bowed, from 2 back to 0
    assert np.abs(loop[:, 1]).max() > 0.5
    # every place's chain, placed by its frame: place 2's corners 6 m to the right
    edges = [ln.get_xydata() for ln in ax.lines if ln.get_label() in ("extended views", "_child")]
    scatters = {c.get_label(): c.get_offsets() for c in ax.collections if c.get_label()}
    assert [1.0, 0.0] in scatters["convex"].tolist() and len(edges) >= 1
    assert "3 places, 3 arcs, 1 loop closures (0 rejected)" in ax.get_title()


def test_fig3_has_the_world_with_dashed_glass_the_map_and_the_grid(tmp_path, captured):
    import viz.figures.diktiometric_map as dm
    from diktiometric.sink import ArcDrawing
    from viz.style import DPI

    walls, true_xy, _, _, _ = _run_args()
    p = np.full((6, 8), 0.5)
    p[2:4, 2:6] = 0.05
    out = dm.plot_fig3(
        tmp_path / "fig3.png",
        walls,
        _places(2),
        [ArcDrawing(0, 1, "odometry")],
        p,
        np.array([0.0, 0.0]),
        0.5,
        true_xy,
        "fig3",
    )
    w, h = dm.FIG3_FIGSIZE_IN
    assert _png_size(out) == (round(w * DPI), round(h * DPI))
    world, diktio, grid = captured["diktiometric_map"][0].axes[:3]
    lines = {ln.get_label(): ln for ln in world.lines}
    assert lines["glass"].get_linestyle() == "--" and lines["wall"].get_linestyle() == "-"
    np.testing.assert_allclose(lines["robot path"].get_xydata(), true_xy)
    assert "arc: odometry" in {ln.get_label() for ln in diktio.lines}
    np.testing.assert_allclose(grid.images[0].get_array(), p)
    assert grid.images[0].get_extent() == [0.0, 4.0, 0.0, 3.0]


def test_coverage_figure_has_one_curve_per_label_and_the_target(tmp_path, captured):
    import viz.figures.coverage as cov
    from sensors.errors import DiktiometricError
    from viz.style import COVERAGE_COLOURS, DPI, GOAL_LINE_COLOUR

    d = np.linspace(0.0, 40.0, 41)
    curves = {"negotiated": (d, np.minimum(d / 20.0, 1.0)), "frontier": (d, d / 100.0)}
    out = cov.plot_coverage(tmp_path / "coverage.png", curves, "fig3", target=0.9)
    w, h = cov.COVERAGE_FIGSIZE_IN
    assert _png_size(out) == (round(w * DPI), round(h * DPI))
    assert _colour_pixels(out, COVERAGE_COLOURS["negotiated"]) > 300
    assert _colour_pixels(out, COVERAGE_COLOURS["frontier"]) > 300
    ax = captured["coverage"][0].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["negotiated (90% at 18.0 m)", "frontier (never 90%)", "target 90%"]
    (target,) = [ln for ln in ax.lines if ln.get_label() == "target 90%"]
    np.testing.assert_allclose(target.get_ydata(), [0.9, 0.9])
    assert target.get_color() == GOAL_LINE_COLOUR
    with pytest.raises(DiktiometricError, match="'bad'"):
        cov.plot_coverage(tmp_path / "bad.png", {"bad": (d, d[:-1])})


def test_past_max_extents_no_place_outline_hides_the_map(tmp_path, captured):
    import viz.figures.diktiometric_map as dm

    n = dm.MAX_EXTENTS + 1
    dm.plot_diktiometric_map(tmp_path / "many.png", _places(n), [])
    labels = [ln.get_label() for ln in captured["diktiometric_map"][0].axes[0].lines]
    assert "place extent" not in labels
    dm.plot_diktiometric_map(tmp_path / "few.png", _places(n - 1), [])
    labels = [ln.get_label() for ln in captured["diktiometric_map"][-1].axes[0].lines]
    assert "place extent" in labels
