"""The LocalView contract and its internal relations (distances, widths, their variances)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from diktiometric.lasmap.features import extract_local_view
from diktiometric.lasmap.views import (
    Chain,
    Corner,
    CornerKind,
    LocalView,
    build_local_view,
    internal_relations,
)
from sensors.errors import ConfigError, DataError
from sensors.laser import Laser, LaserConfig
from sensors.world import world_from_dict

ROOM_XY = np.array([[0, 0], [6, 0], [6, 4], [0, 4]], float)


@pytest.fixture(scope="module")
def room_views():
    """300 seeded scans of a rectangular room from one pose: every view has its 4 corners."""
    world = world_from_dict(
        {
            "name": "room",
            "robot": {"start": [2.0, 1.5, 0.0], "radius": 0.2},
            "obstacles": [{"name": "r", "material": "wall", "polygon": ROOM_XY.tolist()}],
        }
    )
    laser = Laser(world, LaserConfig())
    rng = np.random.default_rng(7)
    pose = np.array([2.0, 1.5, 0.0])
    views = [extract_local_view(laser.scan(pose, rng)) for _ in range(300)]
    assert all(len(v) == 4 and v.chains[0].closed for v in views)
    return views, ROOM_XY - pose[:2]


def _by_position(view, truth_xy):
    """The view's corners in the order of the true corners."""
    return [min(view.corners, key=lambda c, t=t: np.hypot(*(c.xy - t))) for t in truth_xy]


def test_corner_covariances_are_honest(room_views):
    views, truth = room_views
    nees = []
    for v in views:
        for c, t in zip(_by_position(v, truth), truth, strict=True):
            e = c.xy - t
            nees.append(e @ np.linalg.solve(c.cov, e))
    n = len(nees)
    lo, hi = chi2.ppf(0.005, 2 * n) / n, chi2.ppf(0.995, 2 * n) / n
    assert lo <= np.mean(nees) <= hi


def test_internal_relation_variances_match_their_spread(room_views):
    """Distances between corners (consecutive ones share a line, so their errors correlate)
    and widths: the predicted variance matches the spread over 300 scans."""
    views, truth = room_views
    values: dict[tuple, list[float]] = {}
    predicted: dict[tuple, list[float]] = {}
    for v in views:
        order = {c.id: k for k, c in enumerate(_by_position(v, truth))}
        for r in v.relations:
            key = (r.kind, tuple(sorted(order[i] for i in r.ids)))
            values.setdefault(key, []).append(r.value)
            predicted.setdefault(key, []).append(r.var)
    assert {k for k in values if k[0] == "width"} == {("width", (i,)) for i in range(4)}
    assert sum(k[0] == "distance" for k in values) == 6  # every pair of the 4 corners
    for key, vals in values.items():
        ratio = np.var(vals, ddof=1) / np.mean(predicted[key])
        # 300 samples: the sample variance is within ±25 % of the truth at > 3 sigma.
        assert 0.75 < ratio < 1.33, (key, ratio)
    widths = [np.mean(values[("width", (i,))]) for i in range(4)]
    assert np.allclose(widths, math.pi / 2, atol=math.radians(0.2))
    d01 = np.mean(values[("distance", (0, 1))])
    assert abs(d01 - 6.0) < 0.005


def _meet(l1, l2):
    n = np.array([[math.cos(l1[0]), math.sin(l1[0])], [math.cos(l2[0]), math.sin(l2[0])]])
    return np.linalg.solve(n, [l1[1], l2[1]])


def test_distance_variance_counts_the_shared_edge():
    """Two corners on one edge: sampling the three lines gives the variance that
    internal_relations predicts, and leaving out the shared line's cross-covariance would not."""
    from diktiometric.lasmap.features import intersection_jacobians
    from diktiometric.lasmap.views import Line

    mean = [(0.3, 2.0), (1.5, 3.0), (2.6, 2.5)]  # (alpha, rho), meeting at 69° and 63°
    # The shared line (the middle one) is the least certain, so its cross-covariance matters.
    covs = [
        np.array([[5e-5, 1e-5], [1e-5, 4e-5]]),
        np.array([[1.5e-3, -3e-4], [-3e-4, 1e-3]]),
        np.array([[4e-5, 0.0], [0.0, 6e-5]]),
    ]
    lines = [Line(a, r, c, 50) for (a, r), c in zip(mean, covs, strict=True)]
    corners = []
    for k, (la, lb) in enumerate([(lines[0], lines[1]), (lines[1], lines[2])]):
        J1, J2 = intersection_jacobians(la, lb)
        cov = J1 @ la.cov @ J1.T + J2 @ lb.cov @ J2.T
        xy = _meet((la.alpha_rad, la.rho_m), (lb.alpha_rad, lb.rho_m))
        corners.append(Corner(k + 1, xy, cov, CornerKind.CONCAVE, 1.0, 1e-3))
    ending = [
        Corner(0, np.zeros(2), np.eye(2), CornerKind.ENDING),
        Corner(3, np.zeros(2), np.eye(2), CornerKind.ENDING),
    ]
    view_corners = [ending[0], *corners, ending[1]]
    chain = Chain((0, 1, 2, 3), tuple(lines))
    rel = next(r for r in internal_relations(view_corners, (chain,)) if r.kind == "distance")
    rng = np.random.default_rng(3)
    samples = [rng.multivariate_normal(m, c, 20000) for m, c in zip(mean, covs, strict=True)]
    d = [np.hypot(*(_meet(l1, l2) - _meet(l0, l1))) for l0, l1, l2 in zip(*samples, strict=True)]
    assert np.var(d) == pytest.approx(rel.var, rel=0.05)
    a, b = corners
    g = (b.xy - a.xy) / np.hypot(*(b.xy - a.xy))
    naive = g @ a.cov @ g + g @ b.cov @ g
    assert abs(naive - np.var(d)) > 0.1 * np.var(d)  # well outside the 5 % above


def _corner(i, xy, kind=CornerKind.CONCAVE, width=math.pi / 2):
    return Corner(i, np.asarray(xy, float), np.eye(2) * 1e-4, kind, width, 1e-4)


def test_relation_choices_and_widths_only():
    corners = [_corner(0, [0, 0]), _corner(1, [1, 0]), _corner(2, [5, 5])]
    chains = (Chain((0, 1)), Chain((2,)))
    every = internal_relations(corners, chains, "all")
    chain = internal_relations(corners, chains, "chain")
    none = internal_relations(corners, chains, "none")
    assert sum(r.kind == "distance" for r in every) == 3
    assert [r.ids for r in chain if r.kind == "distance"] == [(0, 1)]
    assert all(r.kind == "width" for r in none) and len(none) == 3
    d = next(r for r in every if r.ids == (0, 1))
    assert d.value == pytest.approx(1.0) and d.var == pytest.approx(2e-4)
    with pytest.raises(ConfigError, match="pairs must be all, chain or none"):
        internal_relations(corners, chains, "some")


def test_build_local_view_checks_ids_and_neighbours():
    ending = Corner(3, np.zeros(2), np.eye(2), CornerKind.ENDING)
    with pytest.raises(DataError, match="ids"):
        build_local_view([_corner(1, [0, 0])], [])
    closed = build_local_view(
        [_corner(0, [0, 0]), _corner(1, [1, 0]), _corner(2, [1, 1])],
        [Chain((0, 1, 2), closed=True)],
    )
    assert closed.neighbours(0) == (2, 1)
    open_ = build_local_view(
        [_corner(0, [0, 0]), _corner(1, [1, 0]), _corner(2, [1, 1]), ending], [Chain((3, 0, 1))]
    )
    assert open_.neighbours(3) == (None, 0)
    assert open_.neighbours(1) == (0, None)
    assert open_.neighbours(2) == (None, None)
    assert len(open_.real_corners()) == 3


def test_an_empty_view_has_empty_arrays():
    v = LocalView(corners=())
    assert len(v) == 0 and v.corners_xy.shape == (0, 2) and v.corner_covs.shape == (0, 2, 2)


def test_match_caches_are_explicit_and_survive_pickling(tmp_path):
    """What matching derives from a view lives in its declared ``derived`` cache under keys of
    plain parameters (no ``id()``); a place saved and reloaded matches as before."""
    import pickle

    from diktiometric.lasmap.matching import MatchConfig, match_views
    from diktiometric.lasmap.views import DerivedCache

    world = world_from_dict(
        {
            "name": "room",
            "robot": {"start": [2.0, 1.5, 0.0], "radius": 0.2},
            "obstacles": [
                {"name": "r", "material": "wall", "polygon": ROOM_XY.tolist()},
                {
                    "name": "box",
                    "material": "wall",
                    "polygon": [[4, 2.5], [5, 2.5], [5, 3], [4, 3]],
                },
            ],
        }
    )
    laser = Laser(world, LaserConfig())
    rng = np.random.default_rng(3)
    place = extract_local_view(laser.scan(np.array([2.0, 1.5, 0.0]), rng))
    view = extract_local_view(laser.scan(np.array([2.4, 1.7, 0.2]), rng))
    first = match_views(view, place)
    assert first.matched
    assert len(place.derived) > 0 and "derived" not in repr(place) and "_by_id" not in repr(place)
    for key in place.derived._values:
        flat = key if isinstance(key, tuple) else (key,)
        flat = [x for k in flat for x in (k if isinstance(k, tuple) else (k,))]
        assert all(isinstance(x, str | float | int) for x in flat), key
    path = tmp_path / "place.pkl"
    path.write_bytes(pickle.dumps(place))
    again = pickle.loads(path.read_bytes())
    assert isinstance(again.derived, DerivedCache) and len(again.derived) == 0
    assert again.corner(2).id == 2
    for _ in range(2):  # reloaded, then matched again from its own cache
        second = match_views(view, again)
        np.testing.assert_array_equal(second.T_place_view, first.T_place_view)
        np.testing.assert_array_equal(second.cov, first.cov)
        assert second.pairs == first.pairs
    # Another configuration derives its own entries beside the first one's.
    n = len(again.derived)
    match_views(view, again, config=MatchConfig(floor_sigma_m=0.03))
    assert len(again.derived) > n
