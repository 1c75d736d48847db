"""The ICP baseline: 2D normals, point-to-plane registration with open3d, refusals."""

from __future__ import annotations

import numpy as np
import pytest

from diktiometric.lasmap.matching import IcpConfig, icp_register
from diktiometric.lasmap.matching.icp import normals_2d
from sensors.errors import ConfigError
from sensors.geometry import between, inverse, transform_points, wrap_angle


def _polyline_points(vertices: np.ndarray, spacing_m: float, closed: bool) -> np.ndarray:
    vs = np.vstack([vertices, vertices[:1]]) if closed else vertices
    pts = []
    for a, b in zip(vs[:-1], vs[1:], strict=True):
        n = max(int(np.hypot(*(b - a)) / spacing_m), 1)
        t = np.arange(n) / n
        pts.append(a + t[:, None] * (b - a))
    return np.vstack(pts)


ROOM = np.array([[0, 0], [6, 0], [6, 2], [7, 2], [7, 5], [3, 5], [3, 4], [0, 4]], float)


def _scan(world_xy: np.ndarray, T_world_view: np.ndarray, rng, sigma=0.005) -> np.ndarray:
    pts = transform_points(inverse(T_world_view), world_xy)
    return pts + rng.normal(0, sigma, pts.shape)


def test_normals_of_a_line_are_perpendicular_to_it():
    x = np.linspace(0, 3, 60)
    pts = np.column_stack([x, 0.5 * x + 1.0])
    n = normals_2d(pts, 8)
    d = np.array([1.0, 0.5]) / np.hypot(1.0, 0.5)
    assert np.allclose(np.abs(n @ d), 0.0, atol=1e-9)
    assert np.allclose(np.hypot(*n.T), 1.0)


@pytest.mark.parametrize(
    "T_place, T_view, start_error",
    [
        ([1.0, 1.0, 0.2], [1.6, 1.4, 0.5], [0.2, -0.15, 0.08]),
        ([3.0, 2.0, -1.0], [2.0, 2.5, -0.2], [-0.1, 0.2, -0.1]),
    ],
)
def test_icp_registers_a_room_from_a_perturbed_start(T_place, T_view, start_error):
    rng = np.random.default_rng(3)
    world = _polyline_points(ROOM, 0.03, closed=True)
    T_place, T_view = np.array(T_place), np.array(T_view)
    place, view = _scan(world, T_place, rng), _scan(world, T_view, rng)
    truth = between(T_place, T_view)
    r = icp_register(view, place, truth + np.array(start_error))
    assert r.matched, r.reason
    assert np.hypot(*(r.T_place_view[:2] - truth[:2])) < 0.01
    assert abs(wrap_angle(r.T_place_view[2] - truth[2])) < np.deg2rad(0.2)
    assert r.fitness > 0.9 and r.cov.shape == (3, 3)


def test_icp_refuses_a_corridor():
    """Two parallel walls: nothing fixes the position along them."""
    rng = np.random.default_rng(5)
    walls = np.vstack(
        [
            _polyline_points(np.array([[-20.0, -1.0], [20.0, -1.0]]), 0.03, closed=False),
            _polyline_points(np.array([[-20.0, 1.0], [20.0, 1.0]]), 0.03, closed=False),
        ]
    )
    near = lambda p: p[np.hypot(*p.T) < 8.0]  # noqa: E731 - a scanner's range
    place = near(_scan(walls, np.array([0.0, 0.0, 0.0]), rng))
    view = near(_scan(walls, np.array([1.0, 0.0, 0.0]), rng))
    r = icp_register(view, place, np.array([0.7, 0.05, 0.01]))
    assert r.status == "refused" and "cannot fix" in r.reason


def test_icp_degenerate_input_and_bad_config():
    assert icp_register(np.zeros((2, 2)), np.zeros((10, 2)), np.zeros(3)).status == "refused"
    assert icp_register(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(3)).status == "refused"
    with pytest.raises(ConfigError):
        IcpConfig(max_correspondence_m=())
    with pytest.raises(ConfigError):
        IcpConfig(normal_neighbours=2)


def test_icp_refuses_unrelated_scans():
    rng = np.random.default_rng(6)
    place = _scan(_polyline_points(ROOM, 0.03, True), np.array([1.0, 1.0, 0.0]), rng)
    other = np.array([[0, 0], [2, 0], [2, 9], [0, 9]], float)
    view = _scan(_polyline_points(other, 0.03, True), np.array([1.0, 4.0, 0.0]), rng)
    r = icp_register(view, place, np.zeros(3))
    assert r.status == "refused"
