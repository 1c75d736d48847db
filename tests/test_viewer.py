"""GUIEX in a real viewer: rerun's web viewer, in headless Chromium, draws what the sink sends.

Issue 11: every per-cycle column was recorded, read back by our own decoding, and never drawn
by rerun (hand-built Arrow types). This test looks at the picture: a tiny recording is served
with the rerun CLI, opened in Debian's ``chromium`` (``scripts/viewer-screenshots.py``, which
also makes the full set of screenshots), and the screenshot of the world view must show the
laser hits and the true path in their colours, not only the walls.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _screenshots_module():
    spec = importlib.util.spec_from_file_location(
        "viewer_screenshots", REPO / "scripts" / "viewer-screenshots.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _colour_pixels(png: Path, hex_colour: str, tol: float = 40.0) -> int:
    import matplotlib.image

    from viz.style import rgb

    img = matplotlib.image.imread(str(png))[..., :3] * 255.0
    return int(np.sum(np.linalg.norm(img - np.array(rgb(hex_colour)), axis=-1) < tol))


def _tiny_recording(path: Path) -> Path:
    """A 4 m x 3 m room; five cycles of a robot crossing it, each with 60 laser hits on the
    far wall (in the sensor frame, under the sensor's pose), the true path and an odometric
    one drifting off it."""
    from diktiometric.sink import log_observation
    from sensors.types import LaserScan, Observation
    from viz.rerun.sink import open_rerun_sink

    walls = np.array(
        [[[0, 0], [4, 0]], [[4, 0], [4, 3]], [[4, 3], [0, 3]], [[0, 3], [0, 0]]], dtype=float
    )
    sink, _ = open_rerun_sink(rrd=path)
    sink.world({"wall": walls}, np.array([0.5, 1.5, 0.0]), 0.2)
    angles = np.linspace(-0.3, 0.3, 60)
    for k in range(5):
        pose = np.array([0.5 + 0.4 * k, 1.5 + 0.1 * k, 0.0])
        ranges = (4.0 - pose[0]) / np.cos(angles)  # to the wall x = 4
        scan = LaserScan(angles_rad=angles, ranges_m=ranges, max_range_m=8.0)
        odom = pose + [0.0, -0.15 * k, 0.0]  # drifting away from the true path
        obs = Observation(
            index=k, stamp_s=float(k), odom_pose=odom, scan=scan, sonar=None, true_pose=pose
        )
        log_observation(sink, obs)
    sink.close()
    sink.rec.disconnect()
    return path


def test_the_web_viewer_draws_the_laser_hits_and_the_path(tmp_path):
    from viz.style import LASER_COLOUR, PATH_COLOURS

    shots = _screenshots_module()
    rrd = _tiny_recording(tmp_path / "tiny.rrd")
    (png,) = shots.shoot(rrd, tmp_path, ["world"], occupancy=False, size=(800, 600))
    laser = _colour_pixels(png, LASER_COLOUR)
    path = _colour_pixels(png, PATH_COLOURS["true"])
    odometry = _colour_pixels(png, PATH_COLOURS["odometry"])
    # 60 hits of 5 cm across on a 4 m room 800 px wide: hundreds of laser-coloured pixels;
    # before issue 11's fix there were none (the walls alone were drawn)
    assert laser > 150, f"{laser} laser-coloured pixels in {png}"
    assert path > 50, f"{path} true-path-coloured pixels in {png}"
    assert odometry > 50, f"{odometry} odometry-coloured pixels in {png}"
